//! Desired trajectories θd(t) with analytic θ̇d and θ̈d, and the disturbance profiles d_L(t).
//!
//! - [`Trajectory::Group1`], [`Trajectory::Group2`], [`Trajectory::Group3`]: the paper's
//!   Section V profiles (FE and AA; PS held at 0).
//! - [`Trajectory::Hold`], [`Trajectory::SineSweep`], [`Trajectory::MinJerk`]: clinical
//!   profiles.
//! - [`Disturbance`]: the paper's Group 2/3 input disturbance d_L (bar, eq 10) or none.
//!
//! Every derivative is analytic; the tests check them against central finite differences.
//! [`Trajectory::reference`] never allocates.

use serde::{Deserialize, Serialize};

use crate::{JOINTS, PerJoint, Reference};

/// Amplitude of the paper's FE profile (deg): θd_FE = −16·g(t).
pub const GROUP_FE_SCALE_DEG: f64 = -16.0;
/// Amplitude of the paper's AA profile (deg): θd_AA = 10·g(t).
pub const GROUP_AA_SCALE_DEG: f64 = 10.0;
/// Length of the smooth fade-in and fade-out of a [`Trajectory::SineSweep`] (s).
pub const SWEEP_RAMP_S: f64 = 2.0;

/// One posture of a [`Trajectory::MinJerk`] move, reached at time `t_s`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    /// When the posture is reached (s).
    pub t_s: f64,
    /// The posture (deg), FE, AA, PS.
    pub theta_deg: PerJoint<f64>,
}

/// A desired trajectory for the three joints.
///
/// Serialised with a `kind` tag: `{"kind": "group1"}`,
/// `{"kind": "hold", "theta_deg": [0, 0, 0]}`,
/// `{"kind": "sine-sweep", "amplitude_deg": [..], "f0_hz": .., "f1_hz": .., "duration_s": ..}`,
/// `{"kind": "min-jerk", "waypoints": [{"t_s": .., "theta_deg": [..]}, ..]}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Trajectory {
    /// Paper Group 1: θd_FE = −16·g(t), θd_AA = 10·g(t) (deg), PS = 0, with
    /// g(t) = 0.7·tanh(0.5t) + 0.4·sin(0.1πt).
    Group1,
    /// Paper Group 2 (variable amplitude): Group 1 multiplied by e^(−0.01t).
    Group2,
    /// Paper Group 3 (variable frequency): g3(t) = 0.7·tanh(0.5t) + 0.4·sin(0.1πt + 0.002t²).
    Group3,
    /// A constant posture.
    Hold {
        /// The posture (deg).
        theta_deg: PerJoint<f64>,
    },
    /// A linear chirp A·E(t)·sin(φ(t)) per joint, with
    /// φ(t) = 2π(f0·t + (f1 − f0)·t²/(2·duration)), so the instantaneous frequency goes
    /// linearly from f0 at t = 0 to f1 at t = duration. The envelope E(t) fades in over the
    /// first [`SWEEP_RAMP_S`] and out over the last (quintic smoothstep, so θd, θ̇d and θ̈d are
    /// continuous and θd(0) = θ̇d(0) = θ̈d(0) = 0); θd = 0 before 0 and after `duration_s`.
    SineSweep {
        /// Amplitude per joint (deg).
        amplitude_deg: PerJoint<f64>,
        /// Start frequency (Hz), ≥ 0.
        f0_hz: f64,
        /// End frequency (Hz), ≥ 0.
        f1_hz: f64,
        /// Length of the sweep (s), > 0.
        duration_s: f64,
    },
    /// Minimum-jerk (quintic) moves between consecutive waypoints, with zero velocity and
    /// acceleration at every waypoint; the first posture is held before its time and the last
    /// after it. Waypoint times must be strictly increasing (see [`Trajectory::validate`]).
    MinJerk {
        /// The waypoints, in time order, at least one.
        waypoints: Vec<Waypoint>,
    },
}

/// θ, θ̇, θ̈ of one scalar profile.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Scalar3 {
    p: f64,
    v: f64,
    a: f64,
}

/// ω of the paper's sine term, 0.1π rad/s.
const GROUP_OMEGA: f64 = 0.1 * std::f64::consts::PI;

/// 0.7·tanh(0.5t) and its first two derivatives.
fn group_tanh(t: f64) -> Scalar3 {
    let th = (0.5 * t).tanh();
    let sech2 = 1.0 - th * th;
    Scalar3 {
        p: 0.7 * th,
        v: 0.35 * sech2,
        a: -0.35 * th * sech2,
    }
}

/// 0.4·sin(φ) with phase φ, φ̇, φ̈.
fn group_sine(phi: f64, dphi: f64, ddphi: f64) -> Scalar3 {
    let (s, c) = phi.sin_cos();
    Scalar3 {
        p: 0.4 * s,
        v: 0.4 * c * dphi,
        a: 0.4 * (c * ddphi - s * dphi * dphi),
    }
}

fn add(x: Scalar3, y: Scalar3) -> Scalar3 {
    Scalar3 {
        p: x.p + y.p,
        v: x.v + y.v,
        a: x.a + y.a,
    }
}

/// Product rule up to the second derivative.
fn mul(x: Scalar3, y: Scalar3) -> Scalar3 {
    Scalar3 {
        p: x.p * y.p,
        v: x.v * y.p + x.p * y.v,
        a: x.a * y.p + 2.0 * x.v * y.v + x.p * y.a,
    }
}

/// The quintic smoothstep S(x) = 10x³ − 15x⁴ + 6x⁵ on [0, 1] (0 below, 1 above) and its
/// derivatives with respect to x. S' = S'' = 0 at both ends.
fn smoothstep5(x: f64) -> Scalar3 {
    if x <= 0.0 {
        Scalar3::default()
    } else if x >= 1.0 {
        Scalar3 {
            p: 1.0,
            v: 0.0,
            a: 0.0,
        }
    } else {
        let x2 = x * x;
        Scalar3 {
            p: x2 * x * (10.0 + x * (-15.0 + 6.0 * x)),
            v: 30.0 * x2 * (1.0 - x) * (1.0 - x),
            a: 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x),
        }
    }
}

/// The paper's g(t) (Group 1) or g3(t) (Group 3, `chirp` = true).
fn group_g(t: f64, chirp: bool) -> Scalar3 {
    let (phi, dphi, ddphi) = if chirp {
        (
            GROUP_OMEGA * t + 0.002 * t * t,
            GROUP_OMEGA + 0.004 * t,
            0.004,
        )
    } else {
        (GROUP_OMEGA * t, GROUP_OMEGA, 0.0)
    };
    add(group_tanh(t), group_sine(phi, dphi, ddphi))
}

fn scaled(x: Scalar3, k: f64) -> Scalar3 {
    Scalar3 {
        p: k * x.p,
        v: k * x.v,
        a: k * x.a,
    }
}

fn reference_from(per_joint: PerJoint<Scalar3>) -> Reference {
    Reference {
        theta_deg: per_joint.map(|x| x.p),
        omega_deg_s: per_joint.map(|x| x.v),
        accel_deg_s2: per_joint.map(|x| x.a),
    }
}

fn group_reference(g: Scalar3) -> Reference {
    reference_from([
        scaled(g, GROUP_FE_SCALE_DEG),
        scaled(g, GROUP_AA_SCALE_DEG),
        Scalar3::default(),
    ])
}

fn hold_reference(theta_deg: PerJoint<f64>) -> Reference {
    Reference {
        theta_deg,
        omega_deg_s: [0.0; JOINTS],
        accel_deg_s2: [0.0; JOINTS],
    }
}

fn sweep_reference(
    amplitude_deg: &PerJoint<f64>,
    f0_hz: f64,
    f1_hz: f64,
    duration_s: f64,
    t: f64,
) -> Reference {
    if !(t > 0.0 && t < duration_s) {
        return hold_reference([0.0; JOINTS]);
    }
    let two_pi = 2.0 * std::f64::consts::PI;
    let k_hz_s = (f1_hz - f0_hz) / duration_s;
    let phi = two_pi * (f0_hz * t + 0.5 * k_hz_s * t * t);
    let dphi = two_pi * (f0_hz + k_hz_s * t);
    let ddphi = two_pi * k_hz_s;
    let (s, c) = phi.sin_cos();
    let carrier = Scalar3 {
        p: s,
        v: c * dphi,
        a: c * ddphi - s * dphi * dphi,
    };
    // Fade-in S(t/R) times fade-out S((D − t)/R); chain rule for the inner maps.
    let r = SWEEP_RAMP_S;
    let up = smoothstep5(t / r);
    let down = smoothstep5((duration_s - t) / r);
    let fade_in = Scalar3 {
        p: up.p,
        v: up.v / r,
        a: up.a / (r * r),
    };
    let fade_out = Scalar3 {
        p: down.p,
        v: -down.v / r,
        a: down.a / (r * r),
    };
    let unit = mul(mul(fade_in, fade_out), carrier);
    reference_from(amplitude_deg.map(|a| scaled(unit, a)))
}

fn min_jerk_reference(waypoints: &[Waypoint], t: f64) -> Reference {
    let (Some(first), Some(last)) = (waypoints.first(), waypoints.last()) else {
        return hold_reference([0.0; JOINTS]);
    };
    if t.is_nan() || t <= first.t_s {
        return hold_reference(first.theta_deg);
    }
    if t >= last.t_s {
        return hold_reference(last.theta_deg);
    }
    // Segment i runs from waypoints[i] to waypoints[i + 1]; with validated (strictly
    // increasing) times, i is the last waypoint at or before t.
    let i = waypoints.partition_point(|w| w.t_s <= t).saturating_sub(1);
    let (w0, w1) = (&waypoints[i], &waypoints[(i + 1).min(waypoints.len() - 1)]);
    let span_s = w1.t_s - w0.t_s;
    if span_s.is_nan() || span_s <= 0.0 {
        // Not a valid trajectory; hold the later posture rather than divide by zero.
        return hold_reference(w1.theta_deg);
    }
    let x = smoothstep5((t - w0.t_s) / span_s);
    let mut per_joint = [Scalar3::default(); JOINTS];
    for (j, out) in per_joint.iter_mut().enumerate() {
        let delta = w1.theta_deg[j] - w0.theta_deg[j];
        *out = Scalar3 {
            p: w0.theta_deg[j] + delta * x.p,
            v: delta * x.v / span_s,
            a: delta * x.a / (span_s * span_s),
        };
    }
    reference_from(per_joint)
}

fn check_finite(what: &str, x: f64) -> Result<(), String> {
    if x.is_finite() {
        Ok(())
    } else {
        Err(format!("{what} must be finite, got {x}"))
    }
}

impl Trajectory {
    /// The paper's Group `n` (1, 2 or 3); `None` for any other `n`.
    pub fn group(n: u8) -> Option<Trajectory> {
        match n {
            1 => Some(Trajectory::Group1),
            2 => Some(Trajectory::Group2),
            3 => Some(Trajectory::Group3),
            _ => None,
        }
    }

    /// The trajectory's kind, as in its serialised `kind` tag.
    pub fn name(&self) -> &'static str {
        match self {
            Trajectory::Group1 => "group1",
            Trajectory::Group2 => "group2",
            Trajectory::Group3 => "group3",
            Trajectory::Hold { .. } => "hold",
            Trajectory::SineSweep { .. } => "sine-sweep",
            Trajectory::MinJerk { .. } => "min-jerk",
        }
    }

    /// θd (deg), θ̇d (deg/s) and θ̈d (deg/s²) at time `t_s` (s). Analytic; does not allocate.
    ///
    /// For an invalid trajectory (see [`Trajectory::validate`]) the result is defined but
    /// meaningless: an empty waypoint list gives 0, a non-increasing segment holds its end.
    pub fn reference(&self, t_s: f64) -> Reference {
        let t = t_s;
        match self {
            Trajectory::Group1 => group_reference(group_g(t, false)),
            Trajectory::Group2 => {
                let e = (-0.01 * t).exp();
                let envelope = Scalar3 {
                    p: e,
                    v: -0.01 * e,
                    a: 1e-4 * e,
                };
                group_reference(mul(envelope, group_g(t, false)))
            }
            Trajectory::Group3 => group_reference(group_g(t, true)),
            Trajectory::Hold { theta_deg } => hold_reference(*theta_deg),
            Trajectory::SineSweep {
                amplitude_deg,
                f0_hz,
                f1_hz,
                duration_s,
            } => sweep_reference(amplitude_deg, *f0_hz, *f1_hz, *duration_s, t),
            Trajectory::MinJerk { waypoints } => min_jerk_reference(waypoints, t),
        }
    }

    /// Check the parameters: every value finite; for a sweep f0, f1 ≥ 0 and duration > 0;
    /// for min-jerk at least one waypoint and strictly increasing times.
    pub fn validate(&self) -> Result<(), String> {
        match self {
            Trajectory::Group1 | Trajectory::Group2 | Trajectory::Group3 => Ok(()),
            Trajectory::Hold { theta_deg } => {
                for &x in theta_deg {
                    check_finite("hold theta_deg", x)?;
                }
                Ok(())
            }
            Trajectory::SineSweep {
                amplitude_deg,
                f0_hz,
                f1_hz,
                duration_s,
            } => {
                for &x in amplitude_deg {
                    check_finite("sine-sweep amplitude_deg", x)?;
                }
                for (what, f) in [("f0_hz", *f0_hz), ("f1_hz", *f1_hz)] {
                    if !(f.is_finite() && f >= 0.0) {
                        return Err(format!(
                            "sine-sweep {what} must be finite and >= 0, got {f}"
                        ));
                    }
                }
                if !(duration_s.is_finite() && *duration_s > 0.0) {
                    return Err(format!(
                        "sine-sweep duration_s must be finite and > 0, got {duration_s}"
                    ));
                }
                Ok(())
            }
            Trajectory::MinJerk { waypoints } => {
                if waypoints.is_empty() {
                    return Err("min-jerk needs at least one waypoint".to_string());
                }
                for (i, w) in waypoints.iter().enumerate() {
                    check_finite(&format!("min-jerk waypoint {i} t_s"), w.t_s)?;
                    for &x in &w.theta_deg {
                        check_finite(&format!("min-jerk waypoint {i} theta_deg"), x)?;
                    }
                    if i > 0 && w.t_s <= waypoints[i - 1].t_s {
                        return Err(format!(
                            "min-jerk waypoint times must be strictly increasing: \
                             waypoint {i} at {} s is not after {} s",
                            w.t_s,
                            waypoints[i - 1].t_s
                        ));
                    }
                }
                Ok(())
            }
        }
    }

    /// The disturbance the paper applies with this trajectory: [`Disturbance::Paper`] for
    /// Groups 2 and 3, [`Disturbance::None`] otherwise.
    pub fn default_disturbance(&self) -> Disturbance {
        match self {
            Trajectory::Group2 | Trajectory::Group3 => Disturbance::Paper,
            _ => Disturbance::None,
        }
    }
}

/// Start of the paper's disturbance pulse (s).
pub const PAPER_PULSE_START_S: f64 = 41.5;
/// End of the paper's disturbance pulse (s).
pub const PAPER_PULSE_END_S: f64 = 42.5;

/// An external disturbance d_L added at the plant input (bar, paper eq 10: the plant sees
/// u − d_L).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Disturbance {
    /// No external disturbance.
    #[default]
    None,
    /// The paper's Groups 2-3 profile, the same on every joint:
    /// d_L = 0.5·sin(0.1πt) for t ∈ (41.5 s, 42.5 s), 0.18 + 0.6·sin(0.2πt) otherwise.
    /// (Note the "pulse" is a sudden step of the profile, about −0.44 bar at 41.5 s.)
    Paper,
    /// A constant load that steps at `at_s`, the same on every joint: d_L = `before_bar` for
    /// t < at_s and `after_bar` from then on (the tuning procedure's disturbance-rejection check).
    Step {
        /// When the step happens (s).
        at_s: f64,
        /// d_L before the step (bar).
        before_bar: f64,
        /// d_L after the step (bar).
        after_bar: f64,
    },
}

impl Disturbance {
    /// The disturbance's name, as serialised.
    pub fn name(&self) -> &'static str {
        match self {
            Disturbance::None => "none",
            Disturbance::Paper => "paper",
            Disturbance::Step { .. } => "step",
        }
    }

    /// d_L per joint (bar) at time `t_s` (s).
    pub fn d_l_bar(&self, t_s: f64) -> PerJoint<f64> {
        match self {
            Disturbance::None => [0.0; JOINTS],
            Disturbance::Paper => {
                let pi = std::f64::consts::PI;
                let d = if t_s > PAPER_PULSE_START_S && t_s < PAPER_PULSE_END_S {
                    0.5 * (0.1 * pi * t_s).sin()
                } else {
                    0.18 + 0.6 * (0.2 * pi * t_s).sin()
                };
                [d; JOINTS]
            }
            &Disturbance::Step {
                at_s,
                before_bar,
                after_bar,
            } => [if t_s >= at_s { after_bar } else { before_bar }; JOINTS],
        }
    }

    /// The abrupt-disturbance window (start, end) in s, if the profile has one.
    pub fn pulse_window_s(&self) -> Option<(f64, f64)> {
        match self {
            Disturbance::None => None,
            Disturbance::Paper => Some((PAPER_PULSE_START_S, PAPER_PULSE_END_S)),
            &Disturbance::Step { at_s, .. } => Some((at_s, at_s)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sweep() -> Trajectory {
        Trajectory::SineSweep {
            amplitude_deg: [10.0, -6.0, 4.0],
            f0_hz: 0.05,
            f1_hz: 1.0,
            duration_s: 30.0,
        }
    }

    fn moves() -> Trajectory {
        Trajectory::MinJerk {
            waypoints: vec![
                Waypoint {
                    t_s: 1.0,
                    theta_deg: [0.0, 0.0, 0.0],
                },
                Waypoint {
                    t_s: 3.0,
                    theta_deg: [20.0, -10.0, 5.0],
                },
                Waypoint {
                    t_s: 4.5,
                    theta_deg: [-15.0, 5.0, 5.0],
                },
                Waypoint {
                    t_s: 8.0,
                    theta_deg: [0.0, 0.0, -30.0],
                },
            ],
        }
    }

    fn all() -> Vec<Trajectory> {
        vec![
            Trajectory::Group1,
            Trajectory::Group2,
            Trajectory::Group3,
            Trajectory::Hold {
                theta_deg: [3.0, -2.0, 1.0],
            },
            sweep(),
            moves(),
        ]
    }

    /// Times that avoid the knots of the piecewise profiles (0, 2, 28, 30 s for the sweep,
    /// the waypoint times) by far more than the difference step.
    fn sample_times() -> impl Iterator<Item = f64> {
        (0..400).map(|k| 0.0137 + 0.1731 * k as f64)
    }

    #[test]
    fn derivatives_match_central_differences() {
        // Step: truncation error ~h²·|θ'''|/6 and rounding ~1e-16·|θ|/h are both < 1e-7 here.
        let h = 1e-4;
        for tr in all() {
            for t in sample_times() {
                let r = tr.reference(t);
                let (rp, rm) = (tr.reference(t + h), tr.reference(t - h));
                for j in 0..JOINTS {
                    let fd_v = (rp.theta_deg[j] - rm.theta_deg[j]) / (2.0 * h);
                    let fd_a = (rp.omega_deg_s[j] - rm.omega_deg_s[j]) / (2.0 * h);
                    let (v, a) = (r.omega_deg_s[j], r.accel_deg_s2[j]);
                    assert!(
                        (fd_v - v).abs() <= 1e-6 * (1.0 + v.abs()),
                        "{} j{j} t={t}: dθ fd {fd_v} vs {v}",
                        tr.name()
                    );
                    assert!(
                        (fd_a - a).abs() <= 1e-6 * (1.0 + a.abs()),
                        "{} j{j} t={t}: dω fd {fd_a} vs {a}",
                        tr.name()
                    );
                }
            }
        }
    }

    #[test]
    fn group_values_match_hand_computation() {
        // g(5) = 0.7·tanh(2.5) + 0.4·sin(0.5π) = 0.7·0.98661429815 + 0.4.
        let g5 = 0.7 * 0.986_614_298_151_430_3 + 0.4;
        let r = Trajectory::Group1.reference(5.0);
        assert!((r.theta_deg[0] - (-16.0 * g5)).abs() < 1e-12);
        assert!((r.theta_deg[0] - (-17.450_080_139_296_02)).abs() < 1e-9);
        assert!((r.theta_deg[1] - 10.906_300_087_060_012).abs() < 1e-9);
        assert_eq!(r.theta_deg[2], 0.0);
        // ġ(0) = 0.35 + 0.04π.
        let r0 = Trajectory::Group1.reference(0.0);
        assert!((r0.omega_deg_s[0] - (-7.610_619_298_297_467)).abs() < 1e-9);
        // Group 2 at 5 s is Group 1 times e^(−0.05); at 30 s AA is 10·e^(−0.3)·g(30).
        let r2 = Trajectory::Group2.reference(5.0);
        assert!((r2.theta_deg[0] - (-16.599_029_688_393_89)).abs() < 1e-9);
        let r2 = Trajectory::Group2.reference(30.0);
        assert!((r2.theta_deg[1] - 5.185_727_544_771_055).abs() < 1e-9);
        // Group 3 at 10 s: phase π + 0.2, g3 = 0.7·tanh(5) − 0.4·sin(0.2).
        let r3 = Trajectory::Group3.reference(10.0);
        assert!((r3.theta_deg[0] - (-9.927_499_370_652_672)).abs() < 1e-9);
        assert!((r3.theta_deg[1] - 6.204_687_106_657_92).abs() < 1e-9);
        let want = 10.0 * (0.7 * 5f64.tanh() - 0.4 * 0.2f64.sin());
        assert!((r3.theta_deg[1] - want).abs() < 1e-12);
    }

    #[test]
    fn groups_start_at_zero_and_hold_ps() {
        for n in 1..=3 {
            let tr = Trajectory::group(n).unwrap();
            let r = tr.reference(0.0);
            assert_eq!(r.theta_deg, [0.0; 3], "group {n}");
            for t in sample_times() {
                let r = tr.reference(t);
                assert_eq!(
                    (r.theta_deg[2], r.omega_deg_s[2], r.accel_deg_s2[2]),
                    (0.0, 0.0, 0.0)
                );
            }
        }
        assert!(Trajectory::group(0).is_none() && Trajectory::group(4).is_none());
    }

    #[test]
    fn names_and_default_disturbances() {
        let names: Vec<_> = all().iter().map(|t| t.name()).collect();
        assert_eq!(
            names,
            [
                "group1",
                "group2",
                "group3",
                "hold",
                "sine-sweep",
                "min-jerk"
            ]
        );
        assert_eq!(Trajectory::Group1.default_disturbance(), Disturbance::None);
        assert_eq!(Trajectory::Group2.default_disturbance(), Disturbance::Paper);
        assert_eq!(Trajectory::Group3.default_disturbance(), Disturbance::Paper);
        assert_eq!(sweep().default_disturbance(), Disturbance::None);
    }

    #[test]
    fn sweep_starts_smoothly_and_stops() {
        let tr = sweep();
        let r = tr.reference(0.0);
        assert_eq!(r.theta_deg, [0.0; 3]);
        assert_eq!(r.omega_deg_s, [0.0; 3]);
        // Small just after the start, zero after the end.
        let r = tr.reference(0.01);
        assert!(r.omega_deg_s.iter().all(|v| v.abs() < 1e-3));
        assert_eq!(tr.reference(30.0).theta_deg, [0.0; 3]);
        assert_eq!(tr.reference(45.0).omega_deg_s, [0.0; 3]);
        // Mid-sweep the envelope is 1 and the instantaneous frequency is (f0 + f1)/2:
        // the amplitude is reached.
        let peak = (0..20_000)
            .map(|k| tr.reference(10.0 + k as f64 * 1e-3).theta_deg[0].abs())
            .fold(0.0, f64::max);
        assert!((peak - 10.0).abs() < 1e-3, "peak {peak}");
    }

    #[test]
    fn min_jerk_passes_through_waypoints_at_rest() {
        let tr = moves();
        let Trajectory::MinJerk { waypoints } = &tr else {
            unreachable!()
        };
        for w in waypoints {
            for t in [w.t_s, w.t_s - 1e-9, w.t_s + 1e-9] {
                let r = tr.reference(t);
                for j in 0..JOINTS {
                    assert!((r.theta_deg[j] - w.theta_deg[j]).abs() < 1e-6, "t={t}");
                    assert!(r.omega_deg_s[j].abs() < 1e-6, "t={t}");
                    assert!(r.accel_deg_s2[j].abs() < 1e-4, "t={t}");
                }
            }
        }
        assert_eq!(tr.reference(-5.0).theta_deg, [0.0; 3]);
        assert_eq!(tr.reference(100.0).theta_deg, [0.0, 0.0, -30.0]);
        // Halfway through a move the posture is halfway and the speed is 15/8 of the mean.
        let r = tr.reference(2.0);
        assert!((r.theta_deg[0] - 10.0).abs() < 1e-12);
        assert!((r.omega_deg_s[0] - 1.875 * 20.0 / 2.0).abs() < 1e-12);
        // A single waypoint is a hold.
        let one = Trajectory::MinJerk {
            waypoints: vec![Waypoint {
                t_s: 2.0,
                theta_deg: [1.0, 2.0, 3.0],
            }],
        };
        assert!(one.validate().is_ok());
        assert_eq!(one.reference(5.0).theta_deg, [1.0, 2.0, 3.0]);
    }

    #[test]
    fn validate_rejects_bad_input() {
        for tr in all() {
            assert!(tr.validate().is_ok(), "{}", tr.name());
        }
        let bad = |f0_hz: f64, f1_hz: f64, duration_s: f64, a: f64| Trajectory::SineSweep {
            amplitude_deg: [a, 0.0, 0.0],
            f0_hz,
            f1_hz,
            duration_s,
        };
        assert!(bad(-0.1, 1.0, 10.0, 1.0).validate().is_err());
        assert!(bad(0.1, f64::NAN, 10.0, 1.0).validate().is_err());
        assert!(bad(0.1, 1.0, 0.0, 1.0).validate().is_err());
        assert!(bad(0.1, 1.0, f64::INFINITY, 1.0).validate().is_err());
        assert!(bad(0.1, 1.0, 10.0, f64::NAN).validate().is_err());
        assert!(bad(0.0, 0.0, 10.0, 1.0).validate().is_ok());
        let hold = Trajectory::Hold {
            theta_deg: [0.0, f64::INFINITY, 0.0],
        };
        assert!(hold.validate().is_err());
        let empty = Trajectory::MinJerk { waypoints: vec![] };
        assert!(empty.validate().is_err());
        assert_eq!(empty.reference(1.0), Reference::default());
        let w = |t_s: f64, x: f64| Waypoint {
            t_s,
            theta_deg: [x, 0.0, 0.0],
        };
        let same_time = Trajectory::MinJerk {
            waypoints: vec![w(1.0, 0.0), w(1.0, 5.0)],
        };
        assert!(
            same_time
                .validate()
                .unwrap_err()
                .contains("strictly increasing")
        );
        let backwards = Trajectory::MinJerk {
            waypoints: vec![w(2.0, 0.0), w(1.0, 5.0)],
        };
        assert!(backwards.validate().is_err());
        let nan = Trajectory::MinJerk {
            waypoints: vec![w(0.0, 0.0), w(1.0, f64::NAN)],
        };
        assert!(nan.validate().is_err());
        // Invalid trajectories still produce finite references.
        for t in [0.5, 1.0, 1.5] {
            let r = backwards.reference(t);
            assert!(r.theta_deg.iter().all(|x| x.is_finite()));
        }
    }

    #[test]
    fn paper_disturbance_inside_and_outside_the_pulse() {
        let d = Disturbance::Paper;
        assert_eq!(d.pulse_window_s(), Some((41.5, 42.5)));
        assert_eq!(Disturbance::None.pulse_window_s(), None);
        assert_eq!(Disturbance::None.d_l_bar(42.0), [0.0; 3]);
        // Inside: 0.5·sin(4.2π) = 0.5·sin(0.2π).
        let inside = d.d_l_bar(42.0);
        assert!((inside[0] - 0.293_892_626_146_236_4).abs() < 1e-12);
        assert!(inside.iter().all(|&x| x == inside[0]));
        // Outside: 0.18 + 0.6·sin(0.2π·t).
        assert!((d.d_l_bar(0.0)[1] - 0.18).abs() < 1e-15);
        assert!((d.d_l_bar(2.5)[2] - 0.78).abs() < 1e-12);
        // The window is open: its ends use the outside formula.
        assert!((d.d_l_bar(41.5)[0] - 0.665_410_196_624_967_5).abs() < 1e-12);
        assert!(
            (d.d_l_bar(42.5)[0] - (0.18 + 0.6 * (8.5 * std::f64::consts::PI).sin())).abs() < 1e-12
        );
        assert!(
            (d.d_l_bar(41.5001)[0] - 0.5 * (4.15001 * std::f64::consts::PI).sin()).abs() < 1e-12
        );
    }
}
