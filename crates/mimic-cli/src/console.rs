//! How the command line shows a job's messages and progress: messages on stderr; progress as a
//! bar where stderr is a terminal, else a line at every tenth of the work (a log file, CI).

use std::io::IsTerminal;
use std::sync::Mutex;
use std::time::Instant;

/// The command line's [`mimic::Progress`].
#[derive(Debug, Default)]
pub struct Console {
    /// The work in progress: its bar (hidden off a terminal), name, size and start.
    work: Mutex<Option<(indicatif::ProgressBar, String, u64, Instant)>>,
}

impl Console {
    /// A context for a job of this program: this console, worker processes started from this
    /// `mimic` binary, the training loop's own bar on a terminal.
    pub fn ctx(&self) -> mimic::Ctx<'_> {
        let mut ctx = mimic::Ctx::new(self);
        ctx.worker_program = std::env::current_exe().ok();
        ctx.terminal = std::io::stderr().is_terminal();
        ctx
    }

    fn work(&self) -> std::sync::MutexGuard<'_, Option<(indicatif::ProgressBar, String, u64, Instant)>> {
        self.work.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

impl mimic::Progress for Console {
    fn message(&self, text: &str) {
        match &*self.work() {
            Some((bar, ..)) if !bar.is_hidden() => bar.println(text),
            _ => eprintln!("{text}"),
        }
    }

    fn begin(&self, what: &str, len: u64) {
        let bar = if std::io::stderr().is_terminal() {
            let bar = indicatif::ProgressBar::new(len);
            bar.set_style(
                indicatif::ProgressStyle::with_template(&format!("{what} [{{bar:30}}] {{pos}}/{{len}} episodes, {{msg}} eta {{eta}}"))
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            bar
        } else {
            indicatif::ProgressBar::hidden()
        };
        *self.work() = Some((bar, what.to_string(), len, Instant::now()));
    }

    fn set(&self, done: u64, note: &str) {
        let work = self.work();
        let Some((bar, what, len, start)) = &*work else { return };
        let before = bar.position();
        bar.set_position(done);
        if !note.is_empty() {
            bar.set_message(note.to_string());
        }
        if bar.is_hidden() && *len > 0 && done > before && done * 10 / len != before * 10 / len {
            eprintln!("{what}: {done}/{len} episodes, {:.0} s", start.elapsed().as_secs_f64());
        }
    }

    fn end(&self) {
        if let Some((bar, ..)) = self.work().take() {
            bar.finish_and_clear();
        }
    }
}
