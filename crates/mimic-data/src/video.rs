//! The system FFmpeg: versions and the video codecs it offers.

/// Errors of the video layer.
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    /// FFmpeg's libraries failed to initialize.
    #[error("FFmpeg failed to initialize: {0}")]
    Init(String),
}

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

fn version_string(v: u32) -> String {
    format!("{}.{}.{}", v >> 16, (v >> 8) & 0xff, v & 0xff)
}

fn present(names: &[&str], find: fn(&str) -> Option<ffmpeg_next::Codec>) -> Vec<String> {
    names
        .iter()
        .filter(|n| find(n).is_some())
        .map(|n| n.to_string())
        .collect()
}

/// Initializes FFmpeg and reports what it offers.
pub fn probe_ffmpeg() -> Result<FfmpegInfo, VideoError> {
    ffmpeg_next::init().map_err(|e| VideoError::Init(e.to_string()))?;
    use ffmpeg_next::codec::{decoder, encoder};
    Ok(FfmpegInfo {
        avcodec: version_string(ffmpeg_next::codec::version()),
        avformat: version_string(ffmpeg_next::format::version()),
        avutil: version_string(ffmpeg_next::util::version()),
        av1_decoders: present(&["libdav1d", "libaom-av1", "av1"], decoder::find_by_name),
        other_decoders: present(&["h264", "hevc"], decoder::find_by_name),
        av1_encoders: present(&["libsvtav1", "libaom-av1", "librav1e"], encoder::find_by_name),
        h264_encoders: present(&["libx264", "libopenh264"], encoder::find_by_name),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ffmpeg_offers_an_av1_decoder_and_h264() {
        let info = probe_ffmpeg().expect("FFmpeg initializes");
        assert!(info.avcodec.starts_with(|c: char| c.is_ascii_digit()), "{}", info.avcodec);
        assert!(
            !info.av1_decoders.is_empty(),
            "no AV1 decoder in the system FFmpeg (Debian's links libdav1d): {info:?}"
        );
        assert!(info.other_decoders.iter().any(|d| d == "h264"), "{info:?}");
    }

    #[test]
    fn version_strings_unpack_the_fields() {
        assert_eq!(version_string((59 << 16) | (37 << 8) | 100), "59.37.100");
    }
}
