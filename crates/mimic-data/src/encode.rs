//! Encoding camera frames into mp4 through the system FFmpeg.
//!
//! AV1 with libsvtav1 when the system FFmpeg has it (LeRobot's default: yuv420p, a keyframe
//! every 2 frames, crf 30), else H.264 with libx264 at the same settings.

use std::path::{Path, PathBuf};

use ffmpeg_next as ff;

use crate::error::{DataError, Result};
use crate::image::RgbImage;

/// Encoders tried in order, with the codec name written to info.json.
const ENCODERS: [(&str, &str); 3] = [("libsvtav1", "av1"), ("libaom-av1", "av1"), ("libx264", "h264")];

/// The encoder this FFmpeg offers first, as `(encoder, codec)`.
pub fn preferred_encoder() -> Option<(&'static str, &'static str)> {
    let _ = ff::init();
    ENCODERS.into_iter().find(|(e, _)| ff::encoder::find_by_name(e).is_some())
}

/// Serialises opening and closing encoders across threads.
///
/// SVT-AV1 keeps process-wide state (CPU topology, lookup tables) that it fills in when an
/// encoder opens and frees when one closes, without locking: two encoders opening or closing
/// at once in different threads can crash the process. Encoding itself runs unlocked.
static OPEN_CLOSE: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn open_close_lock() -> std::sync::MutexGuard<'static, ()> {
    OPEN_CLOSE.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// An opened encoder that is closed under [`OPEN_CLOSE`].
struct Encoder(Option<ff::encoder::Video>);

impl std::ops::Deref for Encoder {
    type Target = ff::encoder::Video;
    fn deref(&self) -> &Self::Target {
        self.0.as_ref().expect("the encoder lives until drop")
    }
}

impl std::ops::DerefMut for Encoder {
    fn deref_mut(&mut self) -> &mut Self::Target {
        self.0.as_mut().expect("the encoder lives until drop")
    }
}

impl Drop for Encoder {
    fn drop(&mut self) {
        let _guard = open_close_lock();
        drop(self.0.take());
    }
}

/// Streams RGB frames into one mp4 file.
pub struct VideoEncoder {
    path: PathBuf,
    output: ff::format::context::Output,
    encoder: Encoder,
    scaler: ff::software::scaling::Context,
    encoder_tb: ff::Rational,
    width: u32,
    height: u32,
    next_pts: i64,
    codec: &'static str,
}

impl std::fmt::Debug for VideoEncoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VideoEncoder").field("path", &self.path).field("codec", &self.codec).finish()
    }
}

impl VideoEncoder {
    /// Creates `path` for `width` x `height` frames at `fps`.
    ///
    /// Encoders are tried in order (AV1 first): one that refuses the size (libsvtav1 wants at
    /// least 64 rows) gives way to the next.
    pub fn create(path: &Path, width: u32, height: u32, fps: u32) -> Result<Self> {
        let err = |message: String| DataError::Video { path: path.to_path_buf(), message };
        ff::init().map_err(|e| err(format!("FFmpeg failed to initialize: {e}")))?;
        let mut failures = Vec::new();
        for (name, codec_name) in ENCODERS.into_iter().filter(|(e, _)| ff::encoder::find_by_name(e).is_some()) {
            match Self::create_with(path, width, height, fps, name, codec_name) {
                Ok(enc) => return Ok(enc),
                Err(e) => failures.push(e.to_string()),
            }
        }
        if failures.is_empty() {
            return Err(err("the system FFmpeg has no AV1 or H.264 encoder".into()));
        }
        Err(err(format!("no encoder accepted {width}x{height}: {}", failures.join("; "))))
    }

    fn create_with(path: &Path, width: u32, height: u32, fps: u32, name: &'static str, codec_name: &'static str) -> Result<Self> {
        let err = |message: String| DataError::Video { path: path.to_path_buf(), message };
        let codec = ff::encoder::find_by_name(name).ok_or_else(|| err(format!("encoder {name} vanished")))?;
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| DataError::io(dir, e))?;
        }
        let mut output = ff::format::output(path).map_err(|e| err(format!("cannot create: {e}")))?;
        let global_header = output.format().flags().contains(ff::format::Flags::GLOBAL_HEADER);
        let mut stream = output.add_stream(codec).map_err(|e| err(format!("cannot add a stream: {e}")))?;
        let stream_index = stream.index();
        let mut enc = ff::codec::context::Context::new_with_codec(codec)
            .encoder()
            .video()
            .map_err(|e| err(format!("cannot make a {name} encoder: {e}")))?;
        let tb = ff::Rational::new(1, fps as i32);
        enc.set_width(width);
        enc.set_height(height);
        enc.set_format(ff::format::Pixel::YUV420P);
        enc.set_time_base(tb);
        enc.set_frame_rate(Some(ff::Rational::new(fps as i32, 1)));
        enc.set_gop(2);
        // Closed GOPs make every intra frame a real keyframe, so a reader can seek to any
        // even frame and decode at most one more (LeRobot's layout: a keyframe every 2 frames).
        let mut flags = ff::codec::Flags::CLOSED_GOP;
        if global_header {
            flags |= ff::codec::Flags::GLOBAL_HEADER;
        }
        enc.set_flags(flags);
        let mut opts = ff::Dictionary::new();
        opts.set("crf", "30");
        opts.set("g", "2");
        match name {
            "libsvtav1" => opts.set("preset", "10"),
            "libaom-av1" => opts.set("cpu-used", "8"),
            _ => opts.set("preset", "veryfast"),
        }
        let encoder = {
            let _guard = open_close_lock();
            let opened = enc.open_with(opts);
            // A failed open frees its context here, still under the lock.
            Encoder(Some(opened.map_err(|e| err(format!("cannot open {name} for {width}x{height}: {e}")))?))
        };
        stream.set_parameters(&*encoder);
        stream.set_time_base(tb);
        let _ = stream_index;
        output.write_header().map_err(|e| err(format!("cannot write the mp4 header: {e}")))?;
        let scaler = ff::software::scaling::Context::get(
            ff::format::Pixel::RGB24,
            width,
            height,
            ff::format::Pixel::YUV420P,
            width,
            height,
            ff::software::scaling::Flags::BILINEAR,
        )
        .map_err(|e| err(format!("cannot convert RGB to YUV: {e}")))?;
        Ok(Self { path: path.to_path_buf(), output, encoder, scaler, encoder_tb: tb, width, height, next_pts: 0, codec: codec_name })
    }

    /// The codec name for info.json (`av1` or `h264`).
    pub fn codec(&self) -> &'static str {
        self.codec
    }

    /// Frames written so far.
    pub fn frames(&self) -> i64 {
        self.next_pts
    }

    /// Appends one frame.
    pub fn push(&mut self, img: &RgbImage) -> Result<()> {
        if img.width != self.width || img.height != self.height {
            return Err(DataError::Video {
                path: self.path.clone(),
                message: format!("frame is {}x{}, the video is {}x{}", img.width, img.height, self.width, self.height),
            });
        }
        let mut rgb = ff::frame::Video::new(ff::format::Pixel::RGB24, self.width, self.height);
        let stride = rgb.stride(0);
        let row = self.width as usize * 3;
        {
            let data = rgb.data_mut(0);
            for y in 0..self.height as usize {
                data[y * stride..y * stride + row].copy_from_slice(&img.pixels[y * row..(y + 1) * row]);
            }
        }
        let mut yuv = ff::frame::Video::empty();
        self.scaler.run(&rgb, &mut yuv).map_err(|e| self.err(format!("cannot convert a frame: {e}")))?;
        yuv.set_pts(Some(self.next_pts));
        self.next_pts += 1;
        self.encoder.send_frame(&yuv).map_err(|e| self.err(format!("encoder refused a frame: {e}")))?;
        self.drain()
    }

    fn err(&self, message: String) -> DataError {
        DataError::Video { path: self.path.clone(), message }
    }

    fn drain(&mut self) -> Result<()> {
        let stream_tb = self.output.stream(0).map(|s| s.time_base()).unwrap_or(self.encoder_tb);
        let mut packet = ff::Packet::empty();
        while self.encoder.receive_packet(&mut packet).is_ok() {
            packet.set_stream(0);
            // Each packet is one frame; without a duration the last frame has none, and some
            // readers (PyAV through torchvision) then never return it.
            if packet.duration() <= 0 {
                packet.set_duration(1);
            }
            packet.rescale_ts(self.encoder_tb, stream_tb);
            packet
                .write_interleaved(&mut self.output)
                .map_err(|e| DataError::Video { path: self.path.clone(), message: format!("cannot write: {e}") })?;
        }
        Ok(())
    }

    /// Flushes the encoder and closes the file.
    pub fn finish(mut self) -> Result<()> {
        self.encoder.send_eof().map_err(|e| self.err(format!("cannot flush the encoder: {e}")))?;
        self.drain()?;
        self.output.write_trailer().map_err(|e| self.err(format!("cannot finish the mp4: {e}")))?;
        Ok(())
    }
}
