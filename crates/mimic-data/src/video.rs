//! Video through the system FFmpeg: what it offers, and decoding frames at timestamps.
//!
//! Frames are matched to requested times the way LeRobot does: decode from the keyframe before
//! the first requested time, take for each request the decoded frame closest in time, and fail
//! when that frame is further than the tolerance (1e-4 s by default).

use std::path::{Path, PathBuf};

use ffmpeg_next as ff;

use crate::error::{DataError, Result};
use crate::image::RgbImage;

pub use crate::codecs::FfmpegInfo;

fn version_string(v: u32) -> String {
    format!("{}.{}.{}", v >> 16, (v >> 8) & 0xff, v & 0xff)
}

fn present(names: &[&str], find: fn(&str) -> Option<ff::Codec>) -> Vec<String> {
    names
        .iter()
        .filter(|n| find(n).is_some())
        .map(|n| n.to_string())
        .collect()
}

fn init() -> Result<()> {
    ff::init().map_err(|e| DataError::Video {
        path: PathBuf::from("(ffmpeg)"),
        message: format!("FFmpeg failed to initialize: {e}"),
    })?;
    ff::util::log::set_level(ff::util::log::Level::Fatal);
    Ok(())
}

/// Initializes FFmpeg and reports what it offers.
pub fn probe_ffmpeg() -> Result<FfmpegInfo> {
    init()?;
    use ff::codec::{decoder, encoder};
    Ok(FfmpegInfo {
        avcodec: version_string(ff::codec::version()),
        avformat: version_string(ff::format::version()),
        avutil: version_string(ff::util::version()),
        av1_decoders: present(&["libdav1d", "libaom-av1", "av1"], decoder::find_by_name),
        other_decoders: present(&["h264", "hevc"], decoder::find_by_name),
        av1_encoders: present(&["libsvtav1", "libaom-av1", "librav1e"], encoder::find_by_name),
        h264_encoders: present(&["libx264", "libopenh264"], encoder::find_by_name),
    })
}

pub use crate::codecs::DEFAULT_TOLERANCE_S;

/// An open video file, decoding frames at requested times.
pub struct VideoReader {
    path: PathBuf,
    input: ff::format::context::Input,
    stream: usize,
    time_base: f64,
    decoder: ff::decoder::Video,
    scaler: Option<(ScalerKey, ff::software::scaling::Context)>,
    codec: String,
}

impl std::fmt::Debug for VideoReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VideoReader")
            .field("path", &self.path)
            .field("codec", &self.codec)
            .finish()
    }
}

impl VideoReader {
    /// Opens the first video stream of `path`.
    pub fn open(path: &Path) -> Result<Self> {
        init()?;
        let err = |message: String| DataError::Video {
            path: path.to_path_buf(),
            message,
        };
        if !path.is_file() {
            return Err(DataError::Missing {
                path: path.to_path_buf(),
                what: "the dataset's metadata points at this video file".into(),
            });
        }
        let input = ff::format::input(path).map_err(|e| err(format!("cannot open video: {e}")))?;
        let stream = input
            .streams()
            .best(ff::media::Type::Video)
            .ok_or_else(|| err("no video stream".into()))?;
        let index = stream.index();
        let tb = stream.time_base();
        let time_base = f64::from(tb.numerator()) / f64::from(tb.denominator().max(1));
        let ctx = ff::codec::context::Context::from_parameters(stream.parameters())
            .map_err(|e| err(format!("bad codec parameters: {e}")))?;
        let codec = ctx.id();
        let decoder = ctx
            .decoder()
            .video()
            .map_err(|e| err(format!("no decoder for {codec:?} in the system FFmpeg: {e}")))?;
        Ok(Self {
            path: path.to_path_buf(),
            input,
            stream: index,
            time_base,
            decoder,
            scaler: None,
            codec: format!("{codec:?}").to_lowercase(),
        })
    }

    /// The codec name (e.g. `av1`, `h264`).
    pub fn codec(&self) -> &str {
        &self.codec
    }

    /// The stream's duration in seconds as the container declares it (the format's duration
    /// when the stream has none); `None` when neither is recorded.
    pub fn declared_duration(&self) -> Option<f64> {
        let stream = self.input.stream(self.stream)?;
        let d = stream.duration();
        if d > 0 {
            return Some(d as f64 * self.time_base);
        }
        let d = self.input.duration();
        (d > 0).then(|| d as f64 / f64::from(ff::ffi::AV_TIME_BASE))
    }

    /// The latest presentation time (seconds) of a packet of the video stream read after
    /// seeking to the keyframe at or before `from` (0 reads the whole file), without decoding:
    /// how far the file's video data actually reaches. A file cut short ends its packets at the
    /// cut even when its index, written first, promises more. `None` when no packet follows.
    pub fn packets_reach(&mut self, from: f64) -> Result<Option<f64>> {
        let path = self.path.clone();
        let target = (from.max(0.0) * 1e6).floor() as i64;
        self.input
            .seek(target, ..target)
            .map_err(|e| DataError::Video { path: path.clone(), message: format!("cannot seek to {from:.4} s: {e}") })?;
        let mut latest: Option<f64> = None;
        for (s, packet) in self.input.packets() {
            if s.index() != self.stream || packet.size() == 0 {
                continue;
            }
            if let Some(pts) = packet.pts().or(packet.dts()) {
                let t = pts as f64 * self.time_base;
                latest = Some(latest.map_or(t, |l: f64| l.max(t)));
            }
        }
        Ok(latest)
    }

    /// Decodes every frame of the file from the start, keeping only their presentation times
    /// (seconds, in decoding order): a full check that the data decodes.
    pub fn decode_all_times(&mut self) -> Result<Vec<f64>> {
        let path = self.path.clone();
        let err = |message: String| DataError::Video { path: path.clone(), message };
        self.input.seek(0, ..0).map_err(|e| err(format!("cannot seek to the start: {e}")))?;
        self.decoder.flush();
        let mut times = Vec::new();
        let mut frame = ff::frame::Video::empty();
        let mut packets = self.input.packets();
        loop {
            let more = match packets.next() {
                Some((s, packet)) => {
                    if s.index() != self.stream {
                        continue;
                    }
                    self.decoder.send_packet(&packet).map_err(|e| err(format!("corrupt video data at packet {}: {e}", times.len())))?;
                    true
                }
                None => {
                    let _ = self.decoder.send_eof();
                    false
                }
            };
            while self.decoder.receive_frame(&mut frame).is_ok() {
                let pts = frame.timestamp().or(frame.pts()).unwrap_or(0);
                times.push(pts as f64 * self.time_base);
            }
            if !more {
                break;
            }
        }
        Ok(times)
    }

    /// Frames at the given times (seconds in this file), each within `tolerance` seconds.
    pub fn frames_at(&mut self, times: &[f64], tolerance: f64) -> Result<Vec<RgbImage>> {
        self.frames_at_size(times, tolerance, None)
    }

    /// As [`Self::frames_at`], resized (bilinear, in the same pass as the RGB conversion) to
    /// `(width, height)` when given.
    pub fn frames_at_size(&mut self, times: &[f64], tolerance: f64, size: Option<(u32, u32)>) -> Result<Vec<RgbImage>> {
        if times.is_empty() {
            return Ok(Vec::new());
        }
        let first = times.iter().copied().fold(f64::INFINITY, f64::min);
        let last = times.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let path = self.path.clone();
        let err = |message: String| DataError::Video {
            path: path.clone(),
            message,
        };
        // Seek to the keyframe at or before the first time. Containers index keyframes by
        // decoding time, which can run ahead of presentation time (reordered codecs), so when
        // the first frame decoded comes after the requested time, seek further back and retry.
        let mut decoded = Vec::new();
        for margin in [0.0, 0.1, 0.5, 2.0, f64::INFINITY] {
            let start = (first - margin).max(0.0);
            let (frames, overshot) = self.decode_span(start, first, last, tolerance, size)?;
            decoded = frames;
            if !overshot || start == 0.0 {
                break;
            }
        }
        let mut out = Vec::with_capacity(times.len());
        for &t in times {
            let best = decoded
                .iter()
                .min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()));
            match best {
                Some((ft, img)) if (ft - t).abs() <= tolerance => out.push(img.clone()),
                Some((ft, _)) => {
                    return Err(err(format!(
                        "no frame within {tolerance} s of {t:.4} s (closest at {ft:.4} s)"
                    )));
                }
                None => {
                    return Err(err(format!(
                        "no frame within {tolerance} s of {t:.4} s (the video has no frames there)"
                    )));
                }
            }
        }
        Ok(out)
    }

    /// Seeks to `start` and decodes frames presented in `[first - tol, last + tol]`; also says
    /// whether the first frame decoded after the seek was already past `first` (a seek too late).
    fn decode_span(
        &mut self,
        start: f64,
        first: f64,
        last: f64,
        tolerance: f64,
        size: Option<(u32, u32)>,
    ) -> Result<(Vec<(f64, RgbImage)>, bool)> {
        let path = self.path.clone();
        let err = |message: String| DataError::Video { path: path.clone(), message };
        let target = (start * 1e6).floor() as i64;
        self.input
            .seek(target, ..target)
            .map_err(|e| err(format!("cannot seek to {start:.4} s: {e}")))?;
        self.decoder.flush();
        let mut decoded: Vec<(f64, RgbImage)> = Vec::new();
        let mut frame = ff::frame::Video::empty();
        let mut first_seen: Option<f64> = None;
        let mut done = false;
        let mut eof = false;
        let mut packets = self.input.packets();
        while !done {
            if !eof {
                match packets.next() {
                    Some((s, packet)) => {
                        if s.index() != self.stream {
                            continue;
                        }
                        self.decoder
                            .send_packet(&packet)
                            .map_err(|e| err(format!("corrupt video data: {e}")))?;
                    }
                    None => {
                        eof = true;
                        // Errors at EOF (already sent) are harmless.
                        let _ = self.decoder.send_eof();
                    }
                }
            }
            let mut got_any = false;
            while self.decoder.receive_frame(&mut frame).is_ok() {
                got_any = true;
                let pts = frame.timestamp().or(frame.pts()).unwrap_or(0);
                let t = pts as f64 * self.time_base;
                first_seen.get_or_insert(t);
                if t + tolerance < first {
                    continue;
                }
                let img = convert(&mut self.scaler, &frame, size)
                    .map_err(|e| err(format!("cannot convert a frame to RGB: {e}")))?;
                decoded.push((t, img));
                if t + tolerance >= last {
                    done = true;
                    break;
                }
            }
            if eof && !got_any {
                break;
            }
        }
        let overshot = first_seen.is_some_and(|t| t > first + tolerance);
        Ok((decoded, overshot))
    }
}

/// Source format and size, and output size, of a cached scaler.
type ScalerKey = (ff::format::Pixel, u32, u32, u32, u32);

fn convert(
    scaler: &mut Option<(ScalerKey, ff::software::scaling::Context)>,
    frame: &ff::frame::Video,
    size: Option<(u32, u32)>,
) -> std::result::Result<RgbImage, ff::Error> {
    let (fmt, sw, sh) = (frame.format(), frame.width(), frame.height());
    let (w, h) = size.unwrap_or((sw, sh));
    let key = (fmt, sw, sh, w, h);
    if scaler.as_ref().map(|(k, _)| *k) != Some(key) {
        let ctx = ff::software::scaling::Context::get(
            fmt,
            sw,
            sh,
            ff::format::Pixel::RGB24,
            w,
            h,
            ff::software::scaling::Flags::BILINEAR,
        )?;
        *scaler = Some((key, ctx));
    }
    let Some((_, ctx)) = scaler.as_mut() else {
        return Err(ff::Error::Bug);
    };
    let mut rgb = ff::frame::Video::empty();
    ctx.run(frame, &mut rgb)?;
    let stride = rgb.stride(0);
    let data = rgb.data(0);
    let row = w as usize * 3;
    let mut pixels = Vec::with_capacity(row * h as usize);
    for y in 0..h as usize {
        pixels.extend_from_slice(&data[y * stride..y * stride + row]);
    }
    Ok(RgbImage {
        width: w,
        height: h,
        pixels,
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
