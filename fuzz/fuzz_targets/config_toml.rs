//! Experiment configs: any text must parse to a config or a `ConfigError`, never panic; lines
//! after a `--set` line are overrides. An accepted config must survive its own round trip: the
//! resolved TOML it writes (a run's `config.toml`) parses back to the same config.
#![no_main]

use libfuzzer_sys::fuzz_target;
use mimic_core::config::{differences, parse};

#[path = "common.rs"]
mod common;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let (body, sets) = match text.split_once("\n--set\n") {
        Some((b, s)) => (b, s.lines().map(str::to_string).collect::<Vec<_>>()),
        None => (text, Vec::new()),
    };
    let Ok(exp) = parse(body, "fuzz.toml", &sets) else { return };
    let written = exp.to_toml();
    match parse(&written, "config.toml", &[]) {
        Ok(again) => {
            let d = differences(&exp, &again);
            assert!(d.is_empty(), "the round trip changed {d:?}\n{written}");
        }
        Err(e) => panic!("a resolved config does not parse back: {e}\n{written}"),
    }
});
