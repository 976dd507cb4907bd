//! The MPI job a `mimic` process belongs to when `mpirun`/`srun` started it (cargo feature
//! `mpi`, on by default): OpenMPI through the `mpi` crate, installed as
//! [`mimic_core::dist::world`]. Started any other way, the process stays one rank of one and
//! never initializes MPI.

/// Keeps MPI initialized while it lives (finalized on drop).
pub struct Job {
    #[cfg(feature = "mpi")]
    _universe: Option<mpi::environment::Universe>,
}

impl std::fmt::Debug for Job {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let w = mimic_core::dist::world();
        write!(f, "Job(rank {} of {})", w.rank(), w.size())
    }
}

/// Joins the MPI job when the environment says there is one; `Err` names what failed.
pub fn init() -> anyhow::Result<Job> {
    let Some(expected) = mimic_core::dist::launched_by_mpi() else {
        return Ok(Job {
            #[cfg(feature = "mpi")]
            _universe: None,
        });
    };
    imp::init(expected)
}

#[cfg(feature = "mpi")]
mod imp {
    use super::*;
    use mimic_core::dist::Collective;
    use mpi::Threading;
    use mpi::collective::SystemOperation;
    use mpi::point_to_point::{Destination, Source};
    use mpi::topology::{Communicator, SimpleCommunicator};
    use mpi::traits::*;

    /// The largest piece one all-reduce call carries (MPI counts are 32-bit).
    const PIECE: usize = 1 << 26;

    #[derive(Debug)]
    struct MpiWorld {
        rank: usize,
        size: usize,
        local_size: usize,
        library: String,
    }

    fn world() -> SimpleCommunicator {
        SimpleCommunicator::world()
    }

    impl Collective for MpiWorld {
        fn rank(&self) -> usize {
            self.rank
        }
        fn size(&self) -> usize {
            self.size
        }
        fn local_size(&self) -> usize {
            self.local_size
        }
        fn all_reduce_sum(&self, values: &mut [f32]) {
            let w = world();
            for piece in values.chunks_mut(PIECE) {
                let send = piece.to_vec();
                w.all_reduce_into(&send[..], piece, SystemOperation::sum());
            }
        }
        fn gather(&self, bytes: &[u8]) -> Vec<Vec<u8>> {
            let w = world();
            if self.rank != 0 {
                w.process_at_rank(0).send(bytes);
                return Vec::new();
            }
            let mut all = vec![bytes.to_vec()];
            for r in 1..self.size {
                let (msg, _) = w.process_at_rank(r as i32).receive_vec::<u8>();
                all.push(msg);
            }
            all
        }
        fn broadcast(&self, mut bytes: Vec<u8>) -> Vec<u8> {
            let w = world();
            let root = w.process_at_rank(0);
            let mut len = bytes.len() as u64;
            root.broadcast_into(&mut len);
            bytes.resize(len as usize, 0);
            if len > 0 {
                root.broadcast_into(&mut bytes[..]);
            }
            bytes
        }
        fn send_to_root(&self, bytes: &[u8]) {
            world().process_at_rank(0).send(bytes);
        }
        fn receive_from(&self, rank: usize) -> Vec<u8> {
            world().process_at_rank(rank as i32).receive_vec::<u8>().0
        }
        fn barrier(&self) {
            world().barrier();
        }
        fn abort(&self, code: i32) -> ! {
            world().abort(code)
        }
        fn library(&self) -> String {
            self.library.clone()
        }
    }

    pub(super) fn init(expected: usize) -> anyhow::Result<Job> {
        let Some((universe, _level)) = mpi::initialize_with_threading(Threading::Serialized) else {
            anyhow::bail!("MPI was initialized twice");
        };
        let w = universe.world();
        let (rank, size) = (w.rank() as usize, w.size() as usize);
        if expected > 1 && size == 1 {
            tracing::warn!("the launcher announced {expected} ranks but MPI reports a job of 1: was this binary built against another MPI than the launcher's?");
        }
        let local_size = w.split_shared(rank as i32).size() as usize;
        let library = library_version().unwrap_or_default();
        mimic_core::dist::install(Box::new(MpiWorld { rank, size, local_size: local_size.max(1), library }));
        Ok(Job { _universe: Some(universe) })
    }
}

#[cfg(not(feature = "mpi"))]
mod imp {
    use super::*;

    pub(super) fn init(expected: usize) -> anyhow::Result<Job> {
        if expected > 1 {
            anyhow::bail!("this mimic was built without MPI (cargo feature `mpi`), but it was launched as one of {expected} MPI ranks; rebuild with the default features");
        }
        Ok(Job {})
    }
}

/// The MPI library this binary runs on (`None`: built without the `mpi` feature).
pub fn library_version() -> Option<String> {
    #[cfg(feature = "mpi")]
    {
        // MPI_Get_library_version may be called before MPI is initialized.
        let text = mpi::environment::library_version().unwrap_or_default();
        Some(text.lines().next().unwrap_or("MPI").trim_matches(|c: char| c == '\0' || c.is_whitespace()).to_string())
    }
    #[cfg(not(feature = "mpi"))]
    None
}

/// The rank prefix of a message from a rank of a multi-rank job (empty alone).
pub fn rank_prefix() -> String {
    let w = mimic_core::dist::world();
    if w.size() > 1 { format!("rank {} of {}: ", w.rank(), w.size()) } else { String::new() }
}

/// Ends the job after an error on this rank: alone, the exit code; in a job, MPI's abort, which
/// ends every rank (the others would otherwise wait for this one forever).
pub fn fail(code: u8) -> std::process::ExitCode {
    let w = mimic_core::dist::world();
    if w.size() > 1 {
        w.abort(i32::from(code));
    }
    std::process::ExitCode::from(code)
}

/// Threads for this rank when `--threads` is not given: the cores the launcher bound it to when
/// it bound it to fewer than the host has (OpenMPI binds each of 2 ranks to a core by default),
/// else the host's cores shared by the job's ranks on it.
pub fn default_threads() -> Option<usize> {
    let w = mimic_core::dist::world();
    if w.local_size() <= 1 {
        return None;
    }
    let allowed = std::thread::available_parallelism().map_or(1, |n| n.get());
    let host = online_cpus().unwrap_or(allowed);
    Some(if allowed < host { allowed } else { (host / w.local_size()).max(1) })
}

/// The host's online CPUs (`/sys/devices/system/cpu/online`, e.g. `0-15` or `0,2-3`).
fn online_cpus() -> Option<usize> {
    let text = std::fs::read_to_string("/sys/devices/system/cpu/online").ok()?;
    let mut n = 0usize;
    for part in text.trim().split(',') {
        n += match part.split_once('-') {
            Some((a, b)) => b.trim().parse::<usize>().ok()?.checked_sub(a.trim().parse::<usize>().ok()?)? + 1,
            None => usize::from(part.trim().parse::<usize>().is_ok()),
        };
    }
    (n > 0).then_some(n)
}
