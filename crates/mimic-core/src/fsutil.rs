//! Writing folders so that a reader finds them complete or not at all, and the fault points
//! the tests use to check it.
//!
//! A folder is written into a hidden sibling `.NAME.partial-PID` and renamed into place when it
//! is complete: a process killed half-way leaves the destination absent, and the next writer of
//! the same destination removes the partial folders of processes that are no longer running.
//!
//! `MIMIC_FAULT=POINT:ACTION[,POINT:ACTION...]` makes [`fault`] act at a named point of a write,
//! so that tests can check what a fault leaves behind: `kill` ends the process at once (abort:
//! no destructor or buffered write runs, as under SIGKILL), `enospc` fails the write with the
//! operating system's "No space left on device". `ACTION@N` acts on the N-th time the point is
//! reached (1-based; default 1). In an MPI job, `MIMIC_FAULT_RANK=R` limits the faults to rank
//! `R` (a test killing one rank of several). Unset, [`fault`] does nothing.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// The environment variable of [`fault`].
pub const FAULT_VAR: &str = "MIMIC_FAULT";

static HITS: Mutex<BTreeMap<String, u64>> = Mutex::new(BTreeMap::new());

/// A fault point named `point` (see the module docs). Returns the injected error, if any.
pub fn fault(point: &str) -> std::io::Result<()> {
    let Ok(spec) = std::env::var(FAULT_VAR) else { return Ok(()) };
    if let Ok(rank) = std::env::var("MIMIC_FAULT_RANK") {
        if rank.trim().parse::<usize>().ok() != Some(crate::dist::world().rank()) {
            return Ok(());
        }
    }
    for item in spec.split(',') {
        let Some((p, action)) = item.split_once(':') else { continue };
        if p.trim() != point {
            continue;
        }
        let (action, nth) = match action.split_once('@') {
            Some((a, n)) => (a.trim(), n.trim().parse::<u64>().unwrap_or(1)),
            None => (action.trim(), 1),
        };
        let hit = {
            let mut hits = HITS.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
            let n = hits.entry(point.to_string()).or_insert(0);
            *n += 1;
            *n
        };
        if hit != nth {
            continue;
        }
        match action {
            "kill" => {
                eprintln!("{FAULT_VAR}: killing the process at {point}");
                std::process::abort();
            }
            "enospc" => return Err(std::io::Error::from_raw_os_error(28)),
            _ => {}
        }
    }
    Ok(())
}

/// The hidden sibling a folder is written into before it is renamed to `dest`.
pub fn partial_path(dest: &Path) -> PathBuf {
    let parent = parent_of(dest);
    let name = dest.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    parent.join(format!(".{name}.partial-{}", std::process::id()))
}

fn parent_of(dest: &Path) -> &Path {
    dest.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."))
}

/// Removes the partial folders of `dest` left by processes that no longer run (best effort).
pub fn remove_stale_partials(dest: &Path) {
    let parent = parent_of(dest);
    let name = dest.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let prefix = format!(".{name}.partial-");
    let Ok(entries) = std::fs::read_dir(parent) else { return };
    for e in entries.filter_map(Result::ok) {
        let file = e.file_name().to_string_lossy().into_owned();
        let Some(pid) = file.strip_prefix(&prefix).and_then(|p| p.parse::<u32>().ok()) else { continue };
        let alive = Path::new("/proc").join(pid.to_string()).exists();
        if pid != std::process::id() && !alive {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

/// Why [`write_dir`] failed: the writer's own error, or one moving the folder into place.
#[derive(Debug)]
pub enum WriteDirError<E> {
    /// The destination exists and is not empty.
    Occupied(PathBuf),
    /// Creating the partial folder or renaming it into place failed.
    Io(PathBuf, std::io::Error),
    /// The writer failed (the partial folder was removed).
    Write(E),
}

impl<E: std::fmt::Display> std::fmt::Display for WriteDirError<E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Occupied(p) => write!(f, "{}: exists and is not empty", p.display()),
            Self::Io(p, e) => write!(f, "{}: {}", public_path(p).display(), crate::text::io_reason(e)),
            Self::Write(e) => write!(f, "{e}"),
        }
    }
}

impl<E: std::fmt::Debug + std::fmt::Display> std::error::Error for WriteDirError<E> {}

/// Writes the folder `dest` through `write`, which fills the partial folder it is given; then
/// renames it into place. `dest` must be absent or an empty folder. On any failure nothing is
/// left at `dest` or in the partial folder.
pub fn write_dir<E>(dest: &Path, write: impl FnOnce(&Path) -> Result<(), E>) -> Result<(), WriteDirError<E>> {
    if crate::occupied(dest) {
        return Err(WriteDirError::Occupied(dest.to_path_buf()));
    }
    let parent = parent_of(dest);
    std::fs::create_dir_all(parent).map_err(|e| WriteDirError::Io(parent.to_path_buf(), e))?;
    remove_stale_partials(dest);
    let tmp = partial_path(dest);
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(|e| WriteDirError::Io(tmp.clone(), e))?;
    if let Err(e) = write(&tmp) {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(WriteDirError::Write(e));
    }
    let moved = fault("write_dir.rename").and_then(|()| {
        if dest.exists() {
            std::fs::remove_dir(dest)?;
        }
        std::fs::rename(&tmp, dest)
    });
    if let Err(e) = moved {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(WriteDirError::Io(dest.to_path_buf(), e));
    }
    Ok(())
}

/// The path a user knows for `path`: the destination folder for a component of a partial
/// folder (`.NAME.partial-PID` or `.NAME.partial` becomes `NAME`) and the file itself for a
/// temporary sibling (`FILE.tmp`, `FILE.PID-N.tmp`). Error messages name this path, never the
/// temporary one.
pub fn public_path(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    let last = path.components().count().saturating_sub(1);
    for (i, c) in path.components().enumerate() {
        let text = c.as_os_str().to_string_lossy();
        let hidden_partial = text
            .strip_prefix('.')
            .and_then(|t| t.rsplit_once(".partial").map(|(name, rest)| (name, rest)))
            .filter(|(name, rest)| !name.is_empty() && (rest.is_empty() || rest.strip_prefix('-').is_some_and(|p| p.chars().all(|c| c.is_ascii_digit()))));
        if let Some((name, _)) = hidden_partial {
            out.push(name);
        } else if i == last && text.ends_with(".tmp") && text.len() > 4 {
            let stem = &text[..text.len() - 4];
            // `FILE.PID-N.tmp`: drop the `.PID-N` too.
            let stem = match stem.rsplit_once('.') {
                Some((base, tag)) if !base.is_empty() && tag.split_once('-').is_some_and(|(a, b)| {
                    !a.is_empty() && !b.is_empty() && a.chars().chain(b.chars()).all(|c| c.is_ascii_digit())
                }) => base,
                _ => stem,
            };
            out.push(stem);
        } else {
            out.push(c.as_os_str());
        }
    }
    out
}

/// Writes `bytes` to `path` through a temporary sibling renamed into place: `path` keeps its
/// old content until the new one is complete. A failed write removes the temporary file.
pub fn write_file(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    let result = fault("write_file").and_then(|()| std::fs::write(&tmp, bytes)).and_then(|()| std::fs::rename(&tmp, path));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn public_paths_name_the_destination_not_the_temporary_file() {
        let p = |s: &str| public_path(Path::new(s));
        assert_eq!(p("/r/ckpt/.step_00000800.partial/optimizer.bin"), PathBuf::from("/r/ckpt/step_00000800/optimizer.bin"));
        assert_eq!(p("/d/.demos.partial-1234/data/chunk-000/file-000.parquet"), PathBuf::from("/d/demos/data/chunk-000/file-000.parquet"));
        assert_eq!(p("/r/x/optimizer.bin.12129-7.tmp"), PathBuf::from("/r/x/optimizer.bin"));
        assert_eq!(p("/r/x/stats.json.tmp"), PathBuf::from("/r/x/stats.json"));
        // Ordinary names stay as they are.
        assert_eq!(p("/r/.hidden/a.partial.txt"), PathBuf::from("/r/.hidden/a.partial.txt"));
        assert_eq!(p("/r/v1.2-3/x"), PathBuf::from("/r/v1.2-3/x"));
        assert_eq!(p(".tmp"), PathBuf::from(".tmp"));
    }

    #[test]
    fn a_failed_writer_leaves_nothing_and_a_good_one_a_complete_folder() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dest = tmp.path().join("out");
        let err = write_dir(&dest, |d| {
            std::fs::write(d.join("a"), b"1").map_err(|e| e.to_string())?;
            Err::<(), _>("the second file failed".to_string())
        });
        assert!(matches!(err, Err(WriteDirError::Write(ref m)) if m == "the second file failed"));
        assert!(!dest.exists(), "nothing at the destination");
        assert_eq!(std::fs::read_dir(tmp.path()).expect("ls").count(), 0, "no partial folder left");
        write_dir(&dest, |d| std::fs::write(d.join("a"), b"1")).expect("written");
        assert_eq!(std::fs::read(dest.join("a")).expect("read"), b"1");
        assert!(matches!(write_dir(&dest, |_| Ok::<(), String>(())), Err(WriteDirError::Occupied(_))));
    }

    #[test]
    fn stale_partials_of_dead_processes_are_removed() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dest = tmp.path().join("out");
        // No process has pid 0 in /proc; our own partial folder is kept.
        let dead = tmp.path().join(".out.partial-0");
        let ours = partial_path(&dest);
        std::fs::create_dir_all(&dead).expect("mkdir");
        std::fs::create_dir_all(&ours).expect("mkdir");
        remove_stale_partials(&dest);
        assert!(!dead.exists());
        assert!(ours.exists());
    }

    #[test]
    fn write_file_replaces_whole_or_not_at_all() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let p = tmp.path().join("f.json");
        write_file(&p, b"old").expect("write");
        write_file(&p, b"new").expect("write");
        assert_eq!(std::fs::read(&p).expect("read"), b"new");
        assert_eq!(std::fs::read_dir(tmp.path()).expect("ls").count(), 1, "no temporary file left");
    }
}
