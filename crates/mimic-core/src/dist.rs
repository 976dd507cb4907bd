//! The processes of a job: one process alone, or the ranks of an MPI job.
//!
//! Training, evaluation and recording ask [`world`] who they are ([`Collective::rank`] of
//! [`Collective::size`]) and exchange what they must through it. The default is [`Solo`], one
//! process; the command-line tool installs its MPI communicator ([`install`]) when it was started
//! by `mpirun` or `srun`. The library crates never link MPI themselves: everything they need is
//! this trait, so their tests run in one process and the MPI code lives in one place.
//!
//! The fixed rule that splits work across ranks is [`shard`]: rank `r` of `n` gets the
//! contiguous part `[r*len/n, (r+1)*len/n)`, so every part differs from the others by at most
//! one item and the parts in rank order are the whole in its order.

use std::ops::Range;
use std::sync::OnceLock;

/// What a job's processes can do together. Every call is collective: each rank of the job
/// makes the same calls in the same order (a rank that stops calling blocks the others until
/// the job is aborted).
pub trait Collective: Send + Sync + std::fmt::Debug {
    /// This process's rank, `0..size`.
    fn rank(&self) -> usize;
    /// The number of processes in the job.
    fn size(&self) -> usize;
    /// The number of the job's processes on this host (for sharing its cores).
    fn local_size(&self) -> usize;
    /// Replaces `values` on every rank by their element-wise sum over all ranks.
    fn all_reduce_sum(&self, values: &mut [f32]);
    /// Sends `bytes` to rank 0: there it returns every rank's bytes in rank order, elsewhere an
    /// empty list.
    fn gather(&self, bytes: &[u8]) -> Vec<Vec<u8>>;
    /// Rank 0's `bytes` on every rank (the others' arguments are ignored).
    fn broadcast(&self, bytes: Vec<u8>) -> Vec<u8>;
    /// Sends `bytes` to rank 0, which takes them with [`Collective::receive_from`] (point to
    /// point: only the two ranks take part; waits until rank 0 takes large messages).
    fn send_to_root(&self, bytes: &[u8]);
    /// On rank 0: the next message [`Collective::send_to_root`] sent from `rank`.
    fn receive_from(&self, rank: usize) -> Vec<u8>;
    /// Waits until every rank has come here.
    fn barrier(&self);
    /// Ends every process of the job with `code` (for an error on one rank, which the others
    /// would otherwise wait for forever).
    fn abort(&self, code: i32) -> !;
    /// The communication library, for reports (`"none"` alone).
    fn library(&self) -> String;
}

/// One process: rank 0 of 1.
#[derive(Debug, Clone, Copy, Default)]
pub struct Solo;

impl Collective for Solo {
    fn rank(&self) -> usize {
        0
    }
    fn size(&self) -> usize {
        1
    }
    fn local_size(&self) -> usize {
        1
    }
    fn all_reduce_sum(&self, _values: &mut [f32]) {}
    fn gather(&self, bytes: &[u8]) -> Vec<Vec<u8>> {
        vec![bytes.to_vec()]
    }
    fn broadcast(&self, bytes: Vec<u8>) -> Vec<u8> {
        bytes
    }
    fn send_to_root(&self, _bytes: &[u8]) {}
    fn receive_from(&self, rank: usize) -> Vec<u8> {
        // One process has no other rank to hear from: a caller bug, not a runtime condition.
        debug_assert!(rank == 0, "receive_from({rank}) in a one-process job");
        Vec::new()
    }
    fn barrier(&self) {}
    fn abort(&self, code: i32) -> ! {
        std::process::exit(code)
    }
    fn library(&self) -> String {
        String::from("none")
    }
}

static WORLD: OnceLock<Box<dyn Collective>> = OnceLock::new();

/// Makes `c` the job every later [`world`] returns. Only the first call counts (returns false
/// after that).
pub fn install(c: Box<dyn Collective>) -> bool {
    WORLD.set(c).is_ok()
}

/// The job this process belongs to: the installed communicator, else [`Solo`].
pub fn world() -> &'static dyn Collective {
    static SOLO: Solo = Solo;
    WORLD.get().map_or(&SOLO as &dyn Collective, |b| b.as_ref())
}

/// Whether this process is rank 0, the one that writes a job's files and reports.
pub fn is_root() -> bool {
    world().rank() == 0
}

/// Rank `rank`'s part of `len` items split over `size` ranks: `[rank*len/size,
/// (rank+1)*len/size)`.
pub fn shard(len: usize, rank: usize, size: usize) -> Range<usize> {
    let size = size.max(1);
    let at = |r: usize| (r as u128 * len as u128 / size as u128) as usize;
    at(rank.min(size))..at((rank + 1).min(size))
}

/// Whether the environment says this process was started as a rank of an MPI job (by
/// `mpirun`/`mpiexec` of OpenMPI or MPICH, or by Slurm's `srun`): the variables those launchers
/// set, with the job's size when they give it.
pub fn launched_by_mpi() -> Option<usize> {
    for var in ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_SIZE", "MPI_LOCALNRANKS", "SLURM_NTASKS"] {
        if let Ok(v) = std::env::var(var) {
            if var == "SLURM_NTASKS" && std::env::var_os("SLURM_STEP_ID").is_none() {
                // Set in a batch script too, where no task has been launched yet.
                continue;
            }
            return Some(v.trim().parse().unwrap_or(1));
        }
    }
    std::env::var_os("PMIX_RANK").map(|_| 1).or_else(|| std::env::var_os("PMI_RANK").map(|_| 1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_cover_the_whole_in_order_and_differ_by_at_most_one() {
        for len in [0usize, 1, 5, 8, 13, 64] {
            for size in 1..=5 {
                let parts: Vec<Range<usize>> = (0..size).map(|r| shard(len, r, size)).collect();
                assert_eq!(parts[0].start, 0);
                assert_eq!(parts[size - 1].end, len);
                for w in parts.windows(2) {
                    assert_eq!(w[0].end, w[1].start, "len {len} size {size}: contiguous");
                }
                let lens: Vec<usize> = parts.iter().map(|p| p.len()).collect();
                let (lo, hi) = (lens.iter().min().copied().unwrap_or(0), lens.iter().max().copied().unwrap_or(0));
                assert!(hi - lo <= 1, "len {len} size {size}: {lens:?}");
            }
        }
        assert_eq!(shard(8, 1, 2), 4..8);
        assert_eq!(shard(5, 0, 2), 0..2);
        assert_eq!(shard(5, 1, 2), 2..5);
    }

    #[test]
    fn solo_is_rank_zero_of_one_and_returns_what_it_is_given() {
        let s = Solo;
        assert_eq!((s.rank(), s.size()), (0, 1));
        let mut v = vec![1.0f32, 2.0];
        s.all_reduce_sum(&mut v);
        assert_eq!(v, [1.0, 2.0]);
        assert_eq!(s.gather(b"abc"), vec![b"abc".to_vec()]);
        assert_eq!(s.broadcast(b"x".to_vec()), b"x");
        assert!(is_root(), "nothing installed: one process");
    }
}
