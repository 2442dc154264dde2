//! The switching non-singular terminal sliding surface (paper eq 32) and the reaching law of
//! the control input (eq 33), per joint.
//!
//! e1 = θ − θd (deg), e2 = θ̇ − θ̇d (deg/s);
//! s = e2 + a·sig^(α−1)(e1) + b·sig^β(e1)      for |e1| > l,
//! s = e2 + â·e1 + b̂·tanh(e1)                   for |e1| ≤ l.
//!
//! Erratum (see docs/paper-errata.md): the paper's eq 33 differentiates the outer branch as
//! a(α−1)·sig^(α−2)(e1)⊙e2 + bβ·sig^(β−1)(e1)⊙e2. The derivative of sig^p(x) = sgn(x)|x|^p is
//! p·|x|^(p−1), an even function, so the correct term is a(α−1)|e1|^(α−2)·e2 + bβ|e1|^(β−1)·e2.

use serde::{Deserialize, Serialize};

/// sig^p(x) = sgn(x)·|x|^p (0 at 0).
#[inline]
pub fn sig(x: f64, p: f64) -> f64 {
    if x == 0.0 {
        0.0
    } else {
        x.signum() * x.abs().powf(p)
    }
}

/// Parameters of the switching sliding surface (eq 32). Shared by all joints, as in the paper.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SurfaceParams {
    /// Gain of sig^(α−1)(e1) in the outer branch.
    pub a: f64,
    /// Gain of sig^β(e1) in the outer branch.
    pub b: f64,
    /// Linear gain â in the inner branch (fixed by eq 35 for continuity).
    pub a_hat: f64,
    /// Gain b̂ of tanh(e1) in the inner branch.
    pub b_hat: f64,
    /// Exponent α, 1 < α < 2.
    pub alpha: f64,
    /// Exponent β > 1.
    pub beta: f64,
    /// Switching boundary l (deg), > 0.
    pub l_deg: f64,
}

impl SurfaceParams {
    /// The paper's Group 1 surface (a = b = 1e-3, â = 1.975e-3, b̂ = 1e-3, α = 1.5, β = 1.2,
    /// l = 0.2), in its own plant units.
    pub const PAPER: SurfaceParams = SurfaceParams {
        a: 1e-3,
        b: 1e-3,
        a_hat: 1.975e-3,
        b_hat: 1e-3,
        alpha: 1.5,
        beta: 1.2,
        l_deg: 0.2,
    };

    /// The â that makes s continuous at |e1| = l (eq 35), given the other parameters.
    pub fn continuous_a_hat(&self) -> f64 {
        let l = self.l_deg;
        (self.a * l.powf(self.alpha - 1.0) + self.b * l.powf(self.beta) - self.b_hat * l.tanh()) / l
    }

    /// The error part of s, σ(e1), and its derivative dσ/de1 (the corrected one; multiply by
    /// e2 for d/dt of σ), so that s = e2 + σ(e1). Two `powf` on the outer branch, none inside.
    #[inline]
    pub fn sigma_and_slope(&self, e1: f64) -> (f64, f64) {
        let x = e1.abs();
        if x > self.l_deg {
            // |e1|^(α−2) = |e1|^(α−1)/|e1|, |e1|^(β−1) = |e1|^β/|e1| (x > l > 0).
            // Both powers from one logarithm: |e1|^p = e^(p·ln|e1|).
            let ln_x = x.ln();
            let pa = ((self.alpha - 1.0) * ln_x).exp();
            let pb = (self.beta * ln_x).exp();
            let sigma = e1.signum() * (self.a * pa + self.b * pb);
            let slope = (self.a * (self.alpha - 1.0) * pa + self.b * self.beta * pb) / x;
            (sigma, slope)
        } else {
            let t = e1.tanh();
            (
                self.a_hat * e1 + self.b_hat * t,
                self.a_hat + self.b_hat * (1.0 - t * t),
            )
        }
    }

    /// σ(e1) alone.
    #[inline]
    pub fn sigma(&self, e1: f64) -> f64 {
        self.sigma_and_slope(e1).0
    }

    /// dσ/de1 alone.
    #[inline]
    pub fn dsigma_de1(&self, e1: f64) -> f64 {
        self.sigma_and_slope(e1).1
    }

    /// The sliding variable s (deg/s).
    #[inline]
    pub fn s(&self, e1: f64, e2: f64) -> f64 {
        e2 + self.sigma(e1)
    }
}

/// Reaching-law gains per joint (eq 33): −k1·sig^(α−1)(s) − k2·sig^β(s) − k3·tanh(s).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReachingGains {
    /// k1 (> 0).
    pub k1: f64,
    /// k2 (> 0).
    pub k2: f64,
    /// k3 (> 0), must dominate the estimation error (k3 ≥ Δ0 in eq 45).
    pub k3: f64,
}

impl ReachingGains {
    /// The reaching term k1·sig^(α−1)(s) + k2·sig^β(s) + k3·tanh(s) (to be subtracted).
    #[inline]
    pub fn term(&self, s: f64, alpha: f64, beta: f64) -> f64 {
        let x = s.abs();
        if x == 0.0 {
            return 0.0;
        }
        // Both powers from one logarithm: |s|^p = e^(p·ln|s|).
        let ln_x = x.ln();
        s.signum() * (self.k1 * ((alpha - 1.0) * ln_x).exp() + self.k2 * (beta * ln_x).exp())
            + self.k3 * s.tanh()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> SurfaceParams {
        SurfaceParams::PAPER
    }

    fn tuned_like() -> SurfaceParams {
        let mut p = SurfaceParams {
            a: 2.0,
            b: 4.0,
            a_hat: 0.0,
            b_hat: 1.0,
            alpha: 1.5,
            beta: 1.2,
            l_deg: 0.2,
        };
        p.a_hat = p.continuous_a_hat();
        p
    }

    #[test]
    fn sig_is_odd_and_matches_power() {
        assert_eq!(sig(0.0, 0.5), 0.0);
        assert!((sig(4.0, 0.5) - 2.0).abs() < 1e-15);
        assert!((sig(-4.0, 0.5) + 2.0).abs() < 1e-15);
    }

    #[test]
    fn derivative_matches_finite_differences_on_both_branches() {
        for p in [paper(), tuned_like()] {
            for &e1 in &[
                -3.0, -1.0, -0.5, -0.19, -0.05, 0.0, 0.03, 0.15, 0.21, 0.7, 2.5, 9.0,
            ] {
                let h = 1e-6;
                let fd = (p.sigma(e1 + h) - p.sigma(e1 - h)) / (2.0 * h);
                let an = p.dsigma_de1(e1);
                assert!(
                    (fd - an).abs() <= 1e-6 * (1.0 + an.abs()),
                    "e1={e1}: fd {fd} vs analytic {an}"
                );
            }
        }
    }

    #[test]
    fn printed_erratum_derivative_has_the_wrong_sign_for_negative_errors() {
        // The paper's sig^(α−2)(e1) is odd; the true derivative is even.
        let p = tuned_like();
        let e1 = -1.0;
        let printed =
            p.a * (p.alpha - 1.0) * sig(e1, p.alpha - 2.0) + p.b * p.beta * sig(e1, p.beta - 1.0);
        assert!(printed < 0.0 && p.dsigma_de1(e1) > 0.0);
    }

    #[test]
    fn eq35_a_hat_makes_s_continuous() {
        for mut p in [paper(), tuned_like()] {
            p.a_hat = p.continuous_a_hat();
            let l = p.l_deg;
            for sign in [-1.0, 1.0] {
                let outer = p.s(sign * (l + 1e-12), 0.3);
                let inner = p.s(sign * l, 0.3);
                assert!((outer - inner).abs() < 1e-9, "{outer} vs {inner}");
            }
        }
        // The paper's printed â satisfies eq 35 to its printed precision.
        assert!((paper().continuous_a_hat() - 1.975e-3).abs() < 5e-6);
    }
}
