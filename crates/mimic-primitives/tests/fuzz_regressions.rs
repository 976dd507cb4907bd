//! Inputs that crashed the `lasa_mat` fuzz target (`scripts/check/fuzz.sh`), kept in
//! `tests/fixtures/fuzz/lasa_mat/`: each must now be a clean error, from the bytes and from a file.

use std::path::Path;

#[test]
fn mat_inputs_that_crashed_the_fuzzer_are_errors() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/fuzz/lasa_mat");
    let inputs: Vec<_> = std::fs::read_dir(&dir).expect("the regression folder").map(|e| e.expect("entry").path()).collect();
    assert!(!inputs.is_empty(), "no inputs in {}", dir.display());
    for path in inputs {
        let bytes = std::fs::read(&path).expect("read");
        let err = mimic_primitives::mat::parse_mat(&bytes).expect_err("a damaged file is rejected");
        assert!(!err.is_empty(), "{}", path.display());
        let err = mimic_primitives::lasa::load_shape(&path).expect_err("rejected from the file too");
        assert!(err.to_string().contains(&*path.to_string_lossy()), "the error names the file: {err}");
    }
}
