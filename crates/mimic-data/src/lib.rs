//! LeRobot datasets for mimic: reading codebase v2.0, v2.1 and v3.0 (parquet through arrow-rs,
//! video through the system FFmpeg), training samples with action chunks and pad masks,
//! normalization statistics, and writing v3.0 (AV1 video where FFmpeg has an encoder, or PNG
//! frames in the parquet files). Without the `video` feature no FFmpeg library is linked.
#![warn(missing_docs)]

mod codecs;
mod columns;
pub mod convert;
pub mod dataset;
#[cfg(feature = "video")]
pub mod encode;
pub mod error;
pub mod image;
pub mod loader;
pub mod meta;
pub mod split;
pub mod stats;
pub mod synth;
pub mod verify;
#[cfg(feature = "video")]
pub mod video;
#[cfg(not(feature = "video"))]
mod no_video;
#[cfg(not(feature = "video"))]
pub use no_video::{encode, video};
pub mod writer;

pub use dataset::{FrameTable, LeRobotDataset, Sample, VideoCache};
pub use error::{DataError, Result};
pub use image::RgbImage;
pub use loader::{Batch, Loader, LoaderConfig};
pub use split::Split;
pub use meta::{CodebaseVersion, Dtype, Episode, Feature, Info};
pub use stats::{FeatureStats, Stats};
pub use writer::{DatasetWriter, FrameData};
