//! LeRobot datasets for mimic. So far: what the system FFmpeg (through ffmpeg-next) can decode
//! and encode, which the dataset reader and writer rely on for AV1, H.264 and HEVC videos.
#![warn(missing_docs)]

pub mod video;
