//! The double-loop fuzzy neural network (DLFNN) that estimates the lumped disturbance of one
//! joint (paper eqs 14-26 and the adaptive laws of eq 44). One network per joint, inputs
//! X = [θ, θ̇] in deg and deg/s.
//!
//! - Layer 1 (outer loop), eq 14 as printed: Y1_m(T) = X_m(T)·w_f,m·Y4(T−1)
//!   ([`OuterLoop::Multiplicative`]), or the additive variant Y1_m = X_m + w_f,m·Y4(T−1)
//!   ([`OuterLoop::Additive`]). docs/dlfnn.md compares them.
//! - Layer 2 (inner loop, Lee–Teng form): μ_mk(T) = exp(−z_mk²/b_m²),
//!   z_mk = Y1_m(T) + w_r,mk·μ_mk(T−1) − c_mk, k = 1..11, for m = 1 (θ) and m = 2 (θ̇).
//! - Layer 3: φ_n = μ_1k·μ_2j with n = 11(k−1)+j (the paper's "11(i−1)+j" is a typo): 121 rules.
//! - Layer 4: Y4 = Σ w_n·φ_n.
//!
//! Output units: Y4 is the disturbance in input units (bar): D̂ = M*·Y4 in deg/s². This keeps
//! the outer-loop feedback w_f·Y4 of order 0.1 (as in the paper, where the initial weights are
//! 0.1 and the centres span ±20) instead of the ~10⁴ deg/s² that D itself reaches on our plant.
//!
//! Gradients (truncated, "static": Y4(T−1) and μ(T−1) are held constant, evaluated at the current
//! estimates — the paper's "at ω̃" means ω̂) in closed form. With g_mk = ∂μ_mk/∂z_mk =
//! −2·z_mk·μ_mk/b_m², A_k = Σ_j w_kj·μ_2j and B_j = Σ_k w_kj·μ_1k:
//! (∂φ/∂w_f,1)ᵀŵ = Σ_k g_1k·∂Y1_1/∂w_f,1·A_k, (∂φ/∂w_r1)ᵀŵ has entries g_1k·μ_1k(T−1)·A_k, and
//! likewise for m = 2 with B_j — O(121) per joint, never the dense 121×11 matrices.
//! Adaptive laws, forward Euler at the sampling period (signs from eqs 41-43 with
//! ṡ = D − D̂ − …): ŵ̇ = η4·s·φ, ŵ̇_f = η1·s·(∂φ/∂w_f)ᵀŵ, ŵ̇_r1 = η2·s·(∂φ/∂w_r1)ᵀŵ,
//! ŵ̇_r2 = η3·s·(∂φ/∂w_r2)ᵀŵ, with an optional σ-modification leak on ŵ.

use crate::lanes::exp_lanes;
use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

/// Membership functions per input.
pub const MF: usize = 11;
/// Rules: every pair of memberships.
pub const RULES: usize = MF * MF;

/// Layer-1 outer-loop form.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OuterLoop {
    /// Eq 14 as printed: Y1 = X·w_f·Y4(T−1).
    Multiplicative,
    /// Y1 = X + w_f·Y4(T−1).
    Additive,
}

/// Learning rates, initial values and options of the network (shared by all joints).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DlfnnParams {
    /// Layer-1 form.
    pub outer_loop: OuterLoop,
    /// Gaussian width b for the angle memberships (deg).
    pub width_theta_deg: f64,
    /// Gaussian width b for the rate memberships (deg/s).
    pub width_omega_deg_s: f64,
    /// η1: outer-loop feedback weights w_f.
    pub eta_f: f64,
    /// η2: inner-loop feedback weights of the angle memberships w_r1.
    pub eta_r1: f64,
    /// η3: inner-loop feedback weights of the rate memberships w_r2.
    pub eta_r2: f64,
    /// η4: output weights w.
    pub eta_w: f64,
    /// Initial output weights (paper: 0.1).
    pub w_init: f64,
    /// Initial outer- and inner-loop feedback weights (paper: 0.1).
    pub feedback_init: f64,
    /// Y4(−1) before the first sample (bar).
    pub y4_init_bar: f64,
    /// σ-modification leak on the output weights (1/s); 0 = the paper's law.
    pub leak_per_s: f64,
    /// Clamp each input into the span of its centres before Layer 1 (ours, not the paper's):
    /// outside that span every membership decays to 0 and D̂ collapses to 0 exactly when the
    /// joint is moving fastest, which turns a disturbance step into a limit cycle.
    pub clamp_inputs: bool,
}

impl DlfnnParams {
    /// The paper's network: eq 14 as printed, widths 10, η1..η4 = 0.1, 0.5, 0.5, 1, every weight
    /// starting at 0.1, Y4(−1) = 0, none of our additions.
    pub const PAPER: DlfnnParams = DlfnnParams {
        outer_loop: OuterLoop::Multiplicative,
        width_theta_deg: 10.0,
        width_omega_deg_s: 10.0,
        eta_f: 0.1,
        eta_r1: 0.5,
        eta_r2: 0.5,
        eta_w: 1.0,
        w_init: 0.1,
        feedback_init: 0.1,
        y4_init_bar: 0.0,
        leak_per_s: 0.0,
        clamp_inputs: false,
    };
}

/// One network (one joint).
#[derive(Clone, Debug)]
pub struct Dlfnn {
    p: DlfnnParams,
    centres: [[f64; MF]; 2],
    /// (min, max) of each input's centres.
    span: [(f64, f64); 2],
    /// 1/b² per input.
    inv_b2: [f64; 2],
    /// Output weights as a matrix: W[(k, j)] = w_n with n = 11k + j, so Y4 = μ1ᵀ·W·μ2.
    w: SMatrix<f64, MF, MF>,
    wf: [f64; 2],
    wr: [[f64; MF]; 2],
    mu_prev: [[f64; MF]; 2],
    y4_prev: f64,
    // The last forward pass, for the adaptation step.
    x: [f64; 2],
    z: [[f64; MF]; 2],
    mu: [SVector<f64, MF>; 2],
    /// A = W·μ2 (A_k = Σ_j w_kj μ_2j) of the last forward pass.
    a: SVector<f64, MF>,
    /// B = Wᵀ·μ1 (B_j = Σ_k w_kj μ_1k) of the last forward pass.
    b: SVector<f64, MF>,
    y4: f64,
}

/// Gradient of Y4 = ŵᵀφ with respect to the feedback weights.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FeedbackGradient {
    /// (∂φ/∂w_f)ᵀŵ, 2 entries.
    pub wf: [f64; 2],
    /// (∂φ/∂w_r1)ᵀŵ and (∂φ/∂w_r2)ᵀŵ, 11 entries each.
    pub wr: [[f64; MF]; 2],
}

impl Dlfnn {
    /// A network with the given centres (angle, rate) and parameters.
    pub fn new(
        p: DlfnnParams,
        centres_theta_deg: [f64; MF],
        centres_omega_deg_s: [f64; MF],
    ) -> Self {
        let mut n = Dlfnn {
            p,
            centres: [centres_theta_deg, centres_omega_deg_s],
            span: [centres_theta_deg, centres_omega_deg_s].map(|c| {
                c.iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
                        (lo.min(v), hi.max(v))
                    })
            }),
            inv_b2: [p.width_theta_deg, p.width_omega_deg_s].map(|b| 1.0 / (b * b)),
            w: SMatrix::zeros(),
            wf: [0.0; 2],
            wr: [[0.0; MF]; 2],
            mu_prev: [[0.0; MF]; 2],
            y4_prev: 0.0,
            x: [0.0; 2],
            z: [[0.0; MF]; 2],
            mu: [SVector::zeros(); 2],
            a: SVector::zeros(),
            b: SVector::zeros(),
            y4: 0.0,
        };
        n.reset();
        n
    }

    /// Back to the initial weights and memories.
    pub fn reset(&mut self) {
        self.w.fill(self.p.w_init);
        self.wf = [self.p.feedback_init; 2];
        self.wr = [[self.p.feedback_init; MF]; 2];
        self.mu_prev = [[0.0; MF]; 2];
        self.y4_prev = self.p.y4_init_bar;
        self.x = [0.0; 2];
        self.z = [[0.0; MF]; 2];
        self.mu = [SVector::zeros(); 2];
        self.a.fill(0.0);
        self.b.fill(0.0);
        self.y4 = 0.0;
    }

    /// Layer 1 output and its derivative with respect to w_f,m.
    #[inline]
    fn layer1(&self, x: f64, wf: f64) -> (f64, f64) {
        match self.p.outer_loop {
            OuterLoop::Multiplicative => (x * wf * self.y4_prev, x * self.y4_prev),
            OuterLoop::Additive => (x + wf * self.y4_prev, self.y4_prev),
        }
    }

    /// Layers 1-4 for input X = [θ (deg), θ̇ (deg/s)]; returns Y4 (bar). Keeps the pass for
    /// [`Dlfnn::adapt`].
    pub fn forward(&mut self, x: [f64; 2]) -> f64 {
        if !self.y4_prev.is_finite() {
            // A numerical failure must not stick: learn again from the initial state.
            self.reset();
        }
        let x = if self.p.clamp_inputs {
            std::array::from_fn(|m| x[m].clamp(self.span[m].0, self.span[m].1))
        } else {
            x
        };
        self.x = x;
        // All 22 exponents first, then one exp over them all (see `lanes`).
        let mut arg = [0.0; 2 * MF];
        for m in 0..2 {
            let (y1, _) = self.layer1(x[m], self.wf[m]);
            let inv_b2 = self.inv_b2[m];
            for k in 0..MF {
                let z = y1 + self.wr[m][k] * self.mu_prev[m][k] - self.centres[m][k];
                self.z[m][k] = z;
                arg[m * MF + k] = -z * z * inv_b2;
            }
        }
        let mu = exp_lanes(&arg);
        for m in 0..2 {
            for k in 0..MF {
                self.mu[m][k] = mu[m * MF + k];
            }
        }
        // Layers 3-4: Y4 = Σ_n w_n φ_n = Σ_k μ_1k Σ_j w_kj μ_2j = μ1ᵀ·(W·μ2), and B = Wᵀ·μ1 for
        // the gradients. Each sum runs over its own index in the inner loop's lanes, in local
        // arrays that stay in registers: A_k accumulates over the columns j, B_j over the rows
        // k. (Summing B_j as a dot product per column was one chain of 11 dependent additions
        // per column, 0.67 against 0.64 µs per step; the order of every sum is the same.)
        let (mu1, mu2) = (&self.mu[0], &self.mu[1]);
        let mut a = [0.0; MF];
        for (j, col) in self.w.column_iter().enumerate() {
            for k in 0..MF {
                a[k] += col[k] * mu2[j];
            }
        }
        let mut b = [0.0; MF];
        for k in 0..MF {
            for j in 0..MF {
                b[j] += self.w[(k, j)] * mu1[k];
            }
        }
        self.a = SVector::from(a);
        self.b = SVector::from(b);
        self.y4 = mu1.dot(&self.a);
        self.y4
    }

    /// The rule activations φ_n = μ_1k·μ_2j (n = 11k + j) of the last forward pass.
    pub fn phi(&self) -> SVector<f64, RULES> {
        SVector::from_fn(|n, _| self.mu[0][n / MF] * self.mu[1][n % MF])
    }

    /// Closed-form gradients of Y4 with respect to w_f, w_r1, w_r2 at the last forward pass.
    pub fn feedback_gradient(&self) -> FeedbackGradient {
        // A = W·μ2 and B = Wᵀ·μ1, kept from the forward pass.
        let sums = [self.a, self.b];
        let mut g = FeedbackGradient {
            wf: [0.0; 2],
            wr: [[0.0; MF]; 2],
        };
        for m in 0..2 {
            let (_, dy1_dwf) = self.layer1(self.x[m], self.wf[m]);
            let c = -2.0 * self.inv_b2[m];
            for k in 0..MF {
                let dmu_dz = c * self.z[m][k] * self.mu[m][k];
                g.wf[m] += dmu_dz * dy1_dwf * sums[m][k];
                g.wr[m][k] = dmu_dz * self.mu_prev[m][k] * sums[m][k];
            }
        }
        g
    }

    /// The adaptive laws for one period of `dt_s` with sliding variable `s` (deg/s), then
    /// store Y4(T) and μ(T) as the next period's memories. Call after [`Dlfnn::forward`].
    pub fn adapt(&mut self, s: f64, dt_s: f64) {
        let p = self.p;
        if p.eta_f != 0.0 || p.eta_r1 != 0.0 || p.eta_r2 != 0.0 {
            let g = self.feedback_gradient();
            for m in 0..2 {
                self.wf[m] += dt_s * p.eta_f * s * g.wf[m];
                let eta_r = if m == 0 { p.eta_r1 } else { p.eta_r2 };
                for k in 0..MF {
                    self.wr[m][k] += dt_s * eta_r * s * g.wr[m][k];
                }
            }
        }
        // ŵ̇ = η4·s·φ − σ·ŵ: a rank-one update W += η4·s·dt·μ1·μ2ᵀ.
        if p.leak_per_s != 0.0 {
            self.w *= 1.0 - p.leak_per_s * dt_s;
        }
        self.w
            .ger(dt_s * p.eta_w * s, &self.mu[0], &self.mu[1], 1.0);
        self.mu_prev = [self.mu[0].into(), self.mu[1].into()];
        self.y4_prev = self.y4;
    }

    /// Y4 for explicit feedback weights at the current memories (for gradient checks).
    pub fn output_with(&self, x: [f64; 2], wf: [f64; 2], wr: [[f64; MF]; 2]) -> f64 {
        let mut arg = [0.0; 2 * MF];
        for m in 0..2 {
            let (y1, _) = self.layer1(x[m], wf[m]);
            for k in 0..MF {
                let z = y1 + wr[m][k] * self.mu_prev[m][k] - self.centres[m][k];
                arg[m * MF + k] = -z * z * self.inv_b2[m];
            }
        }
        let mu = exp_lanes(&arg);
        let mut y = 0.0;
        for k in 0..MF {
            for j in 0..MF {
                y += self.w[(k, j)] * mu[k] * mu[MF + j];
            }
        }
        y
    }

    /// The current feedback weights (w_f, w_r).
    pub fn feedback_weights(&self) -> ([f64; 2], [[f64; MF]; 2]) {
        (self.wf, self.wr)
    }

    /// The current output weight of rule n = 11k + j.
    pub fn weight(&self, n: usize) -> f64 {
        self.w[(n / MF, n % MF)]
    }
}

/// Evenly spaced centres with the paper's 0.1 in the middle: [−s, …, 0.1, …, s].
pub fn paper_centres(span: f64) -> [f64; MF] {
    std::array::from_fn(|k| {
        if k == MF / 2 {
            0.1
        } else {
            -span + 2.0 * span * k as f64 / (MF - 1) as f64
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(outer_loop: OuterLoop) -> DlfnnParams {
        DlfnnParams {
            outer_loop,
            y4_init_bar: 1.0,
            ..DlfnnParams::PAPER
        }
    }

    /// A network with non-trivial memories and weights.
    fn warmed(outer_loop: OuterLoop) -> Dlfnn {
        let mut n = Dlfnn::new(params(outer_loop), paper_centres(20.0), paper_centres(15.0));
        for t in 0..200 {
            let t = t as f64 * 0.01;
            n.forward([12.0 * (0.7 * t).sin(), 5.0 * (0.9 * t).cos()]);
            n.adapt(2.0 * (1.3 * t).sin() + 0.5, 0.01);
        }
        n.forward([3.7, -2.2]);
        n
    }

    #[test]
    fn paper_centres_match_the_paper() {
        assert_eq!(
            paper_centres(20.0),
            [
                -20.0, -16.0, -12.0, -8.0, -4.0, 0.1, 4.0, 8.0, 12.0, 16.0, 20.0
            ]
        );
        assert_eq!(paper_centres(15.0)[0], -15.0);
        assert_eq!(paper_centres(15.0)[4], -3.0);
    }

    #[test]
    fn rule_index_is_11_k_plus_j() {
        let n = warmed(OuterLoop::Additive);
        for k in [0, 3, 10] {
            for j in [0, 5, 10] {
                assert_eq!(n.phi()[MF * k + j], n.mu[0][k] * n.mu[1][j]);
                let direct: f64 = (0..RULES).map(|m| n.weight(m) * n.phi()[m]).sum();
                assert!((direct - n.y4).abs() < 1e-12 * (1.0 + direct.abs()));
            }
        }
    }

    #[test]
    fn feedback_gradients_match_finite_differences() {
        for form in [OuterLoop::Additive, OuterLoop::Multiplicative] {
            let n = warmed(form);
            let g = n.feedback_gradient();
            let (wf, wr) = n.feedback_weights();
            let x = [3.7, -2.2];
            let h = 1e-6;
            let tol = |an: f64| 1e-6 * (1.0 + an.abs());
            for m in 0..2 {
                let (mut up, mut dn) = (wf, wf);
                up[m] += h;
                dn[m] -= h;
                let fd = (n.output_with(x, up, wr) - n.output_with(x, dn, wr)) / (2.0 * h);
                assert!(
                    (fd - g.wf[m]).abs() < tol(fd),
                    "{form:?} wf{m}: {fd} vs {}",
                    g.wf[m]
                );
                for k in 0..MF {
                    let (mut up, mut dn) = (wr, wr);
                    up[m][k] += h;
                    dn[m][k] -= h;
                    let fd = (n.output_with(x, wf, up) - n.output_with(x, wf, dn)) / (2.0 * h);
                    assert!(
                        (fd - g.wr[m][k]).abs() < tol(fd),
                        "{form:?} wr{m},{k}: {fd} vs {}",
                        g.wr[m][k]
                    );
                }
            }
            // Some gradient entries are far from zero, so the check is not vacuous.
            assert!(g.wr.iter().flatten().any(|v| v.abs() > 1e-4), "{g:?}");
        }
    }

    #[test]
    fn output_gradient_is_phi_and_forward_matches_output_with() {
        let n = warmed(OuterLoop::Additive);
        let (wf, wr) = n.feedback_weights();
        let y = n.y4;
        assert!((n.output_with([3.7, -2.2], wf, wr) - y).abs() < 1e-12);
    }

    #[test]
    fn learns_a_constant_disturbance() {
        // ṡ = D − Y4 (bar units) with D = 1.5: the adaptive law must drive Y4 → D.
        let mut n = Dlfnn::new(
            DlfnnParams {
                w_init: 0.0,
                ..params(OuterLoop::Additive)
            },
            paper_centres(20.0),
            paper_centres(15.0),
        );
        let (dt, d) = (1e-3, 1.5);
        let mut s = 0.0;
        let mut y = 0.0;
        for _ in 0..20_000 {
            y = n.forward([0.0, 0.0]);
            s += dt * (d - y - 5.0 * s);
            n.adapt(s, dt);
        }
        assert!((y - d).abs() < 0.01, "Y4 = {y}");
    }

    #[test]
    fn multiplicative_form_collapses_when_y4_is_zero() {
        let mut n = Dlfnn::new(
            DlfnnParams {
                y4_init_bar: 0.0,
                ..params(OuterLoop::Multiplicative)
            },
            paper_centres(20.0),
            paper_centres(15.0),
        );
        // With Y4(T−1) = 0 the inputs vanish: the output no longer depends on X.
        let a = n.forward([15.0, 8.0]);
        let b = n.output_with([-15.0, -8.0], [0.1; 2], [[0.1; MF]; 2]);
        assert!((a - b).abs() < 1e-12 * a.abs(), "{a} vs {b}");
    }

    #[test]
    fn clamped_inputs_keep_the_estimate_outside_the_centres() {
        let mut p = params(OuterLoop::Additive);
        p.feedback_init = 0.0;
        let mut free = Dlfnn::new(p, paper_centres(20.0), paper_centres(15.0));
        p.clamp_inputs = true;
        let mut clamped = Dlfnn::new(p, paper_centres(20.0), paper_centres(15.0));
        let edge = clamped.forward([0.0, 15.0]);
        clamped.reset();
        let far = clamped.forward([0.0, 80.0]);
        assert_eq!(edge, far);
        assert!(free.forward([0.0, 80.0]) < 0.01 * far);
    }

    #[test]
    fn non_finite_input_does_not_poison_the_weights() {
        let mut n = warmed(OuterLoop::Additive);
        n.forward([f64::NAN, 0.0]);
        n.adapt(1.0, 1e-3);
        let y = n.forward([1.0, 1.0]);
        assert!(y.is_finite());
    }
}
