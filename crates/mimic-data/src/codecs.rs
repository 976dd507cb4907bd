//! What the video code reports, shared by the FFmpeg build and the build without it.

/// Decoders and encoders by the names FFmpeg gives them, with the libraries' versions.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FfmpegInfo {
    /// libavcodec version, `major.minor.micro`.
    pub avcodec: String,
    /// libavformat version.
    pub avformat: String,
    /// libavutil version.
    pub avutil: String,
    /// Decoders present for AV1 (e.g. `libdav1d`).
    pub av1_decoders: Vec<String>,
    /// Decoders present for H.264 and HEVC.
    pub other_decoders: Vec<String>,
    /// AV1 encoders present (e.g. `libsvtav1`, `libaom-av1`).
    pub av1_encoders: Vec<String>,
    /// H.264 encoders present (e.g. `libx264`).
    pub h264_encoders: Vec<String>,
}

/// Default tolerance between a requested time and the frame returned, in seconds.
pub const DEFAULT_TOLERANCE_S: f64 = 1e-4;
