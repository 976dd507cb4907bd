//! Converting a dataset to codebase v3.0 (from v2.0 / v2.1, or re-encoding a v3.0 one).
//!
//! A video camera whose codec is the one mimic encodes with (AV1, where FFmpeg has libsvtav1)
//! keeps its files as they are: each is linked (or copied) into the new dataset and its episodes
//! point into it (a v2.1 episode's own mp4 becomes one v3.0 file), so no frame is encoded again.
//! Other cameras, PNG frames, and every camera with `reencode`, are decoded and encoded again.

use std::path::{Path, PathBuf};

use crate::dataset::LeRobotDataset;
use crate::error::{DataError, Result};
use crate::meta::{DEFAULT_COLUMNS, Dtype};
use crate::writer::DatasetWriter;

/// Reads `src` and writes it as v3.0 at `dst`; `progress(done, total)` is called per episode.
/// Videos in the writer's codec are kept as encoded unless `reencode`; the others are decoded
/// and encoded again (AV1 where FFmpeg has an encoder).
pub fn convert_to_v30(src: &Path, dst: &Path, reencode: bool, mut progress: impl FnMut(usize, usize)) -> Result<PathBuf> {
    let ds = LeRobotDataset::open(src)?;
    let info = ds.info();
    let mut features = Vec::new();
    for f in &info.features {
        if DEFAULT_COLUMNS.contains(&f.key.as_str()) {
            continue;
        }
        match f.dtype {
            Dtype::Float32 | Dtype::Bool | Dtype::Video => features.push(f.clone()),
            // PNG frames in parquet become an AV1 (or H.264) video, as LeRobot's v3.0 datasets have.
            Dtype::Image => {
                let mut f = f.clone();
                f.dtype = Dtype::Video;
                f.info = None;
                features.push(f);
            }
            Dtype::Float64 => {
                let mut f = f.clone();
                f.dtype = Dtype::Float32;
                features.push(f);
            }
            other => {
                return Err(DataError::inconsistent(
                    src.join("meta/info.json"),
                    format!("`{}` has dtype {}, which the converter does not carry over yet", f.key, other.as_str()),
                ));
            }
        }
    }
    let mut w = DatasetWriter::create(dst, info.fps, info.robot_type.as_deref(), features.clone())?;
    // Every feature carried over as it is: the rows are copied and the videos kept.
    let unchanged = features.iter().all(|f| info.feature(&f.key).is_some_and(|g| g.dtype == f.dtype && g.shape == f.shape));
    if unchanged && !reencode {
        w.append_dataset(&ds, progress)?;
        return w.finish();
    }
    // Videos are decoded in one pass per episode.
    let total = ds.episodes().len();
    let mut cache = crate::VideoCache::default();
    for (i, ep) in ds.episodes().iter().enumerate() {
        for frame in crate::writer::episode_frames(&ds, ep, &features, &mut cache)? {
            w.add_frame(frame)?;
        }
        w.save_episode()?;
        progress(i + 1, total);
    }
    w.finish()
}
