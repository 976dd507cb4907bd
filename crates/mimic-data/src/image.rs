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

impl RgbImage {
    /// Decodes PNG bytes (8-bit RGB, RGBA, gray or gray+alpha) into RGB.
    pub fn from_png(bytes: &[u8]) -> Result<Self, String> {
        let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
        decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
        let mut reader = decoder.read_info().map_err(|e| format!("not a PNG: {e}"))?;
        let size = reader.output_buffer_size().ok_or("the PNG is too large")?;
        let mut buf = vec![0u8; size];
        let info = reader.next_frame(&mut buf).map_err(|e| format!("corrupt PNG: {e}"))?;
        let (w, h) = (info.width, info.height);
        let n = (w * h) as usize;
        let pixels = match info.color_type {
            png::ColorType::Rgb => buf[..n * 3].to_vec(),
            png::ColorType::Rgba => buf[..n * 4].chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect(),
            png::ColorType::Grayscale => buf[..n].iter().flat_map(|&g| [g, g, g]).collect(),
            png::ColorType::GrayscaleAlpha => buf[..n * 2].chunks_exact(2).flat_map(|p| [p[0], p[0], p[0]]).collect(),
            png::ColorType::Indexed => return Err("indexed PNG left unexpanded".into()),
        };
        Ok(Self { width: w, height: h, pixels })
    }

    /// Encodes as an 8-bit RGB PNG (lossless: [`Self::from_png`] gives the same pixels back).
    pub fn to_png(&self) -> Result<Vec<u8>, String> {
        let mut out = Vec::new();
        let mut enc = png::Encoder::new(&mut out, self.width, self.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Fast);
        let mut w = enc.write_header().map_err(|e| format!("cannot encode a PNG: {e}"))?;
        w.write_image_data(&self.pixels).map_err(|e| format!("cannot encode a PNG: {e}"))?;
        w.finish().map_err(|e| format!("cannot encode a PNG: {e}"))?;
        Ok(out)
    }

    /// Bilinear resize with pixel-centre alignment (the convention of torchvision with
    /// `align_corners=False`).
    pub fn resize_bilinear(&self, width: u32, height: u32) -> Self {
        if width == self.width && height == self.height {
            return self.clone();
        }
        let (sw, sh) = (self.width as usize, self.height as usize);
        let (dw, dh) = (width as usize, height as usize);
        let sx = sw as f32 / dw as f32;
        let sy = sh as f32 / dh as f32;
        let mut pixels = vec![0u8; dw * dh * 3];
        for y in 0..dh {
            let fy = ((y as f32 + 0.5) * sy - 0.5).clamp(0.0, (sh - 1) as f32);
            let (y0, ty) = (fy.floor() as usize, fy - fy.floor());
            let y1 = (y0 + 1).min(sh - 1);
            for x in 0..dw {
                let fx = ((x as f32 + 0.5) * sx - 0.5).clamp(0.0, (sw - 1) as f32);
                let (x0, tx) = (fx.floor() as usize, fx - fx.floor());
                let x1 = (x0 + 1).min(sw - 1);
                for c in 0..3 {
                    let p = |yy: usize, xx: usize| f32::from(self.pixels[(yy * sw + xx) * 3 + c]);
                    let top = p(y0, x0) * (1.0 - tx) + p(y0, x1) * tx;
                    let bottom = p(y1, x0) * (1.0 - tx) + p(y1, x1) * tx;
                    pixels[(y * dw + x) * 3 + c] = (top * (1.0 - ty) + bottom * ty).round() as u8;
                }
            }
        }
        Self { width, height, pixels }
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

    #[test]
    fn png_round_trip_and_resize() {
        let img = RgbImage { width: 4, height: 2, pixels: (0..24).map(|v| (v * 10) as u8).collect() };
        let mut bytes = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut bytes, 4, 2);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            enc.write_header().expect("header").write_image_data(&img.pixels).expect("data");
        }
        assert_eq!(RgbImage::from_png(&bytes).expect("decodes"), img);
        assert_eq!(RgbImage::from_png(&img.to_png().expect("encodes")).expect("decodes"), img);
        assert!(RgbImage::from_png(&bytes[..bytes.len() / 2]).is_err());
        // Halving a 4x2 image averages 2x2 blocks.
        let half = img.resize_bilinear(2, 1);
        let avg = |c: usize, x0: usize| {
            let p = |y: usize, x: usize| f32::from(img.pixels[(y * 4 + x) * 3 + c]);
            ((p(0, x0) + p(0, x0 + 1) + p(1, x0) + p(1, x0 + 1)) / 4.0).round() as u8
        };
        assert_eq!(half.pixels, vec![avg(0, 0), avg(1, 0), avg(2, 0), avg(0, 2), avg(1, 2), avg(2, 2)]);
        assert_eq!(img.resize_bilinear(4, 2), img);
    }
}
