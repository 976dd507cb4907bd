//! The ProMP as a controller: a time-varying stochastic feedback law `u = K_t x + k_t + eps`,
//! `eps ~ N(0, Sigma_u / dt)`, whose closed loop on a linear(ised) system
//! `x' = A x + B u + c` reproduces the ProMP's distribution over states `x = [q; q']`: the mean
//! and the covariance of the closed loop follow the ProMP's at every time (Paraschos et al.,
//! "Probabilistic Movement Primitives", 2013: match the derivatives of mean and covariance).
//!
//! The gains are those of the control step `dt` the robot runs. The system is discretised
//! exactly over the step (`x_{t+dt} = Phi x_t + Gamma u_t + c_dt`, a zero-order hold); with
//! `Psi_t` the basis rows of `[q; q']`, `Sigma_t = Psi_t Sigma_w Psi_t^T` and `C = Psi_t Sigma_w
//! Psi_{t+dt}^T` the covariance between the states at `t` and `t + dt`, one step of the closed
//! loop must carry `x_t` to the ProMP's `x_{t+dt} | x_t`, whose mean is `mu_{t+dt} + M (x_t -
//! mu_t)` with `M = C^T Sigma_t^-1` and whose covariance is `Sigma_{t+dt} - M C`:
//! `Phi + Gamma K = M`, `Gamma k + c_dt = mu_{t+dt} - M mu_t`, `Gamma Sigma_u Gamma^T =
//! Sigma_{t+dt} - M C` (`Sigma_u` the covariance of the step's control noise). As `dt` goes to
//! 0 this is the lecture's continuous law (match the derivatives of mean and covariance).
//! `Gamma`'s pseudo-inverse solves for `K`, `k` and `Sigma_u` in least squares.

use nalgebra::{DMatrix, DVector};

use crate::promp::{ProMp, ProMpError};

/// The feedback law of one control step.
#[derive(Debug, Clone, PartialEq)]
pub struct Gains {
    /// Feedback gain on `[q; q']` (controls x 2 dims).
    pub k: DMatrix<f64>,
    /// Feed-forward term.
    pub feedforward: DVector<f64>,
    /// Covariance of the step's control noise (`Sigma_u`).
    pub noise: DMatrix<f64>,
}

/// A linear(ised) system `x' = A x + B u + c` on `x = [q; q']`.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearSystem {
    /// State matrix (2 dims x 2 dims).
    pub a: DMatrix<f64>,
    /// Control matrix (2 dims x controls).
    pub b: DMatrix<f64>,
    /// Drift.
    pub c: DVector<f64>,
}

impl LinearSystem {
    /// The exact step of `dt` seconds under a control held over it: `(Phi, Gamma, c_dt)` with
    /// `Phi = exp(A dt)`, `Gamma = int_0^dt exp(A s) ds B`, `c_dt = int_0^dt exp(A s) ds c`.
    pub fn step(&self, dt: f64) -> (DMatrix<f64>, DMatrix<f64>, DVector<f64>) {
        let n = self.a.nrows();
        let (mut phi, mut integral) = (DMatrix::identity(n, n), DMatrix::identity(n, n) * dt);
        let mut term = DMatrix::identity(n, n);
        for i in 1..30 {
            term = &term * &self.a * (dt / f64::from(i));
            phi += &term;
            integral += &term * (dt / f64::from(i + 1));
            if term.norm() < 1e-18 {
                break;
            }
        }
        (phi, &integral * &self.b, &integral * &self.c)
    }

    /// `dims` independent double integrators: `q'' = u`.
    pub fn double_integrator(dims: usize) -> Self {
        let mut a = DMatrix::zeros(2 * dims, 2 * dims);
        let mut b = DMatrix::zeros(2 * dims, dims);
        for d in 0..dims {
            a[(d, dims + d)] = 1.0;
            b[(dims + d, d)] = 1.0;
        }
        Self { a, b, c: DVector::zeros(2 * dims) }
    }
}

/// Rows of `[q; q']` at phase `s` over the ProMP's weights (time derivatives for a movement of
/// `duration` seconds), and their time derivative.
fn state_rows(p: &ProMp, s: f64, duration: f64) -> (DMatrix<f64>, DMatrix<f64>) {
    let (n, d) = (p.bases.len(), p.dims);
    let h = 1e-5;
    let (b, db) = p.bases.eval(s);
    let (_, db_hi) = p.bases.eval(s + h);
    let (_, db_lo) = p.bases.eval(s - h);
    let mut psi = DMatrix::zeros(2 * d, p.mean.len());
    let mut dpsi = DMatrix::zeros(2 * d, p.mean.len());
    for dof in 0..d {
        for j in 0..n {
            let ddb = (db_hi[j] - db_lo[j]) / (2.0 * h);
            psi[(dof, dof * n + j)] = b[j];
            psi[(d + dof, dof * n + j)] = db[j] / duration;
            dpsi[(dof, dof * n + j)] = db[j] / duration;
            dpsi[(d + dof, dof * n + j)] = ddb / (duration * duration);
        }
    }
    (psi, dpsi)
}

/// The ProMP's mean and covariance of `[q; q']` at phase `s` of a `duration`-second movement.
pub fn state_distribution(p: &ProMp, s: f64, duration: f64) -> (DVector<f64>, DMatrix<f64>) {
    let (psi, _) = state_rows(p, s, duration);
    (&psi * &p.mean, &psi * &p.cov * psi.transpose())
}

/// The feedback law at phase `s` of a `duration`-second movement on `system`, for control
/// steps of `dt` seconds; `reg` loads the state covariance's diagonal before it is inverted.
/// A step applies `u = K x + k + eps`, `eps ~ N(0, Sigma_u)`, held for `dt`.
pub fn gains(p: &ProMp, system: &LinearSystem, s: f64, duration: f64, dt: f64, reg: f64) -> Result<Gains, ProMpError> {
    let dim = 2 * p.dims;
    if system.a.shape() != (dim, dim) || system.b.nrows() != dim || system.c.len() != dim {
        return Err(ProMpError::Bad(format!("the system's state has {} values, the ProMP's [q; q'] {dim}", system.a.nrows())));
    }
    let (psi, _) = state_rows(p, s, duration);
    let (psi_next, _) = state_rows(p, s + dt / duration, duration);
    let (phi, gamma, c_dt) = system.step(dt);
    let sigma = &psi * &p.cov * psi.transpose() + DMatrix::identity(dim, dim) * reg;
    let sigma_inv = sigma.clone().try_inverse().ok_or_else(|| ProMpError::Bad("singular state covariance; raise reg".into()))?;
    let cross = &psi * &p.cov * psi_next.transpose();
    let sigma_next = &psi_next * &p.cov * psi_next.transpose();
    // The ProMP's step: x_{t+dt} | x_t has mean mu_next + M (x_t - mu_t), covariance sigma_step.
    let m = cross.transpose() * &sigma_inv;
    let sigma_step = sigma_next - &m * &cross;
    let g_pinv = gamma.pseudo_inverse(1e-15).map_err(|e| ProMpError::Bad(format!("B: {e}")))?;
    let k = &g_pinv * (&m - phi);
    let (mu, mu_next) = (&psi * &p.mean, &psi_next * &p.mean);
    let feedforward = &g_pinv * (mu_next - &m * &mu - c_dt);
    let noise = &g_pinv * &sigma_step * g_pinv.transpose();
    Ok(Gains { k, feedforward, noise: (&noise + noise.transpose()) * 0.5 })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Demos of a 1-DoF reach with varying amplitude and speed.
    fn demos() -> Vec<(Vec<f64>, Vec<Vec<f64>>)> {
        let mut rng = mimic_core::rng::SplitMix64::new(7);
        (0..30)
            .map(|_| {
                let (a, b) = (0.8 + 0.4 * rng.next_f64(), 0.3 * (rng.next_f64() - 0.5));
                let t: Vec<f64> = (0..101).map(|k| f64::from(k) / 100.0).collect();
                let y = t.iter().map(|&s| vec![a * (1.0 - (std::f64::consts::PI * s).cos()) / 2.0 + b * (2.0 * std::f64::consts::PI * s).sin() + 0.05 * b]).collect();
                (t, y)
            })
            .collect()
    }

    /// The closed loop of the feedback law on a double integrator, its mean and covariance
    /// propagated exactly step by step from the ProMP's start, keeps the ProMP's mean and
    /// variance of q.
    #[test]
    fn the_closed_loop_keeps_the_promps_mean_and_variance() {
        let p = ProMp::learn(12, &demos(), None, 1e-9, None).unwrap();
        let sys = LinearSystem::double_integrator(1);
        let (duration, dt) = (2.0, 1e-3);
        let steps = (duration / dt) as usize;
        let (phi, gamma, c_dt) = sys.step(dt);
        let (mut mu, mut sigma) = state_distribution(&p, 0.0, duration);
        let mut worst = (0.0f64, 0.0f64);
        for i in 0..steps {
            let s = i as f64 * dt / duration;
            let g = gains(&p, &sys, s, duration, dt, 1e-12).unwrap();
            let f = &phi + &gamma * &g.k;
            mu = &f * &mu + &gamma * &g.feedforward + &c_dt;
            sigma = &f * &sigma * f.transpose() + &gamma * &g.noise * gamma.transpose();
            if (i + 1) % 100 == 0 && i + 1 < steps {
                let (want_mu, want_sigma) = state_distribution(&p, (i + 1) as f64 * dt / duration, duration);
                let var = want_sigma[(0, 0)];
                worst.0 = worst.0.max((mu[0] - want_mu[0]).abs() / var.sqrt());
                worst.1 = worst.1.max((sigma[(0, 0)] - var).abs() / var);
            }
        }
        eprintln!("closed loop against the ProMP, worst over the movement: mean {:.1e} standard deviations, variance {:.3}%", worst.0, 100.0 * worst.1);
        assert!(worst.0 < 0.01, "mean off by {} standard deviations", worst.0);
        assert!(worst.1 < 0.01, "variance off by {:.1}%", 100.0 * worst.1);
    }

    #[test]
    fn a_system_of_another_size_is_refused() {
        let p = ProMp::learn(6, &demos(), None, 1e-9, None).unwrap();
        let err = gains(&p, &LinearSystem::double_integrator(2), 0.5, 1.0, 1e-3, 1e-9).unwrap_err();
        assert!(err.to_string().contains("4 values") && err.to_string().contains("[q; q'] 2"), "{err}");
    }
}
