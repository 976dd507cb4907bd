//! Turning predicted action chunks into one action per control step.
//!
//! A chunked policy (ACT) predicts `k` future actions at once. Two ways to execute them:
//! - [`ActionQueue`]: run the first `n_action_steps` actions of a chunk open loop, then predict
//!   again (LeRobot's default, `n_action_steps == chunk_size`).
//! - [`TemporalEnsembler`]: predict at every step and average every prediction made so far for
//!   the current step, weighting prediction `i` (0 = the oldest) by `exp(-m * i)` (ACT paper,
//!   Zhao et al. 2023, section 3.3; online form as LeRobot 0.4.4's `ACTTemporalEnsembler`).
//!
//! Chunks are flat row-major `[k * action_dim]` slices of `f32`.

use std::collections::VecDeque;

/// A chunk whose length does not fit the configured chunk size and action dimension.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("action chunk of {got} values, expected {expected} (chunk {chunk_size} x action dim {action_dim})")]
pub struct ChunkShapeError {
    /// Values given.
    pub got: usize,
    /// Values expected.
    pub expected: usize,
    /// Steps per chunk.
    pub chunk_size: usize,
    /// Values per action.
    pub action_dim: usize,
}

fn check_len(chunk: &[f32], chunk_size: usize, action_dim: usize) -> Result<(), ChunkShapeError> {
    let expected = chunk_size * action_dim;
    if chunk.len() == expected {
        Ok(())
    } else {
        Err(ChunkShapeError { got: chunk.len(), expected, chunk_size, action_dim })
    }
}

/// Executes the first `n_action_steps` actions of each chunk, one per step.
#[derive(Debug, Clone)]
pub struct ActionQueue {
    chunk_size: usize,
    action_dim: usize,
    n_action_steps: usize,
    queue: VecDeque<Vec<f32>>,
}

impl ActionQueue {
    /// A queue taking `n_action_steps` (clamped to `1..=chunk_size`) actions of each
    /// `chunk_size x action_dim` chunk.
    pub fn new(chunk_size: usize, action_dim: usize, n_action_steps: usize) -> Self {
        let n_action_steps = n_action_steps.clamp(1, chunk_size.max(1));
        Self { chunk_size, action_dim, n_action_steps, queue: VecDeque::with_capacity(n_action_steps) }
    }

    /// Whether the queue is empty, so the policy must predict a new chunk before [`Self::pop`].
    pub fn needs_chunk(&self) -> bool {
        self.queue.is_empty()
    }

    /// Actions still queued.
    pub fn len(&self) -> usize {
        self.queue.len()
    }

    /// Whether nothing is queued (same as [`Self::needs_chunk`]).
    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }

    /// Replaces what is queued with the first `n_action_steps` actions of `chunk`.
    pub fn push_chunk(&mut self, chunk: &[f32]) -> Result<(), ChunkShapeError> {
        check_len(chunk, self.chunk_size, self.action_dim)?;
        self.queue.clear();
        self.queue
            .extend(chunk.chunks_exact(self.action_dim).take(self.n_action_steps).map(<[f32]>::to_vec));
        Ok(())
    }

    /// The next queued action, if any.
    pub fn pop(&mut self) -> Option<Vec<f32>> {
        self.queue.pop_front()
    }

    /// Drops everything queued (a new episode).
    pub fn reset(&mut self) {
        self.queue.clear();
    }
}

/// Online temporal ensembling of overlapping action chunks.
///
/// For every future step it keeps the weighted average of all predictions made for it so far and
/// how many there were; prediction `i` for a step (0 = the oldest) weighs `w_i = exp(-m * i)`.
/// [`Self::update`] folds a new chunk in (its first `k - 1` actions update the pending steps, its
/// last one starts a new step with count 1) and emits the current step's average. The arithmetic
/// follows LeRobot 0.4.4 in `f32`, operation for operation:
/// `avg = (avg * W[c - 1] + a * w[c]) / W[c]` with `W` the cumulative sum of `w` and `c` the count.
#[derive(Debug, Clone)]
pub struct TemporalEnsembler {
    chunk_size: usize,
    action_dim: usize,
    weights: Vec<f32>,
    cumulative: Vec<f32>,
    /// Pending steps, oldest first: running average and number of predictions averaged.
    pending: VecDeque<(Vec<f32>, usize)>,
}

impl TemporalEnsembler {
    /// An ensembler with coefficient `m` (the ACT paper uses 0.01) over chunks of
    /// `chunk_size x action_dim`.
    pub fn new(coeff: f32, chunk_size: usize, action_dim: usize) -> Self {
        let weights: Vec<f32> = (0..chunk_size).map(|i| (-coeff * i as f32).exp()).collect();
        let cumulative = weights
            .iter()
            .scan(0.0f32, |acc, w| {
                *acc += w;
                Some(*acc)
            })
            .collect();
        Self { chunk_size, action_dim, weights, cumulative, pending: VecDeque::with_capacity(chunk_size) }
    }

    /// Steps per chunk.
    pub fn chunk_size(&self) -> usize {
        self.chunk_size
    }

    /// Folds in the chunk predicted at this step and returns the action to execute now.
    pub fn update(&mut self, chunk: &[f32]) -> Result<Vec<f32>, ChunkShapeError> {
        check_len(chunk, self.chunk_size, self.action_dim)?;
        let mut actions = chunk.chunks_exact(self.action_dim);
        if self.pending.is_empty() {
            self.pending.extend(actions.map(|a| (a.to_vec(), 1)));
        } else {
            let max_count = self.chunk_size;
            for ((avg, count), new) in self.pending.iter_mut().zip(actions.by_ref()) {
                let c = *count;
                let w_new = self.weights[c.min(max_count - 1)];
                let (w_old, w_all) = (self.cumulative[c - 1], self.cumulative[c.min(max_count - 1)]);
                for (x, a) in avg.iter_mut().zip(new) {
                    *x = (*x * w_old + a * w_new) / w_all;
                }
                *count = (c + 1).min(max_count);
            }
            let last = chunk[(self.chunk_size - 1) * self.action_dim..].to_vec();
            self.pending.push_back((last, 1));
        }
        let (action, _) = self.pending.pop_front().expect("a chunk has at least one step");
        Ok(action)
    }

    /// Forgets all pending predictions (a new episode).
    pub fn reset(&mut self) {
        self.pending.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn queue_pops_first_n_actions_then_asks_for_a_chunk() {
        let mut q = ActionQueue::new(4, 2, 3);
        assert!(q.needs_chunk());
        let chunk: Vec<f32> = (0..8).map(|x| x as f32).collect();
        q.push_chunk(&chunk).unwrap();
        assert_eq!(q.len(), 3);
        assert_eq!(q.pop(), Some(vec![0.0, 1.0]));
        assert_eq!(q.pop(), Some(vec![2.0, 3.0]));
        assert_eq!(q.pop(), Some(vec![4.0, 5.0]));
        assert!(q.needs_chunk());
        assert_eq!(q.pop(), None);
        q.push_chunk(&chunk).unwrap();
        q.reset();
        assert!(q.is_empty());
    }

    #[test]
    fn queue_rejects_a_wrong_sized_chunk() {
        let mut q = ActionQueue::new(4, 2, 4);
        let err = q.push_chunk(&[0.0; 7]).unwrap_err();
        assert_eq!(err.expected, 8);
        assert_eq!(err.got, 7);
    }

    /// The online average equals the offline weighted mean of every prediction made for a step.
    #[test]
    fn ensembler_matches_offline_weighted_average() {
        let (k, a, m) = (5usize, 2usize, 0.3f32);
        let steps = 12;
        // Chunk predicted at step t for step t+j: a distinct value per (t, j, dim).
        let pred = |t: usize, j: usize, d: usize| ((t * 31 + j * 7 + d * 3) % 11) as f32 - 5.0;
        let mut ens = TemporalEnsembler::new(m, k, a);
        for t in 0..steps {
            let chunk: Vec<f32> = (0..k).flat_map(|j| (0..a).map(move |d| pred(t, j, d))).collect();
            let got = ens.update(&chunk).unwrap();
            // Predictions for step t were made at steps max(0, t-k+1)..=t, oldest first.
            let first = t.saturating_sub(k - 1);
            for (d, g) in got.iter().enumerate() {
                let (mut num, mut den) = (0.0f64, 0.0f64);
                for (i, s) in (first..=t).enumerate() {
                    let w = (-(m as f64) * i as f64).exp();
                    num += w * pred(s, t - s, d) as f64;
                    den += w;
                }
                assert!((*g as f64 - num / den).abs() < 1e-5, "step {t} dim {d}: {g} vs {}", num / den);
            }
        }
    }

    #[test]
    fn ensembler_first_action_is_the_first_chunk_step_and_reset_forgets() {
        let mut ens = TemporalEnsembler::new(0.01, 3, 1);
        assert_eq!(ens.update(&[1.0, 2.0, 3.0]).unwrap(), vec![1.0]);
        let second = ens.update(&[10.0, 20.0, 30.0]).unwrap();
        assert!(second[0] > 2.0 && second[0] < 10.0, "average of 2 and 10, older weighted more");
        assert!((second[0] - (2.0 + 10.0 * (-0.01f32).exp()) / (1.0 + (-0.01f32).exp())).abs() < 1e-6);
        ens.reset();
        assert_eq!(ens.update(&[7.0, 8.0, 9.0]).unwrap(), vec![7.0]);
        assert!(ens.update(&[0.0; 2]).is_err());
    }
}
