//! Probabilistic movement primitives (Paraschos, Daniel, Peters and Neumann 2013).
//!
//! `y_t = Psi_t^T w + eps`, `w ~ N(mu_w, Sigma_w)`, with normalized Gaussian bases over the phase
//! `s in [0, 1]` and a block-diagonal basis for several DoFs, so one weight vector (and one
//! covariance coupling the DoFs) describes the whole movement. Demos of different lengths are
//! aligned by phase. Learning: per-demo ridge weights, then the maximum-likelihood or MAP
//! (Normal-Inverse-Wishart prior) mean and covariance. Conditioning on via-points, on observed
//! DoFs and on context variables is Gaussian conditioning of the weight distribution; co-activation
//! and blending multiply the primitives' trajectory distributions with activations.

use nalgebra::{DMatrix, DVector};

use mimic_core::rng::SplitMix64;

/// Why a ProMP could not be learned or conditioned.
#[derive(Debug, thiserror::Error)]
pub enum ProMpError {
    /// Unusable input.
    #[error("{0}")]
    Bad(String),
}

/// Normalized Gaussian bases over the phase.
#[derive(Debug, Clone, PartialEq)]
pub struct Bases {
    centers: Vec<f64>,
    width: f64,
}

impl Bases {
    /// `n` bases with centres evenly over [-2h, 1+2h] style margins and widths from their spacing.
    pub fn new(n: usize) -> Self {
        let n = n.max(1);
        let spacing = if n > 1 { 1.0 / (n - 1) as f64 } else { 1.0 };
        let centers = (0..n).map(|i| i as f64 * spacing).collect();
        Self { centers, width: (0.5 * spacing).powi(2).max(1e-6) }
    }

    /// Number of bases.
    pub fn len(&self) -> usize {
        self.centers.len()
    }

    /// Whether there are no bases (never: at least one is made).
    pub fn is_empty(&self) -> bool {
        self.centers.is_empty()
    }

    /// Normalized activations at phase `s` and their derivative with respect to `s`.
    pub fn eval(&self, s: f64) -> (Vec<f64>, Vec<f64>) {
        let b: Vec<f64> = self.centers.iter().map(|c| (-(s - c).powi(2) / (2.0 * self.width)).exp()).collect();
        let db: Vec<f64> = self.centers.iter().zip(&b).map(|(c, v)| -v * (s - c) / self.width).collect();
        let sum: f64 = b.iter().sum::<f64>().max(1e-300);
        let dsum: f64 = db.iter().sum();
        let phi = b.iter().map(|v| v / sum).collect();
        let dphi = b.iter().zip(&db).map(|(v, dv)| (dv * sum - v * dsum) / (sum * sum)).collect();
        (phi, dphi)
    }
}

/// A Normal-Inverse-Wishart prior on the weight distribution.
#[derive(Debug, Clone, PartialEq)]
pub struct NiwPrior {
    /// Prior mean.
    pub m0: DVector<f64>,
    /// Confidence in the prior mean (pseudo-count).
    pub k0: f64,
    /// Prior scale matrix.
    pub s0: DMatrix<f64>,
    /// Degrees of freedom (pseudo-count).
    pub v0: f64,
}

/// A ProMP over `dims` DoFs (and optionally `contexts` context variables learned jointly).
#[derive(Debug, Clone, PartialEq)]
pub struct ProMp {
    /// DoFs.
    pub dims: usize,
    /// Context variables appended to the weight vector.
    pub contexts: usize,
    /// The bases.
    pub bases: Bases,
    /// Mean of `[w; context]`.
    pub mean: DVector<f64>,
    /// Covariance of `[w; context]`.
    pub cov: DMatrix<f64>,
    /// Observation noise variance (mean squared residual of the demos' fits).
    pub noise: f64,
}

/// An observation to condition on.
#[derive(Debug, Clone, PartialEq)]
pub struct ViaPoint {
    /// Phase in [0, 1].
    pub phase: f64,
    /// Observed DoFs (indices into 0..dims).
    pub dofs: Vec<usize>,
    /// Observed values, one per entry of `dofs`.
    pub values: Vec<f64>,
    /// Variance of each observation (its accuracy).
    pub variance: f64,
    /// 0: positions; 1: velocities (per unit phase).
    pub derivative: u8,
}

impl ViaPoint {
    /// Every DoF's position at `phase`.
    pub fn position(phase: f64, values: Vec<f64>, variance: f64) -> Self {
        let dofs = (0..values.len()).collect();
        Self { phase, dofs, values, variance, derivative: 0 }
    }
}

/// Ridge weights of one demo: `y[k]` at phase `s[k]`, returns `dims * n` weights (DoF-major).
pub fn demo_weights(bases: &Bases, s: &[f64], y: &[Vec<f64>], ridge: f64) -> Result<(DVector<f64>, f64), ProMpError> {
    let n = bases.len();
    let m = s.len();
    if m == 0 || y.len() != m {
        return Err(ProMpError::Bad("a demo needs samples, one phase each".into()));
    }
    let dims = y[0].len();
    let mut phi = DMatrix::zeros(m, n);
    for (r, &si) in s.iter().enumerate() {
        let (p, _) = bases.eval(si);
        for (c, v) in p.iter().enumerate() {
            phi[(r, c)] = *v;
        }
    }
    let a = phi.transpose() * &phi + DMatrix::identity(n, n) * ridge;
    let chol = a.cholesky().ok_or_else(|| ProMpError::Bad("singular basis matrix; raise the ridge".into()))?;
    let mut w = DVector::zeros(dims * n);
    let mut sq = 0.0;
    for d in 0..dims {
        let yd = DVector::from_iterator(m, y.iter().map(|v| v[d]));
        let wd = chol.solve(&(phi.transpose() * &yd));
        sq += (&phi * &wd - &yd).norm_squared();
        w.rows_mut(d * n, n).copy_from(&wd);
    }
    Ok((w, sq / (m * dims) as f64))
}

/// Each demo's `[w; context]` (ridge weights at its phases, then its context values) and the
/// mean squared residual of the fits.
fn demo_vectors(
    bases: &Bases,
    dims: usize,
    nc: usize,
    demos: &[(Vec<f64>, Vec<Vec<f64>>)],
    contexts: Option<&[Vec<f64>]>,
    ridge: f64,
) -> Result<(Vec<DVector<f64>>, f64), ProMpError> {
    let mut ws = Vec::with_capacity(demos.len());
    let mut noise = 0.0;
    for (i, (t, y)) in demos.iter().enumerate() {
        if t.len() < 2 || y.iter().any(|v| v.len() != dims) {
            return Err(ProMpError::Bad(format!("demo {i}: needs 2+ samples of {dims} DoFs")));
        }
        let (t0, t1) = (t[0], t[t.len() - 1]);
        let s: Vec<f64> = t.iter().map(|x| (x - t0) / (t1 - t0).max(1e-12)).collect();
        let (w, r) = demo_weights(bases, &s, y, ridge)?;
        noise += r / demos.len() as f64;
        let mut full = DVector::zeros(w.len() + nc);
        full.rows_mut(0, w.len()).copy_from(&w);
        if let Some(c) = contexts {
            let ci = c.get(i).ok_or_else(|| ProMpError::Bad(format!("demo {i} has no context")))?;
            if ci.len() != nc {
                return Err(ProMpError::Bad(format!("demo {i}: context of {} values, expected {nc}", ci.len())));
            }
            for (k, v) in ci.iter().enumerate() {
                full[w.len() + k] = *v;
            }
        }
        ws.push(full);
    }
    Ok((ws, noise))
}

impl ProMp {
    /// Learns from demos (each `(times, samples)`; times are mapped to phase [0, 1] per demo) with
    /// optional per-demo context vectors, by maximum likelihood or, given a prior, MAP.
    pub fn learn(
        n_basis: usize,
        demos: &[(Vec<f64>, Vec<Vec<f64>>)],
        contexts: Option<&[Vec<f64>]>,
        ridge: f64,
        prior: Option<&NiwPrior>,
    ) -> Result<Self, ProMpError> {
        Ok(Self::learn_with_weights(n_basis, demos, contexts, ridge, prior)?.0)
    }

    /// [`ProMp::learn`], and the `[w; context]` vector it fitted for each demo.
    pub fn learn_with_weights(
        n_basis: usize,
        demos: &[(Vec<f64>, Vec<Vec<f64>>)],
        contexts: Option<&[Vec<f64>]>,
        ridge: f64,
        prior: Option<&NiwPrior>,
    ) -> Result<(Self, Vec<DVector<f64>>), ProMpError> {
        if demos.is_empty() {
            return Err(ProMpError::Bad("no demos".into()));
        }
        let bases = Bases::new(n_basis);
        let dims = demos[0].1.first().map(Vec::len).unwrap_or(0);
        let nc = contexts.and_then(|c| c.first()).map(Vec::len).unwrap_or(0);
        let (ws, noise) = demo_vectors(&bases, dims, nc, demos, contexts, ridge)?;
        let (mean, cov) = estimate(&ws, prior)?;
        Ok((Self { dims, contexts: nc, bases, mean, cov, noise: noise.max(1e-12) }, ws))
    }

    /// `log p(observations)` under this ProMP: the via-points' values against its predicted
    /// mean and covariance (plus their variances).
    pub fn log_evidence(&self, points: &[ViaPoint]) -> Result<f64, ProMpError> {
        let mut ys = Vec::new();
        let mut mean = Vec::new();
        let mut blocks = Vec::new();
        for p in points {
            if p.dofs.len() != p.values.len() || p.dofs.iter().any(|&d| d >= self.dims) || p.derivative > 1 {
                return Err(ProMpError::Bad(format!("bad via-point at phase {}", p.phase)));
            }
            let h = self.rows(p.phase, &p.dofs, p.derivative);
            mean.extend((&h * &self.mean).iter().copied());
            ys.extend(p.values.iter().copied());
            blocks.push((h, p.variance.max(1e-12)));
        }
        let rows: usize = blocks.iter().map(|(h, _)| h.nrows()).sum();
        let mut h = DMatrix::zeros(rows, self.mean.len());
        let mut noise = DVector::zeros(rows);
        let mut r0 = 0;
        for (part, var) in blocks {
            h.rows_mut(r0, part.nrows()).copy_from(&part);
            noise.rows_mut(r0, part.nrows()).fill(var);
            r0 += part.nrows();
        }
        let s = &h * &self.cov * h.transpose() + DMatrix::from_diagonal(&noise);
        gaussian_log_density(&DVector::from_vec(ys), &DVector::from_vec(mean), &s)
    }

    /// `log p(context)` under this ProMP's context marginal (plus `variance`).
    pub fn log_context_evidence(&self, context: &[f64], variance: f64) -> Result<f64, ProMpError> {
        if context.len() != self.contexts {
            return Err(ProMpError::Bad(format!("{} context values, the ProMP has {}", context.len(), self.contexts)));
        }
        let w = self.weight_len();
        let mean = self.mean.rows(w, self.contexts).into_owned();
        let cov = self.cov.view((w, w), (self.contexts, self.contexts)).into_owned() + DMatrix::identity(self.contexts, self.contexts) * variance.max(1e-12);
        gaussian_log_density(&DVector::from_column_slice(context), &mean, &cov)
    }

    fn weight_len(&self) -> usize {
        self.dims * self.bases.len()
    }

    /// Observation matrix rows for `dofs` at phase `s` (derivative 0 or 1), over `[w; context]`.
    fn rows(&self, s: f64, dofs: &[usize], derivative: u8) -> DMatrix<f64> {
        let n = self.bases.len();
        let (p, dp) = self.bases.eval(s);
        let basis = if derivative == 0 { p } else { dp };
        let mut h = DMatrix::zeros(dofs.len(), self.mean.len());
        for (r, &d) in dofs.iter().enumerate() {
            for (c, v) in basis.iter().enumerate() {
                h[(r, d * n + c)] = *v;
            }
        }
        h
    }

    /// Mean and covariance of the positions (derivative 0) or phase velocities (1) at phase `s`.
    pub fn marginal(&self, s: f64, derivative: u8) -> (DVector<f64>, DMatrix<f64>) {
        let dofs: Vec<usize> = (0..self.dims).collect();
        let h = self.rows(s, &dofs, derivative);
        (&h * &self.mean, &h * &self.cov * h.transpose())
    }

    /// The mean trajectory at the given phases.
    pub fn mean_trajectory(&self, phases: &[f64]) -> Vec<Vec<f64>> {
        phases.iter().map(|&s| self.marginal(s, 0).0.iter().copied().collect()).collect()
    }

    /// Conditions on observations (several at once): Gaussian conditioning of the weights.
    pub fn condition(&self, points: &[ViaPoint]) -> Result<Self, ProMpError> {
        let mut hs = Vec::new();
        let mut ys = Vec::new();
        let mut rs = Vec::new();
        for p in points {
            if p.dofs.len() != p.values.len() || p.dofs.iter().any(|&d| d >= self.dims) || p.derivative > 1 {
                return Err(ProMpError::Bad(format!("bad via-point at phase {}", p.phase)));
            }
            hs.push(self.rows(p.phase, &p.dofs, p.derivative));
            ys.extend(p.values.iter().copied());
            rs.extend(std::iter::repeat_n(p.variance.max(1e-12), p.values.len()));
        }
        let rows: usize = hs.iter().map(|h| h.nrows()).sum();
        let mut h = DMatrix::zeros(rows, self.mean.len());
        let mut r0 = 0;
        for part in hs {
            h.rows_mut(r0, part.nrows()).copy_from(&part);
            r0 += part.nrows();
        }
        let (mean, cov) = condition_gaussian(&self.mean, &self.cov, &h, &DVector::from_vec(ys), &DMatrix::from_diagonal(&DVector::from_vec(rs)))?;
        Ok(Self { mean, cov, ..self.clone() })
    }

    /// Conditions on observing the given context variables exactly (up to `variance`), then
    /// keeps the distribution of the weights given that context.
    pub fn condition_on_context(&self, context: &[f64], variance: f64) -> Result<Self, ProMpError> {
        if context.len() != self.contexts {
            return Err(ProMpError::Bad(format!("{} context values, the ProMP has {}", context.len(), self.contexts)));
        }
        let w = self.weight_len();
        let mut h = DMatrix::zeros(self.contexts, self.mean.len());
        for k in 0..self.contexts {
            h[(k, w + k)] = 1.0;
        }
        let r = DMatrix::identity(self.contexts, self.contexts) * variance.max(1e-12);
        let (mean, cov) = condition_gaussian(&self.mean, &self.cov, &h, &DVector::from_column_slice(context), &r)?;
        Ok(Self { mean, cov, ..self.clone() })
    }

    /// Draws `k` trajectories at `phases`.
    pub fn sample(&self, k: usize, phases: &[f64], rng: &mut SplitMix64) -> Vec<Vec<Vec<f64>>> {
        let n = self.mean.len();
        let jitter = DMatrix::identity(n, n) * 1e-10;
        let l = (self.cov.clone() + jitter).cholesky().map(|c| c.l()).unwrap_or_else(|| DMatrix::zeros(n, n));
        let dofs: Vec<usize> = (0..self.dims).collect();
        (0..k)
            .map(|_| {
                let z = DVector::from_iterator(n, (0..n).map(|_| normal(rng)));
                let w = &self.mean + &l * z;
                phases.iter().map(|&s| (self.rows(s, &dofs, 0) * &w).iter().copied().collect()).collect()
            })
            .collect()
    }
}

/// Standard normal draw (Box-Muller).
fn normal(rng: &mut SplitMix64) -> f64 {
    let u1 = rng.next_f64().max(1e-300);
    let u2 = rng.next_f64();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// Mean and covariance of weight vectors: ML (`1/N`) without a prior, MAP with a NIW prior.
pub fn estimate(ws: &[DVector<f64>], prior: Option<&NiwPrior>) -> Result<(DVector<f64>, DMatrix<f64>), ProMpError> {
    let n = ws.len() as f64;
    let k = ws[0].len();
    let sum: DVector<f64> = ws.iter().fold(DVector::zeros(k), |a, w| a + w);
    match prior {
        None => {
            let mean = &sum / n;
            let mut cov = DMatrix::zeros(k, k);
            for w in ws {
                let d = w - &mean;
                cov += &d * d.transpose();
            }
            Ok((mean, cov / n))
        }
        Some(p) => {
            if p.m0.len() != k || p.s0.nrows() != k {
                return Err(ProMpError::Bad(format!("the prior has size {}, the weights {k}", p.m0.len())));
            }
            let mean = (&p.m0 * p.k0 + &sum) / (n + p.k0);
            let mut scatter = DMatrix::zeros(k, k);
            for w in ws {
                let d = w - &mean;
                scatter += &d * d.transpose();
            }
            Ok((mean, (&p.s0 * p.v0 + scatter) / (n + p.v0 + 1.0)))
        }
    }
}

/// A covariance's Cholesky factor and log-determinant, for many Gaussian densities under it.
pub(crate) struct GaussianFactor {
    l: DMatrix<f64>,
    log_det: f64,
}

impl GaussianFactor {
    /// `None` when `cov` is not positive definite.
    pub(crate) fn of(cov: &DMatrix<f64>) -> Option<Self> {
        let l = cov.clone().cholesky()?.l();
        let log_det = 2.0 * l.diagonal().iter().map(|v| v.ln()).sum::<f64>();
        Some(Self { l, log_det })
    }

    /// `log N(x; mean, cov)`, `None` when the factor cannot be solved against.
    pub(crate) fn log_density(&self, x: &DVector<f64>, mean: &DVector<f64>) -> Option<f64> {
        let z = self.l.solve_lower_triangular(&(x - mean))?;
        Some(-0.5 * (x.len() as f64 * (2.0 * std::f64::consts::PI).ln() + self.log_det + z.norm_squared()))
    }
}

/// `log N(x; mean, cov)`.
fn gaussian_log_density(x: &DVector<f64>, mean: &DVector<f64>, cov: &DMatrix<f64>) -> Result<f64, ProMpError> {
    let factor = GaussianFactor::of(cov).ok_or_else(|| ProMpError::Bad("the predicted covariance is not positive definite".into()))?;
    factor.log_density(x, mean).ok_or_else(|| ProMpError::Bad("singular predicted covariance".into()))
}

/// `p(x | H x + e = y)`, `x ~ N(mu, sigma)`, `e ~ N(0, r)`.
pub fn condition_gaussian(
    mu: &DVector<f64>,
    sigma: &DMatrix<f64>,
    h: &DMatrix<f64>,
    y: &DVector<f64>,
    r: &DMatrix<f64>,
) -> Result<(DVector<f64>, DMatrix<f64>), ProMpError> {
    let s = r + h * sigma * h.transpose();
    let s_inv = s.try_inverse().ok_or_else(|| ProMpError::Bad("singular innovation covariance".into()))?;
    let gain = sigma * h.transpose() * s_inv;
    let mean = mu + &gain * (y - h * mu);
    let cov = sigma - &gain * h * sigma;
    Ok((mean, (&cov + cov.transpose()) * 0.5))
}

/// Co-activation and blending: at each phase, the product of the primitives' position
/// distributions weighted by activations `alpha(i, s)` (constant for co-activation, varying for
/// blending): `Sigma = (sum_i alpha_i Sigma_i^-1)^-1`, `mu = Sigma sum_i alpha_i Sigma_i^-1 mu_i`.
pub fn combine(prims: &[&ProMp], alpha: &dyn Fn(usize, f64) -> f64, phases: &[f64], reg: f64) -> Result<Vec<(DVector<f64>, DMatrix<f64>)>, ProMpError> {
    let dims = prims.first().map(|p| p.dims).ok_or_else(|| ProMpError::Bad("no primitives".into()))?;
    let mut out = Vec::with_capacity(phases.len());
    for &s in phases {
        let mut info = DMatrix::zeros(dims, dims);
        let mut vec = DVector::zeros(dims);
        for (i, p) in prims.iter().enumerate() {
            let a = alpha(i, s);
            if a <= 0.0 {
                continue;
            }
            let (m, c) = p.marginal(s, 0);
            let c = c + DMatrix::identity(dims, dims) * reg;
            let ci = c.try_inverse().ok_or_else(|| ProMpError::Bad("singular primitive covariance".into()))?;
            vec += &ci * m * a;
            info += ci * a;
        }
        let cov = info.try_inverse().ok_or_else(|| ProMpError::Bad("no active primitive at some phase".into()))?;
        out.push((&cov * vec, cov));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn demos(k: usize) -> Vec<(Vec<f64>, Vec<Vec<f64>>)> {
        (0..k)
            .map(|i| {
                let n = 80 + 10 * i; // different lengths, aligned by phase
                let t: Vec<f64> = (0..n).map(|j| j as f64 * 0.01).collect();
                let amp = 1.0 + 0.1 * i as f64;
                let y = t.iter().map(|&x| {
                    let s = x / t[n - 1];
                    vec![amp * (std::f64::consts::PI * s).sin(), s * amp]
                }).collect();
                (t, y)
            })
            .collect()
    }

    #[test]
    fn learns_the_mean_of_the_demos() {
        let d = demos(5);
        let p = ProMp::learn(15, &d, None, 1e-8, None).expect("learns");
        let mean = p.mean_trajectory(&[0.5]);
        // Mean amplitude 1.2: sin(pi/2) * 1.2 and 0.5 * 1.2.
        assert!((mean[0][0] - 1.2).abs() < 1e-2 && (mean[0][1] - 0.6).abs() < 1e-2, "{mean:?}");
        let (_, cov) = p.marginal(0.5, 0);
        assert!(cov[(0, 0)] > 0.0 && cov[(0, 1)] > 0.0, "the DoFs co-vary: {cov}");
        assert!(p.noise < 1e-4, "{}", p.noise);
    }

    #[test]
    fn conditioning_matches_bayes_on_a_small_gaussian() {
        let mu = DVector::from_vec(vec![1.0, -1.0, 0.5]);
        let a = DMatrix::from_row_slice(3, 3, &[2.0, 0.3, 0.1, 0.0, 1.0, 0.4, 0.0, 0.0, 0.7]);
        let sigma = &a * a.transpose();
        // Observe x0 + x2 with noise 0.1: joint of (x, z), then the conditional by block formula.
        let h = DMatrix::from_row_slice(1, 3, &[1.0, 0.0, 1.0]);
        let r = DMatrix::from_element(1, 1, 0.1);
        let z = DVector::from_element(1, 2.0);
        let (m, c) = condition_gaussian(&mu, &sigma, &h, &z, &r).expect("conditions");
        let s_xz = &sigma * h.transpose();
        let s_zz = &h * &sigma * h.transpose() + &r;
        let s_zz_inv = s_zz.try_inverse().expect("inv");
        let m_ref = &mu + &s_xz * &s_zz_inv * (&z - &h * &mu);
        let c_ref = &sigma - &s_xz * &s_zz_inv * s_xz.transpose();
        assert!((m - m_ref).norm() < 1e-12 && (c - c_ref).norm() < 1e-12);
        // Scalar sanity: x ~ N(0, 4), z = x + e, e ~ N(0, 1), z = 5 -> mean 4, var 0.8.
        let (m, c) = condition_gaussian(
            &DVector::from_element(1, 0.0),
            &DMatrix::from_element(1, 1, 4.0),
            &DMatrix::from_element(1, 1, 1.0),
            &DVector::from_element(1, 5.0),
            &DMatrix::from_element(1, 1, 1.0),
        )
        .expect("conditions");
        assert!((m[0] - 4.0).abs() < 1e-12 && (c[(0, 0)] - 0.8).abs() < 1e-12);
    }

    #[test]
    fn via_points_velocity_and_observed_dofs() {
        let p = ProMp::learn(15, &demos(6), None, 1e-8, None).expect("learns");
        // Six demos varying in amplitude only span one direction of weight space; a weak
        // Normal-Inverse-Wishart prior gives the others some variance so any via-point is reachable.
        let k = 30;
        let prior = NiwPrior { m0: DVector::zeros(k), k0: 1e-9, s0: DMatrix::identity(k, k) * 0.05, v0: 1.0 };
        let broad = ProMp::learn(15, &demos(6), None, 1e-8, Some(&prior)).expect("learns");
        let q = broad.condition(&[ViaPoint::position(0.3, vec![1.5, 0.2], 1e-8), ViaPoint::position(0.8, vec![0.1, 1.0], 1e-8)]).expect("conditions");
        let m = q.mean_trajectory(&[0.3, 0.8]);
        assert!((m[0][0] - 1.5).abs() < 1e-3 && (m[1][1] - 1.0).abs() < 1e-3, "{m:?}");
        let (_, c) = q.marginal(0.3, 0);
        assert!(c[(0, 0)] < 1e-6, "the via-point pins the variance: {c}");
        // Velocity via-point.
        let v = broad.condition(&[ViaPoint { phase: 0.5, dofs: vec![0], values: vec![0.7], variance: 1e-8, derivative: 1 }]).expect("conditions");
        assert!((v.marginal(0.5, 1).0[0] - 0.7).abs() < 1e-3);
        // Interaction primitive: observe DoF 1 only, the correlated DoF 0 follows.
        let o = p.condition(&[ViaPoint { phase: 0.5, dofs: vec![1], values: vec![0.65], variance: 1e-8, derivative: 0 }]).expect("conditions");
        let m0 = o.marginal(0.5, 0).0;
        // DoF 1 at s=0.5 is 0.5*amp, so amp = 1.3 and DoF 0 should be about 1.3.
        assert!((m0[0] - 1.3).abs() < 0.02, "{m0}");
    }

    #[test]
    fn context_variables_are_learned_jointly() {
        let d = demos(6);
        let ctx: Vec<Vec<f64>> = (0..6).map(|i| vec![1.0 + 0.1 * i as f64]).collect();
        let p = ProMp::learn(15, &d, Some(&ctx), 1e-8, None).expect("learns");
        let q = p.condition_on_context(&[1.25], 1e-10).expect("conditions");
        let m = q.mean_trajectory(&[0.5]);
        assert!((m[0][0] - 1.25).abs() < 0.01 && (m[0][1] - 0.625).abs() < 0.01, "{m:?}");
        assert!(p.condition_on_context(&[1.0, 2.0], 1e-6).is_err());
    }

    #[test]
    fn map_estimate_matches_the_formula() {
        let ws = vec![DVector::from_vec(vec![1.0, 2.0]), DVector::from_vec(vec![3.0, 0.0])];
        let prior = NiwPrior { m0: DVector::from_vec(vec![0.0, 0.0]), k0: 2.0, s0: DMatrix::identity(2, 2), v0: 3.0 };
        let (m, c) = estimate(&ws, Some(&prior)).expect("map");
        // mu = (k0 m0 + sum w) / (N + k0) = (4, 2) / 4.
        assert!((m[0] - 1.0).abs() < 1e-12 && (m[1] - 0.5).abs() < 1e-12);
        let scatter = ws.iter().fold(DMatrix::zeros(2, 2), |a, w| a + (w - &m) * (w - &m).transpose());
        let want = (DMatrix::identity(2, 2) * 3.0 + scatter) / (2.0 + 3.0 + 1.0);
        assert!((c - want).norm() < 1e-12);
        let (m_ml, c_ml) = estimate(&ws, None).expect("ml");
        assert_eq!(m_ml, DVector::from_vec(vec![2.0, 1.0]));
        assert!((c_ml[(0, 0)] - 1.0).abs() < 1e-12 && (c_ml[(0, 1)] + 1.0).abs() < 1e-12);
    }

    #[test]
    fn coactivation_is_the_product_of_gaussians() {
        let a = ProMp::learn(10, &demos(4), None, 1e-8, None).expect("a");
        let shifted: Vec<_> = demos(4).into_iter().map(|(t, y)| (t, y.into_iter().map(|v| vec![v[0] + 1.0, v[1] - 0.5]).collect())).collect();
        let b = ProMp::learn(10, &shifted, None, 1e-8, None).expect("b");
        let out = combine(&[&a, &b], &|_, _| 1.0, &[0.4], 0.0).expect("combine");
        let (ma, ca) = a.marginal(0.4, 0);
        let (mb, cb) = b.marginal(0.4, 0);
        let ia = ca.clone().try_inverse().expect("inv");
        let ib = cb.clone().try_inverse().expect("inv");
        let c = (&ia + &ib).try_inverse().expect("inv");
        let m = &c * (&ia * ma + &ib * mb);
        assert!((&out[0].0 - m).norm() < 1e-6 && (&out[0].1 - c).norm() < 1e-9);
        // Blending: all weight on b at the end means b's distribution there.
        let blend = combine(&[&a, &b], &|i, s| if i == 0 { 1.0 - s } else { s }, &[1.0], 0.0).expect("blend");
        assert!((&blend[0].0 - b.marginal(1.0, 0).0).norm() < 1e-9);
    }

    #[test]
    fn samples_spread_like_the_distribution() {
        let p = ProMp::learn(12, &demos(6), None, 1e-8, None).expect("learns");
        let mut rng = SplitMix64::new(1);
        let draws = p.sample(400, &[0.5], &mut rng);
        let xs: Vec<f64> = draws.iter().map(|d| d[0][0]).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        let (m, c) = p.marginal(0.5, 0);
        assert!((mean - m[0]).abs() < 0.03, "{mean} vs {}", m[0]);
        assert!((var / c[(0, 0)] - 1.0).abs() < 0.3, "{var} vs {}", c[(0, 0)]);
    }
}
