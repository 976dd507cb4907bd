//! The build without FFmpeg (mimic-data's `video` feature off): the same API as `video` and
//! `encode`, every entry point a clear error, so such a build links no FFmpeg library. Camera
//! frames then travel as PNG images in the parquet files (LeRobot's `image` dtype).

use std::path::{Path, PathBuf};

use crate::error::DataError;

pub(crate) fn unavailable(path: &Path) -> DataError {
    DataError::Video {
        path: path.to_path_buf(),
        message: "this mimic was built without FFmpeg (cargo feature `video` off): it reads and writes camera frames \
                  as PNG images in the parquet files (`mimic record --frames png`), not as videos"
            .into(),
    }
}

/// Video decoding: unavailable in this build.
pub mod video {
    use std::path::Path;

    pub use crate::codecs::{DEFAULT_TOLERANCE_S, FfmpegInfo};
    use crate::error::Result;
    use crate::image::RgbImage;

    /// Reports that this build has no FFmpeg.
    pub fn probe_ffmpeg() -> Result<FfmpegInfo> {
        Err(super::unavailable(&super::PathBuf::from("(ffmpeg)")))
    }

    /// An open video file: never constructed in this build.
    #[derive(Debug)]
    pub struct VideoReader {
        never: std::convert::Infallible,
    }

    impl VideoReader {
        /// Fails: this build decodes no video.
        pub fn open(path: &Path) -> Result<Self> {
            Err(super::unavailable(path))
        }

        /// The codec name.
        pub fn codec(&self) -> &str {
            match self.never {}
        }

        /// The declared duration.
        pub fn declared_duration(&self) -> Option<f64> {
            match self.never {}
        }

        /// Whether the packets reach `from`.
        pub fn packets_reach(&mut self, _from: f64) -> Result<Option<f64>> {
            match self.never {}
        }

        /// Every frame's time.
        pub fn decode_all_times(&mut self) -> Result<Vec<f64>> {
            match self.never {}
        }

        /// Frames at times.
        pub fn frames_at(&mut self, _times: &[f64], _tolerance: f64) -> Result<Vec<RgbImage>> {
            match self.never {}
        }

        /// Frames at times, resized.
        pub fn frames_at_size(&mut self, _times: &[f64], _tolerance: f64, _size: Option<(u32, u32)>) -> Result<Vec<RgbImage>> {
            match self.never {}
        }
    }
}

/// Video encoding: unavailable in this build.
pub mod encode {
    use std::path::Path;

    use crate::error::Result;
    use crate::image::RgbImage;

    /// No encoder in this build.
    pub fn preferred_encoder() -> Option<(&'static str, &'static str)> {
        None
    }

    /// An mp4 being written: never constructed in this build.
    #[derive(Debug)]
    pub struct VideoEncoder {
        never: std::convert::Infallible,
    }

    impl VideoEncoder {
        /// Fails: this build encodes no video.
        pub fn create(path: &Path, _width: u32, _height: u32, _fps: u32) -> Result<Self> {
            Err(super::unavailable(path))
        }

        /// The codec written.
        pub fn codec(&self) -> &'static str {
            match self.never {}
        }

        /// Frames pushed.
        pub fn frames(&self) -> i64 {
            match self.never {}
        }

        /// Adds a frame.
        pub fn push(&mut self, _img: &RgbImage) -> Result<()> {
            match self.never {}
        }

        /// Closes the file.
        pub fn finish(self) -> Result<()> {
            match self.never {}
        }
    }
}
