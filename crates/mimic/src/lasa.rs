//! Movement primitives on the LASA handwriting dataset: a DMP per demonstration, or ProMP ridge
//! fits per demonstration and one ProMP per shape.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use serde_json::json;

use mimic_primitives::dmp::{Dmp, DmpConfig, ForcingScale, Integrator, rmse};
use mimic_primitives::lasa::{LasaShape, load_all};

/// A LASA run.
#[derive(Debug, Clone)]
pub struct LasaSpec {
    /// ProMP (else DMP).
    pub promp: bool,
    /// Weights (DMP) or bases (ProMP) per dimension.
    pub weights: usize,
    /// The DMP's integrator.
    pub integrator: Integrator,
    /// The forcing term scaled by the goal offset (else the lecture's form).
    pub goal_scaled: bool,
    /// Reuse the basis design matrix between demonstrations of one length.
    pub cache: bool,
    /// Where to draw five shapes' reproductions.
    pub plot: Option<PathBuf>,
}

struct DemoResult {
    rmse: f64,
    fit_s: f64,
    rollout_s: f64,
    reproduction: Vec<Vec<f64>>,
}

fn run_dmp(shapes: &[LasaShape], cfg: &DmpConfig) -> anyhow::Result<Vec<Vec<DemoResult>>> {
    let mut all = Vec::new();
    for s in shapes {
        let mut per = Vec::new();
        for (i, d) in s.demos.iter().enumerate() {
            let y: Vec<Vec<f64>> = d.pos.iter().map(|p| p.to_vec()).collect();
            let t0 = Instant::now();
            let dmp = Dmp::imitate(cfg, &d.t, &y).with_context(|| format!("{} demo {i}", s.name))?;
            let fit_s = t0.elapsed().as_secs_f64();
            let t1 = Instant::now();
            let times: Vec<f64> = d.t.iter().map(|x| x - d.t[0]).collect();
            let reproduction = dmp.rollout(&times, &dmp.start, &dmp.goal, 1.0);
            let rollout_s = t1.elapsed().as_secs_f64();
            per.push(DemoResult { rmse: rmse(&reproduction, &y), fit_s, rollout_s, reproduction });
        }
        all.push(per);
    }
    Ok(all)
}

fn run_promp(shapes: &[LasaShape], n_basis: usize) -> anyhow::Result<(Vec<Vec<DemoResult>>, f64)> {
    use mimic_primitives::promp::{Bases, ProMp, demo_weights};
    let bases = Bases::new(n_basis);
    let mut all = Vec::new();
    let mut learn_s = 0.0;
    for s in shapes {
        let mut per = Vec::new();
        let mut demos = Vec::new();
        for (i, d) in s.demos.iter().enumerate() {
            let y: Vec<Vec<f64>> = d.pos.iter().map(|p| p.to_vec()).collect();
            let (t0, t1) = (d.t[0], d.t[d.t.len() - 1]);
            let phases: Vec<f64> = d.t.iter().map(|x| (x - t0) / (t1 - t0)).collect();
            let t = Instant::now();
            let (w, _) = demo_weights(&bases, &phases, &y, 1e-10).map_err(|e| anyhow::anyhow!("{} demo {i}: {e}", s.name))?;
            let fit_s = t.elapsed().as_secs_f64();
            let t = Instant::now();
            let n = bases.len();
            let reproduction: Vec<Vec<f64>> = phases
                .iter()
                .map(|&ph| {
                    let (b, _) = bases.eval(ph);
                    (0..2).map(|dim| b.iter().enumerate().map(|(k, v)| v * w[dim * n + k]).sum()).collect()
                })
                .collect();
            let rollout_s = t.elapsed().as_secs_f64();
            per.push(DemoResult { rmse: rmse(&reproduction, &y), fit_s, rollout_s, reproduction });
            demos.push((d.t.clone(), y));
        }
        let t = Instant::now();
        ProMp::learn(n_basis, &demos, None, 1e-10, None).map_err(|e| anyhow::anyhow!("{}: {e}", s.name))?;
        learn_s += t.elapsed().as_secs_f64();
        all.push(per);
    }
    Ok((all, learn_s / shapes.len().max(1) as f64))
}

fn svg(shapes: &[LasaShape], results: &[Vec<DemoResult>], picks: &[usize]) -> String {
    let (cell, pad) = (260.0, 10.0);
    let mut out = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{}\" height=\"{}\" font-family=\"sans-serif\" font-size=\"12\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n",
        cell * picks.len() as f64,
        cell + 20.0
    );
    for (col, &s) in picks.iter().enumerate() {
        let shape = &shapes[s];
        let pts = shape.demos.iter().flat_map(|d| d.pos.iter().map(|p| (p[0], p[1])));
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for (x, y) in pts {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        let scale = (cell - 2.0 * pad) / (x1 - x0).max(y1 - y0).max(1e-9);
        let map = |x: f64, y: f64| (col as f64 * cell + pad + (x - x0) * scale, 20.0 + pad + (y1 - y) * scale);
        let _ = writeln!(out, "<text x=\"{}\" y=\"14\">{} (grey: demos, red: reproductions)</text>", col as f64 * cell + pad, shape.name);
        for (d, r) in shape.demos.iter().zip(&results[s]) {
            let line = |points: &mut dyn Iterator<Item = (f64, f64)>| {
                points.map(|(x, y)| map(x, y)).map(|(x, y)| format!("{x:.1},{y:.1}")).collect::<Vec<_>>().join(" ")
            };
            let demo = line(&mut d.pos.iter().step_by(5).map(|p| (p[0], p[1])));
            let rep = line(&mut r.reproduction.iter().step_by(5).map(|p| (p[0], p[1])));
            let _ = writeln!(out, "<polyline fill=\"none\" stroke=\"#999\" stroke-width=\"2\" points=\"{demo}\"/>");
            let _ = writeln!(out, "<polyline fill=\"none\" stroke=\"#d22\" stroke-width=\"1\" points=\"{rep}\"/>");
        }
    }
    out.push_str("</svg>\n");
    out
}

/// Fits every LASA demonstration with `spec.method` and reproduces it: RMSE per shape and
/// overall, fit and rollout times; draws five shapes' reproductions to `spec.plot`.
pub fn lasa(spec: &LasaSpec, progress: &dyn crate::Progress) -> anyhow::Result<serde_json::Value> {
    let LasaSpec { promp, weights, integrator, goal_scaled, cache, plot } = spec;
    let no_cache = !cache;
    mimic_primitives::dmp::set_design_cache(*cache);
    if *weights == 0 {
        anyhow::bail!("--weights must be at least 1");
    }
    let dir = mimic_core::third_party::lasa_dir();
    let shapes = load_all(&dir).with_context(|| format!("cannot read LASA from {} (run scripts/bootstrap.sh)", dir.display()))?;
    let cfg = DmpConfig {
        n_weights: *weights,
        integrator: *integrator,
        scale: if *goal_scaled { ForcingScale::GoalScaled } else { ForcingScale::Lecture },
        ..DmpConfig::default()
    };
    let start = Instant::now();
    let (results, promp_learn_s) = if *promp {
        let (r, s) = run_promp(&shapes, *weights)?;
        (r, Some(s))
    } else {
        (run_dmp(&shapes, &cfg)?, None)
    };
    let name = if *promp { "promp" } else { "dmp" };
    let total_s = start.elapsed().as_secs_f64();
    let flat: Vec<&DemoResult> = results.iter().flatten().collect();
    let n = flat.len() as f64;
    let mean_rmse = flat.iter().map(|r| r.rmse).sum::<f64>() / n;
    let mut sorted: Vec<f64> = flat.iter().map(|r| r.rmse).collect();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let fit_ms = 1e3 * flat.iter().map(|r| r.fit_s).sum::<f64>() / n;
    let rollout_ms = 1e3 * flat.iter().map(|r| r.rollout_s).sum::<f64>() / n;
    if let Some(p) = plot {
        let picks: Vec<usize> = [0usize, 7, 14, 21, 29].into_iter().filter(|&i| i < shapes.len()).collect();
        mimic_core::fsutil::write_file(p, svg(&shapes, &results, &picks).as_bytes()).with_context(|| format!("cannot write {}", p.display()))?;
        progress.message(&format!("wrote {}", p.display()));
    }
    let per_shape: Vec<_> = shapes
        .iter()
        .zip(&results)
        .map(|(s, r)| json!({ "shape": s.name, "demos": r.len(), "rmse_mean": r.iter().map(|x| x.rmse).sum::<f64>() / r.len() as f64 }))
        .collect();
    Ok(json!({ "method": name, "weights_per_dim": weights, "promp_learn_ms_per_shape": promp_learn_s.map(|s| s * 1e3), "integrator": format!("{:?}", cfg.integrator).to_lowercase(),
        "demos": flat.len(), "rmse_mean": mean_rmse, "rmse_median": median, "fit_ms_per_demo": fit_ms,
        "rollout_ms_per_demo": rollout_ms, "total_s": total_s, "design_cache": !no_cache, "per_shape": per_shape }))
}
