//! Running a hot loop with the vector instructions this CPU has.
//!
//! mimic builds for the baseline x86-64 target (SSE2), so that one binary runs anywhere. The
//! element-wise loops of our operations (dropout masks, max pooling, AdamW) are written so the
//! compiler vectorizes them, and [`vectorized`] runs such a loop compiled again for AVX-512 or
//! AVX2 when the CPU has it. The instructions are the same operations lane by lane (no fused
//! multiply-add is formed and no sum is reordered), so the results are the same bits on every
//! path. The one unsafe call is a call of a function compiled for features the CPU was
//! checked to have.
#![allow(unsafe_code)]

/// Runs `f`, inlined into a copy compiled for the widest vector extension the CPU has
/// (AVX-512, else AVX2, else the baseline). `f` should be a small loop over slices: it is
/// inlined into each copy, and what it calls but does not inline runs as baseline code.
#[inline(always)]
pub fn vectorized<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("avx512bw") && std::arch::is_x86_feature_detected!("avx512dq") && std::arch::is_x86_feature_detected!("avx512vl") {
            #[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl,avx2,avx,fma,bmi1,bmi2,popcnt,sse4.2")]
            #[inline]
            fn v4<R>(f: impl FnOnce() -> R) -> R {
                f()
            }
            // SAFETY: the CPU has every feature `v4` is compiled for (detected above).
            return unsafe { v4(f) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            #[target_feature(enable = "avx2,avx,fma,bmi1,bmi2,popcnt,sse4.2")]
            #[inline]
            fn v3<R>(f: impl FnOnce() -> R) -> R {
                f()
            }
            // SAFETY: the CPU has every feature `v3` is compiled for (detected above).
            return unsafe { v3(f) };
        }
    }
    f()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The same loop gives the same bits through [`vectorized`] as compiled for the baseline:
    /// products, sums, quotients and square roots lane by lane, no fused multiply-add formed.
    #[test]
    fn vectorized_loops_give_the_baseline_bits() {
        let mut rng = mimic_core::rng::SplitMix64::new(5);
        let (a, b): (Vec<f32>, Vec<f32>) = (0..10_007).map(|_| ((rng.next_f64() * 8.0 - 4.0) as f32, (rng.next_f64() * 3.0 + 0.1) as f32)).unzip();
        #[inline(always)]
        fn kernel(a: &[f32], b: &[f32], out: &mut [f32]) {
            let n = out.len();
            let (a, b) = (&a[..n], &b[..n]);
            for i in 0..n {
                out[i] = (a[i] * b[i] + 0.3) / (b[i].sqrt() + 1e-5) - a[i] * 0.7;
            }
        }
        let (mut plain, mut fast) = (vec![0.0f32; a.len()], vec![0.0f32; a.len()]);
        kernel(&a, &b, &mut plain);
        vectorized(#[inline(always)] || kernel(&a, &b, &mut fast));
        let differ = plain.iter().zip(&fast).filter(|(x, y)| x.to_bits() != y.to_bits()).count();
        assert!(differ == 0, "{differ} of {} values differ", plain.len());
    }
}
