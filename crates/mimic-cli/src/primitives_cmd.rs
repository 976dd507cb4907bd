//! `mimic primitives lasa`: movement primitives on the LASA handwriting dataset.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Subcommand, ValueEnum};

use mimic_primitives::dmp::Integrator;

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
    /// Two-way demonstrations (above or below an obstacle): one ProMP against a mixture of
    /// ProMPs, how often each one's mean and samples hit the obstacle, the EM log-likelihood.
    Obstacle {
        /// Demonstrations, half above, half below.
        #[arg(long, default_value_t = 20)]
        demos: usize,
        /// Mixture components (0: chosen by BIC).
        #[arg(long, default_value_t = 2)]
        components: usize,
        /// Trajectories sampled from each model.
        #[arg(long, default_value_t = 500)]
        samples: usize,
        /// Seed of the demos, EM and samples.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Write an SVG of the demos and the models' means.
        #[arg(long)]
        plot: Option<PathBuf>,
    },
}

pub fn run(cmd: &PrimitivesCommand) -> anyhow::Result<ExitCode> {
    let (method, weights, integrator, goal_scaled, no_cache, plot, json) = match cmd {
        PrimitivesCommand::Lasa { method, weights, integrator, goal_scaled, no_cache, plot, json } => (method, weights, integrator, goal_scaled, no_cache, plot, json),
        PrimitivesCommand::Obstacle { demos, components, samples, seed, plot } => {
            let spec = mimic::obstacle::ObstacleSpec { demos: *demos, components: *components, samples: *samples, seed: *seed, plot: plot.clone(), ..Default::default() };
            println!("{:#}", mimic::obstacle::obstacle(&spec, &crate::console::Console::default())?);
            return Ok(ExitCode::SUCCESS);
        }
    };
    let integrator = match integrator {
        IntegratorArg::Euler => Integrator::Euler,
        IntegratorArg::Rk4 => Integrator::Rk4,
        IntegratorArg::Exact => Integrator::Exact,
    };
    let spec = mimic::lasa::LasaSpec { promp: matches!(method, Method::Promp), weights: *weights, integrator, goal_scaled: *goal_scaled, cache: !no_cache, plot: plot.clone() };
    let r = mimic::lasa::lasa(&spec, &crate::console::Console::default())?;
    if *json {
        println!("{r}");
    } else {
        for s in r["per_shape"].as_array().into_iter().flatten() {
            println!("  {:<18} rmse {:.3}", s["shape"].as_str().unwrap_or(""), s["rmse_mean"].as_f64().unwrap_or(0.0));
        }
        let how = match method {
            Method::Dmp => format!("DMP, {weights} weights/dim, {integrator:?}"),
            Method::Promp => format!("ProMP ridge fit, {weights} bases/dim"),
        };
        let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
        println!(
            "{how}: {} demos, RMSE mean {:.3} (median {:.3}), fit {:.3} ms + rollout {:.3} ms per demo",
            r["demos"],
            f("rmse_mean"),
            f("rmse_median"),
            f("fit_ms_per_demo"),
            f("rollout_ms_per_demo")
        );
        if let Some(ms) = r["promp_learn_ms_per_shape"].as_f64() {
            println!("ProMP over each shape's demos: {ms:.2} ms per shape");
        }
    }
    Ok(ExitCode::SUCCESS)
}
