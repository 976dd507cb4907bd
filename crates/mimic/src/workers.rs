//! Worker processes for closed-loop evaluation and recording with several workers where cameras
//! render.
//!
//! One process cannot render on several threads at once: its renderers take turns under one lock
//! (see `mimic_sim::scene`), so threads gain nothing where rendering dominates. A worker process
//! has its own MuJoCo, EGL and Mesa state and renders beside the others. The parent starts
//! [`Ctx::worker_program`](crate::Ctx) as `PROGRAM --threads T worker KIND` (the `mimic` binary
//! hands that command to [`crate::worker_main`]) and writes the job's spec as one JSON line on its stdin; the
//! worker opens its simulation (and policy) once, sends a first message when it is ready, then
//! runs the episodes the parent names, one per line on its stdin, answering each with one
//! message on its stdout. A message is a little-endian u64 length and that many bytes. A worker
//! ends when its stdin closes, so one whose parent died stops at its next episode.

use std::path::Path;
use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};

use anyhow::{Context, bail};

/// Compute threads for each worker process: as many as this process has. A policy's sums can
/// depend on how many threads share a product, so fewer threads per worker would let `--workers`
/// change the results; with the same count, N workers give exactly one worker's episodes.
/// (Measured on 2 cores with a camera ACT: 2 workers of 2 threads each ran 12 episodes in 41.0 s,
/// of 1 thread each in 40.9 s, with one episode a step longer.)
pub fn threads_each() -> usize {
    rayon::current_num_threads()
}

/// A running worker process, seen from the parent.
#[derive(Debug)]
pub struct Worker {
    label: String,
    child: Child,
    stdin: Option<ChildStdin>,
    stdout: BufReader<ChildStdout>,
}

impl Worker {
    /// Starts `PROGRAM --threads T worker KIND`, sends it `spec` (one JSON line) and waits for
    /// its ready message, which it returns. `label` names the worker in errors ("worker 2 of 4").
    pub fn spawn(program: &Path, label: String, kind: &str, spec: &str, threads: usize) -> anyhow::Result<(Self, Vec<u8>)> {
        let mut cmd = Command::new(program);
        cmd.arg("--threads").arg(threads.to_string()).arg("worker").arg(kind);
        cmd.stdin(Stdio::piped()).stdout(Stdio::piped()).stderr(Stdio::inherit());
        let mut child = cmd.spawn().with_context(|| format!("{label}: cannot start {}", program.display()))?;
        let stdin = child.stdin.take().context("the worker has no stdin")?;
        let stdout = BufReader::new(child.stdout.take().context("the worker has no stdout")?);
        let mut w = Self { label, child, stdin: Some(stdin), stdout };
        let sent = w.stdin.as_mut().map(|s| writeln!(s, "{spec}").and_then(|()| s.flush()));
        if !matches!(sent, Some(Ok(()))) {
            return Err(w.ended()).context("it stopped before it was given its job");
        }
        let hello = w.read_message().context("it stopped before it was ready")?;
        Ok((w, hello))
    }

    /// Asks for job `n` (an episode number) and returns the worker's answer.
    pub fn request(&mut self, n: usize) -> anyhow::Result<Vec<u8>> {
        let sent = self.stdin.as_mut().map(|s| writeln!(s, "{n}").and_then(|()| s.flush()));
        match sent {
            Some(Ok(())) => {}
            // A worker that died closes its pipe: report how it ended.
            _ => return Err(self.ended()).with_context(|| format!("episode {n}")),
        }
        self.read_message().with_context(|| format!("episode {n}"))
    }

    fn read_message(&mut self) -> anyhow::Result<Vec<u8>> {
        let mut len = [0u8; 8];
        if self.stdout.read_exact(&mut len).is_err() {
            return Err(self.ended());
        }
        let n = usize::try_from(u64::from_le_bytes(len)).context("message too long")?;
        let mut bytes = vec![0u8; n];
        if self.stdout.read_exact(&mut bytes).is_err() {
            return Err(self.ended());
        }
        Ok(bytes)
    }

    /// Why the worker's pipe closed: its exit status (its own error is on stderr above).
    fn ended(&mut self) -> anyhow::Error {
        self.stdin = None;
        match self.child.wait() {
            Ok(status) => anyhow::anyhow!("{} stopped ({status}); its own messages, if any, are above", self.label),
            Err(e) => anyhow::anyhow!("{} stopped and cannot be waited for: {e}", self.label),
        }
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        // Closing stdin ends the worker's loop.
        self.stdin = None;
        let _ = self.child.wait();
    }
}

/// The worker's side: sends `ready`, then answers each job number read from stdin (one of
/// `0..jobs`) with `job(n)`, until stdin closes.
pub fn serve(ready: &[u8], jobs: usize, mut job: impl FnMut(usize) -> anyhow::Result<Vec<u8>>) -> anyhow::Result<()> {
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let send = |out: &mut std::io::StdoutLock<'_>, bytes: &[u8]| -> anyhow::Result<()> {
        out.write_all(&(bytes.len() as u64).to_le_bytes())?;
        out.write_all(bytes)?;
        out.flush()?;
        Ok(())
    };
    send(&mut out, ready).context("cannot answer the parent process")?;
    for line in std::io::stdin().lock().lines() {
        let line = line.context("cannot read from the parent process")?;
        let Ok(n) = line.trim().parse::<usize>() else { bail!("the parent process sent `{line}`, not a job number") };
        if n >= jobs {
            bail!("the parent process asked for episode {n}, not among the {jobs} episodes");
        }
        // A test's stand-in for a worker that crashes (`MIMIC_FAULT=worker.episode:kill`).
        mimic_core::fsutil::fault("worker.episode")?;
        let answer = job(n)?;
        if send(&mut out, &answer).is_err() {
            // The parent is gone.
            return Ok(());
        }
    }
    Ok(())
}
