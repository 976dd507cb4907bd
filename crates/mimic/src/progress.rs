//! What a job tells its caller while it runs: lines for the user, and how far a long piece of
//! work got. Each shell renders them its own way (the CLI: stderr, a bar on a terminal, a line
//! every tenth otherwise; Python: `logging`).

/// Receives a job's messages and progress. Called from the job's threads, so it is `Sync`.
pub trait Progress: Sync {
    /// A line for the user (the CLI prints it on stderr).
    fn message(&self, text: &str);
    /// Work of `len` units (episodes) named `what` begins.
    fn begin(&self, what: &str, len: u64) {
        let _ = (what, len);
    }
    /// `done` of the units are finished; `note` is a short status ("12/20 successful") or empty.
    fn set(&self, done: u64, note: &str) {
        let _ = (done, note);
    }
    /// The work begun last is over.
    fn end(&self) {}
}

impl std::fmt::Debug for dyn Progress + '_ {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Progress")
    }
}

/// Drops everything.
#[derive(Debug, Default, Clone, Copy)]
pub struct Silent;

impl Progress for Silent {
    fn message(&self, _text: &str) {}
}

/// Keeps the messages (for tests and callers that show them later).
#[derive(Debug, Default)]
pub struct Collect(pub std::sync::Mutex<Vec<String>>);

impl Progress for Collect {
    fn message(&self, text: &str) {
        self.0.lock().unwrap_or_else(std::sync::PoisonError::into_inner).push(text.to_string());
    }
}
