//! Converting a dataset to codebase v3.0 (from v2.0 / v2.1, or re-encoding a v3.0 one).

use std::path::{Path, PathBuf};

use crate::dataset::LeRobotDataset;
use crate::error::{DataError, Result};
use crate::meta::{DEFAULT_COLUMNS, Dtype};
use crate::writer::DatasetWriter;

/// Reads `src` and writes it as v3.0 at `dst`; `progress(done, total)` is called per episode.
/// Videos are decoded and encoded again (AV1 where FFmpeg has an encoder).
pub fn convert_to_v30(src: &Path, dst: &Path, mut progress: impl FnMut(usize, usize)) -> Result<PathBuf> {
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
