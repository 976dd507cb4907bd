//! Image augmentation for training visuomotor policies: random shifts (`train.augment_shift`).
//!
//! Each camera image of each sample is padded by `pad` pixels on every side with copies of its
//! border pixels and cropped back to its size at a random offset, so the scene moves by up to
//! `pad` pixels in each direction (the random-shift augmentation of image-based RL and
//! behavioural cloning). The offsets come from the step's seed and the sample's place in the
//! whole batch, not in this process's share of it: a data-parallel job draws the same shifts as
//! one process, and a resumed run the same as an uninterrupted one.

use mimic_core::rng::SplitMix64;
use mimic_data::Batch;

/// Shifts every camera image of `batch` in place by a random offset in `-pad..=pad` pixels on
/// each axis (border pixels repeated), drawn from `seed`, the sample's index in the whole batch
/// (`first` is the index of `batch`'s first sample) and the camera's place in name order.
pub fn random_shift(batch: &mut Batch, pad: usize, seed: u64, first: usize) {
    if pad == 0 {
        return;
    }
    for (cam, (_, (h, w, values))) in batch.images.iter_mut().enumerate() {
        let (h, w) = (*h as usize, *w as usize);
        let image = 3 * h * w;
        if image == 0 {
            continue;
        }
        let mut scratch = vec![0.0f32; image];
        for (i, sample) in values.chunks_mut(image).enumerate() {
            let (dy, dx) = offset(pad, seed, first + i, cam);
            shift_image(sample, &mut scratch, h, w, dy, dx);
            sample.copy_from_slice(&scratch);
        }
    }
}

/// The offset `(dy, dx)`, each in `-pad..=pad`, of sample `index`'s camera `cam`.
fn offset(pad: usize, seed: u64, index: usize, cam: usize) -> (isize, isize) {
    let mut rng = SplitMix64::new(seed ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (cam as u64 + 1).wrapping_mul(0xC2B2_AE3D_27D4_EB4F));
    let span = 2 * pad as u64 + 1;
    let mut draw = || (rng.next_u64() % span) as isize - pad as isize;
    let dy = draw();
    (dy, draw())
}

/// `out[c][y][x] = image[c][clamp(y + dy)][clamp(x + dx)]` for a `[3, h, w]` image: the content
/// moves by `(-dy, -dx)`, and pixels from outside the image repeat its border.
fn shift_image(image: &[f32], out: &mut [f32], h: usize, w: usize, dy: isize, dx: isize) {
    let clamp = |v: isize, n: usize| v.clamp(0, n as isize - 1) as usize;
    for (plane, dst) in image.chunks(h * w).zip(out.chunks_mut(h * w)) {
        for (y, row) in dst.chunks_mut(w).enumerate() {
            let src = &plane[clamp(y as isize + dy, h) * w..][..w];
            for (x, v) in row.iter_mut().enumerate() {
                *v = src[clamp(x as isize + dx, w)];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    fn batch(samples: usize, h: u32, w: u32, cameras: &[&str]) -> Batch {
        let n = samples * 3 * (h * w) as usize;
        let images: BTreeMap<String, (u32, u32, Vec<f32>)> = cameras.iter().enumerate().map(|(c, name)| (name.to_string(), (h, w, (0..n).map(|i| (i + 1000 * c) as f32).collect()))).collect();
        Batch { rows: (0..samples).collect(), observation: BTreeMap::new(), action_dim: 0, chunk: 0, action: Vec::new(), action_is_pad: Vec::new(), images }
    }

    /// A shift moves the content and repeats the border: a 3x4 image shifted by (1, -2).
    #[test]
    fn shift_moves_the_content_and_repeats_the_border() {
        let image: Vec<f32> = (0..3 * 12).map(|v| v as f32).collect();
        let mut out = vec![0.0; image.len()];
        shift_image(&image, &mut out, 3, 4, 1, -2);
        // Channel 0 rows [0 1 2 3], [4 5 6 7], [8 9 10 11]: row y reads row y + 1 (the last
        // repeated), column x reads column x - 2 (the first repeated).
        assert_eq!(&out[..12], &[4.0, 4.0, 4.0, 5.0, 8.0, 8.0, 8.0, 9.0, 8.0, 8.0, 8.0, 9.0]);
        assert_eq!(&out[12..16], &[16.0, 16.0, 16.0, 17.0], "every channel shifts the same way");
        shift_image(&image, &mut out, 3, 4, 0, 0);
        assert_eq!(out, image, "no shift, no change");
    }

    /// Offsets stay within the padding and cover all of it; the same seed gives the same shifts;
    /// a batch split in two shares (as MPI ranks hold it) is shifted as the whole batch is.
    #[test]
    fn offsets_cover_the_padding_and_do_not_depend_on_the_split() {
        let mut seen = std::collections::BTreeSet::new();
        for i in 0..2000 {
            let (dy, dx) = offset(2, 7, i, 0);
            assert!((-2..=2).contains(&dy) && (-2..=2).contains(&dx));
            seen.insert((dy, dx));
        }
        assert_eq!(seen.len(), 25, "every offset of a 2-pixel padding occurs");
        let mut whole = batch(8, 6, 5, &["top", "wrist"]);
        let original = whole.clone();
        random_shift(&mut whole, 3, 11, 0);
        assert_ne!(whole.images, original.images);
        let mut again = original.clone();
        random_shift(&mut again, 3, 11, 0);
        assert_eq!(whole.images, again.images, "the same seed, the same shifts");
        let image = 3 * 6 * 5;
        for (first, range) in [(0usize, 0..4usize), (4, 4..8)] {
            let mut share = original.clone();
            for (_, (_, _, v)) in share.images.iter_mut() {
                *v = v[range.start * image..range.end * image].to_vec();
            }
            random_shift(&mut share, 3, 11, first);
            for (name, (_, _, v)) in &share.images {
                assert_eq!(v[..], whole.images[name].2[range.start * image..range.end * image], "samples {range:?} of {name}");
            }
        }
        let mut other = original.clone();
        random_shift(&mut other, 3, 12, 0);
        assert_ne!(other.images, whole.images, "another step, other shifts");
        let mut none = original.clone();
        random_shift(&mut none, 0, 11, 0);
        assert_eq!(none.images, original.images, "no padding, no change");
    }
}
