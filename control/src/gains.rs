//! The paper's parameter checks for the switching sliding surface and reaching law, per joint:
//! continuity (eq 35) and differentiability (eq 38) of s at |e1| = l, and the paper's
//! fixed-time "bounds" T1 (eq 39, reaching s = 0) and T2 (eq 40, e1 → 0 on the surface).
//!
//! T1 and T2 are computed as printed, for comparison with the paper, and are **not** valid
//! fixed-time bounds for this controller (docs/paper-errata.md):
//! - T1: eqs 45 and 49 drop −k3·s·tanh(s) + s·D̃ using k3 ≥ Δ0 ≥ |D̃|, but that needs
//!   k3·tanh|s| ≥ |D̃|, which fails near s = 0 (tanh|s| → 0). What holds, for k3 > Δ0, is
//!   practical convergence: s enters |s| ≤ artanh(Δ0/k3) within T1 and stays there.
//! - T2: eq 54 writes e1ᵀtanh(e1) = |e1| (tanh taken as sgn), and eqs 55–57 integrate that
//!   into T_B = (1/â)·ln(â·l/b̂ + 1). With tanh, −2(â + b̂)V3 ≤ V̇3 ≤ −2â·V3 inside |e1| ≤ l:
//!   exponential decay that reaches 0 only as t → ∞, so T_B and T2 = T_A + T_B bound nothing.
//!
//! Eq 35 is also a requirement: [`require_continuity`], which `DlfnnNtsmcParams::validate`
//! applies, refuses a surface whose â is off eq 35 by more than [`GAIN_CHECK_TOL`].
//!
//! With l = `l_deg`, the outer branch's error part is a·l^(α−1) + b·l^β at e1 = l and the
//! inner branch's is â·l + b̂·tanh(l); their slopes are a(α−1)l^(α−2) + bβ·l^(β−1) and
//! â + b̂(1 − tanh² l).
//!
//! Non-finite results are never NaN: a residual that cannot be evaluated, and a time bound
//! whose preconditions fail (1 < α < 2, β > 1, positive finite gains, l > 0) or that
//! overflows, is reported as `f64::INFINITY` ("no bound"). serde_json writes infinity as
//! `null`.

use serde::Serialize;

use crate::ntsmc::{ReachingGains, SurfaceParams};

/// Relative tolerance of the continuity and differentiability checks:
/// |residual| ≤ `GAIN_CHECK_TOL`·(1 + |left side|).
pub const GAIN_CHECK_TOL: f64 = 1e-6;

/// The result of [`check_joint`] for one joint.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct JointGainReport {
    /// Eq 35, left minus right: (a·l^(α−1) + b·l^β) − (â·l + b̂·tanh l), in the units of σ
    /// (deg/s). `INFINITY` if not finite.
    pub continuity_residual: f64,
    /// Eq 38, left minus right: (a(α−1)l^(α−2) + bβ·l^(β−1)) − (â + b̂(1 − tanh² l)), in 1/s.
    /// `INFINITY` if not finite.
    pub differentiability_residual: f64,
    /// Eq 39 as printed: T1 = 2^((2−α)/2)/(k1(2−α)) + 2^((1−β)/2)/(k2(β−1)) (s), the paper's
    /// bound on the time to reach s = 0. Not a valid bound (eqs 45/49 erratum, module docs):
    /// with k3 > Δ0 it bounds the time to reach |s| ≤ artanh(Δ0/k3), not s = 0. `INFINITY`
    /// when α, β, k1 or k2 violate the preconditions.
    pub t1_s: f64,
    /// Eq 40 as printed: T2 = 2^((2−α)/2)/(a(2−α)) + 2^((1−β)/2)/(b(β−1)) + (1/â)·ln(â·l/b̂ + 1)
    /// (s), the paper's bound on the time from s = 0 to e1 = 0. Not a valid bound (eqs 54/57
    /// erratum, module docs): inside |e1| ≤ l the decay is exponential and e1 reaches 0 only
    /// as t → ∞. `INFINITY` when α, β, a, b, â, b̂ or l violate the preconditions.
    pub t2_s: f64,
    /// 1 < α < 2.
    pub alpha_ok: bool,
    /// β > 1 (and finite).
    pub beta_ok: bool,
    /// l > 0 and finite.
    pub l_ok: bool,
    /// a, b, â, b̂, k1, k2, k3 all finite and > 0.
    pub gains_positive: bool,
    /// |continuity_residual| ≤ [`GAIN_CHECK_TOL`]·(1 + |a·l^(α−1) + b·l^β|).
    pub continuous: bool,
    /// |differentiability_residual| ≤ [`GAIN_CHECK_TOL`]·(1 + |a(α−1)l^(α−2) + bβ·l^(β−1)|).
    pub differentiable: bool,
}

/// The four sides of eqs 35 and 38: (outer value, inner value, outer slope, inner slope).
fn sides(p: &SurfaceParams) -> (f64, f64, f64, f64) {
    let l = p.l_deg;
    let th = l.tanh();
    let outer = p.a * l.powf(p.alpha - 1.0) + p.b * l.powf(p.beta);
    let inner = p.a_hat * l + p.b_hat * th;
    let outer_slope =
        p.a * (p.alpha - 1.0) * l.powf(p.alpha - 2.0) + p.b * p.beta * l.powf(p.beta - 1.0);
    let inner_slope = p.a_hat + p.b_hat * (1.0 - th * th);
    (outer, inner, outer_slope, inner_slope)
}

fn positive(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

fn finite_or_inf(x: f64) -> f64 {
    if x.is_finite() { x } else { f64::INFINITY }
}

/// Σ of the two fixed-time terms 2^((2−α)/2)/(g1(2−α)) + 2^((1−β)/2)/(g2(β−1)) (Lemma 1).
fn two_term_bound(g1: f64, g2: f64, alpha: f64, beta: f64) -> f64 {
    2f64.powf((2.0 - alpha) / 2.0) / (g1 * (2.0 - alpha))
        + 2f64.powf((1.0 - beta) / 2.0) / (g2 * (beta - 1.0))
}

/// Eq 35 as a requirement: `Ok` when the surface is continuous at |e1| = l to
/// [`GAIN_CHECK_TOL`] (the [`JointGainReport::continuous`] test), else a one-line message
/// with the residual, the tolerance and the â eq 35 gives. `DlfnnNtsmcParams::validate` calls
/// it, so no controller runs with a jump in s.
pub fn require_continuity(p: &SurfaceParams) -> Result<(), String> {
    let (outer, inner, _, _) = sides(p);
    let residual = outer - inner;
    let tol = GAIN_CHECK_TOL * (1.0 + outer.abs());
    if residual.is_finite() && residual.abs() <= tol {
        return Ok(());
    }
    Err(format!(
        "dlfnn-ntsmc: surface.a_hat = {} breaks eq 35 (s continuous at |e1| = l_deg given a, b, b_hat, alpha, beta, l_deg): residual {residual:+.4e} deg/s, tolerance {tol:.3e}; eq 35 gives a_hat = {}",
        p.a_hat,
        p.continuous_a_hat()
    ))
}

/// [`check_joint`] for every joint of a DLFNN-NTSMC parameter set.
pub fn check_params(p: &crate::dlfnn_ntsmc::DlfnnNtsmcParams) -> [JointGainReport; crate::JOINTS] {
    std::array::from_fn(|j| {
        check_joint(
            &p.surface,
            &ReachingGains {
                k1: p.k1[j],
                k2: p.k2[j],
                k3: p.k3[j],
            },
        )
    })
}

/// Check one joint's surface and reaching gains against the paper's conditions (eqs 35, 38)
/// and compute its fixed-time bounds (eqs 39, 40). See [`JointGainReport`] for each field.
pub fn check_joint(surface: &SurfaceParams, reaching: &ReachingGains) -> JointGainReport {
    let p = surface;
    let (outer, inner, outer_slope, inner_slope) = sides(p);
    let continuity_residual = finite_or_inf(outer - inner);
    let differentiability_residual = finite_or_inf(outer_slope - inner_slope);
    let within =
        |r: f64, scale: f64| r.is_finite() && r.abs() <= GAIN_CHECK_TOL * (1.0 + scale.abs());

    let alpha_ok = p.alpha > 1.0 && p.alpha < 2.0;
    let beta_ok = p.beta.is_finite() && p.beta > 1.0;
    let l_ok = positive(p.l_deg);
    let surface_positive = [p.a, p.b, p.a_hat, p.b_hat].into_iter().all(positive);
    let reaching_positive = [reaching.k1, reaching.k2, reaching.k3]
        .into_iter()
        .all(positive);

    let t1_s = if alpha_ok && beta_ok && positive(reaching.k1) && positive(reaching.k2) {
        finite_or_inf(two_term_bound(reaching.k1, reaching.k2, p.alpha, p.beta))
    } else {
        f64::INFINITY
    };
    let t2_s = if alpha_ok && beta_ok && l_ok && surface_positive {
        let t_b = (p.a_hat * p.l_deg / p.b_hat + 1.0).ln() / p.a_hat;
        finite_or_inf(two_term_bound(p.a, p.b, p.alpha, p.beta) + t_b)
    } else {
        f64::INFINITY
    };

    JointGainReport {
        continuity_residual,
        differentiability_residual,
        t1_s,
        t2_s,
        alpha_ok,
        beta_ok,
        l_ok,
        gains_positive: surface_positive && reaching_positive,
        continuous: within(continuity_residual, outer),
        differentiable: within(differentiability_residual, outer_slope),
    }
}

/// The (â, b̂) that make s both continuous (eq 35) and differentiable (eq 38) at |e1| = l,
/// given a, b, α, β and l (the `a_hat`, `b_hat` of `surface` are ignored).
///
/// Eqs 35 and 38 are linear in (â, b̂):
///   â·l + b̂·tanh l = a·l^(α−1) + b·l^β,
///   â + b̂·sech² l = a(α−1)l^(α−2) + bβ·l^(β−1),
/// with determinant l·sech² l − tanh l < 0 for every l > 0, so the solution is unique.
/// Returns `None` unless both â and b̂ are finite and > 0 (the surface requires positive
/// gains). For the paper's a = b = 1e-3, α = 1.5, β = 1.2, l = 0.2 the solution has â < 0, so
/// no admissible pair exists: the paper's surface is continuous but not differentiable.
pub fn differentiable_pair(surface: &SurfaceParams) -> Option<(f64, f64)> {
    let l = surface.l_deg;
    if !positive(l) {
        return None;
    }
    let (value, _, slope, _) = sides(surface);
    let th = l.tanh();
    let sech2 = 1.0 - th * th;
    let det = l * sech2 - th;
    if !(det.is_finite() && det != 0.0) {
        return None;
    }
    let a_hat = (value * sech2 - th * slope) / det;
    let b_hat = (l * slope - value) / det;
    (positive(a_hat) && positive(b_hat)).then_some((a_hat, b_hat))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_surface() -> SurfaceParams {
        SurfaceParams::PAPER
    }

    const PAPER_FE: ReachingGains = ReachingGains {
        k1: 2.8e-2,
        k2: 1e-3,
        k3: 1e-2,
    };
    const PAPER_AA: ReachingGains = ReachingGains {
        k1: 1e-2,
        k2: 1e-3,
        k3: 1e-2,
    };

    /// x equals `want` to 3 significant figures (|x − want| ≤ half a unit in the 3rd figure).
    fn assert_3sf(x: f64, want: f64) {
        let half_unit = 0.5 * 10f64.powf(want.abs().log10().floor() - 2.0);
        assert!((x - want).abs() <= half_unit, "{x} is not {want} to 3 s.f.");
    }

    /// One-sided finite-difference estimates at e1 = l from σ of ntsmc.rs, independent of
    /// this module's formulas: (outer limit − σ(l), right slope − left slope).
    fn fd_residuals(p: &SurfaceParams, h: f64) -> (f64, f64) {
        let l = p.l_deg;
        let (s1, s2) = (p.sigma(l + h), p.sigma(l + 2.0 * h));
        let right_slope = (s2 - s1) / h; // outer branch only
        let right_limit = s1 - h * right_slope; // linear extrapolation to l⁺
        let left_slope = (p.sigma(l) - p.sigma(l - h)) / h; // inner branch (|e1| ≤ l)
        (right_limit - p.sigma(l), right_slope - left_slope)
    }

    #[test]
    fn paper_gains_are_continuous_but_not_differentiable() {
        let p = paper_surface();
        let r = check_joint(&p, &PAPER_FE);
        let (outer, inner, outer_slope, inner_slope) = sides(&p);
        // Both sides of eq 35 ≈ 5.92e-4; the residual is below 1e-6.
        assert_3sf(outer, 5.92e-4);
        assert_3sf(inner, 5.92e-4);
        assert!(r.continuity_residual.abs() < 1e-6, "{r:?}");
        assert!(r.continuous);
        // Eq 38: the outer slope 1.99e-3 against the inner 2.94e-3.
        assert_3sf(outer_slope, 1.99e-3);
        assert_3sf(inner_slope, 2.94e-3);
        assert_3sf(r.differentiability_residual, -9.48e-4);
        assert!(!r.differentiable);
        assert!(r.alpha_ok && r.beta_ok && r.l_ok && r.gains_positive);
        // The same from independent one-sided difference quotients of σ.
        let (fd_c, fd_d) = fd_residuals(&p, 1e-6);
        assert!((fd_c - r.continuity_residual).abs() < 1e-12, "{fd_c}");
        assert!((fd_d - r.differentiability_residual).abs() < 1e-7, "{fd_d}");
    }

    #[test]
    fn paper_fixed_time_bounds_are_hours() {
        let p = paper_surface();
        let (fe, aa) = (check_joint(&p, &PAPER_FE), check_joint(&p, &PAPER_AA));
        // By hand: 2^0.25/(k1·0.5) + 2^(−0.1)/(k2·0.2).
        let c1 = 2f64.powf(0.25) / 0.5;
        let c2 = 2f64.powf(-0.1) / 0.2;
        assert!((fe.t1_s - (c1 / 2.8e-2 + c2 / 1e-3)).abs() < 1e-9);
        assert!((aa.t1_s - (c1 / 1e-2 + c2 / 1e-3)).abs() < 1e-9);
        assert!((fe.t1_s - 4750.0).abs() < 1.0, "{}", fe.t1_s); // 84.94 + 4665.17
        assert!(fe.t1_s > 1e3 && fe.t1_s < 1e4 && aa.t1_s > fe.t1_s);
        let t_b = (1.975e-3 * 0.2 / 1e-3 + 1.0f64).ln() / 1.975e-3;
        assert!((fe.t2_s - (c1 / 1e-3 + c2 / 1e-3 + t_b)).abs() < 1e-9);
        assert!(fe.t2_s > 7e3 && fe.t2_s < 7.3e3, "{}", fe.t2_s);
        assert_eq!(fe.t2_s, aa.t2_s);
    }

    #[test]
    fn no_positive_differentiable_pair_for_the_paper() {
        assert_eq!(differentiable_pair(&paper_surface()), None);
    }

    #[test]
    fn differentiable_pair_makes_both_residuals_vanish() {
        // With α = 1.5, β = 1.2, l = 0.2 a positive pair needs about 6.46·a < b < 7.71·a.
        let mut p = SurfaceParams {
            a: 1.0,
            b: 7.0,
            ..paper_surface()
        };
        let (a_hat, b_hat) = differentiable_pair(&p).expect("a positive pair");
        assert!(a_hat > 0.0 && b_hat > 0.0);
        p.a_hat = a_hat;
        p.b_hat = b_hat;
        let r = check_joint(
            &p,
            &ReachingGains {
                k1: 1.0,
                k2: 1.0,
                k3: 1.0,
            },
        );
        assert!(r.continuity_residual.abs() < 1e-12, "{r:?}");
        assert!(r.differentiability_residual.abs() < 1e-12, "{r:?}");
        assert!(r.continuous && r.differentiable);
        // The eq 35 â of ntsmc.rs agrees.
        assert!((p.continuous_a_hat() - a_hat).abs() < 1e-12);
        // And σ itself has no kink: one-sided quotients agree to O(h·σ'').
        let (fd_c, fd_d) = fd_residuals(&p, 1e-7);
        assert!(fd_c.abs() < 1e-9, "{fd_c}");
        assert!(fd_d.abs() < 1e-5, "{fd_d}");
        // Outside the window no positive pair exists.
        for b in [6.0, 8.0] {
            assert_eq!(differentiable_pair(&SurfaceParams { b, ..p }), None);
        }
    }

    #[test]
    fn failed_preconditions_give_infinite_bounds_never_nan() {
        let p = paper_surface();
        let cases = [
            SurfaceParams { alpha: 2.0, ..p },
            SurfaceParams { alpha: 2.5, ..p },
            SurfaceParams { beta: 1.0, ..p },
            SurfaceParams {
                beta: f64::NAN,
                ..p
            },
            SurfaceParams { l_deg: 0.0, ..p },
            SurfaceParams { l_deg: -1.0, ..p },
            SurfaceParams { a: 0.0, ..p },
            SurfaceParams { b_hat: -1e-3, ..p },
            SurfaceParams {
                a_hat: f64::INFINITY,
                ..p
            },
        ];
        for s in cases {
            let r = check_joint(&s, &PAPER_FE);
            assert!(!r.continuity_residual.is_nan(), "{s:?}");
            assert!(!r.differentiability_residual.is_nan(), "{s:?}");
            assert_eq!(r.t2_s, f64::INFINITY, "{s:?}");
            assert!(!(r.alpha_ok && r.beta_ok && r.l_ok && r.gains_positive));
        }
        let r = check_joint(&SurfaceParams { alpha: 2.5, ..p }, &PAPER_FE);
        assert!(!r.alpha_ok && r.t1_s == f64::INFINITY);
        let r = check_joint(&SurfaceParams { l_deg: 0.0, ..p }, &PAPER_FE);
        assert!(!r.l_ok && r.differentiability_residual == f64::INFINITY);
        let zero_k1 = ReachingGains {
            k1: 0.0,
            ..PAPER_FE
        };
        let r = check_joint(&p, &zero_k1);
        assert!(!r.gains_positive && r.t1_s == f64::INFINITY && r.t2_s.is_finite());
        let zero_k3 = ReachingGains {
            k3: 0.0,
            ..PAPER_FE
        };
        assert!(!check_joint(&p, &zero_k3).gains_positive);
        assert_eq!(
            differentiable_pair(&SurfaceParams { l_deg: 0.0, ..p }),
            None
        );
    }
}
