//! A training step's batch split across the ranks of a data-parallel job, as the models' random
//! draws see it.
//!
//! Rank `r` computes the loss of rows `offset..offset + local` of the step's global batch of
//! `global` rows. For its loss and gradients to be exactly its share of what one process would
//! compute for the whole batch, every random draw a model makes for a row must be the draw one
//! process makes for that row: the dropout masks (keyed by element position, so a rank's rows
//! draw from their position in the global batch: [`dropout_offset`]) and the values drawn from
//! the step's generator (the CVAE's latent noise, IBC's counter-examples, which [`draw_rows`]
//! draws for the whole batch and keeps the rank's rows of).
//!
//! The shard is set for the duration of one loss evaluation on the thread that runs it
//! ([`with_shard`]); unset (one process, evaluation, inference) everything is drawn as before.

use std::cell::Cell;

use mimic_core::rng::SplitMix64;

/// Which rows of the global batch this process computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatchShard {
    /// The first row of ours in the global batch.
    pub offset: usize,
    /// Our rows.
    pub local: usize,
    /// Rows of the global batch.
    pub global: usize,
}

thread_local! {
    static SHARD: Cell<Option<BatchShard>> = const { Cell::new(None) };
}

/// Runs `f` with `shard` as the current batch shard of this thread.
pub fn with_shard<R>(shard: Option<BatchShard>, f: impl FnOnce() -> R) -> R {
    struct Restore(Option<BatchShard>);
    impl Drop for Restore {
        fn drop(&mut self) {
            SHARD.with(|s| s.set(self.0));
        }
    }
    let _restore = Restore(SHARD.with(|s| s.replace(shard)));
    f()
}

/// The current batch shard (`None`: the batch is the whole batch).
pub fn current() -> Option<BatchShard> {
    SHARD.with(Cell::get)
}

/// Draws `local` rows' values with `draw_row` (called once per row, in row order, with the
/// generator), as one process drawing for the whole batch would draw them for this shard's rows:
/// with a shard, every row of the global batch is drawn and only ours are kept, so the
/// generator also ends where the whole batch's draws leave it.
pub fn draw_rows<T>(rng: &mut SplitMix64, local: usize, mut draw_row: impl FnMut(&mut SplitMix64) -> T) -> Vec<T> {
    match current() {
        Some(s) if s.local == local => {
            let mut kept = Vec::with_capacity(local);
            for row in 0..s.global {
                let v = draw_row(rng);
                if (s.offset..s.offset + s.local).contains(&row) {
                    kept.push(v);
                }
            }
            kept
        }
        _ => (0..local).map(|_| draw_row(rng)).collect(),
    }
}

/// The flat position in the global batch's tensor of element 0 of `dims`, a tensor whose first
/// axis runs over this shard's rows (one or several entries per row, row-major, as
/// `[B, ...]` or `[B * N, ...]` tensors do). 0 without a shard.
pub fn dropout_offset(dims: &[usize]) -> u64 {
    let Some(s) = current() else { return 0 };
    let (first, numel) = (dims.first().copied().unwrap_or(0), dims.iter().product::<usize>());
    if s.local == 0 || first == 0 || first % s.local != 0 {
        debug_assert!(first == 0, "a dropout input of first axis {first} under a batch shard of {} rows", s.local);
        return 0;
    }
    let per_row = first / s.local;
    let per_entry = numel / first;
    (s.offset * per_row * per_entry) as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shards_draws_are_the_whole_batchs_draws_for_its_rows() {
        let draw = |r: &mut SplitMix64| [r.next_f64(), r.next_f64()];
        let mut whole_rng = SplitMix64::new(9);
        let whole = draw_rows(&mut whole_rng, 5, draw);
        let after_whole = whole_rng.next_u64();
        for (offset, local) in [(0, 2), (2, 3)] {
            let mut rng = SplitMix64::new(9);
            let part = with_shard(Some(BatchShard { offset, local, global: 5 }), || draw_rows(&mut rng, local, draw));
            assert_eq!(part, whole[offset..offset + local]);
            assert_eq!(rng.next_u64(), after_whole, "the generator ends where the whole batch leaves it");
        }
        assert_eq!(current(), None, "restored after the closure");
    }

    #[test]
    fn dropout_offsets_follow_the_rows() {
        assert_eq!(dropout_offset(&[4, 3]), 0);
        let s = Some(BatchShard { offset: 4, local: 2, global: 6 });
        with_shard(s, || {
            assert_eq!(dropout_offset(&[2, 3]), 12, "[B, 3]: row 4 starts at 12");
            assert_eq!(dropout_offset(&[6, 5]), 4 * 3 * 5, "[B * 3, 5]");
            assert_eq!(dropout_offset(&[2, 8, 4, 4]), 4 * 128, "[B, H, L, L]");
        });
    }

    /// The mask of a shard's rows is the whole batch's mask for them, forward and backward.
    #[test]
    fn a_shards_dropout_mask_is_its_part_of_the_whole_mask() {
        use burn::tensor::{Tensor, TensorData};
        let device = crate::training_device();
        let (global, width) = (6usize, 50usize);
        let x: Vec<f32> = (0..global * width).map(|i| 1.0 + i as f32 * 0.01).collect();
        let whole = Tensor::<2>::from_data(TensorData::new(x.clone(), [global, width]), &device).require_grad();
        let y = crate::fused::dropout_mask_at(whole.clone(), 0.4, 77, 0);
        let want = crate::data::values(y.clone().inner());
        let gw = crate::data::values(whole.grad(&y.sum().backward()).expect("grad"));
        let (offset, local) = (2usize, 3usize);
        let part = Tensor::<2>::from_data(TensorData::new(x[offset * width..(offset + local) * width].to_vec(), [local, width]), &device).require_grad();
        let at = with_shard(Some(BatchShard { offset, local, global }), || dropout_offset(&[local, width]));
        let y = crate::fused::dropout_mask_at(part.clone(), 0.4, 77, at);
        assert_eq!(crate::data::values(y.clone().inner()), want[offset * width..(offset + local) * width]);
        let gp = crate::data::values(part.grad(&y.sum().backward()).expect("grad"));
        assert_eq!(gp, gw[offset * width..(offset + local) * width]);
    }
}
