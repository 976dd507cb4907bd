//! Winograd's minimal filtering F(2x2, 3x3) for the 3x3, stride-1, padding-1 convolutions of a
//! ResNet, forward and input gradient.
//!
//! Each output channel's map is cut into 2x2 tiles. A tile is computed from the 4x4 input patch
//! under it: the patch is transformed, `V = B^T d B`, multiplied point by point by the
//! transformed kernel, `U = G g G^T`, summed over the input channels, and transformed back, `Y =
//! A^T M A`. The sum over input channels is 16 matrix products, one per point of the 4x4
//! transform: `M_p [C_out, tiles] = U_p [C_out, C_in] @ V_p [C_in, tiles]`. That is 16
//! multiply-adds per tile and input channel where the direct convolution needs 36: 2.25x fewer,
//! for the price of the transforms (additions, each value read and written once).
//!
//! The result rounds differently from a direct sum: the transforms add and subtract neighbouring
//! pixels before the products. The tests bound the difference against the direct convolution.
//! The input gradient of such a convolution is the same convolution of the output gradient with
//! every kernel rotated by 180 degrees and the channel axes swapped, so it runs through the same
//! code ([`input_grad`]); the weight gradient stays a direct product (`super::backward`).
//!
//! Tiles are processed in blocks of a fixed [`BLOCK`] count, whatever the thread count, so every
//! value is summed in the same order on any number of threads.
//!
//! Where it runs by default ([`pays`]): on the 2-core AVX2 machine it was measured on, `mimic
//! bench conv` found it 1.2-1.6x faster than the direct products per convolution at 480x640
//! images, where the direct products' outputs and columns outgrow the cache, and 0.75-1.3x at
//! 120x160, where they do not and the transforms (loops the compiler vectorizes only in part)
//! cost about what the 2.25x fewer multiplies save.
use super::*;

/// Tiles per block: the block's transformed input `[C_in, 16, BLOCK]` and products `[16, C_out,
/// BLOCK]` stay within a core's L2 cache at 64-128 channels.
pub(super) const BLOCK: usize = 128;

/// Fewest tiles for which the transforms pay: below this the products are too narrow (a single
/// image's deepest stage has 6 tiles) and the transformed kernel, 16/9 the size of the weight,
/// is read for a handful of columns.
const MIN_TILES: usize = 64;

/// Whether a convolution runs through Winograd's algorithm: a 3x3 kernel, stride 1, padding 1,
/// enough channels for the products to outweigh the transforms, and at least [`MIN_TILES`] tiles.
pub(super) fn applies(g: &Geometry) -> bool {
    g.kh == 3 && g.kw == 3 && g.stride == 1 && g.pad == 1 && g.c_in >= 16 && g.c_out >= 16 && Tiles::new(g.batch, g.h, g.w).count >= MIN_TILES
}

/// Whether the algorithm pays for a convolution it applies to: one image's input is at least
/// 2^17 values (512 KB, a core's L2 cache on the machines measured), beyond which the direct
/// products stream their operands from memory. In a ResNet18 that is every stage at 480x640, the
/// first two at 240x320 and none at 120x160 or smaller.
pub(super) fn pays(g: &Geometry) -> bool {
    g.c_in * g.h * g.w >= 1 << 17
}

/// The tiling of a batch of `h x w` maps.
#[derive(Clone, Copy)]
struct Tiles {
    batch: usize,
    h: usize,
    w: usize,
    /// Tile rows and columns per map.
    th: usize,
    tw: usize,
    /// The zero-padded input plane, `(2 th + 2) x (2 tw + 2)`: every tile's patch lies inside it.
    hp: usize,
    wp: usize,
    count: usize,
}

impl Tiles {
    fn new(batch: usize, h: usize, w: usize) -> Self {
        let (th, tw) = (h.div_ceil(2), w.div_ceil(2));
        Self { batch, h, w, th, tw, hp: 2 * th + 2, wp: 2 * tw + 2, count: batch * th * tw }
    }

    fn plane(&self) -> usize {
        self.hp * self.wp
    }

    /// The runs of tiles `t0..t0 + n` that share an image, a tile row and a block: `(image, tile
    /// row, first tile column, length, offset in the block)`.
    fn runs(&self, t0: usize, n: usize) -> impl Iterator<Item = (usize, usize, usize, usize, usize)> + '_ {
        let mut t = t0;
        std::iter::from_fn(move || {
            if t >= t0 + n {
                return None;
            }
            let (row, tx) = (t / self.tw, t % self.tw);
            let len = (self.tw - tx).min(t0 + n - t).min(BLOCK - t % BLOCK);
            let run = (row / self.th, row % self.th, tx, len, t % BLOCK);
            t += len;
            Some(run)
        })
    }
}

/// `G g G^T` of one 3x3 kernel (row-major), `G = [[1, 0, 0], [1/2, 1/2, 1/2], [1/2, -1/2, 1/2],
/// [0, 0, 1]]`.
fn kernel_transform(g: &[f32; 9]) -> [f32; 16] {
    let mut t = [0.0f32; 12];
    for j in 0..3 {
        let (a, b, c) = (g[j], g[3 + j], g[6 + j]);
        t[j] = a;
        t[3 + j] = 0.5 * (a + b + c);
        t[6 + j] = 0.5 * (a - b + c);
        t[9 + j] = c;
    }
    let mut u = [0.0f32; 16];
    for i in 0..4 {
        let (a, b, c) = (t[3 * i], t[3 * i + 1], t[3 * i + 2]);
        u[4 * i] = a;
        u[4 * i + 1] = 0.5 * (a + b + c);
        u[4 * i + 2] = 0.5 * (a - b + c);
        u[4 * i + 3] = c;
    }
    u
}

/// The transformed kernels `[rows, 16, cols]` of `w [C_out, C_in, 3, 3]`: `rows = C_out, cols =
/// C_in`, or for the input gradient (`transposed`) `rows = C_in, cols = C_out` with every kernel
/// rotated by 180 degrees.
fn transform_kernels(w: &[f32], c_out: usize, c_in: usize, transposed: bool) -> Vec<f32> {
    let (rows, cols) = if transposed { (c_in, c_out) } else { (c_out, c_in) };
    let mut u = vec![0.0f32; rows * 16 * cols];
    chunks(&mut u, 16 * cols, true, |r, dst| {
        for c in 0..cols {
            let (k, ci) = if transposed { (c, r) } else { (r, c) };
            let src = &w[(k * c_in + ci) * 9..][..9];
            let mut g = [0.0f32; 9];
            if transposed {
                g.iter_mut().zip(src.iter().rev()).for_each(|(d, v)| *d = *v);
            } else {
                g.copy_from_slice(src);
            }
            for (p, v) in kernel_transform(&g).into_iter().enumerate() {
                dst[p * cols + c] = v;
            }
        }
    });
    u
}

/// `x [B, C, h, w]` zero-padded into `[B, C, hp, wp]` (one pixel of padding above and to the
/// left, the rest below and to the right), each channel `c` multiplied by `scale[c]` when given.
fn pad_input(tl: &Tiles, channels: usize, x: &[f32], scale: Option<&[f32]>) -> Vec<f32> {
    let mut xp = zeros(tl.batch * channels * tl.plane());
    let (h, w) = (tl.h, tl.w);
    chunks(&mut xp, tl.plane(), true, |i, dst| {
        let s = scale.map_or(1.0, |s| s[i % channels]);
        for (y, row) in x[i * h * w..][..h * w].chunks(w.max(1)).enumerate() {
            dst[(y + 1) * tl.wp + 1..][..w].iter_mut().zip(row).for_each(|(d, v)| *d = v * s);
        }
    });
    xp
}

/// The 1-D input transform `B^T` of four values: `[a - c, b + c, c - b, b - d]`.
#[inline(always)]
fn input_1d(a: f32, b: f32, c: f32, d: f32) -> [f32; 4] {
    [a - c, b + c, c - b, b - d]
}

/// The block's transformed input `v [C_in, 16, n]` for tiles `t0..t0 + n` of `xp`, channels in
/// parallel when `parallel`.
fn gather(tl: &Tiles, c_in: usize, xp: &[f32], t0: usize, n: usize, v: &mut [f32], parallel: bool) {
    let plane = tl.plane();
    chunks(&mut v[..c_in * 16 * n], 16 * n, parallel, |c, vc| {
        crate::simd::vectorized(
            #[inline(always)]
            || {
                for (b, ty, tx, len, j) in tl.runs(t0, n) {
                    let src = &xp[(b * c_in + c) * plane + 2 * ty * tl.wp + 2 * tx..];
                    let rows: [&[f32]; 4] = std::array::from_fn(|r| &src[r * tl.wp..][..2 * len + 2]);
                    let mut points = vc.chunks_mut(n);
                    let out: [&mut [f32]; 16] = std::array::from_fn(|_| &mut points.next().expect("16 points per channel")[j..j + len]);
                    for l in 0..len {
                        // The column transform of the patch's four rows, then the row transform.
                        let mut q = [[0.0f32; 4]; 4];
                        for (qr, row) in q.iter_mut().zip(rows) {
                            *qr = input_1d(row[2 * l], row[2 * l + 1], row[2 * l + 2], row[2 * l + 3]);
                        }
                        for s in 0..4 {
                            let [e0, e1, e2, e3] = input_1d(q[0][s], q[1][s], q[2][s], q[3][s]);
                            out[s][l] = e0;
                            out[4 + s][l] = e1;
                            out[8 + s][l] = e2;
                            out[12 + s][l] = e3;
                        }
                    }
                }
            },
        );
    });
}

/// The block's output `y [C_out, 4, n]` (the tile's 2x2 values, row-major) from the products `m
/// [16, C_out, n]`, times `scale` plus `bias` per channel, channels in parallel when `parallel`.
fn scatter_block(c_out: usize, m: &[f32], n: usize, scale: &[f32], bias: &[f32], y: &mut [f32], parallel: bool) {
    chunks(&mut y[..c_out * 4 * n], 4 * n, parallel, |k, yk| {
        crate::simd::vectorized(
            #[inline(always)]
            || {
                let (s, b0) = (scale[k], bias[k]);
                let (y01, y23) = yk.split_at_mut(2 * n);
                let (y0, y1) = y01.split_at_mut(n);
                let (y2, y3) = y23.split_at_mut(n);
                // A^T M A, A^T = [[1, 1, 1, 0], [0, 1, -1, -1]]: each row of the 4x4 first, into
                // the two columns' partial values `p`, then the columns.
                let mut p = [[0.0f32; BLOCK]; 8];
                for r in 0..4 {
                    let at = |c: usize| &m[((4 * r + c) * c_out + k) * n..][..n];
                    let (a, b, c, d) = (at(0), at(1), at(2), at(3));
                    let (lo, hi) = p.split_at_mut(2 * r + 1);
                    let (p0, p1) = (&mut lo[2 * r][..n], &mut hi[0][..n]);
                    for l in 0..n {
                        p0[l] = a[l] + b[l] + c[l];
                        p1[l] = b[l] - c[l] - d[l];
                    }
                }
                for l in 0..n {
                    y0[l] = (p[0][l] + p[2][l] + p[4][l]) * s + b0;
                    y1[l] = (p[1][l] + p[3][l] + p[5][l]) * s + b0;
                    y2[l] = (p[2][l] - p[4][l] - p[6][l]) * s + b0;
                    y3[l] = (p[3][l] - p[5][l] - p[7][l]) * s + b0;
                }
            },
        );
    });
}

/// One block of tiles `t0..t0 + n`: transform, 16 products, transform back into `y [C_out, 4,
/// n]`. `parallel`: the block's channels and products across the worker threads.
#[allow(clippy::too_many_arguments)]
fn block(tl: &Tiles, c_in: usize, c_out: usize, xp: &[f32], u: &[f32], scale: &[f32], bias: &[f32], t0: usize, n: usize, y: &mut [f32], parallel: bool) {
    with_scratch(c_in * 16 * n, |v| {
        gather(tl, c_in, xp, t0, n, v, parallel);
        with_scratch(16 * c_out * n, |m| {
            // M_p [C_out, n] = U_p [C_out, C_in] @ V_p [C_in, n], U and V at rows 16 points apart.
            let product = |p: usize, dst: &mut [f32]| matmul(dst, false, c_out, n, c_in, (&u[p * c_in..], 1, (16 * c_in) as isize), (&v[p * n..], 1, (16 * n) as isize), false);
            if parallel {
                m.par_chunks_mut(c_out * n).enumerate().for_each(|(p, dst)| product(p, dst));
            } else {
                m.chunks_mut(c_out * n).enumerate().for_each(|(p, dst)| product(p, dst));
            }
            scatter_block(c_out, m, n, scale, bias, y, parallel);
        });
    });
}

/// The convolution of `x [B, C_in, h, w]` (each input channel times `in_scale` when given) with
/// the transformed kernels `u [C_out, 16, C_in]`, each output channel times `scale` plus `bias`:
/// `[B, C_out, h, w]`.
#[allow(clippy::too_many_arguments)]
fn convolve(batch: usize, c_in: usize, h: usize, w: usize, c_out: usize, x: &[f32], in_scale: Option<&[f32]>, u: &[f32], scale: &[f32], bias: &[f32]) -> Vec<f32> {
    let tl = Tiles::new(batch, h, w);
    let xp = pad_input(&tl, c_in, x, in_scale);
    let blocks = tl.count.div_ceil(BLOCK);
    let per_block = c_out * 4 * BLOCK;
    let mut y = vec![0.0f32; blocks * per_block];
    let size = |i: usize| BLOCK.min(tl.count - i * BLOCK);
    if blocks >= 2 * rayon::current_num_threads() {
        y.par_chunks_mut(per_block).enumerate().for_each(|(i, yb)| block(&tl, c_in, c_out, &xp, u, scale, bias, i * BLOCK, size(i), yb, false));
    } else {
        y.chunks_mut(per_block).enumerate().for_each(|(i, yb)| block(&tl, c_in, c_out, &xp, u, scale, bias, i * BLOCK, size(i), yb, true));
    }
    // The tiles' values into the output maps, one (image, channel) plane per task, each run of
    // a tile row that lies in one block copied as two interleaved rows.
    let mut out = zeros(batch * c_out * h * w);
    chunks(&mut out, h * w, true, |i, plane| {
        let (b, k) = (i / c_out, i % c_out);
        for ty in 0..tl.th {
            let first = (b * tl.th + ty) * tl.tw;
            for (_, _, tx, len, j) in tl.runs(first, tl.tw) {
                let blk = (first + tx) / BLOCK;
                let n = size(blk);
                let yb = &y[blk * per_block + k * 4 * n..][..4 * n];
                for r in 0..2.min(h - 2 * ty) {
                    let row = &mut plane[(2 * ty + r) * w + 2 * tx..][..(2 * len).min(w - 2 * tx)];
                    let (even, odd) = (&yb[2 * r * n + j..][..len], &yb[(2 * r + 1) * n + j..][..len]);
                    for (pair, (a, c)) in row.chunks_mut(2).zip(even.iter().zip(odd)) {
                        pair[0] = *a;
                        if let Some(v) = pair.get_mut(1) {
                            *v = *c;
                        }
                    }
                }
            }
        }
    });
    out
}

/// The forward convolution `[B, C_out, H, W]`, each output channel `c` times `scale[c]` plus
/// `bias[c]` (for a geometry where [`applies`] holds).
pub(super) fn forward(g: &Geometry, x: &[f32], w: &[f32], scale: &[f32], bias: &[f32]) -> Vec<f32> {
    let u = transform_kernels(w, g.c_out, g.c_in, false);
    convolve(g.batch, g.c_in, g.h, g.w, g.c_out, x, None, &u, scale, bias)
}

/// The input gradient `[B, C_in, H, W]` of [`forward`] from the output gradient `dy [B, C_out, H,
/// W]`: the convolution of `dy * scale` with the rotated, transposed kernels.
pub(super) fn input_grad(g: &Geometry, w: &[f32], scale: &[f32], dy: &[f32]) -> Vec<f32> {
    let u = transform_kernels(w, g.c_out, g.c_in, true);
    let (ones, zero) = (vec![1.0f32; g.c_in], vec![0.0f32; g.c_in]);
    convolve(g.batch, g.c_out, g.h, g.w, g.c_in, dy, Some(scale), &u, &ones, &zero)
}
