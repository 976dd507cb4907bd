//! Golden test: online temporal ensembling against LeRobot 0.4.4's `ACTTemporalEnsembler`.
//!
//! `tests/fixtures/act/act_tiny_a` was written by `tests/fixtures/tools/make_act_fixture.py` with the real
//! LeRobot code: `te_stream` [25, B=2, 10, 14] holds 25 chunks fed in order to an ensembler with
//! coefficient 0.01, `te_actions` [25, 2, 14] the action it returned after each.

use mimic_core::chunking::TemporalEnsembler;
use safetensors::SafeTensors;
use std::path::PathBuf;

fn fixture_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/act/act_tiny_a")
}

fn read_f32(st: &SafeTensors<'_>, name: &str) -> (Vec<f32>, Vec<usize>) {
    let view = st.tensor(name).unwrap_or_else(|e| panic!("{name}: {e}"));
    assert_eq!(view.dtype(), safetensors::Dtype::F32, "{name}");
    let data = view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    (data, view.shape().to_vec())
}

#[test]
fn reproduces_lerobot_temporal_ensembling() {
    let dir = fixture_dir();
    let inputs = std::fs::read(dir.join("inputs.safetensors")).expect("fixture inputs");
    let outputs = std::fs::read(dir.join("outputs.safetensors")).expect("fixture outputs");
    let inputs = SafeTensors::deserialize(&inputs).unwrap();
    let outputs = SafeTensors::deserialize(&outputs).unwrap();
    let (stream, s) = read_f32(&inputs, "te_stream");
    let (expected, e) = read_f32(&outputs, "te_actions");
    let (steps, batch, k, a) = (s[0], s[1], s[2], s[3]);
    assert_eq!(e, vec![steps, batch, a]);

    let mut ens: Vec<TemporalEnsembler> = (0..batch).map(|_| TemporalEnsembler::new(0.01, k, a)).collect();
    let mut max_err = 0.0f32;
    for t in 0..steps {
        for (b, ens) in ens.iter_mut().enumerate() {
            let start = (t * batch + b) * k * a;
            let got = ens.update(&stream[start..start + k * a]).unwrap();
            let want = &expected[(t * batch + b) * a..(t * batch + b + 1) * a];
            for (g, w) in got.iter().zip(want) {
                max_err = max_err.max((g - w).abs());
            }
        }
    }
    assert!(max_err < 1e-5, "max abs error {max_err}");
    eprintln!("temporal ensembling: max abs error {max_err:e} over {steps} steps x {batch}");
}
