//! Disturbance-observer-based integral sliding mode control (DO-ISMC), per joint: a Chen-style
//! nonlinear disturbance observer (W.-H. Chen et al., IEEE TIE 47:932–938, 2000) specialised to
//! θ̈ = M*·u + D, and an integral sliding surface.
//!
//! ```text
//! e1 = θ − θd (deg), e2 = θ̇ − θ̇d (deg/s)
//! observer:  D̂_k = (1 − α)·D̂_{k−1} + (α/Ts)·[θ̇_k − θ̇_{k−1} − Ts·M*·u_{k−1}],  α = min(L·Ts, 1)
//!            (α = L·Ts is the discretised D̂̇ = L·(D − D̂)), optionally low-passed:
//!            D̂f_k = D̂f_{k−1} + Ts/(τ + Ts)·(D̂_k − D̂f_{k−1})   (τ = 0: off)
//! surface:   s = e2 + λ1·e1 + λ2·∫e1 dt (deg/s)
//! control:   u = (1/M*)·[θ̈d − λ1·e2 − λ2·e1 − D̂f − K·s − d_m·sat(s/φ)],  then saturated
//! ```
//!
//! u_{k−1} in the observer is the applied (saturated) input. ∫e1 uses conditional integration:
//! it is frozen in a sample where u saturates and integrating would push u further into
//! saturation (u_raw·e1 < 0, since ∂u/∂∫e1 < 0). Both D̂ and the integral's share of u are
//! bounded by twice the input authority, |D̂| ≤ 2·M*·dp_max and |λ2·K·∫e1| ≤ 2·M*·dp_max, so an
//! absurd (huge but finite) sample cannot leave the state unrecoverable. The observer needs two consecutive good
//! samples: it holds D̂ at the first sample after construction, reset or a non-finite sample.
//!
//! All gains are per joint. See `docs/baselines.md` for units, the paper mapping, defaults and
//! the observer's noise amplification.

use serde::{Deserialize, Serialize};

use super::{check_per_joint, check_setup, inputs_finite, sat};
use crate::joint::{Command, Controller, JOINTS, LoopSetup, Measurement, PerJoint, Reference};

/// Parameters of [`DoIsmc`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DoIsmcParams {
    /// Gain λ1 of e1 in the surface (1/s), > 0.
    pub lambda1: PerJoint<f64>,
    /// Gain λ2 of ∫e1 in the surface (1/s²), ≥ 0 (0: no integral term).
    pub lambda2: PerJoint<f64>,
    /// Observer gain L (1/s, the observer's bandwidth), > 0.
    pub observer_gain_l: PerJoint<f64>,
    /// Time constant τ of the low-pass on the observer output (s), ≥ 0 (0: off).
    pub observer_lpf_tau_s: PerJoint<f64>,
    /// Proportional reaching gain K (1/s), > 0.
    pub k: PerJoint<f64>,
    /// Switching gain d_m, the assumed bound on |D − D̂| (deg/s²), ≥ 0.
    pub d_m: PerJoint<f64>,
    /// Boundary-layer width φ of sat(s/φ) (deg/s), > 0.
    pub phi: PerJoint<f64>,
}

impl DoIsmcParams {
    /// The paper's values mapped onto this form (see `docs/baselines.md`): K → k, d_m → d_m,
    /// P → observer L·Ts, i.e. L = P / 1 ms = 2 1/s. λ1, λ2, φ and τ are not given by the
    /// paper and are the default's. In our units these gains are tiny: a reference point.
    pub fn paper() -> Self {
        Self {
            observer_gain_l: [2.0; JOINTS],
            k: [0.01; JOINTS],
            d_m: [1.5e-3; JOINTS],
            ..Self::tuning_start()
        }
    }

    /// Check every field: finite, and > 0 (≥ 0 for `lambda2`, `observer_lpf_tau_s`, `d_m`).
    pub fn validate(&self) -> Result<(), String> {
        check_per_joint("lambda1", &self.lambda1, true)?;
        check_per_joint("lambda2", &self.lambda2, false)?;
        check_per_joint("observer_gain_l", &self.observer_gain_l, true)?;
        check_per_joint("observer_lpf_tau_s", &self.observer_lpf_tau_s, false)?;
        check_per_joint("k", &self.k, true)?;
        check_per_joint("d_m", &self.d_m, false)?;
        check_per_joint("phi", &self.phi, true)?;
        Ok(())
    }

    /// [`Self::validate`] plus the loop (dt, M*, dp_max valid) and L·Ts ≤ 1 (above it the
    /// discrete observer would overshoot; [`DoIsmc`] clamps L·Ts to 1 rather than misbehave).
    pub fn validate_for(&self, setup: &LoopSetup) -> Result<(), String> {
        self.validate()?;
        check_setup(setup)?;
        for j in crate::joint::Joint::ALL {
            let x = self.observer_gain_l[j.index()] * setup.dt_s;
            if x > 1.0 {
                return Err(format!(
                    "observer_gain_l·dt for {} must be <= 1, got {x}",
                    j.name()
                ));
            }
        }
        Ok(())
    }
}

impl DoIsmcParams {
    /// The hand-reasoned starting point of the tuning procedure (docs/tuning.md), a stable one for our units (reasoning in `docs/baselines.md`).
    pub fn tuning_start() -> Self {
        Self {
            lambda1: [10.0; JOINTS],
            lambda2: [25.0; JOINTS],
            observer_gain_l: [20.0; JOINTS],
            observer_lpf_tau_s: [0.0; JOINTS],
            k: [20.0; JOINTS],
            d_m: [5.0; JOINTS],
            phi: [1.0; JOINTS],
        }
    }
}

impl Default for DoIsmcParams {
    /// The tuned defaults: `carpal tune --controller do-ismc --budget 1000` (search seed 1) from
    /// [`DoIsmcParams::tuning_start`], docs/tuning.md.
    fn default() -> Self {
        Self {
            lambda1: [4.764107894057716; JOINTS],
            lambda2: [12.506244386407774; JOINTS],
            observer_gain_l: [13.934167622210133; JOINTS],
            k: [303.0553088254295; JOINTS],
            d_m: [41.19682411486939; JOINTS],
            phi: [0.37421000802197507; JOINTS],
            ..Self::tuning_start()
        }
    }
}

/// Per-joint state of [`DoIsmc`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct JointState {
    /// ∫e1 dt (deg·s).
    int_e1: f64,
    /// Raw observer output D̂ (deg/s²).
    d_hat: f64,
    /// Low-passed observer output (deg/s²).
    d_hat_f: f64,
    /// θ̇ at the previous good sample (deg/s).
    prev_omega: f64,
    /// Applied u at the previous good sample (bar).
    prev_u: f64,
    /// Whether prev_omega and prev_u belong to the immediately preceding sample.
    primed: bool,
}

impl JointState {
    fn is_finite(&self) -> bool {
        [
            self.int_e1,
            self.d_hat,
            self.d_hat_f,
            self.prev_omega,
            self.prev_u,
        ]
        .iter()
        .all(|x| x.is_finite())
    }
}

/// DO-ISMC for the three joints (see the module docs).
#[derive(Clone, Debug)]
pub struct DoIsmc {
    params: DoIsmcParams,
    setup: LoopSetup,
    state: PerJoint<JointState>,
}

impl DoIsmc {
    /// A controller with D̂ = 0 and ∫e1 = 0. Call [`DoIsmcParams::validate_for`] first.
    pub fn new(params: DoIsmcParams, setup: LoopSetup) -> Self {
        Self {
            params,
            setup,
            state: [JointState::default(); JOINTS],
        }
    }

    /// The parameters in use.
    pub fn params(&self) -> &DoIsmcParams {
        &self.params
    }

    /// The current (low-passed) disturbance estimates D̂ per joint (deg/s²).
    pub fn d_hat_deg_s2(&self) -> PerJoint<f64> {
        self.state.map(|s| s.d_hat_f)
    }

    /// The current integrals ∫e1 dt per joint (deg·s).
    pub fn integral_e1(&self) -> PerJoint<f64> {
        self.state.map(|s| s.int_e1)
    }
}

impl Controller for DoIsmc {
    fn step(&mut self, y: &Measurement, r: &Reference) -> Command {
        let p = &self.params;
        let dt = self.setup.dt_s;
        let mut cmd = Command::default();
        for j in 0..JOINTS {
            let m_star = self.setup.m_star_deg_s2_per_bar[j];
            if !inputs_finite(j, y, r) {
                // No usable sample: command ΔP = 0, keep D̂ and ∫e1, re-prime the observer.
                self.state[j].primed = false;
                cmd.d_hat_deg_s2[j] = self.state[j].d_hat_f;
                continue;
            }
            let mut st = self.state[j];
            // Twice the input's authority: no useful estimate is larger (bounds the observer
            // and the integral against absurd finite samples).
            let d_max = 2.0 * m_star * self.setup.limits.dp_max_bar[j];
            let omega = y.omega_deg_s[j];

            if st.primed {
                let alpha = (p.observer_gain_l[j] * dt).min(1.0);
                let innovation = omega - st.prev_omega - dt * m_star * st.prev_u;
                st.d_hat =
                    ((1.0 - alpha) * st.d_hat + alpha / dt * innovation).clamp(-d_max, d_max);
                let tau = p.observer_lpf_tau_s[j];
                st.d_hat_f = if tau > 0.0 {
                    st.d_hat_f + dt / (tau + dt) * (st.d_hat - st.d_hat_f)
                } else {
                    st.d_hat
                };
            }

            let e1 = y.theta_deg[j] - r.theta_deg[j];
            let e2 = omega - r.omega_deg_s[j];
            let s = e2 + p.lambda1[j] * e1 + p.lambda2[j] * st.int_e1;
            let u_raw = (r.accel_deg_s2[j]
                - p.lambda1[j] * e2
                - p.lambda2[j] * e1
                - st.d_hat_f
                - p.k[j] * s
                - p.d_m[j] * sat(s / p.phi[j]))
                / m_star;
            let u = self.setup.limits.clamp(j, u_raw);
            let saturated = u != u_raw;
            if !(saturated && u_raw * e1 < 0.0) {
                st.int_e1 += e1 * dt;
                if p.lambda2[j] > 0.0 {
                    let i_max = 2.0 * d_max / (p.lambda2[j] * p.k[j]);
                    st.int_e1 = st.int_e1.clamp(-i_max, i_max);
                }
            }
            st.prev_omega = omega;
            st.prev_u = u;
            st.primed = true;
            if st.is_finite() {
                self.state[j] = st;
            } else {
                // Overflow from absurd (finite) inputs: drop this sample's update.
                self.state[j].primed = false;
            }

            cmd.dp_bar[j] = u;
            cmd.d_hat_deg_s2[j] = self.state[j].d_hat_f;
            cmd.s_deg_s[j] = if s.is_finite() { s } else { 0.0 };
        }
        cmd
    }

    fn reset(&mut self) {
        self.state = [JointState::default(); JOINTS];
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::*;
    use super::*;

    fn ctl() -> DoIsmc {
        DoIsmc::new(DoIsmcParams::tuning_start(), setup())
    }

    #[test]
    fn defaults_and_paper_values_validate() {
        assert_eq!(DoIsmcParams::tuning_start().validate_for(&setup()), Ok(()));
        assert_eq!(DoIsmcParams::paper().validate_for(&setup()), Ok(()));
        assert_eq!(DoIsmcParams::paper().k, [0.01; JOINTS]);
        assert_eq!(DoIsmcParams::paper().observer_gain_l, [2.0; JOINTS]);
    }

    #[test]
    fn tracks_a_slow_sine() {
        // Reached: 0.22° (ideal), 0.24° with the 5 ms output low-pass. Without the observer
        // (L → 0) the same loop is off by more than 2°, so the bound tests the observer.
        let r = track_slow_sine(&mut ctl(), &mut Plant::ideal());
        for e in r.max_e1_after {
            assert!(e < 0.5, "max |e1| after 5 s = {e}");
        }
        let lpf = DoIsmcParams {
            observer_lpf_tau_s: [0.005; JOINTS],
            ..DoIsmcParams::tuning_start()
        };
        let r = track_slow_sine(&mut DoIsmc::new(lpf, setup()), &mut Plant::ideal());
        assert!(
            r.max_e1_after.iter().all(|&e| e < 0.5),
            "{:?}",
            r.max_e1_after
        );
        let blind = DoIsmcParams {
            observer_gain_l: [1e-6; JOINTS],
            ..DoIsmcParams::tuning_start()
        };
        let r0 = track_slow_sine(&mut DoIsmc::new(blind, setup()), &mut Plant::ideal());
        assert!(
            r0.max_e1_after[0] > 2.0,
            "without observer: {:?}",
            r0.max_e1_after
        );
    }

    #[test]
    fn observer_converges_to_the_constant_disturbance() {
        // θd = 0: the plant settles near 0 and D = 2000 − 900·θ is (nearly) constant.
        let mut c = ctl();
        let mut plant = Plant::ideal();
        let r = run(&mut c, &mut plant, 5.0, 4.0, |_| Reference::default());
        for j in 0..JOINTS {
            let d = Plant::disturbance(r.theta_end[j]);
            let err = (r.last.d_hat_deg_s2[j] - d).abs();
            assert!(
                err < 0.01 * D_CONST,
                "joint {j}: D̂ {} vs D {d}",
                r.last.d_hat_deg_s2[j]
            );
            assert!(r.max_e1_after[j] < 0.02, "{:?}", r.max_e1_after);
        }
    }

    #[test]
    fn stays_stable_with_delay_lag_and_quantisation() {
        // Reached: 0.22°.
        check_stable_with_delay_lag_and_quantisation(&mut ctl(), 1.0);
    }

    #[test]
    fn saturation_holds_and_the_integral_does_not_wind_up() {
        // ∫e1 grows only until u saturates (≈ 8.7 deg·s here); without the anti-windup it would
        // reach ≈ 67°·5 s ≈ 335 deg·s (the clamp alone would stop it at 112).
        let bounded = |c: &DoIsmc| {
            assert!(
                c.integral_e1().iter().all(|i| i.abs() < 15.0),
                "{:?}",
                c.integral_e1()
            );
        };
        check_saturation_then_recovery(&mut ctl(), bounded, 0.5);
    }

    #[test]
    fn non_finite_samples_command_zero_and_the_loop_recovers() {
        let finite = |c: &DoIsmc| {
            assert!(c.d_hat_deg_s2().iter().all(|d| d.is_finite()));
            assert!(c.integral_e1().iter().all(|i| i.is_finite()));
        };
        check_non_finite_recovery(&mut ctl(), finite, 0.5);
    }

    #[test]
    fn reset_restores_the_initial_behaviour_bit_for_bit() {
        check_reset_restores_bits(ctl);
    }

    #[test]
    fn validate_names_the_bad_field() {
        check_validate_names_the_bad_field(
            DoIsmcParams::tuning_start,
            DoIsmcParams::validate,
            |field| format!("{field} for "),
            &[
                ("lambda1", |p| p.lambda1[0] = 0.0),
                ("lambda2", |p| p.lambda2[1] = -1.0),
                ("observer_gain_l", |p| p.observer_gain_l[2] = f64::NAN),
                ("observer_lpf_tau_s", |p| p.observer_lpf_tau_s[0] = -0.1),
                ("k", |p| p.k[1] = f64::INFINITY),
                ("d_m", |p| p.d_m[2] = f64::NAN),
                ("phi", |p| p.phi[0] = 0.0),
            ],
        );
        let mut p = DoIsmcParams::tuning_start();
        p.observer_gain_l[1] = 2000.0;
        assert!(
            p.validate_for(&setup())
                .unwrap_err()
                .contains("observer_gain_l·dt for AA")
        );
    }
}
