//! Camera frames: RGB HWC bytes as decoded, and the float CHW view models take.

/// An RGB image, row-major HWC, top row first.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `height * width * 3` bytes.
    pub pixels: Vec<u8>,
}

impl RgbImage {
    /// The pixel at row `y`, column `x`.
    pub fn pixel(&self, y: usize, x: usize) -> Option<[u8; 3]> {
        if y >= self.height as usize || x >= self.width as usize {
            return None;
        }
        let i = (y * self.width as usize + x) * 3;
        Some([self.pixels[i], self.pixels[i + 1], self.pixels[i + 2]])
    }

    /// `[3, height, width]` floats in [0, 1] (byte / 255), as LeRobot hands images to models.
    /// Shapes: HWC u8 -> CHW f32.
    pub fn to_chw_f32(&self) -> Vec<f32> {
        let hw = self.width as usize * self.height as usize;
        let lut: [f32; 256] = std::array::from_fn(|v| v as f32 / 255.0);
        let mut out = vec![0.0f32; 3 * hw];
        let (r, rest) = out.split_at_mut(hw);
        let (g, b) = rest.split_at_mut(hw);
        for (((px, r), g), b) in self.pixels.chunks_exact(3).zip(r).zip(g).zip(b) {
            *r = lut[px[0] as usize];
            *g = lut[px[1] as usize];
            *b = lut[px[2] as usize];
        }
        out
    }

    /// Mean of each channel in [0, 1].
    pub fn channel_means(&self) -> [f64; 3] {
        let mut sum = [0u64; 3];
        for px in self.pixels.chunks_exact(3) {
            for c in 0..3 {
                sum[c] += u64::from(px[c]);
            }
        }
        let n = (self.pixels.len() / 3).max(1) as f64;
        [0, 1, 2].map(|c| sum[c] as f64 / n / 255.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chw_layout_and_means() {
        // 1 row, 2 columns: red then blue.
        let img = RgbImage { width: 2, height: 1, pixels: vec![255, 0, 0, 0, 0, 51] };
        assert_eq!(img.to_chw_f32(), vec![1.0, 0.0, 0.0, 0.0, 0.0, 0.2]);
        assert_eq!(img.pixel(0, 1), Some([0, 0, 51]));
        assert_eq!(img.pixel(1, 0), None);
        let m = img.channel_means();
        assert!((m[0] - 0.5).abs() < 1e-12 && m[1] == 0.0 && (m[2] - 0.1).abs() < 1e-12);
    }
}
