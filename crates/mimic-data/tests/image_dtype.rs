//! `image` features (PNG bytes in parquet, as in LeRobot's `*_image` ALOHA datasets): a copy of
//! the v2.1 fixture whose camera moves from mp4 into its parquet files must read back the same
//! frames, exactly (PNG is lossless).

use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use arrow_array::{ArrayRef, BinaryArray, RecordBatch, StringArray, StructArray};
use arrow_schema::{DataType, Field, Fields, Schema};
use mimic_data::{LeRobotDataset, Loader, LoaderConfig, RgbImage};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

mod common;
use common::fixture;

fn png(img: &RgbImage) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, img.width, img.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header().expect("header").write_image_data(&img.pixels).expect("data");
    }
    out
}

fn copy_meta(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst.join("meta")).expect("mkdir");
    for f in ["episodes.jsonl", "tasks.jsonl", "episodes_stats.jsonl", "info.json"] {
        std::fs::copy(src.join("meta").join(f), dst.join("meta").join(f)).expect("copy");
    }
}

/// The v2.1 fixture with its camera stored as PNG structs in the episode parquet files.
fn image_dataset(dst: &Path) -> LeRobotDataset {
    let src_root = fixture("tiny_v21_a");
    let src = LeRobotDataset::open(&src_root).expect("fixture");
    copy_meta(&src_root, dst);
    let cam = "observation.images.top";
    for ep in src.episodes() {
        let frames = src.decode_frames(cam, &(ep.from..ep.to).collect::<Vec<_>>()).expect("decode");
        let path = src_root.join(&ep.data_file);
        let reader = ParquetRecordBatchReaderBuilder::try_new(File::open(&path).expect("open")).expect("pq").build().expect("reader");
        let batches: Vec<RecordBatch> = reader.map(|b| b.expect("batch")).collect();
        let batch = arrow_select_concat(&batches);
        let bytes: Vec<Vec<u8>> = frames.iter().map(png).collect();
        let bytes = BinaryArray::from(bytes.iter().map(|b| Some(b.as_slice())).collect::<Vec<_>>());
        let paths = StringArray::from(vec![None::<&str>; frames.len()]);
        let fields = Fields::from(vec![Field::new("bytes", DataType::Binary, true), Field::new("path", DataType::Utf8, true)]);
        let image = StructArray::new(fields.clone(), vec![Arc::new(bytes) as ArrayRef, Arc::new(paths)], None);
        let mut schema_fields: Vec<Field> = batch.schema().fields().iter().map(|f| f.as_ref().clone()).collect();
        schema_fields.push(Field::new(cam, DataType::Struct(fields), true));
        let mut cols = batch.columns().to_vec();
        cols.push(Arc::new(image));
        let out = RecordBatch::try_new(Arc::new(Schema::new(schema_fields)), cols).expect("batch");
        let dst_file = dst.join(&ep.data_file);
        std::fs::create_dir_all(dst_file.parent().expect("parent")).expect("mkdir");
        let mut w = ArrowWriter::try_new(File::create(&dst_file).expect("create"), out.schema(), None).expect("writer");
        w.write(&out).expect("write");
        w.close().expect("close");
    }
    let info_path = dst.join("meta/info.json");
    let mut info: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&info_path).expect("read")).expect("json");
    info["features"][cam]["dtype"] = "image".into();
    info["features"][cam].as_object_mut().expect("obj").remove("info");
    info["video_path"] = serde_json::Value::Null;
    info["total_videos"] = 0.into();
    std::fs::write(&info_path, serde_json::to_string_pretty(&info).expect("ser")).expect("write");
    LeRobotDataset::open(dst).expect("the image dataset opens")
}

fn arrow_select_concat(batches: &[RecordBatch]) -> RecordBatch {
    assert_eq!(batches.len(), 1, "the fixture's episode files are one batch each");
    batches[0].clone()
}

#[test]
fn png_frames_read_back_exactly() {
    let tmp = tempfile::tempdir().expect("tmp");
    let ds = image_dataset(&tmp.path().join("img"));
    let video = LeRobotDataset::open(&fixture("tiny_v21_a")).expect("fixture");
    assert_eq!(ds.info().feature("observation.images.top").expect("cam").dtype, mimic_data::Dtype::Image);
    for row in [0usize, 29, 30, 77, 141] {
        let a = ds.sample(row, 1, true).expect("sample");
        let b = video.sample(row, 1, true).expect("sample");
        assert_eq!(a.images["observation.images.top"], b.images["observation.images.top"], "row {row}");
        assert_eq!(a.observation, b.observation);
    }
    // Through the loader, resized.
    let ds = Arc::new(ds);
    let cfg = LoaderConfig { batch_size: 4, image_size: Some((48, 64)), shuffle: false, ..LoaderConfig::default() };
    let batch = Loader::epoch(ds.clone(), &[0, 1, 2, 3], 0, &cfg).next().expect("batch").expect("decodes");
    let (h, w, px) = &batch.images["observation.images.top"];
    assert_eq!((*h, *w, px.len()), (48, 64, 4 * 3 * 48 * 64));
    let want = video.sample(2, 1, true).expect("s").images["observation.images.top"].resize_bilinear(64, 48).to_chw_f32();
    assert_eq!(&px[2 * want.len()..3 * want.len()], want.as_slice());
}

#[test]
fn a_corrupt_png_is_an_error_naming_the_file() {
    let tmp = tempfile::tempdir().expect("tmp");
    let root = tmp.path().join("img");
    drop(image_dataset(&root));
    // Rewrite info.json to claim a size the PNGs do not have.
    let info_path = root.join("meta/info.json");
    let mut info: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&info_path).expect("read")).expect("json");
    info["features"]["observation.images.top"]["shape"] = serde_json::json!([48, 64, 3]);
    std::fs::write(&info_path, info.to_string()).expect("write");
    let ds = LeRobotDataset::open(&root).expect("opens");
    let e = ds.sample(3, 1, true).expect_err("size mismatch").to_string();
    assert!(e.contains("episode_000000.parquet") && e.contains("info.json says 64x48"), "{e}");
}

#[test]
fn converting_an_image_dataset_makes_videos() {
    let tmp = tempfile::tempdir().expect("tmp");
    drop(image_dataset(&tmp.path().join("img")));
    let dst = tmp.path().join("v30");
    mimic_data::convert::convert_to_v30(&tmp.path().join("img"), &dst, false, |_, _| {}).expect("convert");
    let out = LeRobotDataset::open(&dst).expect("reads");
    let cam = out.info().feature("observation.images.top").expect("cam");
    assert_eq!(cam.dtype, mimic_data::Dtype::Video);
    let reference = LeRobotDataset::open(&fixture("tiny_v30_a")).expect("reference");
    assert_eq!(out.frames(), reference.frames());
    assert!(out.sample(100, 1, true).is_ok());
}
