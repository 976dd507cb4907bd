//! Panics inside a dependency's reader turned into errors.
//!
//! Some third-party readers panic on damaged input instead of failing (the fuzz targets in
//! `fuzz/` found this in parquet's bit unpacking and in burn's optimizer records). [`catch`] runs
//! such a call and returns the panic's message as an error. While it runs, the panic is not
//! printed: a process-wide hook, installed on first use around whatever hook was there, stays
//! silent on the threads inside [`catch`] and defers to the previous hook everywhere else.

use std::cell::{Cell, RefCell};
use std::sync::Once;

thread_local! {
    static GUARDED: Cell<usize> = const { Cell::new(0) };
    static MESSAGE: RefCell<Option<String>> = const { RefCell::new(None) };
}

fn install() {
    static HOOK: Once = Once::new();
    HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if GUARDED.with(Cell::get) > 0 {
                let payload = info.payload();
                let text = payload
                    .downcast_ref::<&str>()
                    .map(|s| (*s).to_string())
                    .or_else(|| payload.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "a panic".to_string());
                let at = info.location().map(|l| format!(" (at {}:{})", l.file(), l.line())).unwrap_or_default();
                MESSAGE.with(|m| *m.borrow_mut() = Some(format!("{text}{at}")));
            } else {
                previous(info);
            }
        }));
    });
}

/// Runs `f`; a panic inside it (on this thread) becomes `Err` with the panic's message.
pub fn catch<T>(f: impl FnOnce() -> T) -> Result<T, String> {
    install();
    GUARDED.with(|g| g.set(g.get() + 1));
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
    GUARDED.with(|g| g.set(g.get() - 1));
    result.map_err(|_| MESSAGE.with(|m| m.borrow_mut().take()).unwrap_or_else(|| "a panic".to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_becomes_its_message_and_a_value_passes_through() {
        assert_eq!(catch(|| 7), Ok(7));
        let err = catch(|| -> u8 { panic!("bad record {}", 3) }).expect_err("the panic is caught");
        assert!(err.starts_with("bad record 3 (at "), "{err}");
        // Nested: the inner one is caught, the outer goes on.
        assert_eq!(catch(|| catch(|| -> u8 { panic!("inner") }).is_err()), Ok(true));
    }
}
