//! MATLAB v5 files as the LASA loader reads them: parsing and the shape extraction must fail
//! cleanly, never panic, hang or exhaust memory.
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;

fn path() -> &'static PathBuf {
    static P: OnceLock<PathBuf> = OnceLock::new();
    P.get_or_init(|| common::scratch("mat").join("Shape.mat"))
}

fuzz_target!(|data: &[u8]| {
    let _ = mimic_primitives::mat::parse_mat(data);
    let p = path();
    std::fs::write(p, data).expect("write");
    let _ = mimic_primitives::lasa::load_shape(p);
});
