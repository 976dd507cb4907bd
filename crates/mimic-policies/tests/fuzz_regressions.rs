//! Inputs that crashed the `checkpoint` fuzz target (`scripts/check/fuzz.sh`), kept in
//! `tests/fixtures/fuzz/checkpoint/`. The first byte picks the checkpoint file the rest is, as in
//! the target; each must load as an error naming the file, never a panic.

use std::path::Path;

#[test]
fn checkpoint_files_that_crashed_the_fuzzer_are_errors() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/fuzz/checkpoint");
    let inputs: Vec<_> = std::fs::read_dir(&dir).expect("the regression folder").map(|e| e.expect("entry").path()).collect();
    assert!(!inputs.is_empty(), "no inputs in {}", dir.display());
    let tmp = tempfile::tempdir().expect("tempdir");
    for input in inputs {
        let data = std::fs::read(&input).expect("read");
        let (pick, bytes) = data.split_first().expect("a selector byte");
        let message = match pick % 5 {
            4 => {
                let p = tmp.path().join("optimizer.bin");
                std::fs::write(&p, bytes).expect("write");
                let optim = mimic_policies::optim::FusedAdamW::new(0.9, 0.999, 1e-8, 0.01).init();
                match mimic_policies::trainer::load_optimizer(optim, &p) {
                    Ok(_) => panic!("{}: a damaged optimizer state was accepted", input.display()),
                    Err(e) => e.to_string(),
                }
            }
            1 => {
                let p = tmp.path().join("stats.json");
                std::fs::write(&p, bytes).expect("write");
                mimic_core::normalize::Normalizer::load(&p).expect_err("damaged statistics are rejected").to_string()
            }
            other => panic!("{}: add the replay of selector {other} here (see fuzz/fuzz_targets/checkpoint.rs)", input.display()),
        };
        assert!(message.contains(&*tmp.path().to_string_lossy()), "{}: the error names the file: {message}", input.display());
    }
}
