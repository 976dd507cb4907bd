//! Dynamic movement primitives (Ijspeert, Nakanishi, Hoffmann, Pastor and Schaal 2013), discrete
//! and rhythmic, multi-DoF with a shared phase.
//!
//! Discrete: phase `z(t) = exp(-alpha_z t / T)` for a movement of duration `T`; transformation
//! system `T^2 y'' = alpha_y (beta_y (g - y) - T y') + f(z)`; forcing term
//! `f(z) = sum_i psi_i(z) w_i z / sum_j psi_j(z)` with Gaussian bases `psi_i = exp(-h_i (z - c_i)^2)`
//! centred evenly in time and overlapping their neighbours at 0.8. [`ForcingScale::GoalScaled`]
//! multiplies `f` by `(g - y0)` (the survey variant: the shape scales with the new goal);
//! [`ForcingScale::Lecture`] does not (the lecture formulation, and dfki movement_primitives').
//! Imitation: velocities and accelerations by finite differences (zero at the last sample unless
//! `final_rest` is off: the movement ends at rest on its goal), then ridge regression of the
//! forcing target on the normalized bases, one weight vector per DoF.
//! Defaults: `alpha_y = 25`, `beta_y = alpha_y / 4`, `alpha_z = -ln(0.01)` (the phase decays to 1%
//! at `T`), integration step 1 ms (Euler, RK4) or the output samples up to 10 ms (exact).

use std::cell::{Cell, RefCell};
use std::rc::Rc;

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
    /// Exact: the transformation system is linear in `(y, y')`, so its transition over a step is
    /// a matrix exponential; the forcing term is held first-order (linear) between steps of at
    /// most `hold_dt`, which are the requested output times when those are closer. No 1 ms
    /// substeps: one forcing evaluation per output sample.
    Exact,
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
    /// Integration step of [`Integrator::Euler`] and [`Integrator::Rk4`] in seconds.
    pub int_dt: f64,
    /// Longest step of [`Integrator::Exact`] in seconds.
    pub hold_dt: f64,
    /// Forcing-term formulation.
    pub scale: ForcingScale,
    /// The demonstration ends at rest: its last velocity and acceleration are fitted as zero
    /// (dfki movement_primitives' default). Turn off for demonstrations cut off mid-motion.
    pub final_rest: bool,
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
            hold_dt: 1e-2,
            scale: ForcingScale::Lecture,
            final_rest: true,
            integrator: Integrator::Euler,
        }
    }
}

/// Basis activations more than this exponent below the largest are taken as zero.
const NEGLIGIBLE_EXPONENT: f64 = 40.0;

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

/// Basis features over a grid of phases, stored banded: row `r` is non-zero only in
/// `bands[r].0..bands[r].1` of `values[r * k..(r + 1) * k]`.
#[derive(Debug)]
struct Design {
    k: usize,
    alpha_z: u64,
    phases: Vec<f64>,
    values: Vec<f64>,
    bands: Vec<(usize, usize)>,
    /// Cholesky factor of `Phi^T Phi + ridge I` for the ridge with these bits, once needed.
    normal: RefCell<Option<(u64, nalgebra::Cholesky<f64, nalgebra::Dyn>)>>,
}

impl Design {
    fn row(&self, r: usize) -> (usize, &[f64]) {
        let (lo, hi) = self.bands[r];
        (lo, &self.values[r * self.k + lo..r * self.k + hi])
    }
}

const DESIGN_CACHE_SIZE: usize = 4;

thread_local! {
    /// The last few designs this thread built: demonstrations sampled on the same normalized
    /// grid (a fixed rate and length, as LASA's and most recorded datasets are) share their
    /// basis features and the factor of their normal equations, so only the first pays for them.
    static DESIGNS: RefCell<Vec<Rc<Design>>> = const { RefCell::new(Vec::new()) };
    static DESIGN_CACHE: Cell<bool> = const { Cell::new(true) };
}

/// Turns the per-thread cache of basis features on or off (on by default). Results are the
/// same either way; off, every fit and rollout evaluates its bases afresh (what
/// `mimic primitives lasa --no-cache` measures).
pub fn set_design_cache(on: bool) {
    DESIGN_CACHE.with(|c| c.set(on));
    if !on {
        DESIGNS.with(|d| d.borrow_mut().clear());
    }
}

/// `points / duration`, where points that are evenly spaced from 0 (to 1e-9 of their span)
/// become exactly `i / (n - 1)` of their span: demonstrations recorded at a fixed rate then share
/// one grid of phases bit for bit, whatever rounding their time stamps carry.
fn normalized(points: &[f64], duration: f64) -> Vec<f64> {
    let n = points.len();
    let span = points[n - 1];
    let even = n > 1
        && points[0] == 0.0
        && span > 0.0
        && points.iter().enumerate().all(|(i, &p)| (p - span * i as f64 / (n - 1) as f64).abs() <= 1e-9 * span);
    if even {
        let scale = span / duration;
        (0..n).map(|i| i as f64 / (n - 1) as f64 * scale).collect()
    } else {
        points.iter().map(|p| p / duration).collect()
    }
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

    /// Normalized, phase-weighted basis activations at phase `z`; returns the range of
    /// indices outside which they are zero.
    ///
    /// Activations below `e^-40` of the largest are set to zero without evaluating them: the
    /// normalized features then differ from the full sum by under 1e-17 relative, and a phase
    /// only meets the dozen or so bases near it (neighbours overlap at 0.8, so the k-th
    /// neighbour weighs about 0.8^(k^2)).
    fn features(&self, z: f64, out: &mut [f64]) -> (usize, usize) {
        let mut amin = f64::INFINITY;
        for (i, o) in out.iter_mut().enumerate() {
            let d = z - self.centers[i];
            *o = self.widths[i] * d * d;
            amin = amin.min(*o);
        }
        let cut = amin + NEGLIGIBLE_EXPONENT;
        let (mut lo, mut hi, mut sum) = (out.len(), 0, 0.0);
        for (i, o) in out.iter_mut().enumerate() {
            if *o < cut {
                // Relative to the largest activation, so nothing underflows far from the centres.
                *o = (amin - *o).exp();
                sum += *o;
                lo = lo.min(i);
                hi = i + 1;
            } else {
                *o = 0.0;
            }
        }
        let s = z / sum;
        out[lo..hi].iter_mut().for_each(|o| *o *= s);
        (lo, hi)
    }

    /// The forcing term at phase `z`, per DoF, without the goal scaling.
    fn forcing(&self, z: f64, feat: &mut [f64], out: &mut [f64]) {
        let (lo, hi) = self.features(z, feat);
        for (d, o) in out.iter_mut().enumerate() {
            let w = self.weights.column(d);
            *o = (lo..hi).map(|i| feat[i] * w[i]).sum();
        }
    }

    /// The features at `phases`, from the cache when this grid was seen before.
    fn design(&self, phases: Vec<f64>) -> Rc<Design> {
        let (k, alpha_z) = (self.centers.len(), self.cfg.alpha_z.to_bits());
        let use_cache = DESIGN_CACHE.with(Cell::get);
        if use_cache {
            let hit = DESIGNS.with(|d| d.borrow().iter().find(|x| x.k == k && x.alpha_z == alpha_z && x.phases == phases).cloned());
            if let Some(x) = hit {
                return x;
            }
        }
        let mut values = vec![0.0; phases.len() * k];
        let mut bands = Vec::with_capacity(phases.len());
        for (r, &z) in phases.iter().enumerate() {
            bands.push(self.features(z, &mut values[r * k..(r + 1) * k]));
        }
        let x = Rc::new(Design { k, alpha_z, phases, values, bands, normal: RefCell::new(None) });
        if use_cache {
            DESIGNS.with(|d| {
                let mut d = d.borrow_mut();
                if d.len() == DESIGN_CACHE_SIZE {
                    d.remove(0);
                }
                d.push(x.clone());
            });
        }
        x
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
        let big_t = duration;
        // Forcing targets, per DoF.
        let mut targets = Vec::with_capacity(dims);
        for d in 0..dims {
            let yd: Vec<f64> = y.iter().map(|v| v[d]).collect();
            // A discrete DMP comes to rest at its goal: with `final_rest` the demonstration's last
            // velocity and acceleration are taken as zero, whatever the last difference says.
            let mut v = gradient(&tt, &yd);
            if cfg.final_rest {
                v[n - 1] = 0.0;
            }
            let mut acc = gradient(&tt, &v);
            if cfg.final_rest {
                acc[n - 1] = 0.0;
            }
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
            let g = dmp.goal[d];
            targets.push(
                (0..n)
                    .map(|i| (big_t * big_t * acc[i] - cfg.alpha_y * (cfg.beta_y * (g - yd[i]) - big_t * v[i])) / scale)
                    .collect::<Vec<f64>>(),
            );
        }
        // Normal equations of the ridge fit, accumulated over each sample's non-zero bases.
        let design = dmp.design(normalized(&tt, duration).into_iter().map(|u| (-cfg.alpha_z * u).exp()).collect());
        let mut atf = vec![0.0; k * dims];
        for r in 0..n {
            let (lo, row) = design.row(r);
            for (d, target) in targets.iter().enumerate() {
                let f = target[r];
                atf[d * k + lo..d * k + lo + row.len()].iter_mut().zip(row).for_each(|(a, &p)| *a += p * f);
            }
        }
        let mut normal = design.normal.borrow_mut();
        if normal.as_ref().is_none_or(|(ridge, _)| *ridge != cfg.ridge.to_bits()) {
            let mut ata = vec![0.0; k * k];
            for r in 0..n {
                let (lo, row) = design.row(r);
                for (a, &ri) in row.iter().enumerate() {
                    let i = lo + a;
                    ata[i * k + i..i * k + lo + row.len()].iter_mut().zip(&row[a..]).for_each(|(x, &rj)| *x += ri * rj);
                }
            }
            for i in 0..k {
                ata[i * k + i] += cfg.ridge;
                for j in 0..i {
                    ata[i * k + j] = ata[j * k + i];
                }
            }
            let a = DMatrix::from_row_slice(k, k, &ata);
            match a.clone().cholesky() {
                Some(c) => *normal = Some((cfg.ridge.to_bits(), c)),
                None => {
                    // Singular without a ridge (more bases than the samples resolve).
                    for d in 0..dims {
                        let rhs = DVector::from_column_slice(&atf[d * k..(d + 1) * k]);
                        let w = a.clone().svd(true, true).solve(&rhs, 1e-12).map_err(|e| DmpError::BadDemo(e.to_string()))?;
                        dmp.weights.set_column(d, &w);
                    }
                    drop(normal);
                    return Ok(dmp);
                }
            }
        }
        let (_, chol) = normal.as_ref().expect("factored above");
        for d in 0..dims {
            let w = chol.solve(&DVector::from_column_slice(&atf[d * k..(d + 1) * k]));
            dmp.weights.set_column(d, &w);
        }
        drop(normal);
        Ok(dmp)
    }

    /// The configuration it was fitted with.
    pub fn config(&self) -> &DmpConfig {
        &self.cfg
    }

    /// Acceleration of the transformation system.
    #[allow(clippy::too_many_arguments)]
    fn accel(&self, duration: f64, t: f64, y: &[f64], v: &[f64], start: &[f64], goal: &[f64], feat: &mut [f64], out: &mut [f64]) {
        let z = (-self.cfg.alpha_z * t / duration).exp();
        self.forcing(z, feat, out);
        for d in 0..y.len() {
            let mut f = out[d];
            if self.cfg.scale == ForcingScale::GoalScaled {
                f *= goal[d] - start[d];
            }
            out[d] = (self.cfg.alpha_y * (self.cfg.beta_y * (goal[d] - y[d]) - duration * v[d]) + f) / (duration * duration);
        }
    }

    /// Rolls out from `start` (at rest) towards `goal` at speed `tau` (2 = twice as fast),
    /// returning the positions at `times` (seconds from the start, increasing).
    pub fn rollout(&self, times: &[f64], start: &[f64], goal: &[f64], tau: f64) -> Vec<Vec<f64>> {
        if self.cfg.integrator == Integrator::Exact {
            return self.rollout_exact(times, start, goal, tau);
        }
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
                    Integrator::Exact => unreachable!("handled by rollout_exact"),
                }
                t += step;
            }
            out.push(y.clone());
        }
        out
    }

    /// [`Integrator::Exact`]: with `e = y - g`, `e'' = -(a b / T^2) e - (a / T) e' + f(t) / T^2`
    /// is propagated exactly over each step, `f` linear between the step's ends.
    fn rollout_exact(&self, times: &[f64], start: &[f64], goal: &[f64], tau: f64) -> Vec<Vec<f64>> {
        let dims = start.len();
        let duration = self.duration / tau.max(1e-9);
        let scale: Vec<f64> = (0..dims)
            .map(|d| if self.cfg.scale == ForcingScale::GoalScaled { goal[d] - start[d] } else { 1.0 })
            .collect();
        let system = SpringDamper {
            stiffness: self.cfg.alpha_y * self.cfg.beta_y / (duration * duration),
            damping: self.cfg.alpha_y / duration,
            gain: 1.0 / (duration * duration),
        };
        // Every point the forcing term is needed at: the start, then each output time reached
        // in equal steps of at most `hold_dt`.
        let mut points = vec![0.0];
        let mut steps = Vec::with_capacity(times.len());
        let mut t = 0.0;
        for &target in times {
            let gap = target - t;
            let m = if gap > 0.0 { (gap / self.cfg.hold_dt.max(1e-9)).ceil().max(1.0) as usize } else { 0 };
            for s in 1..=m {
                points.push(t + gap * s as f64 / m as f64);
            }
            steps.push((m, if m > 0 { gap / m as f64 } else { 0.0 }));
            t = t.max(target);
        }
        let design = self.design(normalized(&points, duration).into_iter().map(|u| (-self.cfg.alpha_z * u).exp()).collect());
        let forcing_at = |r: usize, out: &mut [f64]| {
            let (lo, row) = design.row(r);
            for (d, o) in out.iter_mut().enumerate() {
                let w = &self.weights.as_slice()[d * self.weights.nrows() + lo..d * self.weights.nrows() + lo + row.len()];
                *o = scale[d] * row.iter().zip(w).map(|(p, w)| p * w).sum::<f64>();
            }
        };
        let mut e: Vec<f64> = start.iter().zip(goal).map(|(y, g)| y - g).collect();
        let mut v = vec![0.0; dims];
        let (mut f0, mut f1) = (vec![0.0; dims], vec![0.0; dims]);
        forcing_at(0, &mut f0);
        let mut cached: Option<(f64, Transition)> = None;
        let mut out = Vec::with_capacity(times.len());
        let mut r = 0;
        for &(m, h) in &steps {
            if m > 0 {
                let tr = match cached {
                    Some((h0, tr)) if (h0 - h).abs() <= 1e-12 * h => tr,
                    _ => {
                        let tr = system.transition(h);
                        cached = Some((h, tr));
                        tr
                    }
                };
                for _ in 0..m {
                    r += 1;
                    forcing_at(r, &mut f1);
                    for d in 0..dims {
                        let (e0, v0, slope) = (e[d], v[d], (f1[d] - f0[d]) / h);
                        e[d] = tr.phi[0][0] * e0 + tr.phi[0][1] * v0 + tr.hold[0] * f0[d] + tr.ramp[0] * slope;
                        v[d] = tr.phi[1][0] * e0 + tr.phi[1][1] * v0 + tr.hold[1] * f0[d] + tr.ramp[1] * slope;
                    }
                    std::mem::swap(&mut f0, &mut f1);
                }
            }
            out.push(e.iter().zip(goal).map(|(e, g)| e + g).collect());
        }
        out
    }
}

/// `x' = A x + B u` with `x = (e, e')`, `A = [[0, 1], [-stiffness, -damping]]`, `B = (0, gain)`.
#[derive(Debug, Clone, Copy)]
struct SpringDamper {
    stiffness: f64,
    damping: f64,
    gain: f64,
}

/// The exact transition over one step `h` for an input linear in time:
/// `x(h) = phi x(0) + hold u(0) + ramp u'`.
#[derive(Debug, Clone, Copy)]
struct Transition {
    phi: [[f64; 2]; 2],
    hold: [f64; 2],
    ramp: [f64; 2],
}

impl SpringDamper {
    /// Van Loan's block exponential: `exp(h [[A, B, 0], [0, 0, 1], [0, 0, 0]])` holds `phi`,
    /// `hold = int_0^h e^{A(h-s)} B ds` and `ramp = int_0^h e^{A(h-s)} B s ds` in its first rows.
    fn transition(&self, h: f64) -> Transition {
        let mut m = [[0.0f64; 4]; 4];
        m[0][1] = h;
        m[1][0] = -self.stiffness * h;
        m[1][1] = -self.damping * h;
        m[1][2] = self.gain * h;
        m[2][3] = h;
        let x = expm4(m);
        Transition { phi: [[x[0][0], x[0][1]], [x[1][0], x[1][1]]], hold: [x[0][2], x[1][2]], ramp: [x[0][3], x[1][3]] }
    }
}

fn matmul4(a: &[[f64; 4]; 4], b: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let mut c = [[0.0; 4]; 4];
    for i in 0..4 {
        for k in 0..4 {
            for j in 0..4 {
                c[i][j] += a[i][k] * b[k][j];
            }
        }
    }
    c
}

/// Matrix exponential of a 4x4 matrix: scaling and squaring around a Taylor series, to
/// machine precision for the small, well-conditioned matrices of [`SpringDamper`].
fn expm4(m: [[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let norm = m.iter().map(|r| r.iter().map(|x| x.abs()).sum::<f64>()).fold(0.0, f64::max);
    let squarings = if norm > 0.5 { (norm / 0.5).log2().ceil() as u32 } else { 0 };
    let scale = 0.5f64.powi(squarings as i32);
    let a = m.map(|r| r.map(|x| x * scale));
    let mut result = [[0.0; 4]; 4];
    let mut term = [[0.0; 4]; 4];
    for i in 0..4 {
        result[i][i] = 1.0;
        term[i][i] = 1.0;
    }
    for k in 1..=20 {
        term = matmul4(&term, &a).map(|r| r.map(|x| x / k as f64));
        for i in 0..4 {
            for j in 0..4 {
                result[i][j] += term[i][j];
            }
        }
    }
    for _ in 0..squarings {
        result = matmul4(&result, &result);
    }
    result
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
                // Starts and ends at rest, as a discrete movement does.
                vec![2.0 * smooth + 0.3 * (std::f64::consts::PI * u).sin().powi(2), -1.0 + smooth]
            })
            .collect();
        (t, y)
    }

    #[test]
    fn reproduces_the_demonstration_and_reaches_the_goal() {
        let (t, y) = demo();
        for integrator in [Integrator::Euler, Integrator::Rk4, Integrator::Exact] {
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
    fn the_exact_integrator_agrees_with_fine_runge_kutta() {
        let (t, y) = demo();
        for scale in [ForcingScale::Lecture, ForcingScale::GoalScaled] {
            let fit = |integrator, int_dt| {
                Dmp::imitate(&DmpConfig { n_weights: 25, integrator, int_dt, scale, ..DmpConfig::default() }, &t, &y).expect("fits")
            };
            let (exact, rk4) = (fit(Integrator::Exact, 1e-3), fit(Integrator::Rk4, 1e-4));
            let goal = vec![2.5, 0.5];
            // The output samples (10 ms apart), a sparse sampling that forces substeps, and
            // twice the speed.
            for (times, tau) in [(t.clone(), 1.0), (vec![0.3, 1.1, 2.5], 1.0), (t.clone(), 2.0)] {
                let a = exact.rollout(&times, &[0.2, -1.0], &goal, tau);
                let b = rk4.rollout(&times, &[0.2, -1.0], &goal, tau);
                let worst = a.iter().flatten().zip(b.iter().flatten()).map(|(p, q)| (p - q).abs()).fold(0.0, f64::max);
                assert!(worst < 2e-4, "{scale:?} tau {tau}: exact and RK4 differ by {worst}");
            }
        }
    }

    #[test]
    fn truncated_features_and_banded_fit_match_the_full_computation() {
        let (t, y) = demo();
        for n_weights in [5, 50, 200] {
            let cfg = DmpConfig { n_weights, ..DmpConfig::default() };
            let dmp = Dmp::imitate(&cfg, &t, &y).expect("fits");
            // Every basis evaluated, as the formula reads.
            let full = |z: f64| {
                let psi: Vec<f64> = (0..n_weights).map(|i| (-dmp.widths[i] * (z - dmp.centers[i]).powi(2)).exp()).collect();
                let sum: f64 = psi.iter().sum();
                psi.iter().map(|p| p * z / sum).collect::<Vec<f64>>()
            };
            let mut row = vec![0.0; n_weights];
            let mut phi = DMatrix::zeros(t.len(), n_weights);
            for (r, &ti) in t.iter().enumerate() {
                let z = (-cfg.alpha_z * ti / dmp.duration).exp();
                let (lo, hi) = dmp.features(z, &mut row);
                let want = full(z);
                for i in 0..n_weights {
                    assert!((row[i] - want[i]).abs() <= 1e-15 * z, "{n_weights} bases, z {z}, basis {i}: {} vs {}", row[i], want[i]);
                    assert!(row[i] == 0.0 || (lo..hi).contains(&i));
                    phi[(r, i)] = want[i];
                }
            }
            // The weights solve the dense normal equations.
            let a = phi.transpose() * &phi + DMatrix::identity(n_weights, n_weights) * cfg.ridge;
            for d in 0..2 {
                let lhs = &a * dmp.weights.column(d);
                let yd: Vec<f64> = y.iter().map(|v| v[d]).collect();
                let mut v = gradient(&t, &yd);
                v[t.len() - 1] = 0.0;
                let mut acc = gradient(&t, &v);
                acc[t.len() - 1] = 0.0;
                assert!(cfg.final_rest);
                let big_t = dmp.duration;
                let f = DVector::from_iterator(
                    t.len(),
                    (0..t.len()).map(|i| big_t * big_t * acc[i] - cfg.alpha_y * (cfg.beta_y * (dmp.goal[d] - yd[i]) - big_t * v[i])),
                );
                let rhs = phi.transpose() * f;
                let rel = (&lhs - &rhs).norm() / rhs.norm();
                assert!(rel < 1e-9, "{n_weights} bases, dof {d}: normal equations residual {rel}");
            }
        }
    }

    #[test]
    fn the_design_cache_changes_nothing() {
        let (t, y) = demo();
        let run = || {
            let mut all = Vec::new();
            for n_weights in [10, 40, 10] {
                for integrator in [Integrator::Exact, Integrator::Euler] {
                    let cfg = DmpConfig { n_weights, integrator, ..DmpConfig::default() };
                    let dmp = Dmp::imitate(&cfg, &t, &y).expect("fits");
                    // Twice the same grid (a hit the second time), then a shifted goal.
                    all.push(dmp.rollout(&t, &dmp.start, &dmp.goal, 1.0));
                    all.push(dmp.rollout(&t, &dmp.start, &dmp.goal, 1.0));
                    all.push(dmp.rollout(&t[..50], &[0.0, 0.0], &[1.0, 1.0], 1.5));
                    all.push(vec![dmp.weights.as_slice().to_vec()]);
                }
            }
            all
        };
        set_design_cache(false);
        let cold = run();
        set_design_cache(true);
        let warm = run();
        assert_eq!(cold, warm);
        assert_eq!(cold[0], cold[1]);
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
