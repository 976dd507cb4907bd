//! Dynamic movement primitives (Ijspeert, Nakanishi, Hoffmann, Pastor and Schaal 2013), discrete
//! and rhythmic, multi-DoF with a shared phase.
//!
//! Discrete: phase `z(t) = exp(-alpha_z t / T)` for a movement of duration `T`; transformation
//! system `T^2 y'' = alpha_y (beta_y (g - y) - T y') + f(z)`; forcing term
//! `f(z) = sum_i psi_i(z) w_i z / sum_j psi_j(z)` with Gaussian bases `psi_i = exp(-h_i (z - c_i)^2)`
//! centred evenly in time and overlapping their neighbours at 0.8. [`ForcingScale::GoalScaled`]
//! multiplies `f` by `(g - y0)` (the survey variant: the shape scales with the new goal);
//! [`ForcingScale::Lecture`] does not (the lecture formulation, and dfki movement_primitives').
//! Imitation: velocities and accelerations by finite differences, then ridge regression of the
//! forcing target on the normalized bases, one weight vector per DoF.
//! Defaults: `alpha_y = 25`, `beta_y = alpha_y / 4`, `alpha_z = -ln(0.01)` (the phase decays to 1%
//! at `T`), integration step 1 ms.

use nalgebra::{DMatrix, DVector};

/// Whether the forcing term scales with the movement's amplitude `g - y0`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ForcingScale {
    /// `f(z)` as fitted (the lecture formulation).
    Lecture,
    /// `f(z) (g - y0)`: a new goal stretches the learned shape.
    GoalScaled,
}

/// How rollouts integrate the transformation system.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Integrator {
    /// Semi-implicit Euler.
    Euler,
    /// Classical fourth-order Runge-Kutta.
    Rk4,
}

/// DMP hyperparameters.
#[derive(Debug, Clone, PartialEq)]
pub struct DmpConfig {
    /// Basis functions per DoF.
    pub n_weights: usize,
    /// Spring gain.
    pub alpha_y: f64,
    /// Damper ratio term (critically damped at `alpha_y / 4`).
    pub beta_y: f64,
    /// Phase decay.
    pub alpha_z: f64,
    /// Ridge coefficient of the weight fit.
    pub ridge: f64,
    /// Integration step in seconds.
    pub int_dt: f64,
    /// Forcing-term formulation.
    pub scale: ForcingScale,
    /// Integrator.
    pub integrator: Integrator,
}

impl Default for DmpConfig {
    fn default() -> Self {
        Self {
            n_weights: 10,
            alpha_y: 25.0,
            beta_y: 6.25,
            alpha_z: -(0.01f64.ln()),
            ridge: 1e-10,
            int_dt: 1e-3,
            scale: ForcingScale::Lecture,
            integrator: Integrator::Euler,
        }
    }
}

/// Why a DMP could not be fitted.
#[derive(Debug, thiserror::Error)]
pub enum DmpError {
    /// The demonstration is unusable.
    #[error("{0}")]
    BadDemo(String),
}

/// Central finite differences (one-sided at the ends) of samples `y` at times `t`.
pub fn gradient(t: &[f64], y: &[f64]) -> Vec<f64> {
    let n = y.len();
    if n < 2 {
        return vec![0.0; n];
    }
    (0..n)
        .map(|i| match i {
            0 => (y[1] - y[0]) / (t[1] - t[0]),
            i if i == n - 1 => (y[n - 1] - y[n - 2]) / (t[n - 1] - t[n - 2]),
            i => (y[i + 1] - y[i - 1]) / (t[i + 1] - t[i - 1]),
        })
        .collect()
}

/// A fitted discrete DMP.
#[derive(Debug, Clone, PartialEq)]
pub struct Dmp {
    cfg: DmpConfig,
    /// Demonstrated duration.
    pub duration: f64,
    /// Demonstrated start.
    pub start: Vec<f64>,
    /// Demonstrated goal.
    pub goal: Vec<f64>,
    centers: Vec<f64>,
    widths: Vec<f64>,
    /// Weights, `n_weights x dims`.
    pub weights: DMatrix<f64>,
}

impl Dmp {
    fn bases(cfg: &DmpConfig) -> (Vec<f64>, Vec<f64>) {
        let n = cfg.n_weights.max(1);
        let centers: Vec<f64> = (0..n)
            .map(|i| (-cfg.alpha_z * if n == 1 { 0.0 } else { i as f64 / (n - 1) as f64 }).exp())
            .collect();
        let mut widths = Vec::with_capacity(n);
        for i in 0..n {
            let d = if n == 1 { 1.0 } else if i + 1 < n { centers[i + 1] - centers[i] } else { centers[i] - centers[i - 1] };
            widths.push(-(0.8f64.ln()) / (d * d));
        }
        (centers, widths)
    }

    /// Normalized, phase-weighted basis activations at phase `z`.
    fn features(&self, z: f64, out: &mut [f64]) {
        let mut sum = 0.0;
        for (i, o) in out.iter_mut().enumerate() {
            let d = z - self.centers[i];
            *o = (-self.widths[i] * d * d).exp();
            sum += *o;
        }
        let s = z / sum.max(1e-300);
        out.iter_mut().for_each(|o| *o *= s);
    }

    /// Fits a DMP to one demonstration: `y[k]` is the `dims`-vector at time `t[k]`.
    pub fn imitate(cfg: &DmpConfig, t: &[f64], y: &[Vec<f64>]) -> Result<Self, DmpError> {
        let n = t.len();
        if n < 3 || y.len() != n {
            return Err(DmpError::BadDemo(format!("need at least 3 samples with times ({} times, {} samples)", n, y.len())));
        }
        let dims = y[0].len();
        if dims == 0 || y.iter().any(|v| v.len() != dims) {
            return Err(DmpError::BadDemo("samples must all have the same, non-zero length".into()));
        }
        if t.windows(2).any(|w| w[1] <= w[0]) || t.iter().chain(y.iter().flatten()).any(|x| !x.is_finite()) {
            return Err(DmpError::BadDemo("times must increase and every value must be finite".into()));
        }
        let duration = t[n - 1] - t[0];
        let (centers, widths) = Self::bases(cfg);
        let mut dmp = Dmp {
            cfg: cfg.clone(),
            duration,
            start: y[0].clone(),
            goal: y[n - 1].clone(),
            centers,
            widths,
            weights: DMatrix::zeros(cfg.n_weights.max(1), dims),
        };
        let tt: Vec<f64> = t.iter().map(|x| x - t[0]).collect();
        let k = dmp.centers.len();
        let mut phi = DMatrix::zeros(n, k);
        let mut row = vec![0.0; k];
        for (r, &ti) in tt.iter().enumerate() {
            dmp.features((-cfg.alpha_z * ti / duration).exp(), &mut row);
            for (c, v) in row.iter().enumerate() {
                phi[(r, c)] = *v;
            }
        }
        let a = phi.transpose() * &phi + DMatrix::identity(k, k) * cfg.ridge;
        let chol = a.clone().cholesky();
        let big_t = duration;
        for d in 0..dims {
            let yd: Vec<f64> = y.iter().map(|v| v[d]).collect();
            let v = gradient(&tt, &yd);
            let acc = gradient(&tt, &v);
            let amp = dmp.goal[d] - dmp.start[d];
            let scale = match cfg.scale {
                ForcingScale::Lecture => 1.0,
                ForcingScale::GoalScaled => {
                    if amp.abs() < 1e-9 {
                        1e-9f64.copysign(amp)
                    } else {
                        amp
                    }
                }
            };
            let f = DVector::from_iterator(
                n,
                (0..n).map(|i| {
                    (big_t * big_t * acc[i] - cfg.alpha_y * (cfg.beta_y * (dmp.goal[d] - yd[i]) - big_t * v[i])) / scale
                }),
            );
            let rhs = phi.transpose() * f;
            let w = match &chol {
                Some(c) => c.solve(&rhs),
                None => a.clone().svd(true, true).solve(&rhs, 1e-12).map_err(|e| DmpError::BadDemo(e.to_string()))?,
            };
            dmp.weights.set_column(d, &w);
        }
        Ok(dmp)
    }

    /// The configuration it was fitted with.
    pub fn config(&self) -> &DmpConfig {
        &self.cfg
    }

    /// Acceleration of the transformation system.
    fn accel(&self, duration: f64, t: f64, y: &[f64], v: &[f64], start: &[f64], goal: &[f64], feat: &mut [f64], out: &mut [f64]) {
        let z = (-self.cfg.alpha_z * t / duration).exp();
        self.features(z, feat);
        for d in 0..y.len() {
            let mut f: f64 = feat.iter().enumerate().map(|(i, p)| p * self.weights[(i, d)]).sum();
            if self.cfg.scale == ForcingScale::GoalScaled {
                f *= goal[d] - start[d];
            }
            out[d] = (self.cfg.alpha_y * (self.cfg.beta_y * (goal[d] - y[d]) - duration * v[d]) + f) / (duration * duration);
        }
    }

    /// Rolls out from `start` (at rest) towards `goal` at speed `tau` (2 = twice as fast),
    /// returning the positions at `times` (seconds from the start, increasing).
    pub fn rollout(&self, times: &[f64], start: &[f64], goal: &[f64], tau: f64) -> Vec<Vec<f64>> {
        let dims = start.len();
        let duration = self.duration / tau.max(1e-9);
        let h = self.cfg.int_dt;
        let mut y = start.to_vec();
        let mut v = vec![0.0; dims];
        let mut feat = vec![0.0; self.centers.len()];
        let (mut k1, mut k2, mut k3, mut k4) = (vec![0.0; dims], vec![0.0; dims], vec![0.0; dims], vec![0.0; dims]);
        let (mut ys, mut vs) = (vec![0.0; dims], vec![0.0; dims]);
        let mut out = Vec::with_capacity(times.len());
        let mut t = 0.0;
        for &target in times {
            while t + 0.5 * h < target {
                let step = h.min(target - t).max(h * 1e-3);
                match self.cfg.integrator {
                    Integrator::Euler => {
                        self.accel(duration, t, &y, &v, start, goal, &mut feat, &mut k1);
                        for d in 0..dims {
                            v[d] += step * k1[d];
                            y[d] += step * v[d];
                        }
                    }
                    Integrator::Rk4 => {
                        // State (y, v): y' = v, v' = a(t, y, v).
                        self.accel(duration, t, &y, &v, start, goal, &mut feat, &mut k1);
                        for d in 0..dims {
                            ys[d] = y[d] + 0.5 * step * v[d];
                            vs[d] = v[d] + 0.5 * step * k1[d];
                        }
                        let v2 = vs.clone();
                        self.accel(duration, t + 0.5 * step, &ys, &vs, start, goal, &mut feat, &mut k2);
                        for d in 0..dims {
                            ys[d] = y[d] + 0.5 * step * v2[d];
                            vs[d] = v[d] + 0.5 * step * k2[d];
                        }
                        let v3 = vs.clone();
                        self.accel(duration, t + 0.5 * step, &ys, &vs, start, goal, &mut feat, &mut k3);
                        for d in 0..dims {
                            ys[d] = y[d] + step * v3[d];
                            vs[d] = v[d] + step * k3[d];
                        }
                        let v4 = vs.clone();
                        self.accel(duration, t + step, &ys, &vs, start, goal, &mut feat, &mut k4);
                        for d in 0..dims {
                            y[d] += step / 6.0 * (v[d] + 2.0 * v2[d] + 2.0 * v3[d] + v4[d]);
                            v[d] += step / 6.0 * (k1[d] + 2.0 * k2[d] + 2.0 * k3[d] + k4[d]);
                        }
                    }
                }
                t += step;
            }
            out.push(y.clone());
        }
        out
    }
}

/// A rhythmic DMP: periodic phase `phi = 2 pi t / period`, von Mises bases
/// `psi_i = exp(h (cos(phi - c_i) - 1))`, forcing `f = sum psi_i w_i / sum psi_j`, oscillating
/// around the anchor `g` (the demonstration's mean).
#[derive(Debug, Clone, PartialEq)]
pub struct RhythmicDmp {
    cfg: DmpConfig,
    /// Period in seconds.
    pub period: f64,
    /// Anchor (mean of the demonstration).
    pub anchor: Vec<f64>,
    centers: Vec<f64>,
    width: f64,
    /// Weights, `n_weights x dims`.
    pub weights: DMatrix<f64>,
}

impl RhythmicDmp {
    fn features(&self, phi: f64, out: &mut [f64]) {
        let mut sum = 0.0;
        for (i, o) in out.iter_mut().enumerate() {
            *o = (self.width * ((phi - self.centers[i]).cos() - 1.0)).exp();
            sum += *o;
        }
        out.iter_mut().for_each(|o| *o /= sum.max(1e-300));
    }

    /// Fits one period of a periodic demonstration sampled at `t` (spanning `period`).
    pub fn imitate(cfg: &DmpConfig, t: &[f64], y: &[Vec<f64>], period: f64) -> Result<Self, DmpError> {
        let n = t.len();
        if n < 3 || y.len() != n || period <= 0.0 {
            return Err(DmpError::BadDemo("need at least 3 samples and a positive period".into()));
        }
        let dims = y[0].len();
        let k = cfg.n_weights.max(1);
        let anchor: Vec<f64> = (0..dims).map(|d| y.iter().map(|v| v[d]).sum::<f64>() / n as f64).collect();
        let centers = (0..k).map(|i| 2.0 * std::f64::consts::PI * i as f64 / k as f64).collect();
        let width = 2.5 * k as f64;
        let mut dmp = RhythmicDmp { cfg: cfg.clone(), period, anchor, centers, width, weights: DMatrix::zeros(k, dims) };
        let tt: Vec<f64> = t.iter().map(|x| x - t[0]).collect();
        let tau = period / (2.0 * std::f64::consts::PI);
        let mut phi_m = DMatrix::zeros(n, k);
        let mut row = vec![0.0; k];
        for (r, &ti) in tt.iter().enumerate() {
            dmp.features(ti / tau, &mut row);
            for (c, v) in row.iter().enumerate() {
                phi_m[(r, c)] = *v;
            }
        }
        let a = phi_m.transpose() * &phi_m + DMatrix::identity(k, k) * cfg.ridge;
        let chol = a.clone().cholesky().ok_or_else(|| DmpError::BadDemo("singular basis matrix".into()))?;
        for d in 0..dims {
            let yd: Vec<f64> = y.iter().map(|v| v[d]).collect();
            let v = gradient(&tt, &yd);
            let acc = gradient(&tt, &v);
            let f = DVector::from_iterator(
                n,
                (0..n).map(|i| tau * tau * acc[i] - cfg.alpha_y * (cfg.beta_y * (dmp.anchor[d] - yd[i]) - tau * v[i])),
            );
            dmp.weights.set_column(d, &chol.solve(&(phi_m.transpose() * f)));
        }
        Ok(dmp)
    }

    /// Rolls out from `start` with velocity `start_vel`, returning positions at `times`.
    pub fn rollout(&self, times: &[f64], start: &[f64], start_vel: &[f64]) -> Vec<Vec<f64>> {
        let dims = start.len();
        let tau = self.period / (2.0 * std::f64::consts::PI);
        let h = self.cfg.int_dt;
        let (mut y, mut v) = (start.to_vec(), start_vel.to_vec());
        let mut feat = vec![0.0; self.centers.len()];
        let mut out = Vec::with_capacity(times.len());
        let mut t = 0.0;
        for &target in times {
            while t + 0.5 * h < target {
                let step = h.min(target - t).max(h * 1e-3);
                self.features(t / tau, &mut feat);
                for d in 0..dims {
                    let f: f64 = feat.iter().enumerate().map(|(i, p)| p * self.weights[(i, d)]).sum();
                    let a = (self.cfg.alpha_y * (self.cfg.beta_y * (self.anchor[d] - y[d]) - tau * v[d]) + f) / (tau * tau);
                    v[d] += step * a;
                    y[d] += step * v[d];
                }
                t += step;
            }
            out.push(y.clone());
        }
        out
    }
}

/// Root mean squared error over every coordinate of two equally long trajectories.
pub fn rmse(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for (x, y) in a.iter().zip(b) {
        for (p, q) in x.iter().zip(y) {
            s += (p - q) * (p - q);
            n += 1;
        }
    }
    (s / n.max(1) as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn demo() -> (Vec<f64>, Vec<Vec<f64>>) {
        let t: Vec<f64> = (0..200).map(|i| i as f64 * 0.01).collect();
        let y = t
            .iter()
            .map(|&s| {
                let u = s / 1.99;
                let smooth = u * u * (3.0 - 2.0 * u);
                vec![2.0 * smooth + 0.3 * (std::f64::consts::PI * u).sin(), -1.0 + smooth]
            })
            .collect();
        (t, y)
    }

    #[test]
    fn reproduces_the_demonstration_and_reaches_the_goal() {
        let (t, y) = demo();
        for integrator in [Integrator::Euler, Integrator::Rk4] {
            for scale in [ForcingScale::Lecture, ForcingScale::GoalScaled] {
                let cfg = DmpConfig { n_weights: 30, integrator, scale, ..DmpConfig::default() };
                let dmp = Dmp::imitate(&cfg, &t, &y).expect("fits");
                let out = dmp.rollout(&t, &dmp.start, &dmp.goal, 1.0);
                let e = rmse(&out, &y);
                assert!(e < 0.02, "{integrator:?} {scale:?}: rmse {e}");
                // Run on past the end: it settles at the goal.
                let later = dmp.rollout(&[4.0], &dmp.start, &dmp.goal, 1.0);
                assert!((later[0][0] - 2.0).abs() < 1e-2 && (later[0][1] - 0.0).abs() < 1e-2, "{later:?}");
            }
        }
    }

    #[test]
    fn more_weights_fit_better() {
        let (t, y) = demo();
        let err = |n| {
            let dmp = Dmp::imitate(&DmpConfig { n_weights: n, ..DmpConfig::default() }, &t, &y).expect("fits");
            rmse(&dmp.rollout(&t, &dmp.start, &dmp.goal, 1.0), &y)
        };
        assert!(err(5) > err(20), "{} vs {}", err(5), err(20));
    }

    #[test]
    fn new_goal_new_start_and_temporal_scaling() {
        let (t, y) = demo();
        let dmp = Dmp::imitate(&DmpConfig { n_weights: 30, ..DmpConfig::default() }, &t, &y).expect("fits");
        let goal = vec![3.0, 1.0];
        let out = dmp.rollout(&[6.0], &[0.5, -2.0], &goal, 1.0);
        assert!((out[0][0] - 3.0).abs() < 1e-2 && (out[0][1] - 1.0).abs() < 1e-2, "{out:?}");
        // Twice as fast: the point reached at t is the one normally reached at 2t.
        let normal = dmp.rollout(&[1.0], &dmp.start, &dmp.goal, 1.0);
        let fast = dmp.rollout(&[0.5], &dmp.start, &dmp.goal, 2.0);
        for d in 0..2 {
            assert!((normal[0][d] - fast[0][d]).abs() < 1e-2, "{normal:?} vs {fast:?}");
        }
        // The goal-scaled variant stretches the shape with the amplitude.
        let cfg = DmpConfig { n_weights: 30, scale: ForcingScale::GoalScaled, ..DmpConfig::default() };
        let g = Dmp::imitate(&cfg, &t, &y).expect("fits");
        let doubled: Vec<f64> = g.goal.iter().zip(&g.start).map(|(g, s)| s + 2.0 * (g - s)).collect();
        let a = g.rollout(&t, &g.start, &doubled, 1.0);
        let b = g.rollout(&t, &g.start, &g.goal, 1.0);
        // The system is linear in y - y0 when f scales with g - y0: twice the amplitude gives
        // exactly twice the excursion, all along the way.
        for k in (0..t.len()).step_by(10) {
            for d in 0..2 {
                let expect = g.start[d] + 2.0 * (b[k][d] - g.start[d]);
                assert!((a[k][d] - expect).abs() < 1e-9, "sample {k} dim {d}: {} vs {expect}", a[k][d]);
            }
        }
        // Without the scaling a new goal is reached but the shape is not stretched.
        let l = dmp.rollout(&t, &dmp.start, &doubled, 1.0);
        assert!((l[100][0] - a[100][0]).abs() > 0.1);
    }

    #[test]
    fn rhythmic_dmp_follows_a_periodic_demo() {
        let period = 1.0;
        let t: Vec<f64> = (0..100).map(|i| i as f64 * 0.01).collect();
        let f = |s: f64| vec![(2.0 * std::f64::consts::PI * s).sin() + 0.3 * (4.0 * std::f64::consts::PI * s).cos()];
        let y: Vec<Vec<f64>> = t.iter().map(|&s| f(s)).collect();
        let dmp = RhythmicDmp::imitate(&DmpConfig { n_weights: 25, ..DmpConfig::default() }, &t, &y, period).expect("fits");
        // Start on the demo's state and roll out three periods: it keeps tracing the cycle.
        let v0 = vec![(f(0.001)[0] - f(0.0)[0]) / 0.001];
        let times: Vec<f64> = (0..300).map(|i| i as f64 * 0.01).collect();
        let out = dmp.rollout(&times, &y[0], &v0);
        let want: Vec<Vec<f64>> = times.iter().map(|&s| f(s)).collect();
        let e = rmse(&out[200..], &want[200..]);
        assert!(e < 0.1, "third period rmse {e}");
    }

    #[test]
    fn bad_demonstrations_are_errors() {
        let cfg = DmpConfig::default();
        assert!(Dmp::imitate(&cfg, &[0.0, 1.0], &[vec![0.0], vec![1.0]]).is_err());
        assert!(Dmp::imitate(&cfg, &[0.0, 1.0, 0.5], &[vec![0.0], vec![1.0], vec![2.0]]).is_err());
        assert!(Dmp::imitate(&cfg, &[0.0, 1.0, 2.0], &[vec![0.0], vec![f64::NAN], vec![2.0]]).is_err());
    }

    #[test]
    fn gradient_is_exact_on_quadratics() {
        let t: Vec<f64> = (0..10).map(|i| i as f64 * 0.5).collect();
        let y: Vec<f64> = t.iter().map(|s| s * s).collect();
        let g = gradient(&t, &y);
        for i in 1..9 {
            assert!((g[i] - 2.0 * t[i]).abs() < 1e-9);
        }
    }
}
