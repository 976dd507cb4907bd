//! Writing LeRobot codebase v3.0 datasets: one data parquet, one mp4 per camera (episodes back
//! to back; after the files kept from another dataset by [`DatasetWriter::append_dataset`]) or,
//! for `image` cameras, PNG frames in the data parquet (as LeRobot's `*_image` datasets keep
//! them), the episode and task tables, stats and info.json.
//!
//! Everything is written under a temporary folder beside the destination and renamed into place
//! by [`DatasetWriter::finish`], so an interrupted or failed write leaves no half dataset behind.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::builder::{ListBuilder, StringBuilder};
use arrow_array::{
    ArrayRef, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int64Array, RecordBatch,
    StringArray, StructArray,
};
use arrow_schema::{DataType, Field, Fields, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use serde_json::{Value, json};

use crate::dataset::LeRobotDataset;
use crate::encode::VideoEncoder;
use crate::error::{DataError, Result};
use crate::image::RgbImage;
use crate::meta::{Dtype, Feature};
use crate::stats::Stats;

/// One frame handed to the writer.
#[derive(Debug, Clone, Default)]
pub struct FrameData {
    /// Numeric features by key (each with the feature's width).
    pub vectors: BTreeMap<String, Vec<f32>>,
    /// Camera frames by key.
    pub images: BTreeMap<String, RgbImage>,
    /// The task being performed.
    pub task: String,
}

#[derive(Debug)]
struct EpisodeRecord {
    length: usize,
    tasks: Vec<String>,
    from: usize,
    /// Per video camera, where the episode's frames are.
    videos: BTreeMap<String, VideoRef>,
}

/// Where one episode's frames of one video camera are: the writer's file number `file` (file
/// `file % 1000` of chunk `file / 1000`) and the time of the episode's frame 0 in it.
#[derive(Debug, Clone, Copy)]
struct VideoRef {
    file: usize,
    from: f64,
}

/// Quantiles LeRobot v3.0 records in stats.
const QUANTILES: [(&str, f64); 5] = [("q01", 0.01), ("q10", 0.10), ("q50", 0.50), ("q90", 0.90), ("q99", 0.99)];

/// Writes one dataset.
#[derive(Debug)]
pub struct DatasetWriter {
    root: PathBuf,
    tmp: PathBuf,
    fps: u32,
    robot_type: Option<String>,
    features: Vec<Feature>,
    tasks: Vec<String>,
    vectors: BTreeMap<String, Vec<f32>>,
    timestamp: Vec<f32>,
    frame_index: Vec<i64>,
    episode_index: Vec<i64>,
    task_index: Vec<i64>,
    episodes: Vec<EpisodeRecord>,
    current: Vec<FrameData>,
    encoders: BTreeMap<String, VideoEncoder>,
    /// The PNG frames of each `image` camera, spilled to a file as they come.
    pngs: BTreeMap<String, PngSpill>,
    /// Per camera and channel: how many pixels had each byte value.
    histograms: BTreeMap<String, [[u64; 256]; 3]>,
    /// Per video camera whose files [`DatasetWriter::append_dataset`] copied: how many (the
    /// writer's own frames go into the next file) and their codec.
    copied_files: BTreeMap<String, (usize, String)>,
    finished: bool,
}

/// PNG frames written back to back into a scratch file inside the temporary folder (a recording
/// at 640x480 holds gigabytes of them), read back in row groups when the data parquet is written.
#[derive(Debug)]
struct PngSpill {
    path: PathBuf,
    out: Option<std::io::BufWriter<std::fs::File>>,
    lengths: Vec<usize>,
}

/// Rows per parquet row group in a dataset with `image` cameras: a reader seeking one frame
/// skips whole groups instead of decoding the column from its start.
const IMAGE_ROWS_PER_GROUP: usize = 100;

/// Where the PNG spills live inside the temporary folder (removed before it is renamed).
const SPILL_DIR: &str = ".frames";

/// Why a video camera cannot be written: `None` with FFmpeg, the build's error without it.
#[cfg(feature = "video")]
fn video_unavailable(_root: &Path) -> Option<DataError> {
    None
}

#[cfg(not(feature = "video"))]
fn video_unavailable(root: &Path) -> Option<DataError> {
    Some(crate::no_video::unavailable(root))
}

fn camera_file(key: &str, file: usize) -> String {
    format!("videos/{key}/chunk-{:03}/file-{:03}.mp4", file / 1000, file % 1000)
}

impl DatasetWriter {
    /// Starts a dataset at `root` (which must not exist or be an empty folder) with the given
    /// user features (state, action, cameras...; the default columns are added).
    pub fn create(root: &Path, fps: u32, robot_type: Option<&str>, features: Vec<Feature>) -> Result<Self> {
        if root.exists() {
            let empty = std::fs::read_dir(root).map_err(|e| DataError::io(root, e))?.next().is_none();
            if !empty {
                return Err(DataError::inconsistent(root, "already exists and is not empty: refusing to overwrite"));
            }
        }
        if fps == 0 {
            return Err(DataError::inconsistent(root, "fps must be at least 1"));
        }
        for f in &features {
            if crate::meta::DEFAULT_COLUMNS.contains(&f.key.as_str()) {
                return Err(DataError::inconsistent(root, format!("`{}` is a default column; do not declare it", f.key)));
            }
            if !matches!(f.dtype, Dtype::Float32 | Dtype::Bool | Dtype::Video | Dtype::Image) {
                return Err(DataError::inconsistent(
                    root,
                    format!("`{}`: the writer stores float32, bool, video and image features (got {})", f.key, f.dtype.as_str()),
                ));
            }
            if f.dtype == Dtype::Video {
                if let Some(e) = video_unavailable(root) {
                    return Err(e);
                }
            }
        }
        let parent = root.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        std::fs::create_dir_all(parent).map_err(|e| DataError::io(parent, e))?;
        let tmp = mimic_core::fsutil::partial_path(root);
        // Partial folders of recordings killed earlier go; the destination never held them.
        mimic_core::fsutil::remove_stale_partials(root);
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).map_err(|e| DataError::io(&tmp, e))?;
        }
        std::fs::create_dir_all(tmp.join("meta")).map_err(|e| DataError::io(&tmp, e))?;
        let vectors = features
            .iter()
            .filter(|f| !f.dtype.is_visual())
            .map(|f| (f.key.clone(), Vec::new()))
            .collect();
        Ok(Self {
            root: root.to_path_buf(),
            tmp,
            fps,
            robot_type: robot_type.map(str::to_string),
            features,
            tasks: Vec::new(),
            vectors,
            timestamp: Vec::new(),
            frame_index: Vec::new(),
            episode_index: Vec::new(),
            task_index: Vec::new(),
            episodes: Vec::new(),
            current: Vec::new(),
            encoders: BTreeMap::new(),
            pngs: BTreeMap::new(),
            histograms: BTreeMap::new(),
            copied_files: BTreeMap::new(),
            finished: false,
        })
    }

    /// Episodes saved so far.
    pub fn episodes(&self) -> usize {
        self.episodes.len()
    }

    /// Adds a frame to the episode in progress, checking it against the features.
    pub fn add_frame(&mut self, frame: FrameData) -> Result<()> {
        for f in &self.features {
            match f.dtype {
                Dtype::Video | Dtype::Image => {
                    let img = frame.images.get(&f.key).ok_or_else(|| {
                        DataError::inconsistent(&self.root, format!("frame lacks camera `{}`", f.key))
                    })?;
                    if img.height as usize != f.shape[0] || img.width as usize != f.shape[1] {
                        return Err(DataError::inconsistent(
                            &self.root,
                            format!("`{}` is {}x{}, declared {}x{}", f.key, img.width, img.height, f.shape[1], f.shape[0]),
                        ));
                    }
                }
                _ => {
                    let v = frame.vectors.get(&f.key).ok_or_else(|| {
                        DataError::inconsistent(&self.root, format!("frame lacks `{}`", f.key))
                    })?;
                    if v.len() != f.width() {
                        return Err(DataError::inconsistent(
                            &self.root,
                            format!("`{}` has {} values, declared {}", f.key, v.len(), f.width()),
                        ));
                    }
                }
            }
        }
        self.current.push(frame);
        Ok(())
    }

    /// Drops the episode in progress (e.g. a failed demonstration).
    pub fn discard_episode(&mut self) {
        self.current.clear();
    }

    /// Ends the episode in progress and stores it.
    pub fn save_episode(&mut self) -> Result<()> {
        self.store_episode(BTreeMap::new())
    }

    /// Adds every episode of `src`, whose features must be this writer's, before any episode of
    /// the writer's own. A video camera whose codec is the one this writer encodes with keeps its
    /// frames as encoded: `src`'s mp4 files are linked (or copied) in unchanged and the episodes
    /// point into them, so no frame loses quality to a second encoding, and the writer's own
    /// episodes go into a file after them. Other cameras' frames are decoded and written again.
    /// The kept frames are still decoded once, for the image stats. `progress(done, total)` is
    /// called per episode.
    pub fn append_dataset(&mut self, src: &LeRobotDataset, mut progress: impl FnMut(usize, usize)) -> Result<()> {
        if !self.episodes.is_empty() || !self.current.is_empty() || !self.copied_files.is_empty() {
            return Err(DataError::inconsistent(&self.root, "append_dataset: add another dataset before any episode of the writer's own"));
        }
        let info_path = src.root().join("meta/info.json");
        for f in &self.features {
            let theirs = src.info().feature(&f.key).ok_or_else(|| DataError::inconsistent(&info_path, format!("has no `{}`, which the dataset being written has", f.key)))?;
            if theirs.dtype != f.dtype || theirs.shape != f.shape {
                return Err(DataError::inconsistent(
                    &info_path,
                    format!("`{}` is {} {:?}, the dataset being written has {} {:?}", f.key, theirs.dtype.as_str(), theirs.shape, f.dtype.as_str(), f.shape),
                ));
            }
        }
        // The video files kept as they are, per camera, in the order episodes first use them.
        let ours = crate::encode::preferred_encoder().map(|(_, codec)| codec);
        let mut kept: BTreeMap<String, Vec<PathBuf>> = BTreeMap::new();
        for f in self.features.iter().filter(|f| f.dtype == Dtype::Video) {
            let codec = src.info().feature(&f.key).and_then(|f| f.video_codec()).map(str::to_string);
            let Some(codec) = codec.filter(|c| Some(c.as_str()) == ours) else { continue };
            let mut files: Vec<PathBuf> = Vec::new();
            for ep in src.episodes() {
                let span = ep.videos.get(&f.key).ok_or_else(|| DataError::inconsistent(src.root().join("meta"), format!("episode {} has no video entry for `{}`", ep.index, f.key)))?;
                if !files.contains(&span.file) {
                    files.push(span.file.clone());
                }
            }
            for (n, file) in files.iter().enumerate() {
                let (from, to) = (src.root().join(file), self.tmp.join(camera_file(&f.key, n)));
                if let Some(dir) = to.parent() {
                    std::fs::create_dir_all(dir).map_err(|e| DataError::io(dir, e))?;
                }
                std::fs::hard_link(&from, &to).or_else(|_| std::fs::copy(&from, &to).map(|_| ())).map_err(|e| DataError::io(&from, e))?;
            }
            self.copied_files.insert(f.key.clone(), (files.len(), codec));
            kept.insert(f.key.clone(), files);
        }
        let total = src.episodes().len();
        let mut cache = crate::VideoCache::default();
        for (i, ep) in src.episodes().iter().enumerate() {
            let frames = episode_frames(src, ep, &self.features, &mut cache)?;
            let mut refs = BTreeMap::new();
            for (cam, files) in &kept {
                let span = &ep.videos[cam];
                let file = files.iter().position(|f| *f == span.file).expect("listed above");
                refs.insert(cam.clone(), VideoRef { file, from: span.from_timestamp });
            }
            self.current = frames;
            self.store_episode(refs)?;
            progress(i + 1, total);
        }
        Ok(())
    }

    /// Stores the episode in progress; the video cameras in `kept` already have its frames in a
    /// file, at the given place, and are not encoded.
    fn store_episode(&mut self, kept: BTreeMap<String, VideoRef>) -> Result<()> {
        if self.current.is_empty() {
            return Err(DataError::inconsistent(&self.root, "save_episode: the episode has no frames"));
        }
        let frames = std::mem::take(&mut self.current);
        let ep = self.episodes.len();
        let from = self.timestamp.len();
        let kept_keys: Vec<String> = kept.keys().cloned().collect();
        let mut videos = kept;
        for f in self.features.iter().filter(|f| f.dtype == Dtype::Video) {
            if !videos.contains_key(&f.key) {
                let file = self.copied_files.get(&f.key).map_or(0, |(n, _)| *n);
                let at = self.encoders.get(&f.key).map_or(0.0, |e| e.frames() as f64 / f64::from(self.fps));
                videos.insert(f.key.clone(), VideoRef { file, from: at });
            }
        }
        let mut ep_tasks: Vec<String> = Vec::new();
        for (i, frame) in frames.into_iter().enumerate() {
            let task = match self.tasks.iter().position(|t| *t == frame.task) {
                Some(t) => t,
                None => {
                    self.tasks.push(frame.task.clone());
                    self.tasks.len() - 1
                }
            };
            if !ep_tasks.contains(&frame.task) {
                ep_tasks.push(frame.task.clone());
            }
            self.timestamp.push(i as f32 / self.fps as f32);
            self.frame_index.push(i as i64);
            self.episode_index.push(ep as i64);
            self.task_index.push(task as i64);
            for (k, col) in self.vectors.iter_mut() {
                col.extend_from_slice(&frame.vectors[k]);
            }
            for (key, img) in &frame.images {
                match self.features.iter().find(|f| f.key == *key).map(|f| f.dtype) {
                    Some(Dtype::Video) if kept_keys.contains(key) => {}
                    Some(Dtype::Video) => {
                        if !self.encoders.contains_key(key) {
                            let (file, codec) = self.copied_files.get(key).map_or((0, None), |(n, c)| (*n, Some(c)));
                            let path = self.tmp.join(camera_file(key, file));
                            let enc = VideoEncoder::create(&path, img.width, img.height, self.fps)?;
                            if let Some(codec) = codec.filter(|c| c.as_str() != enc.codec()) {
                                return Err(DataError::Video {
                                    path,
                                    message: format!("the kept files of `{key}` are {codec}, but the encoder for new frames writes {}", enc.codec()),
                                });
                            }
                            self.encoders.insert(key.clone(), enc);
                        }
                        self.encoders.get_mut(key).expect("inserted above").push(img)?;
                    }
                    Some(Dtype::Image) => {
                        use std::io::Write as _;
                        let png = img.to_png().map_err(|m| DataError::inconsistent(&self.root, format!("`{key}`: {m}")))?;
                        if !self.pngs.contains_key(key) {
                            let dir = self.tmp.join(SPILL_DIR);
                            std::fs::create_dir_all(&dir).map_err(|e| DataError::io(&dir, e))?;
                            let path = dir.join(format!("{}.png-stream", self.pngs.len()));
                            let file = std::fs::File::create(&path).map_err(|e| DataError::io(&path, e))?;
                            self.pngs.insert(key.clone(), PngSpill { path, out: Some(std::io::BufWriter::new(file)), lengths: Vec::new() });
                        }
                        let spill = self.pngs.get_mut(key).expect("inserted above");
                        let out = spill.out.as_mut().expect("open until the data is written");
                        out.write_all(&png).map_err(|e| DataError::io(&spill.path, e))?;
                        spill.lengths.push(png.len());
                    }
                    _ => continue,
                }
                let h = self.histograms.entry(key.clone()).or_insert([[0u64; 256]; 3]);
                for px in img.pixels.chunks_exact(3) {
                    for c in 0..3 {
                        h[c][px[c] as usize] += 1;
                    }
                }
            }
        }
        let length = self.timestamp.len() - from;
        self.episodes.push(EpisodeRecord { length, tasks: ep_tasks, from, videos });
        Ok(())
    }

    /// Writes the tables, stats and info.json, closes the videos and moves the dataset into place.
    pub fn finish(mut self) -> Result<PathBuf> {
        if !self.current.is_empty() {
            self.save_episode()?;
        }
        if self.episodes.is_empty() {
            return Err(DataError::inconsistent(&self.root, "no episodes to write"));
        }
        let encoders = std::mem::take(&mut self.encoders);
        let mut codecs: BTreeMap<String, String> = self.copied_files.iter().map(|(k, (_, c))| (k.clone(), c.clone())).collect();
        for (k, e) in encoders {
            codecs.insert(k, e.codec().to_string());
            e.finish()?;
        }
        self.write_data()?;
        let stats = self.stats_json();
        self.write_episodes()?;
        self.write_tasks()?;
        write_json(&self.tmp.join("meta/stats.json"), &stats)?;
        write_json(&self.tmp.join("meta/info.json"), &self.info_json(&codecs))?;
        mimic_core::fsutil::fault("dataset.rename").map_err(|e| DataError::io(&self.root, e))?;
        std::fs::rename(&self.tmp, &self.root).or_else(|_| {
            // An empty destination folder may exist: replace it.
            std::fs::remove_dir(&self.root).map_err(|e| DataError::io(&self.root, e))?;
            std::fs::rename(&self.tmp, &self.root).map_err(|e| DataError::io(&self.root, e))
        })?;
        self.finished = true;
        Ok(self.root.clone())
    }

    fn all_features(&self) -> Vec<Feature> {
        let mut out = self.features.clone();
        for (key, dtype) in [
            ("timestamp", Dtype::Float32),
            ("frame_index", Dtype::Int64),
            ("episode_index", Dtype::Int64),
            ("index", Dtype::Int64),
            ("task_index", Dtype::Int64),
        ] {
            out.push(Feature { key: key.into(), dtype, shape: vec![1], names: Value::Null, info: None });
        }
        out
    }

    fn write_data(&mut self) -> Result<()> {
        let n = self.timestamp.len();
        let mut fields = Vec::new();
        let mut cols: Vec<ArrayRef> = Vec::new();
        for f in self.features.iter().filter(|f| !f.dtype.is_visual()) {
            let v = &self.vectors[&f.key];
            let w = f.width();
            let (field, col): (Field, ArrayRef) = match (f.dtype, w) {
                (Dtype::Bool, 1) => (
                    Field::new(&f.key, DataType::Boolean, true),
                    Arc::new(BooleanArray::from(v.iter().map(|x| *x != 0.0).collect::<Vec<_>>())),
                ),
                (Dtype::Float32, 1) => {
                    (Field::new(&f.key, DataType::Float32, true), Arc::new(Float32Array::from(v.clone())))
                }
                (Dtype::Bool, _) => {
                    let item = Arc::new(Field::new("element", DataType::Boolean, true));
                    let values = Arc::new(BooleanArray::from(v.iter().map(|x| *x != 0.0).collect::<Vec<_>>()));
                    let list = FixedSizeListArray::try_new(item.clone(), w as i32, values, None)
                        .map_err(|e| DataError::inconsistent(&self.tmp, e.to_string()))?;
                    (Field::new(&f.key, DataType::FixedSizeList(item, w as i32), true), Arc::new(list))
                }
                _ => {
                    let item = Arc::new(Field::new("element", DataType::Float32, true));
                    let list = FixedSizeListArray::try_new(item.clone(), w as i32, Arc::new(Float32Array::from(v.clone())), None)
                        .map_err(|e| DataError::inconsistent(&self.tmp, e.to_string()))?;
                    (Field::new(&f.key, DataType::FixedSizeList(item, w as i32), true), Arc::new(list))
                }
            };
            fields.push(field);
            cols.push(col);
        }
        // `image` cameras: a struct of the PNG bytes and a (null) path per row, as the Hugging
        // Face `Image` feature stores it; their columns are filled in per row group below.
        let struct_fields = Fields::from(vec![Field::new("bytes", DataType::Binary, true), Field::new("path", DataType::Utf8, true)]);
        let image_keys: Vec<String> = self.features.iter().filter(|f| f.dtype == Dtype::Image).map(|f| f.key.clone()).collect();
        let first_image = fields.len();
        for key in &image_keys {
            fields.push(Field::new(key, DataType::Struct(struct_fields.clone()), true));
        }
        fields.push(Field::new("timestamp", DataType::Float32, true));
        cols.push(Arc::new(Float32Array::from(self.timestamp.clone())));
        for (name, v) in [
            ("frame_index", &self.frame_index),
            ("episode_index", &self.episode_index),
            ("index", &(0..n as i64).collect::<Vec<_>>()),
            ("task_index", &self.task_index),
        ] {
            fields.push(Field::new(name, DataType::Int64, true));
            cols.push(Arc::new(Int64Array::from(v.clone())));
        }
        let hf = json!({ "info": { "features": hf_features(&self.all_features()) } });
        let schema = Schema::new(fields).with_metadata(std::collections::HashMap::from([("huggingface".to_string(), hf.to_string())]));
        let path = self.tmp.join("data/chunk-000/file-000.parquet");
        if image_keys.is_empty() {
            return write_parquet(&path, schema, cols);
        }
        for spill in self.pngs.values_mut() {
            if let Some(mut out) = spill.out.take() {
                use std::io::Write as _;
                out.flush().map_err(|e| DataError::io(&spill.path, e))?;
            }
        }
        let mut readers = Vec::new();
        for key in &image_keys {
            let spill = self.pngs.get(key).ok_or_else(|| DataError::inconsistent(&self.root, format!("no frames of `{key}`")))?;
            let file = std::fs::File::open(&spill.path).map_err(|e| DataError::io(&spill.path, e))?;
            readers.push((std::io::BufReader::new(file), &spill.lengths, spill.path.clone()));
        }
        // Group by group: only one group's frames are in memory at a time.
        let mut from = 0;
        write_parquet_groups(&path, schema, Some(IMAGE_ROWS_PER_GROUP), || {
            if from == n {
                return Ok(None);
            }
            let len = IMAGE_ROWS_PER_GROUP.min(n - from);
            let mut group: Vec<ArrayRef> = cols.iter().map(|c| c.slice(from, len)).collect();
            for (i, (reader, lengths, spill)) in readers.iter_mut().enumerate() {
                use std::io::Read as _;
                let mut frames = Vec::with_capacity(len);
                for &bytes in &lengths[from..from + len] {
                    let mut png = vec![0u8; bytes];
                    reader.read_exact(&mut png).map_err(|e| DataError::io(spill.as_path(), e))?;
                    frames.push(png);
                }
                let bytes = BinaryArray::from(frames.iter().map(|b| Some(b.as_slice())).collect::<Vec<_>>());
                let paths = StringArray::from(vec![None::<&str>; len]);
                let col = StructArray::try_new(struct_fields.clone(), vec![Arc::new(bytes) as ArrayRef, Arc::new(paths)], None)
                    .map_err(|e| DataError::inconsistent(spill.as_path(), e.to_string()))?;
                group.insert(first_image + i, Arc::new(col));
            }
            from += len;
            Ok(Some(group))
        })?;
        drop(readers);
        let spills = self.tmp.join(SPILL_DIR);
        std::fs::remove_dir_all(&spills).map_err(|e| DataError::io(&spills, e))
    }

    fn write_episodes(&self) -> Result<()> {
        let n = self.episodes.len();
        let ints = |f: &dyn Fn(usize, &EpisodeRecord) -> i64| -> ArrayRef {
            Arc::new(Int64Array::from(self.episodes.iter().enumerate().map(|(i, e)| f(i, e)).collect::<Vec<_>>()))
        };
        let mut tasks = ListBuilder::new(StringBuilder::new());
        for e in &self.episodes {
            for t in &e.tasks {
                tasks.values().append_value(t);
            }
            tasks.append(true);
        }
        let mut fields = vec![
            Field::new("episode_index", DataType::Int64, true),
            Field::new("tasks", DataType::List(Arc::new(Field::new("item", DataType::Utf8, true))), true),
            Field::new("length", DataType::Int64, true),
            Field::new("data/chunk_index", DataType::Int64, true),
            Field::new("data/file_index", DataType::Int64, true),
            Field::new("dataset_from_index", DataType::Int64, true),
            Field::new("dataset_to_index", DataType::Int64, true),
        ];
        let mut cols: Vec<ArrayRef> = vec![
            ints(&|i, _| i as i64),
            Arc::new(tasks.finish()),
            ints(&|_, e| e.length as i64),
            ints(&|_, _| 0),
            ints(&|_, _| 0),
            ints(&|_, e| e.from as i64),
            ints(&|_, e| (e.from + e.length) as i64),
        ];
        for cam in self.features.iter().filter(|f| f.dtype == Dtype::Video) {
            let k = &cam.key;
            let at = |e: &EpisodeRecord| e.videos.get(k).copied().unwrap_or(VideoRef { file: 0, from: 0.0 });
            fields.push(Field::new(format!("videos/{k}/chunk_index"), DataType::Int64, true));
            cols.push(ints(&|_, e| (at(e).file / 1000) as i64));
            fields.push(Field::new(format!("videos/{k}/file_index"), DataType::Int64, true));
            cols.push(ints(&|_, e| (at(e).file % 1000) as i64));
            let fps = f64::from(self.fps);
            fields.push(Field::new(format!("videos/{k}/from_timestamp"), DataType::Float64, true));
            cols.push(Arc::new(Float64Array::from(self.episodes.iter().map(|e| at(e).from).collect::<Vec<_>>())));
            fields.push(Field::new(format!("videos/{k}/to_timestamp"), DataType::Float64, true));
            cols.push(Arc::new(Float64Array::from(
                self.episodes.iter().map(|e| at(e).from + e.length as f64 / fps).collect::<Vec<_>>(),
            )));
        }
        fields.push(Field::new("meta/episodes/chunk_index", DataType::Int64, true));
        cols.push(ints(&|_, _| 0));
        fields.push(Field::new("meta/episodes/file_index", DataType::Int64, true));
        cols.push(ints(&|_, _| 0));
        debug_assert_eq!(cols[0].len(), n);
        write_parquet(&self.tmp.join("meta/episodes/chunk-000/file-000.parquet"), Schema::new(fields), cols)
    }

    fn write_tasks(&self) -> Result<()> {
        // pandas keeps the task strings as the frame's index, which LeRobot reads back by name.
        let pandas = json!({
            "index_columns": ["__index_level_0__"],
            "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
            "columns": [
                {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
                {"name": "task", "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object", "metadata": null}
            ],
            "attributes": {},
            "creator": {"library": "mimic", "version": env!("CARGO_PKG_VERSION")},
            "pandas_version": "2.2.0"
        });
        let schema = Schema::new(vec![
            Field::new("task_index", DataType::Int64, true),
            Field::new("__index_level_0__", DataType::Utf8, true),
        ])
        .with_metadata(std::collections::HashMap::from([("pandas".to_string(), pandas.to_string())]));
        let cols: Vec<ArrayRef> = vec![
            Arc::new(Int64Array::from((0..self.tasks.len() as i64).collect::<Vec<_>>())),
            Arc::new(StringArray::from(self.tasks.clone())),
        ];
        write_parquet(&self.tmp.join("meta/tasks.parquet"), schema, cols)
    }

    fn stats_json(&self) -> Value {
        let n = self.timestamp.len();
        let index: Vec<f32> = (0..n).map(|i| i as f32).collect();
        let as_f32 = |v: &[i64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
        let (fi, ei, ti) = (as_f32(&self.frame_index), as_f32(&self.episode_index), as_f32(&self.task_index));
        let mut columns: Vec<(&str, usize, &[f32])> =
            self.features.iter().filter(|f| !f.dtype.is_visual()).map(|f| (f.key.as_str(), f.width(), self.vectors[&f.key].as_slice())).collect();
        columns.extend([
            ("timestamp", 1, self.timestamp.as_slice()),
            ("frame_index", 1, fi.as_slice()),
            ("episode_index", 1, ei.as_slice()),
            ("index", 1, index.as_slice()),
            ("task_index", 1, ti.as_slice()),
        ]);
        let stats = Stats::compute(columns.iter().copied());
        let mut out = serde_json::Map::new();
        for (key, w, v) in &columns {
            let s = &stats.features[*key];
            let mut obj = serde_json::Map::new();
            obj.insert("min".into(), json!(s.min));
            obj.insert("max".into(), json!(s.max));
            obj.insert("mean".into(), json!(s.mean));
            obj.insert("std".into(), json!(s.std));
            obj.insert("count".into(), json!([n]));
            let mut sorted: Vec<Vec<f32>> = (0..*w).map(|j| v.iter().skip(j).step_by(*w).copied().collect()).collect();
            sorted.iter_mut().for_each(|c| c.sort_by(f32::total_cmp));
            for (name, q) in QUANTILES {
                let vals: Vec<f64> = sorted.iter().map(|c| quantile_sorted(c, q)).collect();
                obj.insert(name.into(), json!(vals));
            }
            out.insert((*key).to_string(), Value::Object(obj));
        }
        for (key, h) in &self.histograms {
            let chan = |f: &dyn Fn(&[u64; 256]) -> f64| json!([[[f(&h[0])]], [[f(&h[1])]], [[f(&h[2])]]]);
            let count: u64 = h[0].iter().sum();
            let mean = |c: &[u64; 256]| c.iter().enumerate().map(|(v, &k)| v as f64 * k as f64).sum::<f64>() / count as f64 / 255.0;
            let std = |c: &[u64; 256]| {
                let m = mean(c) * 255.0;
                (c.iter().enumerate().map(|(v, &k)| (v as f64 - m).powi(2) * k as f64).sum::<f64>() / count as f64).sqrt() / 255.0
            };
            let min = |c: &[u64; 256]| c.iter().position(|&k| k > 0).unwrap_or(0) as f64 / 255.0;
            let max = |c: &[u64; 256]| c.iter().rposition(|&k| k > 0).unwrap_or(0) as f64 / 255.0;
            let mut obj = serde_json::Map::new();
            obj.insert("min".into(), chan(&min));
            obj.insert("max".into(), chan(&max));
            obj.insert("mean".into(), chan(&mean));
            obj.insert("std".into(), chan(&std));
            obj.insert("count".into(), json!([n]));
            for (name, q) in QUANTILES {
                let quant = |c: &[u64; 256]| {
                    let target = q * count as f64;
                    let mut acc = 0u64;
                    for (v, &k) in c.iter().enumerate() {
                        acc += k;
                        if acc as f64 >= target {
                            return v as f64 / 255.0;
                        }
                    }
                    1.0
                };
                obj.insert(name.into(), chan(&quant));
            }
            out.insert(key.clone(), Value::Object(obj));
        }
        Value::Object(out)
    }

    fn info_json(&self, codecs: &BTreeMap<String, String>) -> Value {
        let mut features = serde_json::Map::new();
        for f in self.all_features() {
            let mut spec = serde_json::Map::new();
            spec.insert("dtype".into(), json!(f.dtype.as_str()));
            spec.insert("shape".into(), json!(f.shape));
            spec.insert("names".into(), f.names.clone());
            if f.dtype == Dtype::Video {
                spec.insert(
                    "info".into(),
                    json!({
                        "video.height": f.shape[0],
                        "video.width": f.shape[1],
                        "video.codec": codecs.get(&f.key).map_or("av1", String::as_str),
                        "video.pix_fmt": "yuv420p",
                        "video.is_depth_map": false,
                        "video.fps": self.fps,
                        "video.channels": 3,
                        "has_audio": false
                    }),
                );
            }
            features.insert(f.key.clone(), Value::Object(spec));
        }
        let has_video = self.features.iter().any(|f| f.dtype == Dtype::Video);
        json!({
            "codebase_version": "v3.0",
            "robot_type": self.robot_type,
            "total_episodes": self.episodes.len(),
            "total_frames": self.timestamp.len(),
            "total_tasks": self.tasks.len(),
            "chunks_size": 1000,
            "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200,
            "fps": self.fps,
            "splits": { "train": format!("0:{}", self.episodes.len()) },
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": if has_video { json!("videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4") } else { Value::Null },
            "features": features,
        })
    }
}

/// The frames of `ep` of `ds` as a writer takes them: per row its task and the vectors of the
/// non-visual `features`, and every visual feature's image, decoded (features are looked up by
/// key in `ds`, whatever their dtype there).
pub(crate) fn episode_frames(ds: &LeRobotDataset, ep: &crate::meta::Episode, features: &[Feature], cache: &mut crate::VideoCache) -> Result<Vec<FrameData>> {
    let rows: Vec<usize> = (ep.from..ep.to).collect();
    let mut frames = Vec::with_capacity(rows.len());
    for &row in &rows {
        // Opening the dataset checked every task_index against the task table.
        let mut frame = FrameData { task: ds.tasks()[ds.frames().task_index[row] as usize].clone(), ..FrameData::default() };
        for f in features.iter().filter(|f| !f.dtype.is_visual()) {
            let v = ds.frames().vector(&f.key, row).ok_or_else(|| DataError::inconsistent(ds.root(), format!("no `{}` at row {row}", f.key)))?;
            frame.vectors.insert(f.key.clone(), v.to_vec());
        }
        frames.push(frame);
    }
    for f in features.iter().filter(|f| f.dtype.is_visual()) {
        for (frame, img) in frames.iter_mut().zip(ds.decode_frames_with(&f.key, &rows, None, cache)?) {
            frame.images.insert(f.key.clone(), img);
        }
    }
    Ok(frames)
}

impl Drop for DatasetWriter {
    fn drop(&mut self) {
        if !self.finished {
            // Leave nothing half-written behind.
            let _ = std::fs::remove_dir_all(&self.tmp);
        }
    }
}

/// Linear-interpolated quantile of sorted values (NumPy's default).
fn quantile_sorted(v: &[f32], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let pos = q * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    let t = pos - lo as f64;
    f64::from(v[lo]) * (1.0 - t) + f64::from(v[hi]) * t
}

fn hf_features(features: &[Feature]) -> Value {
    let mut out = serde_json::Map::new();
    for f in features.iter().filter(|f| f.dtype == Dtype::Image) {
        out.insert(f.key.clone(), json!({ "_type": "Image" }));
    }
    for f in features.iter().filter(|f| !f.dtype.is_visual()) {
        let value = json!({ "dtype": f.dtype.as_str(), "_type": "Value" });
        let spec = if f.width() == 1 && f.shape.len() == 1 {
            value
        } else {
            json!({ "feature": value, "length": f.width(), "_type": "List" })
        };
        out.insert(f.key.clone(), spec);
    }
    Value::Object(out)
}

fn write_parquet(path: &Path, schema: Schema, cols: Vec<ArrayRef>) -> Result<()> {
    let mut cols = Some(cols);
    write_parquet_groups(path, schema, None, || Ok(cols.take()))
}

/// Writes the batches `next` gives until it gives `None` into one parquet file, in row groups of
/// at most `rows_per_group` rows (the writer's default when `None`).
fn write_parquet_groups(
    path: &Path,
    schema: Schema,
    rows_per_group: Option<usize>,
    mut next: impl FnMut() -> Result<Option<Vec<ArrayRef>>>,
) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| DataError::io(dir, e))?;
    }
    let pq = |e: parquet::errors::ParquetError| DataError::Parquet { path: path.to_path_buf(), message: e.to_string() };
    let schema = Arc::new(schema);
    let batch = |cols: Vec<ArrayRef>| {
        RecordBatch::try_new(schema.clone(), cols).map_err(|e| DataError::inconsistent(path, format!("cannot build the table: {e}")))
    };
    let first = next()?.map(batch).transpose()?;
    mimic_core::fsutil::fault("dataset.write").map_err(|e| DataError::io(path, e))?;
    let file = std::fs::File::create(path).map_err(|e| DataError::io(path, e))?;
    let mut props = WriterProperties::builder().set_compression(Compression::SNAPPY);
    if rows_per_group.is_some() {
        props = props.set_max_row_group_row_count(rows_per_group);
    }
    let mut w = ArrowWriter::try_new(file, schema.clone(), Some(props.build())).map_err(pq)?;
    if let Some(b) = first {
        w.write(&b).map_err(pq)?;
        while let Some(cols) = next()? {
            w.write(&batch(cols)?).map_err(pq)?;
        }
    }
    w.close().map_err(pq)?;
    Ok(())
}

fn write_json(path: &Path, v: &Value) -> Result<()> {
    let text = serde_json::to_string_pretty(v).map_err(|e| DataError::json(path, e.to_string()))?;
    mimic_core::fsutil::fault("dataset.write").and_then(|()| std::fs::write(path, text + "\n")).map_err(|e| DataError::io(path, e))
}
