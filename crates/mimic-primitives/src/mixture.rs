//! Mixtures of ProMPs for multi-modal demonstrations: a Gaussian mixture over the demos' weight
//! vectors, learned by expectation-maximisation, each component a full [`ProMp`] (MAP prior,
//! conditioning and context kept). When the demonstrations solve a task in two ways (above or
//! below an obstacle), one Gaussian averages the modes and its mean goes through the obstacle;
//! the mixture keeps one component per mode, and the posterior over components given what is
//! observed (a context, the first steps of a movement) picks the mode.
//!
//! One component is the single ProMP exactly ([`ProMp::learn`]'s numbers). With more, each
//! component's covariance gets `reg` times the weights' mean variance on its diagonal: a mode
//! seen in fewer demos than the weight vector has entries has a singular scatter otherwise.

use nalgebra::{DMatrix, DVector};

use mimic_core::rng::SplitMix64;

use crate::promp::{GaussianFactor, NiwPrior, ProMp, ProMpError, ViaPoint};

/// How a mixture is learned.
#[derive(Debug, Clone, PartialEq)]
pub struct MixtureOptions {
    /// Components; 0 chooses the count in `1..=max_components` with the lowest BIC.
    pub components: usize,
    /// The largest count BIC tries.
    pub max_components: usize,
    /// EM iterations at most.
    pub iterations: usize,
    /// EM stops when the log-likelihood gains less than this (relative).
    pub tolerance: f64,
    /// Diagonal loading of each component's covariance, relative to the weights' mean variance.
    pub reg: f64,
    /// Seed of the k-means++ initialisation.
    pub seed: u64,
}

impl Default for MixtureOptions {
    fn default() -> Self {
        Self { components: 2, max_components: 4, iterations: 100, tolerance: 1e-9, reg: 1e-3, seed: 0 }
    }
}

/// A mixture of ProMPs.
#[derive(Debug, Clone, PartialEq)]
pub struct ProMpMixture {
    /// The components.
    pub components: Vec<ProMp>,
    /// Their prior probabilities (sum 1).
    pub priors: Vec<f64>,
    /// The data log-likelihood after each EM iteration (one value for a single component).
    pub log_likelihood: Vec<f64>,
    /// Each demo's most probable component.
    pub assignment: Vec<usize>,
}

fn log_sum_exp(v: &[f64]) -> f64 {
    let m = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        return m;
    }
    m + v.iter().map(|x| (x - m).exp()).sum::<f64>().ln()
}

/// k-means++ centres' nearest-centre assignment of `ws` into `k` groups.
fn initial_assignment(ws: &[DVector<f64>], k: usize, seed: u64) -> Vec<usize> {
    let mut rng = SplitMix64::new(seed);
    let mut centres = vec![ws[rng.below(ws.len() as u64) as usize].clone()];
    while centres.len() < k {
        let d2: Vec<f64> = ws.iter().map(|w| centres.iter().map(|c| (w - c).norm_squared()).fold(f64::INFINITY, f64::min)).collect();
        let total: f64 = d2.iter().sum();
        let mut pick = rng.next_f64() * total;
        let mut chosen = ws.len() - 1;
        for (i, d) in d2.iter().enumerate() {
            if pick < *d {
                chosen = i;
                break;
            }
            pick -= d;
        }
        centres.push(ws[chosen].clone());
    }
    ws.iter()
        .map(|w| (0..k).min_by(|&a, &b| (w - &centres[a]).norm_squared().total_cmp(&(w - &centres[b]).norm_squared())).unwrap_or(0))
        .collect()
}

/// One component's mean and covariance from responsibility-weighted weight vectors (MAP with
/// the prior, as [`crate::promp::estimate`] does for one), with the diagonal loading.
fn weighted_estimate(ws: &[DVector<f64>], r: &[f64], prior: Option<&NiwPrior>, load: f64) -> (DVector<f64>, DMatrix<f64>, f64) {
    let k = ws[0].len();
    let nk: f64 = r.iter().sum::<f64>().max(1e-12);
    let sum = ws.iter().zip(r).fold(DVector::zeros(k), |a, (w, ri)| a + w * *ri);
    let (mean, denom, base) = match prior {
        None => (&sum / nk, nk, DMatrix::zeros(k, k)),
        Some(p) => ((&p.m0 * p.k0 + &sum) / (nk + p.k0), nk + p.v0 + 1.0, &p.s0 * p.v0),
    };
    let mut scatter = base;
    for (w, ri) in ws.iter().zip(r) {
        let d = w - &mean;
        scatter += &d * d.transpose() * *ri;
    }
    let cov = scatter / denom + DMatrix::identity(k, k) * load;
    (mean, cov, nk)
}

impl ProMpMixture {
    /// Learns a mixture from demos as [`ProMp::learn`] takes them. One component (or BIC's
    /// choice of one) is that ProMP exactly.
    pub fn learn(
        n_basis: usize,
        demos: &[(Vec<f64>, Vec<Vec<f64>>)],
        contexts: Option<&[Vec<f64>]>,
        ridge: f64,
        prior: Option<&NiwPrior>,
        opts: &MixtureOptions,
    ) -> Result<Self, ProMpError> {
        if opts.components == 0 {
            let most = opts.max_components.clamp(1, demos.len().max(1));
            let mut best: Option<(f64, Self)> = None;
            for k in 1..=most {
                let m = Self::learn(n_basis, demos, contexts, ridge, prior, &MixtureOptions { components: k, ..opts.clone() })?;
                let bic = m.bic(demos.len());
                if best.as_ref().is_none_or(|(b, _)| bic < *b) {
                    best = Some((bic, m));
                }
            }
            return best.map(|(_, m)| m).ok_or_else(|| ProMpError::Bad("no demos".into()));
        }
        let (single, ws) = ProMp::learn_with_weights(n_basis, demos, contexts, ridge, prior)?;
        if opts.components == 1 {
            let factor = GaussianFactor::of(&single.cov);
            let ll = ws.iter().filter_map(|w| factor.as_ref()?.log_density(w, &single.mean)).sum();
            return Ok(Self { components: vec![single], priors: vec![1.0], log_likelihood: vec![ll], assignment: vec![0; ws.len()] });
        }
        let k = opts.components;
        if k > ws.len() {
            return Err(ProMpError::Bad(format!("{k} components from {} demos: at most one component per demo", ws.len())));
        }
        let load = opts.reg * single.cov.trace() / single.cov.nrows() as f64;
        let mut resp: Vec<Vec<f64>> = initial_assignment(&ws, k, opts.seed).into_iter().map(|a| (0..k).map(|j| f64::from(u8::from(j == a))).collect()).collect();
        let mut log_likelihood = Vec::new();
        let mut params = Vec::new();
        for _ in 0..opts.iterations.max(1) {
            // M-step: each component from its responsibilities.
            params = (0..k)
                .map(|j| {
                    let r: Vec<f64> = resp.iter().map(|row| row[j]).collect();
                    weighted_estimate(&ws, &r, prior, load)
                })
                .collect::<Vec<_>>();
            let n = ws.len() as f64;
            // E-step: the posterior of each component for each demo.
            let mut ll = 0.0;
            let factors: Vec<Option<GaussianFactor>> = params.iter().map(|(_, cov, _)| GaussianFactor::of(cov)).collect();
            for (w, row) in ws.iter().zip(resp.iter_mut()) {
                let logs: Vec<f64> = params
                    .iter()
                    .zip(&factors)
                    .map(|((mean, _, nk), f)| (nk / n).ln() + f.as_ref().and_then(|f| f.log_density(w, mean)).unwrap_or(f64::NEG_INFINITY))
                    .collect();
                let total = log_sum_exp(&logs);
                ll += total;
                for (r, l) in row.iter_mut().zip(&logs) {
                    *r = (l - total).exp();
                }
            }
            let done = log_likelihood.last().is_some_and(|prev: &f64| (ll - prev).abs() <= opts.tolerance * prev.abs().max(1.0));
            log_likelihood.push(ll);
            if done {
                break;
            }
        }
        let total: f64 = params.iter().map(|p| p.2).sum();
        let priors = params.iter().map(|p| p.2 / total).collect();
        let components = params.into_iter().map(|(mean, cov, _)| ProMp { mean, cov, ..single.clone() }).collect();
        let assignment = resp.iter().map(|row| (0..k).max_by(|&a, &b| row[a].total_cmp(&row[b])).unwrap_or(0)).collect();
        Ok(Self { components, priors, log_likelihood, assignment })
    }

    /// Bayesian information criterion on `n` demos: `-2 log L + parameters * ln n`.
    pub fn bic(&self, n: usize) -> f64 {
        let d = self.components[0].mean.len() as f64;
        let k = self.components.len() as f64;
        let params = k * (d + d * (d + 1.0) / 2.0) + (k - 1.0);
        -2.0 * self.log_likelihood.last().copied().unwrap_or(f64::NEG_INFINITY) + params * (n.max(1) as f64).ln()
    }

    /// The posterior over components given observations (via-points: positions at phases, the
    /// first steps of a movement).
    pub fn posterior_given(&self, points: &[ViaPoint]) -> Result<Vec<f64>, ProMpError> {
        let logs = self
            .components
            .iter()
            .zip(&self.priors)
            .map(|(c, p)| Ok(p.ln() + c.log_evidence(points)?))
            .collect::<Result<Vec<f64>, ProMpError>>()?;
        Ok(normalize(&logs))
    }

    /// The posterior over components given the context variables (up to `variance`).
    pub fn posterior_given_context(&self, context: &[f64], variance: f64) -> Result<Vec<f64>, ProMpError> {
        let logs = self
            .components
            .iter()
            .zip(&self.priors)
            .map(|(c, p)| Ok(p.ln() + c.log_context_evidence(context, variance)?))
            .collect::<Result<Vec<f64>, ProMpError>>()?;
        Ok(normalize(&logs))
    }

    /// The most probable component given `points`, conditioned on them: `(index, ProMP)`.
    pub fn condition(&self, points: &[ViaPoint]) -> Result<(usize, ProMp), ProMpError> {
        let post = self.posterior_given(points)?;
        let best = (0..post.len()).max_by(|&a, &b| post[a].total_cmp(&post[b])).unwrap_or(0);
        Ok((best, self.components[best].condition(points)?))
    }

    /// Draws `k` trajectories: a component by its prior, then a trajectory from it.
    pub fn sample(&self, k: usize, phases: &[f64], rng: &mut SplitMix64) -> Vec<(usize, Vec<Vec<f64>>)> {
        (0..k)
            .map(|_| {
                let mut u = rng.next_f64();
                let mut c = self.priors.len() - 1;
                for (i, p) in self.priors.iter().enumerate() {
                    if u < *p {
                        c = i;
                        break;
                    }
                    u -= p;
                }
                let traj = self.components[c].sample(1, phases, rng).pop().unwrap_or_default();
                (c, traj)
            })
            .collect()
    }
}

fn normalize(logs: &[f64]) -> Vec<f64> {
    let total = log_sum_exp(logs);
    logs.iter().map(|l| (l - total).exp()).collect()
}

/// Demonstrations that solve one task in two ways: 2-D paths from (0, 0) to (1, 0) passing above
/// (even demos) or below (odd demos) an obstacle of radius [`OBSTACLE_RADIUS`] at
/// [`OBSTACLE`], each with its own height and timing. `(times, samples)` per demo.
pub fn obstacle_demos(n: usize, seed: u64) -> Vec<(Vec<f64>, Vec<Vec<f64>>)> {
    let mut rng = SplitMix64::new(seed);
    (0..n)
        .map(|i| {
            let side = if i % 2 == 0 { 1.0 } else { -1.0 };
            let height = 0.35 + 0.1 * rng.next_f64();
            let warp = 0.8 + 0.4 * rng.next_f64();
            let samples = 100;
            let times: Vec<f64> = (0..samples).map(|k| k as f64 / (samples - 1) as f64).collect();
            let ys = times
                .iter()
                .map(|&t| {
                    let s = t.powf(warp);
                    vec![s, side * height * (std::f64::consts::PI * s).sin()]
                })
                .collect();
            (times, ys)
        })
        .collect()
}

/// The obstacle's centre in [`obstacle_demos`].
pub const OBSTACLE: [f64; 2] = [0.5, 0.0];
/// The obstacle's radius.
pub const OBSTACLE_RADIUS: f64 = 0.15;

/// Whether a 2-D path comes within the obstacle.
pub fn hits_obstacle(path: &[Vec<f64>]) -> bool {
    path.iter().any(|p| ((p[0] - OBSTACLE[0]).powi(2) + (p[1] - OBSTACLE[1]).powi(2)).sqrt() < OBSTACLE_RADIUS)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn phases() -> Vec<f64> {
        (0..101).map(|k| k as f64 / 100.0).collect()
    }

    #[test]
    fn one_component_is_the_single_promp_exactly() {
        let demos = obstacle_demos(12, 1);
        let single = ProMp::learn(10, &demos, None, 1e-6, None).unwrap();
        let m = ProMpMixture::learn(10, &demos, None, 1e-6, None, &MixtureOptions { components: 1, ..MixtureOptions::default() }).unwrap();
        assert_eq!(m.components, vec![single]);
        assert_eq!(m.priors, vec![1.0]);
    }

    #[test]
    fn two_modes_the_single_mean_goes_through_the_obstacle_the_mixture_around_it() {
        let demos = obstacle_demos(20, 2);
        assert!(demos.iter().all(|(_, y)| !hits_obstacle(y)), "no demo touches the obstacle");
        let single = ProMp::learn(10, &demos, None, 1e-6, None).unwrap();
        assert!(hits_obstacle(&single.mean_trajectory(&phases())), "the single ProMP averages the modes");
        let m = ProMpMixture::learn(10, &demos, None, 1e-6, None, &MixtureOptions::default()).unwrap();
        for c in &m.components {
            assert!(!hits_obstacle(&c.mean_trajectory(&phases())), "each component keeps one mode");
        }
        // The components split the demos by side, half each.
        let above: Vec<usize> = m.assignment.iter().step_by(2).copied().collect();
        let below: Vec<usize> = m.assignment.iter().skip(1).step_by(2).copied().collect();
        assert!(above.iter().all(|&a| a == above[0]) && below.iter().all(|&b| b == below[0]) && above[0] != below[0], "{:?}", m.assignment);
        assert!((m.priors[0] - 0.5).abs() < 1e-6, "{:?}", m.priors);
        // EM never lowers the likelihood.
        assert!(m.log_likelihood.windows(2).all(|w| w[1] >= w[0] - 1e-6 * w[0].abs()), "{:?}", m.log_likelihood);
        // Samples: the single ProMP's often hit, the mixture's rarely.
        let mut rng = SplitMix64::new(5);
        let single_hits = single.sample(200, &phases(), &mut rng).iter().filter(|p| hits_obstacle(p)).count();
        let mixture_hits = m.sample(200, &phases(), &mut rng).iter().filter(|(_, p)| hits_obstacle(p)).count();
        assert!(single_hits > 40 && mixture_hits < 10, "single {single_hits}/200, mixture {mixture_hits}/200");
        // Seeing the first steps go up picks the upper component.
        let first = &demos[0].1;
        let points: Vec<ViaPoint> = (0..15).map(|k| ViaPoint::position(demos[0].0[k], first[k].clone(), 1e-4)).collect();
        let (chosen, conditioned) = m.condition(&points).unwrap();
        assert_eq!(chosen, above[0]);
        assert!(conditioned.mean_trajectory(&[0.5])[0][1] > 0.2);
    }

    #[test]
    fn bic_prefers_two_components_on_two_modes() {
        let demos = obstacle_demos(20, 3);
        let m = ProMpMixture::learn(6, &demos, None, 1e-6, None, &MixtureOptions { components: 0, ..MixtureOptions::default() }).unwrap();
        assert_eq!(m.components.len(), 2, "BIC: {:?}", m.log_likelihood);
    }
}
