//! PID with acceleration feedforward, per joint:
//!
//! ```text
//! e1 = θ − θd (deg), e2 = θ̇ − θ̇d (deg/s)
//! u = θ̈d/M* − kp·e1 − ki·∫e1 dt − kd·e2,  then saturated
//! ```
//!
//! The derivative acts on e2, the measured rate error, so no measurement is differentiated.
//! Anti-windup: conditional integration (∫e1 is frozen in a sample where u saturates and
//! integrating would push u further into saturation, u_raw·e1 < 0) plus a clamp
//! |ki·∫e1| ≤ dp_max, so the integral alone never commands more than full scale.
//! No disturbance estimate and no sliding variable: `d_hat_deg_s2` and `s_deg_s` are 0.

use serde::{Deserialize, Serialize};

use super::{check_per_joint, check_setup, inputs_finite};
use crate::joint::{Command, Controller, JOINTS, LoopSetup, Measurement, PerJoint, Reference};

/// Parameters of [`Pid`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PidParams {
    /// Proportional gain kp (bar/deg), > 0.
    pub kp: PerJoint<f64>,
    /// Integral gain ki (bar/(deg·s)), ≥ 0.
    pub ki: PerJoint<f64>,
    /// Derivative gain kd on e2 (bar/(deg/s)), ≥ 0.
    pub kd: PerJoint<f64>,
}

impl PidParams {
    /// Check every field: finite, kp > 0, ki ≥ 0, kd ≥ 0.
    pub fn validate(&self) -> Result<(), String> {
        check_per_joint("kp", &self.kp, true)?;
        check_per_joint("ki", &self.ki, false)?;
        check_per_joint("kd", &self.kd, false)?;
        Ok(())
    }

    /// [`Self::validate`] plus the loop (dt, M*, dp_max valid).
    pub fn validate_for(&self, setup: &LoopSetup) -> Result<(), String> {
        self.validate()?;
        check_setup(setup)
    }
}

impl PidParams {
    /// The hand-reasoned starting point of the tuning procedure (docs/tuning.md): kp ≈ 3.3× the joint's static stiffness (1/11 bar/deg), integral time 0.3 s, kd for a
    /// damping ratio ≈ 0.7 on the ideal test plant (reasoning in `docs/baselines.md`).
    pub fn tuning_start() -> Self {
        Self {
            kp: [0.3; JOINTS],
            ki: [1.0; JOINTS],
            kd: [0.008; JOINTS],
        }
    }
}

impl Default for PidParams {
    /// The tuned defaults: `carpal tune --controller pid --budget 1000` (search seed 1) from
    /// [`PidParams::tuning_start`], docs/tuning.md.
    fn default() -> Self {
        Self {
            kp: [0.3296888624810893; JOINTS],
            ki: [6.902932478668204; JOINTS],
            kd: [0.03186867389633373; JOINTS],
        }
    }
}

/// PID for the three joints (see the module docs).
#[derive(Clone, Debug)]
pub struct Pid {
    params: PidParams,
    setup: LoopSetup,
    /// ∫e1 dt per joint (deg·s).
    int_e1: PerJoint<f64>,
}

impl Pid {
    /// A controller with ∫e1 = 0. Call [`PidParams::validate_for`] first.
    pub fn new(params: PidParams, setup: LoopSetup) -> Self {
        Self {
            params,
            setup,
            int_e1: [0.0; JOINTS],
        }
    }

    /// The parameters in use.
    pub fn params(&self) -> &PidParams {
        &self.params
    }

    /// The current integrals ∫e1 dt per joint (deg·s).
    pub fn integral_e1(&self) -> PerJoint<f64> {
        self.int_e1
    }
}

impl Controller for Pid {
    fn step(&mut self, y: &Measurement, r: &Reference) -> Command {
        let p = &self.params;
        let mut cmd = Command::default();
        for j in 0..JOINTS {
            if !inputs_finite(j, y, r) {
                // No usable sample: command ΔP = 0, keep the integral.
                continue;
            }
            let e1 = y.theta_deg[j] - r.theta_deg[j];
            let e2 = y.omega_deg_s[j] - r.omega_deg_s[j];
            let u_raw = r.accel_deg_s2[j] / self.setup.m_star_deg_s2_per_bar[j]
                - p.kp[j] * e1
                - p.ki[j] * self.int_e1[j]
                - p.kd[j] * e2;
            let u = self.setup.limits.clamp(j, u_raw);
            let saturated = u != u_raw;
            if !(saturated && u_raw * e1 < 0.0) && p.ki[j] > 0.0 {
                let i_max = self.setup.limits.dp_max_bar[j] / p.ki[j];
                let next = (self.int_e1[j] + e1 * self.setup.dt_s).clamp(-i_max, i_max);
                if next.is_finite() {
                    self.int_e1[j] = next;
                }
            }
            cmd.dp_bar[j] = u;
        }
        cmd
    }

    fn reset(&mut self) {
        self.int_e1 = [0.0; JOINTS];
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::*;
    use super::*;

    fn ctl() -> Pid {
        Pid::new(PidParams::tuning_start(), setup())
    }

    #[test]
    fn default_validates() {
        assert_eq!(PidParams::tuning_start().validate_for(&setup()), Ok(()));
    }

    #[test]
    fn tracks_a_slow_sine() {
        // Reached: 0.38° (the brief allows 2°); P+D alone (ki = 0) leaves the 2000 deg/s² offset and the
        // stiffness as a steady error, so the bound tests the integral action.
        let r = track_slow_sine(&mut ctl(), &mut Plant::ideal());
        for e in r.max_e1_after {
            assert!(e < 0.6, "max |e1| after 5 s = {e}");
        }
        assert_eq!(r.last.d_hat_deg_s2, [0.0; JOINTS]);
        assert_eq!(r.last.s_deg_s, [0.0; JOINTS]);
        let p_only = PidParams {
            ki: [0.0; JOINTS],
            ..PidParams::tuning_start()
        };
        let r0 = track_slow_sine(&mut Pid::new(p_only, setup()), &mut Plant::ideal());
        assert!(r0.max_e1_after[0] > 1.0, "P+D only: {:?}", r0.max_e1_after);
    }

    #[test]
    fn stays_stable_with_delay_lag_and_quantisation() {
        check_stable_with_delay_lag_and_quantisation(&mut ctl(), 2.0);
    }

    #[test]
    fn saturation_holds_and_the_integral_does_not_wind_up() {
        // kp·e1 saturates at once: the integral never starts.
        let bounded = |c: &Pid| {
            assert!(
                c.integral_e1().iter().all(|i| i.abs() < 0.1),
                "{:?}",
                c.integral_e1()
            );
        };
        check_saturation_then_recovery(&mut ctl(), bounded, 0.6);
    }

    #[test]
    fn non_finite_samples_command_zero_and_the_loop_recovers() {
        let finite = |c: &Pid| assert!(c.integral_e1().iter().all(|i| i.is_finite()));
        check_non_finite_recovery(&mut ctl(), finite, 0.6);
    }

    #[test]
    fn reset_restores_the_initial_behaviour_bit_for_bit() {
        check_reset_restores_bits(ctl);
    }

    #[test]
    fn validate_names_the_bad_field() {
        check_validate_names_the_bad_field(
            PidParams::tuning_start,
            PidParams::validate,
            |field| format!("{field} for "),
            &[
                ("kp", |p| p.kp[0] = 0.0),
                ("kp", |p| p.kp[1] = f64::NAN),
                ("ki", |p| p.ki[2] = -1.0),
                ("kd", |p| p.kd[0] = f64::INFINITY),
            ],
        );
        let mut s = setup();
        s.dt_s = 0.0;
        assert!(
            PidParams::tuning_start()
                .validate_for(&s)
                .unwrap_err()
                .contains("dt_s")
        );
    }
}
