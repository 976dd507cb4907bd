//! Episode-level train / held-out splits: a held-out episode contributes no frame to training.

use mimic_core::config::EpisodeSplit;

use crate::dataset::LeRobotDataset;
use crate::error::{DataError, Result};

/// Episode indices for training and for held-out evaluation, each sorted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Split {
    /// Training episodes.
    pub train: Vec<usize>,
    /// Held-out episodes.
    pub held_out: Vec<usize>,
}

impl Split {
    /// Applies a config split to the episodes of `ds`.
    ///
    /// `HeldOutFraction(f)` holds out the last `ceil(f * n)` episodes by index (at least one when
    /// `f > 0`), always leaving one for training. Explicit lists must name existing episodes.
    pub fn new(ds: &LeRobotDataset, split: &EpisodeSplit) -> Result<Self> {
        let all: Vec<usize> = ds.episodes().iter().map(|e| e.index).collect();
        let err = |m: String| DataError::OutOfRange(format!("{}: {m}", ds.root().display()));
        let (train, held_out) = match split {
            EpisodeSplit::HeldOutFraction(f) => {
                let n = all.len();
                let mut k = (f * n as f64).ceil() as usize;
                if *f > 0.0 {
                    k = k.max(1);
                }
                if n <= k {
                    return Err(err(format!(
                        "holding out {k} of {n} episodes leaves none to train on; lower held_out_fraction"
                    )));
                }
                (all[..n - k].to_vec(), all[n - k..].to_vec())
            }
            EpisodeSplit::Explicit { train, held_out } => {
                let check = |list: &[u64], what: &str| -> Result<Vec<usize>> {
                    let mut v = Vec::with_capacity(list.len());
                    for &e in list {
                        let e = e as usize;
                        if !all.contains(&e) {
                            return Err(err(format!("{what} episode {e} is not in the dataset ({} episodes)", all.len())));
                        }
                        v.push(e);
                    }
                    v.sort_unstable();
                    Ok(v)
                };
                let held = check(held_out, "held-out")?;
                let train = match train {
                    Some(t) => check(t, "training")?,
                    None => all.iter().copied().filter(|e| !held.contains(e)).collect(),
                };
                if train.is_empty() {
                    return Err(err("no episodes left to train on".into()));
                }
                (train, held)
            }
        };
        Ok(Self { train, held_out })
    }

    /// Global rows of the given episodes, in order.
    pub fn rows(ds: &LeRobotDataset, episodes: &[usize]) -> Vec<usize> {
        ds.episodes()
            .iter()
            .filter(|e| episodes.contains(&e.index))
            .flat_map(|e| e.from..e.to)
            .collect()
    }
}
