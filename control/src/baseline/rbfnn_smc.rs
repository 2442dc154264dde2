//! RBF neural-network sliding mode control (J. Liu's textbook form, our sign convention),
//! per joint:
//!
//! ```text
//! e1 = θ − θd (deg), e2 = θ̇ − θ̇d (deg/s), s = e2 + λ·e1 (deg/s)
//! X = [θ, θ̇] (deg, deg/s), h_j = exp(−‖X − c_j‖² / (2δ²)), j = 1..11
//! D̂_bar = Ŵᵀh (bar), D̂ = M*·D̂_bar (deg/s²)
//! u = −Ŵᵀh + (1/M*)·[θ̈d − λ·e2 − K_s·s − ε_n·sat(s/L)],  then saturated
//! Ŵ̇ = Γ·(s·h − a_d·Ŵ)   (σ-modification), forward Euler at dt
//! ```
//!
//! Anti-windup: besides the σ-leakage, the s·h learning term is skipped in a sample where u is
//! saturated and learning would push u further into saturation (s·u_raw < 0), and each weight
//! is clamped to |Ŵ_j| ≤ 2·dp_max (a box projection; normal operation uses a small fraction
//! of it), so an absurd finite sample cannot leave the weights unrecoverable.
//!
//! Gains are per joint; the network geometry (δ, centre span) is shared. The centres lie on the
//! diagonal of the box [−span_θ, span_θ] × [−span_θ̇, span_θ̇], evenly spaced, as in Liu's
//! examples. See `docs/baselines.md` for units, the paper mapping and the defaults.

use serde::{Deserialize, Serialize};

use super::{check_per_joint, check_positive, check_setup, inputs_finite, sat};
use crate::joint::{Command, Controller, JOINTS, LoopSetup, Measurement, PerJoint, Reference};

/// Number of hidden Gaussian neurons (the paper's m = 11).
pub const RBF_NEURONS: usize = 11;

/// Parameters of [`RbfnnSmc`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RbfnnSmcParams {
    /// Surface slope λ (1/s), > 0.
    pub lambda: PerJoint<f64>,
    /// Learning rate Γ (bar/deg: Ŵ̇ in bar/s per unit s in deg/s), > 0.
    pub gamma: PerJoint<f64>,
    /// Proportional reaching gain K_s (1/s), > 0.
    pub k_s: PerJoint<f64>,
    /// Robust switching gain ε_n (deg/s²), ≥ 0.
    pub eps_n: PerJoint<f64>,
    /// σ-modification leakage a_d ((deg/s)/bar; the leakage rate is Γ·a_d in 1/s), ≥ 0.
    pub a_d: PerJoint<f64>,
    /// Boundary-layer width L of sat(s/L) (deg/s), > 0.
    pub boundary_l: PerJoint<f64>,
    /// Gaussian width δ (deg and deg/s, the same number on both inputs), > 0.
    pub width_delta: f64,
    /// Half-spans of the centres: [θ (deg), θ̇ (deg/s)], > 0; centre j is
    /// (−span + 2·span·j/10) on each axis.
    pub centre_span_deg: [f64; 2],
}

impl RbfnnSmcParams {
    /// The paper's values mapped onto this form (see `docs/baselines.md`): P → Γ, K_s → K_s,
    /// ε_n → ε_n, a_d → a_d, L → boundary L, δ → δ, c → λ; the centre span, which the paper
    /// does not give, is the default's. In our units these gains are tiny: a reference point,
    /// not a working tuning.
    pub fn paper() -> Self {
        Self {
            lambda: [200.0; JOINTS],
            gamma: [5e-3; JOINTS],
            k_s: [1e-2; JOINTS],
            eps_n: [1.2e-2; JOINTS],
            a_d: [8e-3; JOINTS],
            boundary_l: [0.1; JOINTS],
            width_delta: 10.0,
            ..Self::tuning_start()
        }
    }

    /// Check every field: finite, and > 0 (≥ 0 for `eps_n`, `a_d`).
    pub fn validate(&self) -> Result<(), String> {
        check_per_joint("lambda", &self.lambda, true)?;
        check_per_joint("gamma", &self.gamma, true)?;
        check_per_joint("k_s", &self.k_s, true)?;
        check_per_joint("eps_n", &self.eps_n, false)?;
        check_per_joint("a_d", &self.a_d, false)?;
        check_per_joint("boundary_l", &self.boundary_l, true)?;
        check_positive("width_delta", self.width_delta)?;
        check_positive("centre_span_deg[0] (theta)", self.centre_span_deg[0])?;
        check_positive("centre_span_deg[1] (omega)", self.centre_span_deg[1])?;
        Ok(())
    }

    /// [`Self::validate`] plus the loop: dt, M*, dp_max valid, and the σ-leakage per sample
    /// Γ·a_d·dt < 1 (otherwise forward Euler overshoots the weights through zero).
    pub fn validate_for(&self, setup: &LoopSetup) -> Result<(), String> {
        self.validate()?;
        check_setup(setup)?;
        for j in 0..JOINTS {
            let x = self.gamma[j] * self.a_d[j] * setup.dt_s;
            if x >= 1.0 {
                return Err(format!(
                    "gamma·a_d·dt for {} must be < 1, got {x}",
                    crate::joint::Joint::ALL[j].name()
                ));
            }
        }
        Ok(())
    }

    /// The centres c_j = (c_θ,j, c_θ̇,j), j = 0..10.
    pub fn centres(&self) -> [[f64; 2]; RBF_NEURONS] {
        let mut c = [[0.0; 2]; RBF_NEURONS];
        for (j, cj) in c.iter_mut().enumerate() {
            let f = -1.0 + 2.0 * j as f64 / (RBF_NEURONS - 1) as f64;
            *cj = [f * self.centre_span_deg[0], f * self.centre_span_deg[1]];
        }
        c
    }
}

impl RbfnnSmcParams {
    /// The hand-reasoned starting point of the tuning procedure (docs/tuning.md), a stable one for our units (reasoning in `docs/baselines.md`).
    pub fn tuning_start() -> Self {
        Self {
            lambda: [10.0; JOINTS],
            gamma: [0.02; JOINTS],
            k_s: [20.0; JOINTS],
            eps_n: [5.0; JOINTS],
            a_d: [1.0; JOINTS],
            boundary_l: [1.0; JOINTS],
            width_delta: 40.0,
            centre_span_deg: [20.0, 30.0],
        }
    }
}

impl Default for RbfnnSmcParams {
    /// The tuned defaults: `carpal tune --controller rbfnn-smc --budget 1000` (search seed 1) from
    /// [`RbfnnSmcParams::tuning_start`], docs/tuning.md.
    fn default() -> Self {
        Self {
            lambda: [11.323969720418559; JOINTS],
            gamma: [0.03484126945896208; JOINTS],
            k_s: [12.610986373231652; JOINTS],
            eps_n: [29.567151260314816; JOINTS],
            a_d: [1.7604027261713797; JOINTS],
            boundary_l: [0.6535776604201811; JOINTS],
            width_delta: 32.37218067304838,
            ..Self::tuning_start()
        }
    }
}

/// RBFNN sliding mode controller for the three joints (see the module docs).
#[derive(Clone, Debug)]
pub struct RbfnnSmc {
    params: RbfnnSmcParams,
    setup: LoopSetup,
    centres: [[f64; 2]; RBF_NEURONS],
    inv_two_delta_sq: f64,
    /// Output weights Ŵ per joint (bar).
    weights: PerJoint<[f64; RBF_NEURONS]>,
}

impl RbfnnSmc {
    /// A controller with zero initial weights. Call [`RbfnnSmcParams::validate_for`] first:
    /// invalid parameters give a controller whose output is finite but meaningless.
    pub fn new(params: RbfnnSmcParams, setup: LoopSetup) -> Self {
        let centres = params.centres();
        let inv_two_delta_sq = 1.0 / (2.0 * params.width_delta * params.width_delta);
        Self {
            params,
            setup,
            centres,
            inv_two_delta_sq,
            weights: [[0.0; RBF_NEURONS]; JOINTS],
        }
    }

    /// The parameters in use.
    pub fn params(&self) -> &RbfnnSmcParams {
        &self.params
    }

    /// The current output weights Ŵ per joint (bar).
    pub fn weights(&self) -> &PerJoint<[f64; RBF_NEURONS]> {
        &self.weights
    }

    /// Hidden-layer outputs h(X) for X = [θ, θ̇].
    #[inline]
    fn hidden(&self, theta: f64, omega: f64) -> [f64; RBF_NEURONS] {
        let mut h = [0.0; RBF_NEURONS];
        for (hj, c) in h.iter_mut().zip(&self.centres) {
            let (a, b) = (theta - c[0], omega - c[1]);
            *hj = (-(a * a + b * b) * self.inv_two_delta_sq).exp();
        }
        h
    }
}

impl Controller for RbfnnSmc {
    fn step(&mut self, y: &Measurement, r: &Reference) -> Command {
        let p = &self.params;
        let mut cmd = Command::default();
        for j in 0..JOINTS {
            let m_star = self.setup.m_star_deg_s2_per_bar[j];
            let w = self.weights[j];
            if !inputs_finite(j, y, r) {
                // No usable sample: command ΔP = 0, keep the weights, report s = D̂ = 0.
                continue;
            }
            let e1 = y.theta_deg[j] - r.theta_deg[j];
            let e2 = y.omega_deg_s[j] - r.omega_deg_s[j];
            let s = e2 + p.lambda[j] * e1;
            let h = self.hidden(y.theta_deg[j], y.omega_deg_s[j]);
            let d_hat_bar: f64 = w.iter().zip(&h).map(|(a, b)| a * b).sum();
            let u_raw = -d_hat_bar
                + (r.accel_deg_s2[j]
                    - p.lambda[j] * e2
                    - p.k_s[j] * s
                    - p.eps_n[j] * sat(s / p.boundary_l[j]))
                    / m_star;
            let u = self.setup.limits.clamp(j, u_raw);
            let saturated = u != u_raw;

            // σ-modified weight law, learning frozen while it would deepen saturation.
            let learn = if saturated && s * u_raw < 0.0 { 0.0 } else { s };
            let g = p.gamma[j] * self.setup.dt_s;
            let w_max = 2.0 * self.setup.limits.dp_max_bar[j];
            let mut next = w;
            for (wk, hk) in next.iter_mut().zip(&h) {
                *wk = (*wk + g * (learn * hk - p.a_d[j] * *wk)).clamp(-w_max, w_max);
            }
            if next.iter().all(|x| x.is_finite()) {
                self.weights[j] = next;
            }

            let d_hat = m_star * d_hat_bar;
            cmd.dp_bar[j] = u;
            cmd.d_hat_deg_s2[j] = if d_hat.is_finite() { d_hat } else { 0.0 };
            cmd.s_deg_s[j] = if s.is_finite() { s } else { 0.0 };
        }
        cmd
    }

    fn reset(&mut self) {
        self.weights = [[0.0; RBF_NEURONS]; JOINTS];
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::*;
    use super::*;

    fn ctl() -> RbfnnSmc {
        RbfnnSmc::new(RbfnnSmcParams::tuning_start(), setup())
    }

    #[test]
    fn defaults_and_paper_values_validate() {
        assert_eq!(
            RbfnnSmcParams::tuning_start().validate_for(&setup()),
            Ok(())
        );
        assert_eq!(RbfnnSmcParams::paper().validate_for(&setup()), Ok(()));
        assert_eq!(RbfnnSmcParams::paper().gamma, [5e-3; JOINTS]);
        assert_eq!(RbfnnSmcParams::paper().lambda, [200.0; JOINTS]);
    }

    #[test]
    fn tracks_a_slow_sine_and_learning_is_what_makes_it() {
        // Reached: 0.24° (ideal plant, 5..20 s). Without learning the same loop is off by
        // several degrees, so the bound tests the network, not the feedback alone.
        let r = track_slow_sine(&mut ctl(), &mut Plant::ideal());
        for e in r.max_e1_after {
            assert!(e < 0.5, "max |e1| after 5 s = {e}");
        }
        let slow = RbfnnSmcParams {
            gamma: [1e-6; JOINTS],
            ..RbfnnSmcParams::tuning_start()
        };
        let r0 = track_slow_sine(&mut RbfnnSmc::new(slow, setup()), &mut Plant::ideal());
        assert!(
            r0.max_e1_after[0] > 4.0,
            "without learning: {:?}",
            r0.max_e1_after
        );
    }

    #[test]
    fn estimate_approaches_the_disturbance() {
        let r = track_slow_sine(&mut ctl(), &mut Plant::ideal());
        let d = Plant::disturbance(r.theta_end[0]);
        assert!(
            (r.last.d_hat_deg_s2[0] - d).abs() < 0.05 * 9000.0,
            "{:?} vs {d}",
            r.last
        );
    }

    #[test]
    fn stays_stable_with_delay_lag_and_quantisation() {
        // Reached: 0.24°.
        check_stable_with_delay_lag_and_quantisation(&mut ctl(), 1.0);
    }

    #[test]
    fn saturation_holds_and_weights_do_not_wind_up() {
        let bounded = |c: &RbfnnSmc| {
            assert!(
                c.weights()
                    .iter()
                    .flatten()
                    .all(|w| w.is_finite() && w.abs() < 10.0)
            );
        };
        check_saturation_then_recovery(&mut ctl(), bounded, 0.5);
    }

    #[test]
    fn non_finite_samples_command_zero_and_the_loop_recovers() {
        let finite = |c: &RbfnnSmc| assert!(c.weights().iter().flatten().all(|w| w.is_finite()));
        check_non_finite_recovery(&mut ctl(), finite, 0.5);
    }

    #[test]
    fn reset_restores_the_initial_behaviour_bit_for_bit() {
        check_reset_restores_bits(ctl);
    }

    #[test]
    fn validate_names_the_bad_field() {
        // Scalar fields have no " for <joint>", so the prefix is the field name alone.
        check_validate_names_the_bad_field(
            RbfnnSmcParams::tuning_start,
            RbfnnSmcParams::validate,
            str::to_string,
            &[
                ("lambda", |p| p.lambda[0] = 0.0),
                ("gamma", |p| p.gamma[1] = f64::NAN),
                ("k_s", |p| p.k_s[2] = -1.0),
                ("eps_n", |p| p.eps_n[0] = -0.1),
                ("a_d", |p| p.a_d[1] = f64::INFINITY),
                ("boundary_l", |p| p.boundary_l[2] = 0.0),
                ("width_delta", |p| p.width_delta = 0.0),
                ("centre_span_deg[0]", |p| p.centre_span_deg[0] = f64::NAN),
                ("centre_span_deg[1]", |p| p.centre_span_deg[1] = -3.0),
            ],
        );
        let mut p = RbfnnSmcParams::tuning_start();
        p.gamma[0] = 1e3;
        p.a_d[0] = 10.0;
        assert!(
            p.validate_for(&setup())
                .unwrap_err()
                .contains("gamma·a_d·dt")
        );
        let mut s = setup();
        s.m_star_deg_s2_per_bar[1] = 0.0;
        assert!(
            RbfnnSmcParams::tuning_start()
                .validate_for(&s)
                .unwrap_err()
                .contains("m_star")
        );
    }
}
