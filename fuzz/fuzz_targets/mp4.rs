//! Video containers as the reader opens them: open, the declared duration, the packet scan of
//! `dataset verify`, frames at times, and a full decode must fail cleanly, never panic or hang.
#![no_main]

use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;

fuzz_target!(|data: &[u8]| {
    let p = common::input_file("input.mp4");
    std::fs::write(p, data).expect("write");
    let Ok(mut r) = mimic_data::video::VideoReader::open(p) else { return };
    let _ = r.codec();
    let _ = r.declared_duration();
    let _ = r.packets_reach(0.0);
    let _ = r.frames_at(&[0.0, 0.02, 0.1], mimic_data::video::DEFAULT_TOLERANCE_S);
    let _ = r.decode_all_times();
});
