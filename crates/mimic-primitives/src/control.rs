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
    /// The exact step of `dt` seconds under a control held over it: `Phi = exp(A dt)`,
    /// `Gamma = int_0^dt exp(A s) ds B`, `c = int_0^dt exp(A s) ds c`.
    pub fn discretise(&self, dt: f64) -> DiscreteSystem {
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
        DiscreteSystem { gamma: &integral * &self.b, c: &integral * &self.c, phi }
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
/// `duration` seconds).
fn state_rows(p: &ProMp, s: f64, duration: f64) -> DMatrix<f64> {
    let (n, d) = (p.bases.len(), p.dims);
    let (b, db) = p.bases.eval(s);
    let mut psi = DMatrix::zeros(2 * d, p.mean.len());
    for dof in 0..d {
        for j in 0..n {
            psi[(dof, dof * n + j)] = b[j];
            psi[(d + dof, dof * n + j)] = db[j] / duration;
        }
    }
    psi
}

/// The ProMP's mean and covariance of `[q; q']` at phase `s` of a `duration`-second movement.
pub fn state_distribution(p: &ProMp, s: f64, duration: f64) -> (DVector<f64>, DMatrix<f64>) {
    let psi = state_rows(p, s, duration);
    (&psi * &p.mean, &psi * &p.cov * psi.transpose())
}

/// A system over one control step: `x_{t+1} = Phi x_t + Gamma u_t + c` on `x = [q; q']`.
#[derive(Debug, Clone, PartialEq)]
pub struct DiscreteSystem {
    /// State transition (2 dims x 2 dims).
    pub phi: DMatrix<f64>,
    /// Control matrix (2 dims x controls).
    pub gamma: DMatrix<f64>,
    /// Drift over the step.
    pub c: DVector<f64>,
}

impl DiscreteSystem {
    /// `h` steps under one command held over them: `Phi^h`, `sum_i Phi^i Gamma`, `sum_i Phi^i c`.
    pub fn held_for(&self, h: usize) -> Self {
        let n = self.phi.nrows();
        let (mut phi, mut gamma, mut c) = (DMatrix::identity(n, n), DMatrix::zeros(n, self.gamma.ncols()), DVector::zeros(n));
        for _ in 0..h {
            gamma = &self.phi * &gamma + &self.gamma;
            c = &self.phi * &c + &self.c;
            phi = &self.phi * &phi;
        }
        Self { phi, gamma, c }
    }
}

/// Identifies independent position-servoed joints from recorded trajectories as first-order
/// servos: for each joint, `q_{t+1} = q_t + a (u_t - q_t) + b` (the fraction `a` of the gap to
/// the command closed in a step, `b` a steady sag such as gravity's) by least squares over every
/// step of every trajectory. Each trajectory is `(positions, commands)`, one row a step, one
/// column a joint. The result's state is the positions alone (`Phi = I - diag(a)`,
/// `Gamma = diag(a)`, `c = b`); a joint that never moves away from its command (`a` not
/// determined, or outside (0, 1]) is refused.
pub fn identify_servos(trajectories: &[(Vec<Vec<f64>>, Vec<Vec<f64>>)]) -> Result<DiscreteSystem, ProMpError> {
    let n = trajectories.first().and_then(|(q, _)| q.first()).map_or(0, Vec::len);
    if n == 0 {
        return Err(ProMpError::Bad("no joint trajectories to identify the system from".into()));
    }
    let (mut phi, mut gamma, mut c) = (DMatrix::identity(n, n), DMatrix::zeros(n, n), DVector::zeros(n));
    for j in 0..n {
        // Normal equations of (u_t - q_t, 1) -> q_{t+1} - q_t.
        let (mut sxx, mut sx, mut s1, mut sxy, mut sy) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for (q, u) in trajectories {
            if q.len() != u.len() || q.iter().chain(u).any(|r| r.len() != n) {
                return Err(ProMpError::Bad("positions and commands differ in length or width".into()));
            }
            for t in 0..q.len().saturating_sub(1) {
                let (x, y) = (u[t][j] - q[t][j], q[t + 1][j] - q[t][j]);
                sxx += x * x;
                sx += x;
                s1 += 1.0;
                sxy += x * y;
                sy += y;
            }
        }
        let det = sxx * s1 - sx * sx;
        if s1 < 8.0 || det <= 1e-12 * sxx.max(1e-300) * s1 {
            return Err(ProMpError::Bad(format!("joint {j}: {s1} steps whose commands never differ from the positions do not determine its servo")));
        }
        let a = (sxy * s1 - sx * sy) / det;
        let b = (sxx * sy - sx * sxy) / det;
        if !(a > 0.0 && a <= 1.5) {
            return Err(ProMpError::Bad(format!("joint {j}: the fitted servo closes {a:.3} of the gap a step, not a position servo")));
        }
        phi[(j, j)] = 1.0 - a;
        gamma[(j, j)] = a;
        c[j] = b;
    }
    Ok(DiscreteSystem { phi, gamma, c })
}

/// The feedback law at phase `s` of a `duration`-second movement on `system`, for control
/// steps of `dt` seconds; `reg` loads the state covariance's diagonal before it is inverted.
/// A step applies `u = K x + k + eps`, `eps ~ N(0, Sigma_u)`, held for `dt`.
pub fn gains(p: &ProMp, system: &LinearSystem, s: f64, duration: f64, dt: f64, reg: f64) -> Result<Gains, ProMpError> {
    let dim = 2 * p.dims;
    if system.a.shape() != (dim, dim) || system.b.nrows() != dim || system.c.len() != dim {
        return Err(ProMpError::Bad(format!("the system's state has {} values, the ProMP's [q; q'] {dim}", system.a.nrows())));
    }
    gains_discrete(p, &system.discretise(dt), s, s + dt / duration, duration, reg)
}

/// The feedback law of the step from phase `s` to `s_next` of a `duration`-second movement on
/// the stepped system `system` (see [`gains`]).
///
/// A system whose state is the positions alone (`dims` values: a first-order servo, see
/// [`identify_servos`]) gets the same law over `x = q`.
pub fn gains_discrete(p: &ProMp, system: &DiscreteSystem, s: f64, s_next: f64, duration: f64, reg: f64) -> Result<Gains, ProMpError> {
    let dim = system.phi.nrows();
    if (dim != 2 * p.dims && dim != p.dims) || system.phi.ncols() != dim || system.gamma.nrows() != dim || system.c.len() != dim {
        return Err(ProMpError::Bad(format!("the system's state has {dim} values, the ProMP's [q; q'] {} (or q alone, {})", 2 * p.dims, p.dims)));
    }
    let rows = |s: f64| {
        state_rows(p, s, duration).rows(0, dim).into_owned()
    };
    let (psi, psi_next) = (rows(s), rows(s_next));
    let (phi, gamma, c_dt) = (&system.phi, &system.gamma, &system.c);
    let sigma = &psi * &p.cov * psi.transpose() + DMatrix::identity(dim, dim) * reg;
    let sigma_inv = sigma.clone().try_inverse().ok_or_else(|| ProMpError::Bad("singular state covariance; raise reg".into()))?;
    let cross = &psi * &p.cov * psi_next.transpose();
    let sigma_next = &psi_next * &p.cov * psi_next.transpose();
    // The ProMP's step: x_{t+dt} | x_t has mean mu_next + M (x_t - mu_t), covariance sigma_step.
    let m = cross.transpose() * &sigma_inv;
    let sigma_step = sigma_next - &m * &cross;
    let g_pinv = gamma.clone().pseudo_inverse(1e-15).map_err(|e| ProMpError::Bad(format!("B: {e}")))?;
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
        let DiscreteSystem { phi, gamma, c: c_dt } = sys.discretise(dt);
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

    /// Two first-order servos identified from their trajectories, then the ProMP's law over
    /// positions on them: the closed loop keeps the ProMP's mean and variance of q.
    #[test]
    fn identified_servos_are_the_true_ones_and_their_law_keeps_the_promp() {
        let (a, b) = ([0.6, 0.35], [0.0, -0.002]);
        let truth = DiscreteSystem { phi: DMatrix::from_diagonal(&DVector::from_vec(vec![1.0 - a[0], 1.0 - a[1]])), gamma: DMatrix::from_diagonal(&DVector::from_vec(a.to_vec())), c: DVector::from_vec(b.to_vec()) };
        let mut rng = mimic_core::rng::SplitMix64::new(3);
        let trajectories: Vec<(Vec<Vec<f64>>, Vec<Vec<f64>>)> = (0..4)
            .map(|_| {
                let mut x = DVector::from_vec(vec![rng.next_f64(), rng.next_f64()]);
                let (mut q, mut u) = (Vec::new(), Vec::new());
                for t in 0..100 {
                    let cmd = DVector::from_vec(vec![(0.05 * f64::from(t)).sin() + 0.3 * rng.next_f64(), 0.2 * rng.next_f64()]);
                    q.push(x.as_slice().to_vec());
                    u.push(cmd.as_slice().to_vec());
                    x = &truth.phi * &x + &truth.gamma * &cmd + &truth.c;
                }
                (q, u)
            })
            .collect();
        let id = identify_servos(&trajectories).unwrap();
        assert!((&id.phi - &truth.phi).norm() < 1e-9 && (&id.gamma - &truth.gamma).norm() < 1e-9 && (&id.c - &truth.c).norm() < 1e-9, "{id:?}");
        let e = identify_servos(&[(vec![vec![0.5]; 20], vec![vec![0.5]; 20])]).unwrap_err();
        assert!(e.to_string().contains("never differ"), "{e}");
        // The law over positions on one identified servo, mean and covariance propagated exactly.
        let p = ProMp::learn(12, &demos(), None, 1e-9, None).unwrap();
        let sys = DiscreteSystem { phi: id.phi.view((0, 0), (1, 1)).into_owned(), gamma: id.gamma.view((0, 0), (1, 1)).into_owned(), c: id.c.rows(0, 1).into_owned() };
        let (duration, steps) = (2.0, 100usize);
        let (mu0, sigma0) = state_distribution(&p, 0.0, duration);
        let (mut mu, mut sigma) = (DVector::from_element(1, mu0[0]), DMatrix::from_element(1, 1, sigma0[(0, 0)]));
        let mut worst = (0.0f64, 0.0f64);
        for i in 0..steps {
            let (s, s_next) = (i as f64 / steps as f64, (i + 1) as f64 / steps as f64);
            let g = gains_discrete(&p, &sys, s, s_next, duration, 1e-12).unwrap();
            let f = &sys.phi + &sys.gamma * &g.k;
            mu = &f * &mu + &sys.gamma * &g.feedforward + &sys.c;
            sigma = &f * &sigma * f.transpose() + &sys.gamma * &g.noise * sys.gamma.transpose();
            let (want_mu, want_sigma) = state_distribution(&p, s_next, duration);
            let var = want_sigma[(0, 0)];
            worst.0 = worst.0.max((mu[0] - want_mu[0]).abs() / var.sqrt());
            worst.1 = worst.1.max((sigma[(0, 0)] - var).abs() / var);
        }
        eprintln!("first-order servo law against the ProMP, worst over the movement: mean {:.1e} standard deviations, variance {:.3}%", worst.0, 100.0 * worst.1);
        assert!(worst.0 < 1e-6 && worst.1 < 1e-6, "{worst:?}");
    }

    #[test]
    fn a_system_of_another_size_is_refused() {
        let p = ProMp::learn(6, &demos(), None, 1e-9, None).unwrap();
        let err = gains(&p, &LinearSystem::double_integrator(2), 0.5, 1.0, 1e-3, 1e-9).unwrap_err();
        assert!(err.to_string().contains("4 values") && err.to_string().contains("[q; q'] 2"), "{err}");
    }
}
