//! Training batches from a dataset on disk: seeded shuffling, camera frames decoded ahead on
//! worker threads (resized in the same pass), bounded memory.
//!
//! Batch `b` of an epoch is built by worker `b % workers`; each worker runs at most `prefetch`
//! batches ahead through a bounded channel, and the consumer takes batches in order, so the
//! sequence of batches depends only on the seed and the epoch, never on thread timing.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use mimic_core::rng::SplitMix64;

use crate::dataset::{LeRobotDataset, VideoCache};
use crate::error::{DataError, Result};

/// How batches are made.
#[derive(Debug, Clone, PartialEq)]
pub struct LoaderConfig {
    /// Samples per batch.
    pub batch_size: usize,
    /// Action chunk length (1: a single action).
    pub chunk: usize,
    /// Resize camera frames to `(height, width)`; `None` keeps the dataset's size.
    pub image_size: Option<(u32, u32)>,
    /// Decode camera frames at all (low-dimensional policies need none).
    pub images: bool,
    /// Shuffle rows each epoch.
    pub shuffle: bool,
    /// Seed of the shuffles.
    pub seed: u64,
    /// Decoding threads.
    pub workers: usize,
    /// Batches each worker may hold ready.
    pub prefetch: usize,
    /// Drop the last, smaller batch of an epoch.
    pub drop_last: bool,
}

impl Default for LoaderConfig {
    fn default() -> Self {
        Self {
            batch_size: 8,
            chunk: 1,
            image_size: None,
            images: true,
            shuffle: true,
            seed: 0,
            workers: 2,
            prefetch: 2,
            drop_last: false,
        }
    }
}

/// One batch, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    /// Global rows, in batch order.
    pub rows: Vec<usize>,
    /// Numeric observation features (everything but `action`): `(width, [B, width])`.
    pub observation: BTreeMap<String, (usize, Vec<f32>)>,
    /// Action dimension.
    pub action_dim: usize,
    /// Chunk length K.
    pub chunk: usize,
    /// Actions `[B, K, action_dim]`.
    pub action: Vec<f32>,
    /// Pad mask `[B, K]`.
    pub action_is_pad: Vec<bool>,
    /// Camera images `(height, width, [B, 3, height, width])` in [0, 1].
    pub images: BTreeMap<String, (u32, u32, Vec<f32>)>,
}

impl Batch {
    /// Samples in the batch.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// An empty batch?
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }
}

/// Builds the batch for `rows`.
pub fn make_batch(ds: &LeRobotDataset, rows: &[usize], cfg: &LoaderConfig, cache: &mut VideoCache) -> Result<Batch> {
    let k = cfg.chunk.max(1);
    let frames = ds.frames();
    let mut observation = BTreeMap::new();
    for (key, (w, v)) in &frames.vectors {
        if key == "action" {
            continue;
        }
        let mut out = Vec::with_capacity(rows.len() * w);
        for &r in rows {
            out.extend_from_slice(&v[r * w..(r + 1) * w]);
        }
        observation.insert(key.clone(), (*w, out));
    }
    let (action_dim, action_values) = match frames.vectors.get("action") {
        Some((w, v)) => (*w, Some(v)),
        None => (0, None),
    };
    let mut action = Vec::with_capacity(rows.len() * k * action_dim);
    let mut action_is_pad = Vec::with_capacity(rows.len() * k);
    for &r in rows {
        let (chunk_rows, pad) = ds.chunk_rows(r, k)?;
        if let Some(v) = action_values {
            for c in chunk_rows {
                action.extend_from_slice(&v[c * action_dim..(c + 1) * action_dim]);
            }
        }
        action_is_pad.extend(pad);
    }
    let mut images = BTreeMap::new();
    if cfg.images {
        let size = cfg.image_size.map(|(h, w)| (w, h));
        for cam in ds.info().cameras().map(|c| c.key.clone()).collect::<Vec<_>>() {
            let mut out = Vec::new();
            let mut hw = (0, 0);
            for &r in rows {
                let img = ds
                    .decode_frames_with(&cam, &[r], size, cache)?
                    .pop()
                    .ok_or_else(|| DataError::OutOfRange(format!("no frame for {cam} at row {r}")))?;
                hw = (img.height, img.width);
                out.extend(img.to_chw_f32());
            }
            images.insert(cam, (hw.0, hw.1, out));
        }
    }
    Ok(Batch {
        rows: rows.to_vec(),
        observation,
        action_dim,
        chunk: k,
        action,
        action_is_pad,
        images,
    })
}

/// The rows of one epoch in the order they are served.
pub fn epoch_order(rows: &[usize], cfg: &LoaderConfig, epoch: u64) -> Vec<usize> {
    let mut order = rows.to_vec();
    if cfg.shuffle {
        let mut rng = SplitMix64::new(cfg.seed ^ epoch.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        rng.shuffle(&mut order);
    }
    order
}

/// The batches of one epoch, decoded ahead on worker threads.
#[derive(Debug)]
pub struct Loader {
    receivers: Vec<Receiver<Result<Batch>>>,
    handles: Vec<JoinHandle<()>>,
    next: usize,
    total: usize,
}

impl Loader {
    /// Starts epoch `epoch` over `rows` (e.g. the training split's rows).
    pub fn epoch(ds: Arc<LeRobotDataset>, rows: &[usize], epoch: u64, cfg: &LoaderConfig) -> Self {
        let order = epoch_order(rows, cfg, epoch);
        let bs = cfg.batch_size.max(1);
        let mut batches: Vec<Vec<usize>> = order.chunks(bs).map(<[usize]>::to_vec).collect();
        if cfg.drop_last && batches.last().is_some_and(|b| b.len() < bs) {
            batches.pop();
        }
        let total = batches.len();
        let workers = cfg.workers.max(1).min(total.max(1));
        let batches = Arc::new(batches);
        let mut receivers = Vec::with_capacity(workers);
        let mut handles = Vec::with_capacity(workers);
        for w in 0..workers {
            let (tx, rx): (SyncSender<Result<Batch>>, _) = sync_channel(cfg.prefetch.max(1));
            let (ds, batches, cfg) = (ds.clone(), batches.clone(), cfg.clone());
            handles.push(std::thread::spawn(move || {
                let mut cache = VideoCache::default();
                for b in (w..batches.len()).step_by(workers) {
                    let batch = make_batch(&ds, &batches[b], &cfg, &mut cache);
                    let failed = batch.is_err();
                    // The consumer hung up: stop quietly.
                    if tx.send(batch).is_err() || failed {
                        return;
                    }
                }
            }));
            receivers.push(rx);
        }
        Self { receivers, handles, next: 0, total }
    }

    /// Batches in this epoch.
    pub fn batches(&self) -> usize {
        self.total
    }
}

impl Iterator for Loader {
    type Item = Result<Batch>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.next >= self.total {
            return None;
        }
        let rx = &self.receivers[self.next % self.receivers.len()];
        self.next += 1;
        match rx.recv() {
            Ok(b) => Some(b),
            Err(_) => {
                self.next = self.total;
                Some(Err(DataError::OutOfRange("a loader worker stopped unexpectedly".into())))
            }
        }
    }
}

impl Drop for Loader {
    fn drop(&mut self) {
        // Closing the channels makes blocked workers return.
        self.receivers.clear();
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}
