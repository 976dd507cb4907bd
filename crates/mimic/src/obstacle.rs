//! The multi-modal case for mixtures of ProMPs: 2-D demonstrations that pass above or below an
//! obstacle, half each ([`mimic_primitives::mixture::obstacle_demos`]). One ProMP averages the
//! two ways and its mean goes through the obstacle; the mixture keeps one component per way.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use serde_json::{Value, json};

use mimic_core::rng::SplitMix64;
use mimic_primitives::mixture::{MixtureOptions, OBSTACLE, OBSTACLE_RADIUS, ProMpMixture, hits_obstacle, obstacle_demos};
use mimic_primitives::promp::ProMp;

/// The study's settings.
#[derive(Debug, Clone)]
pub struct ObstacleSpec {
    /// Demonstrations (even: above, odd: below).
    pub demos: usize,
    /// Mixture components (0: chosen by BIC).
    pub components: usize,
    /// Basis functions per dimension.
    pub bases: usize,
    /// Trajectories sampled from each model.
    pub samples: usize,
    /// Seed of the demos, the EM initialisation and the samples.
    pub seed: u64,
    /// Where to draw the demos, the single ProMP's mean and the components' means.
    pub plot: Option<PathBuf>,
}

impl Default for ObstacleSpec {
    fn default() -> Self {
        Self { demos: 20, components: 2, bases: 10, samples: 500, seed: 0, plot: None }
    }
}

/// Learns one ProMP and a mixture on the same demos and counts how often each one's mean and
/// samples hit the obstacle; the EM log-likelihood per iteration.
pub fn obstacle(spec: &ObstacleSpec, progress: &dyn crate::Progress) -> anyhow::Result<Value> {
    let demos = obstacle_demos(spec.demos, spec.seed);
    let single = ProMp::learn(spec.bases, &demos, None, 1e-6, None).map_err(|e| anyhow::anyhow!("{e}"))?;
    let opts = MixtureOptions { components: spec.components, seed: spec.seed, ..MixtureOptions::default() };
    let mixture = ProMpMixture::learn(spec.bases, &demos, None, 1e-6, None, &opts).map_err(|e| anyhow::anyhow!("{e}"))?;
    let phases: Vec<f64> = (0..=200).map(|k| f64::from(k) / 200.0).collect();
    let mut rng = SplitMix64::new(spec.seed ^ 0x5eed);
    let single_samples = single.sample(spec.samples, &phases, &mut rng);
    let mixture_samples = mixture.sample(spec.samples, &phases, &mut rng);
    let rate = |hits: usize| hits as f64 / spec.samples.max(1) as f64;
    let single_hits = single_samples.iter().filter(|p| hits_obstacle(p)).count();
    let mixture_hits = mixture_samples.iter().filter(|(_, p)| hits_obstacle(p)).count();
    let means: Vec<Vec<Vec<f64>>> = mixture.components.iter().map(|c| c.mean_trajectory(&phases)).collect();
    if let Some(p) = &spec.plot {
        let single_mean = single.mean_trajectory(&phases);
        mimic_core::fsutil::write_file(p, svg(&demos, &single_mean, &means).as_bytes()).with_context(|| format!("cannot write {}", p.display()))?;
        progress.message(&format!("wrote {}", p.display()));
    }
    Ok(json!({
        "demos": spec.demos,
        "bases": spec.bases,
        "seed": spec.seed,
        "obstacle": {"centre": OBSTACLE, "radius": OBSTACLE_RADIUS},
        "demos_hitting": demos.iter().filter(|(_, y)| hits_obstacle(y)).count(),
        "single": {
            "mean_hits": hits_obstacle(&single.mean_trajectory(&phases)),
            "samples": spec.samples,
            "sample_hits": single_hits,
            "sample_hit_rate": rate(single_hits),
        },
        "mixture": {
            "components": mixture.components.len(),
            "priors": mixture.priors,
            "mean_hits": means.iter().map(|m| hits_obstacle(m)).collect::<Vec<_>>(),
            "samples": spec.samples,
            "sample_hits": mixture_hits,
            "sample_hit_rate": rate(mixture_hits),
            "em_log_likelihood": mixture.log_likelihood,
            "bic": mixture.bic(spec.demos),
            "assignment": mixture.assignment,
        },
    }))
}

fn svg(demos: &[(Vec<f64>, Vec<Vec<f64>>)], single: &[Vec<f64>], components: &[Vec<Vec<f64>>]) -> String {
    let (w, h) = (520.0, 360.0);
    let map = |p: &[f64]| (40.0 + p[0] * 440.0, h / 2.0 - p[1] * 300.0);
    let line = |path: &[Vec<f64>]| path.iter().step_by(4).map(|p| map(p)).map(|(x, y)| format!("{x:.1},{y:.1}")).collect::<Vec<_>>().join(" ");
    let mut out = format!("<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"12\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n");
    let _ = writeln!(out, "<text x=\"10\" y=\"16\">demos (grey), one ProMP's mean (black, dashed), the mixture's component means (colours)</text>");
    let (cx, cy) = map(&OBSTACLE);
    let _ = writeln!(out, "<circle cx=\"{cx:.1}\" cy=\"{cy:.1}\" r=\"{:.1}\" fill=\"#f4c7c3\" stroke=\"#c33\"/>", OBSTACLE_RADIUS * 300.0);
    for (_, y) in demos {
        let _ = writeln!(out, "<polyline fill=\"none\" stroke=\"#aaa\" stroke-width=\"1\" points=\"{}\"/>", line(y));
    }
    let _ = writeln!(out, "<polyline fill=\"none\" stroke=\"#000\" stroke-width=\"2\" stroke-dasharray=\"6 4\" points=\"{}\"/>", line(single));
    for (m, colour) in components.iter().zip(["#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b"].iter().cycle()) {
        let _ = writeln!(out, "<polyline fill=\"none\" stroke=\"{colour}\" stroke-width=\"2.5\" points=\"{}\"/>", line(m));
    }
    out.push_str("</svg>\n");
    out
}
