//! MATLAB v5 files as the LASA loader reads them: parsing and the shape extraction must fail
//! cleanly, never panic, hang or exhaust memory.
#![no_main]

use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;

fuzz_target!(|data: &[u8]| {
    let _ = mimic_primitives::mat::parse_mat(data);
    let p = common::input_file("Shape.mat");
    std::fs::write(p, data).expect("write");
    let _ = mimic_primitives::lasa::load_shape(p);
});
