//! Synthetic ALOHA-shaped datasets (moving shapes on a textured background, sine-wave joints)
//! for benchmarks and tests that need a dataset of a given size without a simulator.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::error::Result;
use crate::image::RgbImage;
use crate::meta::{Dtype, Feature};
use crate::writer::{DatasetWriter, FrameData};

/// Writes `episodes` episodes of `length` frames with a `height` x `width` `top` camera.
pub fn write_synthetic(root: &Path, episodes: usize, length: usize, height: u32, width: u32, fps: u32) -> Result<PathBuf> {
    let cam = "observation.images.top";
    let features = vec![
        Feature { key: "observation.state".into(), dtype: Dtype::Float32, shape: vec![14], names: Value::Null, info: None },
        Feature { key: "action".into(), dtype: Dtype::Float32, shape: vec![14], names: Value::Null, info: None },
        Feature { key: "next.done".into(), dtype: Dtype::Bool, shape: vec![1], names: Value::Null, info: None },
        Feature { key: cam.into(), dtype: Dtype::Video, shape: vec![height as usize, width as usize, 3], names: Value::Null, info: None },
    ];
    let mut w = DatasetWriter::create(root, fps, Some("aloha"), features)?;
    for ep in 0..episodes {
        for f in 0..length {
            let t = f as f32 / fps as f32;
            let state: Vec<f32> = (0..14).map(|j| (t * 0.7 + j as f32 * 0.4 + ep as f32).sin()).collect();
            let action: Vec<f32> = (0..14).map(|j| ((t + 0.02) * 0.7 + j as f32 * 0.4 + ep as f32).sin()).collect();
            let mut vectors = BTreeMap::new();
            vectors.insert("observation.state".to_string(), state);
            vectors.insert("action".to_string(), action);
            vectors.insert("next.done".to_string(), vec![if f + 1 == length { 1.0 } else { 0.0 }]);
            let images = [(cam.to_string(), frame(ep, f, height, width))].into();
            w.add_frame(FrameData { vectors, images, task: "Transfer the cube to the left arm.".into() })?;
        }
        w.save_episode()?;
    }
    w.finish()
}

fn frame(ep: usize, f: usize, height: u32, width: u32) -> RgbImage {
    let (h, w) = (height as usize, width as usize);
    let mut pixels = vec![0u8; h * w * 3];
    let side = (h / 8).max(2);
    let cx = (f * 5 + ep * 37) % w.saturating_sub(side).max(1);
    let cy = (f * 3 + ep * 11) % h.saturating_sub(side).max(1);
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) * 3;
            let px = if (cx..cx + side).contains(&x) && (cy..cy + side).contains(&y) {
                [220, 40, 40]
            } else {
                // A smooth wood-like texture so the encoder has real work to do.
                let v = (((x as f32 * 0.05).sin() + (y as f32 * 0.03 + ep as f32).cos()) * 30.0) as i32;
                [(120 + v) as u8, (100 + v / 2) as u8, (70 + v / 3) as u8]
            };
            pixels[i..i + 3].copy_from_slice(&px);
        }
    }
    RgbImage { width, height, pixels }
}
