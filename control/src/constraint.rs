//! The exponential constraint terms of the paper (eqs 27-30):
//!
//! F(x) = k·x̄²·(exp(x²/(x̄² − x²)) − 1) for |x| < x̄.
//!
//! They act as time-varying PD gains in the control law (the term −s·(F_p + F_v) of eq 33): small
//! near the origin, growing without bound as |x| → x̄. As x̄ → ∞, F(x) → k·x² (eqs 29-30).
//!
//! Numerics: with r = x/x̄ and q = r²/(1 − r²), x̄²·(e^q − 1) = x²/(1 − r²) · (e^q − 1)/q, which
//! is finite for every finite x and every x̄ > 0 including +∞ (no x̄² overflow, no ∞·0). At or
//! beyond the bound, and once q exceeds [`Q_MAX`], the term is capped at its value at q = Q_MAX
//! so it never becomes infinite; reaching the bound is reported so the supervisor can act.

/// Largest exponent argument q evaluated; beyond it (from |x| ≈ 0.91·x̄ on) the term is held
/// at k·x̄²·(e^5 − 1) ≈ 147·k·x̄². A larger cap only adds a gain on s that the valve delay
/// cannot follow: the loop then chatters at full pressure along the bound (docs/constraints.md).
pub const Q_MAX: f64 = 5.0;

/// One evaluated constraint term.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConstraintValue {
    /// The (capped) value of F(x).
    pub value: f64,
    /// True when |x| ≥ x̄ (the constraint is violated) or x is not finite.
    pub at_bound: bool,
}

/// (e^q − 1)/q, continuous at q = 0.
#[inline]
fn expm1_over(q: f64) -> f64 {
    if q < 1e-8 {
        1.0 + 0.5 * q
    } else {
        q.exp_m1() / q
    }
}

/// F(x) = k·x̄²·(exp(x²/(x̄² − x²)) − 1), capped (see the module documentation).
///
/// `k` ≥ 0, `x_max` > 0 (may be +∞). Never returns NaN or ±∞ for finite `k`.
#[inline]
pub fn exp_term(k: f64, x: f64, x_max: f64) -> ConstraintValue {
    let cap = |x_max: f64| {
        // Value at q = Q_MAX: x̄²·(e^Q − 1). A NaN x with x̄ = ∞ caps as if x̄ = 1.
        let xm = if x_max.is_finite() { x_max } else { 1.0 };
        k * xm * xm * Q_MAX.exp_m1()
    };
    if !x.is_finite() {
        return ConstraintValue {
            value: cap(x_max),
            at_bound: true,
        };
    }
    let r = x / x_max; // 0 when x_max = ∞
    let r2 = r * r;
    if r2 >= 1.0 {
        return ConstraintValue {
            value: cap(x_max),
            at_bound: true,
        };
    }
    let q = r2 / (1.0 - r2);
    if q > Q_MAX {
        return ConstraintValue {
            value: cap(x_max),
            at_bound: false,
        };
    }
    ConstraintValue {
        value: k * x * x / (1.0 - r2) * expm1_over(q),
        at_bound: false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn direct(k: f64, x: f64, xm: f64) -> f64 {
        k * xm * xm * ((x * x / (xm * xm - x * x)).exp() - 1.0)
    }

    #[test]
    fn matches_the_printed_formula_inside_the_bound() {
        for &(x, xm) in &[
            (0.5, 5.0),
            (-3.0, 5.0),
            (4.5, 5.0),
            (9.0, 10.0),
            (0.01, 0.2),
        ] {
            let v = exp_term(0.3, x, xm);
            let d = direct(0.3, x, xm);
            assert!(
                (v.value - d).abs() <= 1e-12 * d.abs().max(1e-300),
                "{x} {xm}"
            );
            assert!(!v.at_bound);
        }
    }

    #[test]
    fn tends_to_k_x_squared_as_bound_grows() {
        let (k, x) = (0.01, 3.0);
        let mut last_err = f64::INFINITY;
        for &xm in &[10.0, 100.0, 1e3, 1e5, 1e10, 1e200, f64::INFINITY] {
            let err = (exp_term(k, x, xm).value - k * x * x).abs();
            assert!(err <= last_err, "error must shrink with x̄ = {xm}");
            last_err = err;
        }
        assert_eq!(exp_term(k, x, f64::INFINITY).value, k * x * x);
        assert!((exp_term(k, x, 1e5).value - k * x * x).abs() < 1e-9);
    }

    #[test]
    fn is_capped_and_flagged_at_and_beyond_the_bound() {
        let at = exp_term(1.0, 5.0, 5.0);
        let beyond = exp_term(1.0, -7.0, 5.0);
        let near = exp_term(1.0, 4.99999, 5.0);
        assert!(at.at_bound && beyond.at_bound && !near.at_bound);
        assert!(at.value.is_finite() && at.value == beyond.value && near.value == at.value);
        assert!(exp_term(1.0, f64::NAN, 5.0).at_bound);
    }

    #[test]
    fn series_and_expm1_agree_at_the_switch() {
        for q in [
            1e-12f64,
            1e-6,
            1e-3,
            0.009_999_999,
            0.01,
            0.010_000_001,
            0.5,
        ] {
            let exact = q.exp_m1() / q;
            assert!((expm1_over(q) - exact).abs() <= 4e-16 * exact, "q = {q}");
        }
    }

    #[test]
    fn is_even_and_increasing_in_x() {
        let mut prev = -1.0;
        for i in 0..500 {
            let x = i as f64 * 0.01;
            let v = exp_term(2.0, x, 5.0).value;
            assert_eq!(v, exp_term(2.0, -x, 5.0).value);
            assert!(v >= prev);
            prev = v;
        }
    }

    proptest! {
        #[test]
        fn never_nan_or_infinite(k in 0.0..1e3f64, x in -1e6..1e6f64, xm in 1e-6..1e12f64) {
            let v = exp_term(k, x, xm);
            prop_assert!(v.value.is_finite() && v.value >= 0.0);
        }
    }
}
