//! The comparison controllers of the paper's experiments, in standard textbook forms and in our
//! units (deg, deg/s, deg/s², bar), per joint, three independent joints:
//!
//! - [`rbfnn_smc`]: RBF neural-network sliding mode control (J. Liu's form): s = e2 + λ·e1, an
//!   11-neuron Gaussian network on X = [θ, θ̇] estimates the lumped disturbance in bar,
//!   σ-modification weight law.
//! - [`do_ismc`]: a Chen-style nonlinear disturbance observer plus an integral sliding surface
//!   s = e2 + λ1·e1 + λ2·∫e1.
//! - [`pid`]: PID on e1 with acceleration feedforward θ̈d/M*, derivative on the measured rate
//!   error e2, conditional-integration anti-windup.
//!
//! All three implement [`crate::joint::Controller`], take a parameter struct with `validate()`
//! and `validate_for(&LoopSetup)`, never allocate in `step()`, and keep their internal state
//! finite: a non-finite measurement or reference sample for a joint commands ΔP = 0 for that
//! joint, freezes its state for that sample and the controller resumes on the next good sample.
//! The forms, the mapping of the paper's parameter names and the defaults are documented in
//! `docs/baselines.md`.

pub mod do_ismc;
pub mod pid;
pub mod rbfnn_smc;

pub use do_ismc::{DoIsmc, DoIsmcParams};
pub use pid::{Pid, PidParams};
pub use rbfnn_smc::{RbfnnSmc, RbfnnSmcParams};

use crate::joint::{JOINTS, Joint, LoopSetup, Measurement, PerJoint, Reference};

/// sat(x) = x clamped to [−1, 1] (the boundary-layer switching function).
#[inline]
pub(crate) fn sat(x: f64) -> f64 {
    x.clamp(-1.0, 1.0)
}

/// True when every input of joint `j` this sample is finite.
#[inline]
pub(crate) fn inputs_finite(j: usize, y: &Measurement, r: &Reference) -> bool {
    y.theta_deg[j].is_finite()
        && y.omega_deg_s[j].is_finite()
        && r.theta_deg[j].is_finite()
        && r.omega_deg_s[j].is_finite()
        && r.accel_deg_s2[j].is_finite()
}

/// Check one per-joint parameter: finite and > 0 (`strict`) or ≥ 0.
pub(crate) fn check_per_joint(name: &str, v: &PerJoint<f64>, strict: bool) -> Result<(), String> {
    for j in Joint::ALL {
        let x = v[j.index()];
        let ok = x.is_finite() && if strict { x > 0.0 } else { x >= 0.0 };
        if !ok {
            let req = if strict { "> 0" } else { ">= 0" };
            return Err(format!(
                "{name} for {} must be finite and {req}, got {x}",
                j.name()
            ));
        }
    }
    Ok(())
}

/// Check one scalar parameter: finite and > 0.
pub(crate) fn check_positive(name: &str, x: f64) -> Result<(), String> {
    if x.is_finite() && x > 0.0 {
        Ok(())
    } else {
        Err(format!("{name} must be finite and > 0, got {x}"))
    }
}

/// Check what the baselines need from the loop: dt > 0, M* > 0, dp_max ≥ 0, all finite.
pub(crate) fn check_setup(setup: &LoopSetup) -> Result<(), String> {
    check_positive("setup.dt_s", setup.dt_s)?;
    check_per_joint(
        "setup.m_star_deg_s2_per_bar",
        &setup.m_star_deg_s2_per_bar,
        true,
    )?;
    check_per_joint("setup.limits.dp_max_bar", &setup.limits.dp_max_bar, false)?;
    debug_assert_eq!(JOINTS, 3);
    Ok(())
}

/// A closed-loop test bench shared by the three baselines' tests.
#[cfg(test)]
pub(crate) mod test_support {
    use crate::joint::{
        Bounds, Command, Controller, InputLimits, JOINTS, LoopSetup, Measurement, Reference,
    };

    /// M* of the test plant (deg/s² per bar).
    pub const M_STAR: f64 = 1.17e4;
    /// Stiffness of the test plant's disturbance (deg/s² per deg).
    pub const STIFFNESS: f64 = 900.0;
    /// Constant part of the test plant's disturbance (deg/s²).
    pub const D_CONST: f64 = 2000.0;
    /// |ΔP| limit of the test loop (bar).
    pub const DP_MAX: f64 = 2.4;

    pub fn setup() -> LoopSetup {
        LoopSetup {
            dt_s: 1e-3,
            m_star_deg_s2_per_bar: [M_STAR; JOINTS],
            limits: InputLimits {
                dp_max_bar: [DP_MAX; JOINTS],
            },
            bounds: Bounds::PAPER,
        }
    }

    /// θ̈ = M*·u_eff + D(θ), D = −900·θ + 2000, u_eff = u delayed by `delay_steps` samples
    /// and passed through a first-order lag `lag_tau_s` (0 = none); θ quantised to `quant_deg`
    /// (0 = none) in the measurement. RK4 with u held over each 1 ms period.
    pub struct Plant {
        pub theta: [f64; JOINTS],
        pub omega: [f64; JOINTS],
        pub delay_steps: usize,
        pub lag_tau_s: f64,
        pub quant_deg: f64,
        /// Viscous damping of the joint (1/s): adds −damping·θ̇ to θ̈ (0 in the ideal plant).
        pub damping: f64,
        queue: Vec<[f64; JOINTS]>,
        u_lag: [f64; JOINTS],
    }

    impl Plant {
        pub fn ideal() -> Self {
            Self::with(0, 0.0, 0.0)
        }

        /// Our hardware's main non-idealities: 20 ms valve delay, 40 ms pressure lag, 0.1° IMU,
        /// and joint damping (ζ ≈ 1 on the 30 rad/s stiffness mode; the notes estimate ζ ≈ 2).
        pub fn realistic() -> Self {
            Self {
                damping: 60.0,
                ..Self::with(20, 0.04, 0.1)
            }
        }

        pub fn with(delay_steps: usize, lag_tau_s: f64, quant_deg: f64) -> Self {
            Self {
                theta: [0.0; JOINTS],
                omega: [0.0; JOINTS],
                delay_steps,
                lag_tau_s,
                quant_deg,
                damping: 0.0,
                queue: vec![[0.0; JOINTS]; delay_steps],
                u_lag: [0.0; JOINTS],
            }
        }

        pub fn disturbance(theta: f64) -> f64 {
            -STIFFNESS * theta + D_CONST
        }

        pub fn measure(&self) -> Measurement {
            let q = |x: f64, step: f64| {
                if step > 0.0 {
                    (x / step).round() * step
                } else {
                    x
                }
            };
            Measurement {
                theta_deg: self.theta.map(|t| q(t, self.quant_deg)),
                omega_deg_s: self.omega.map(|w| q(w, self.quant_deg)),
            }
        }

        pub fn advance(&mut self, u: [f64; JOINTS], dt: f64) {
            let delayed = if self.delay_steps == 0 {
                u
            } else {
                self.queue.push(u);
                self.queue.remove(0)
            };
            for (j, &uj) in delayed.iter().enumerate() {
                if self.lag_tau_s > 0.0 {
                    let a = dt / (self.lag_tau_s + dt);
                    self.u_lag[j] += a * (uj - self.u_lag[j]);
                } else {
                    self.u_lag[j] = uj;
                }
                let ue = self.u_lag[j];
                let c = self.damping;
                let f = |th: f64, om: f64| (om, M_STAR * ue + Self::disturbance(th) - c * om);
                let (th, om) = (self.theta[j], self.omega[j]);
                let (k1a, k1b) = f(th, om);
                let (k2a, k2b) = f(th + 0.5 * dt * k1a, om + 0.5 * dt * k1b);
                let (k3a, k3b) = f(th + 0.5 * dt * k2a, om + 0.5 * dt * k2b);
                let (k4a, k4b) = f(th + dt * k3a, om + dt * k3b);
                self.theta[j] = th + dt / 6.0 * (k1a + 2.0 * k2a + 2.0 * k3a + k4a);
                self.omega[j] = om + dt / 6.0 * (k1b + 2.0 * k2b + 2.0 * k3b + k4b);
            }
        }
    }

    /// θd = amp·sin(w·t) on every joint, with analytic derivatives.
    pub fn sine(t: f64, amp: f64, w: f64) -> Reference {
        Reference {
            theta_deg: [amp * (w * t).sin(); JOINTS],
            omega_deg_s: [amp * w * (w * t).cos(); JOINTS],
            accel_deg_s2: [-amp * w * w * (w * t).sin(); JOINTS],
        }
    }

    /// What a closed-loop run produced.
    #[derive(Debug)]
    pub struct Run {
        /// max |e1| over t ≥ `after_s`, per joint (deg).
        pub max_e1_after: [f64; JOINTS],
        /// max |u| over the run (bar).
        pub max_u: f64,
        /// The last command.
        pub last: Command,
        /// The plant's state at the end.
        pub theta_end: [f64; JOINTS],
    }

    /// Run `c` on `plant` for `t_end_s`, reference from `r(t)`.
    pub fn run(
        c: &mut impl Controller,
        plant: &mut Plant,
        t_end_s: f64,
        after_s: f64,
        r: impl Fn(f64) -> Reference,
    ) -> Run {
        let dt = 1e-3;
        let n = (t_end_s / dt).round() as usize;
        let mut out = Run {
            max_e1_after: [0.0; JOINTS],
            max_u: 0.0,
            last: Command::default(),
            theta_end: [0.0; JOINTS],
        };
        for k in 0..n {
            let t = k as f64 * dt;
            let rk = r(t);
            let y = plant.measure();
            let cmd = c.step(&y, &rk);
            for j in 0..JOINTS {
                assert!(cmd.dp_bar[j].is_finite() && cmd.d_hat_deg_s2[j].is_finite());
                out.max_u = out.max_u.max(cmd.dp_bar[j].abs());
                if t >= after_s {
                    let e1 = (plant.theta[j] - rk.theta_deg[j]).abs();
                    out.max_e1_after[j] = out.max_e1_after[j].max(e1);
                }
            }
            plant.advance(cmd.dp_bar, dt);
            out.last = cmd;
        }
        out.theta_end = plant.theta;
        out
    }

    /// Outputs of `n` steps on a fixed pseudo-random-ish input sequence, for reset tests.
    pub fn trace(c: &mut impl Controller, n: usize) -> Vec<Command> {
        let mut plant = Plant::ideal();
        (0..n)
            .map(|k| {
                let r = sine(k as f64 * 1e-3, 10.0, 3.0);
                let cmd = c.step(&plant.measure(), &r);
                plant.advance(cmd.dp_bar, 1e-3);
                cmd
            })
            .collect()
    }

    /// The slow sine every baseline is tested on: θd = 10°·sin(0.5·t), 20 s, errors counted
    /// from 5 s.
    pub fn track_slow_sine(c: &mut impl Controller, plant: &mut Plant) -> Run {
        run(c, plant, 20.0, 5.0, |t| sine(t, 10.0, 0.5))
    }

    /// Every joint's max |e1| after 5 s of the slow sine on [`Plant::realistic`] is below
    /// `tol_deg`.
    pub fn check_stable_with_delay_lag_and_quantisation(c: &mut impl Controller, tol_deg: f64) {
        let r = track_slow_sine(c, &mut Plant::realistic());
        for e in r.max_e1_after {
            assert!(e < tol_deg, "max |e1| after 5 s = {e}");
        }
    }

    /// 5 s at an unreachable reference (100° is unreachable: the plant reaches at most
    /// (2.4·M* + 2000)/900 ≈ 33°): |u| stays within DP_MAX and `after_saturation(c)` checks the
    /// controller's own state (no wind-up). Then back to the reachable slow sine for 20 s:
    /// |u| ≤ DP_MAX and max |e1| after 10 s is below `recovery_tol_deg`.
    pub fn check_saturation_then_recovery<C: Controller>(
        c: &mut C,
        after_saturation: impl FnOnce(&C),
        recovery_tol_deg: f64,
    ) {
        let mut plant = Plant::ideal();
        let far = run(c, &mut plant, 5.0, 0.0, |_| Reference {
            theta_deg: [100.0, -100.0, 100.0],
            ..Reference::default()
        });
        assert!(far.max_u <= DP_MAX, "{}", far.max_u);
        after_saturation(c);
        let back = run(c, &mut plant, 20.0, 10.0, |t| sine(t, 10.0, 0.5));
        assert!(back.max_u <= DP_MAX);
        for e in back.max_e1_after {
            assert!(e < recovery_tol_deg, "after recovery {e}");
        }
    }

    /// After 5 s on the slow sine: NaN/±∞ samples (measurement and reference) command ΔP = 0
    /// with finite D̂ and s; huge but finite samples give finite |u| ≤ DP_MAX;
    /// `state_finite(c)` checks the controller's own state stayed finite; then 15 s more of the
    /// sine and max |e1| after 5 s of it is below `recovery_tol_deg`.
    pub fn check_non_finite_recovery<C: Controller>(
        c: &mut C,
        state_finite: impl FnOnce(&C),
        recovery_tol_deg: f64,
    ) {
        let mut plant = Plant::ideal();
        run(c, &mut plant, 5.0, 0.0, |t| sine(t, 10.0, 0.5));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let mut y = plant.measure();
            y.theta_deg[0] = bad;
            y.omega_deg_s[1] = bad;
            let mut r = sine(5.0, 10.0, 0.5);
            r.accel_deg_s2[2] = bad;
            let cmd = c.step(&y, &r);
            assert_eq!(cmd.dp_bar, [0.0; JOINTS]);
            assert!(
                cmd.d_hat_deg_s2
                    .iter()
                    .chain(&cmd.s_deg_s)
                    .all(|x| x.is_finite())
            );
            plant.advance(cmd.dp_bar, 1e-3);
        }
        // Huge but finite samples: the output and the state stay finite.
        let huge = Measurement {
            theta_deg: [1e300; JOINTS],
            omega_deg_s: [-1e300; JOINTS],
        };
        let cmd = c.step(&huge, &sine(5.0, 10.0, 0.5));
        assert!(
            cmd.dp_bar
                .iter()
                .all(|u| u.is_finite() && u.abs() <= DP_MAX)
        );
        let huge_ref = Reference {
            theta_deg: [1e300; JOINTS],
            ..Reference::default()
        };
        let cmd = c.step(&plant.measure(), &huge_ref);
        assert!(
            cmd.dp_bar
                .iter()
                .all(|u| u.is_finite() && u.abs() <= DP_MAX)
        );
        state_finite(c);
        let after = run(c, &mut plant, 15.0, 5.0, |t| sine(t + 5.0, 10.0, 0.5));
        for e in after.max_e1_after {
            assert!(e < recovery_tol_deg, "after the bad samples {e}");
        }
    }

    /// `reset()` after use reproduces a fresh controller's output bit for bit, and so does a
    /// newly built one.
    pub fn check_reset_restores_bits<C: Controller>(new: impl Fn() -> C) {
        let mut c = new();
        let first = trace(&mut c, 3000);
        let _ = trace(&mut c, 1234);
        c.reset();
        assert!(same_bits(&first, &trace(&mut c, 3000)));
        assert!(same_bits(&first, &trace(&mut new(), 3000)));
    }

    /// One bad-parameter case: the field `validate` must name, and the edit that breaks it.
    pub type BadField<'a, P> = (&'a str, fn(&mut P));

    /// Each `(field, edit)` applied to `start()` makes `validate` fail with a one-line message
    /// that starts with `prefix(field)`.
    pub fn check_validate_names_the_bad_field<P>(
        start: impl Fn() -> P,
        validate: impl Fn(&P) -> Result<(), String>,
        prefix: impl Fn(&str) -> String,
        cases: &[BadField<P>],
    ) {
        for &(field, edit) in cases {
            let mut p = start();
            edit(&mut p);
            let msg = validate(&p).unwrap_err();
            assert!(msg.starts_with(&prefix(field)), "{field}: {msg}");
            assert!(!msg.contains('\n'));
        }
    }

    /// Bit-level equality of two command traces.
    pub fn same_bits(a: &[Command], b: &[Command]) -> bool {
        a.len() == b.len()
            && a.iter().zip(b).all(|(x, y)| {
                (0..JOINTS).all(|j| {
                    x.dp_bar[j].to_bits() == y.dp_bar[j].to_bits()
                        && x.d_hat_deg_s2[j].to_bits() == y.d_hat_deg_s2[j].to_bits()
                        && x.s_deg_s[j].to_bits() == y.s_deg_s[j].to_bits()
                })
            })
    }
}
