//! `mimic primitives lasa`: movement primitives on the LASA handwriting dataset.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use clap::{Subcommand, ValueEnum};
use serde_json::json;

use mimic_primitives::dmp::{Dmp, DmpConfig, ForcingScale, Integrator, rmse};
use mimic_primitives::lasa::{LasaShape, load_all};

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum Method {
    /// Discrete dynamic movement primitive, one per demonstration.
    Dmp,
    /// Probabilistic movement primitive: each demonstration's ridge fit is reproduced, and one
    /// ProMP is learned per shape from its demonstrations.
    Promp,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum IntegratorArg {
    /// Semi-implicit Euler, 1 ms steps.
    Euler,
    /// Runge-Kutta 4, 1 ms steps.
    Rk4,
    /// Exact transition of the linear system between output samples (forcing linear between them).
    Exact,
}

#[derive(Debug, Subcommand)]
pub enum PrimitivesCommand {
    /// Fit every LASA demonstration and report reproduction error and time, per shape.
    Lasa {
        /// The primitive.
        #[arg(long, value_enum, default_value_t = Method::Dmp)]
        method: Method,
        /// Basis functions per dimension.
        #[arg(long, default_value_t = 10)]
        weights: usize,
        /// Integrator of the rollouts.
        #[arg(long, value_enum, default_value_t = IntegratorArg::Exact)]
        integrator: IntegratorArg,
        /// Scale the forcing term by (g - y0).
        #[arg(long)]
        goal_scaled: bool,
        /// Evaluate every demonstration's basis features afresh instead of sharing them
        /// between demonstrations sampled on the same grid (timing without the cache).
        #[arg(long)]
        no_cache: bool,
        /// Write an SVG of demonstrations against reproductions for a few shapes.
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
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

pub fn run(cmd: &PrimitivesCommand) -> anyhow::Result<ExitCode> {
    let PrimitivesCommand::Lasa { method, weights, integrator, goal_scaled, no_cache, plot, json } = cmd;
    mimic_primitives::dmp::set_design_cache(!no_cache);
    if *weights == 0 {
        anyhow::bail!("--weights must be at least 1");
    }
    let dir = mimic_core::third_party::lasa_dir();
    let shapes = load_all(&dir).with_context(|| format!("cannot read LASA from {} (run scripts/bootstrap.sh)", dir.display()))?;
    let cfg = DmpConfig {
        n_weights: *weights,
        integrator: match integrator {
            IntegratorArg::Euler => Integrator::Euler,
            IntegratorArg::Rk4 => Integrator::Rk4,
            IntegratorArg::Exact => Integrator::Exact,
        },
        scale: if *goal_scaled { ForcingScale::GoalScaled } else { ForcingScale::Lecture },
        ..DmpConfig::default()
    };
    let start = Instant::now();
    let (results, promp_learn_s) = match method {
        Method::Dmp => (run_dmp(&shapes, &cfg)?, None),
        Method::Promp => {
            let (r, s) = run_promp(&shapes, *weights)?;
            (r, Some(s))
        }
    };
    let name = match method {
        Method::Dmp => "dmp",
        Method::Promp => "promp",
    };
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
        eprintln!("wrote {}", p.display());
    }
    let per_shape: Vec<_> = shapes
        .iter()
        .zip(&results)
        .map(|(s, r)| json!({ "shape": s.name, "demos": r.len(), "rmse_mean": r.iter().map(|x| x.rmse).sum::<f64>() / r.len() as f64 }))
        .collect();
    if *json {
        println!(
            "{}",
            json!({ "method": name, "weights_per_dim": weights, "promp_learn_ms_per_shape": promp_learn_s.map(|s| s * 1e3), "integrator": format!("{:?}", cfg.integrator).to_lowercase(),
                "demos": flat.len(), "rmse_mean": mean_rmse, "rmse_median": median, "fit_ms_per_demo": fit_ms,
                "rollout_ms_per_demo": rollout_ms, "total_s": total_s, "design_cache": !no_cache, "per_shape": per_shape })
        );
    } else {
        for s in &per_shape {
            println!("  {:<18} rmse {:.3}", s["shape"].as_str().unwrap_or(""), s["rmse_mean"].as_f64().unwrap_or(0.0));
        }
        let how = match method {
            Method::Dmp => format!("DMP, {weights} weights/dim, {:?}", cfg.integrator),
            Method::Promp => format!("ProMP ridge fit, {weights} bases/dim"),
        };
        println!(
            "{how}: {} demos, RMSE mean {mean_rmse:.3} (median {median:.3}), fit {fit_ms:.3} ms + rollout {rollout_ms:.3} ms per demo",
            flat.len()
        );
        if let Some(s) = promp_learn_s {
            println!("ProMP over each shape's demos: {:.2} ms per shape", s * 1e3);
        }
    }
    Ok(ExitCode::SUCCESS)
}
