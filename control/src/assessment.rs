//! Robot-run patient assessments (issue 13): passive range of motion, active range of motion
//! and resistance to passive movement (spasticity), as allocation-free programs that the
//! control thread steps once per period. Protocols, definitions and validation figures:
//! docs/assessments.md.
//!
//! A [`Program`] is built off the control thread ([`Program::new`] allocates and runs a
//! calibration simulation); [`Program::step`] then hands the thread, each period, either a
//! [`Reference`] for the session's controller to track, an open-loop ΔP (active ROM: the
//! robot made transparent), or [`ProgramStep::Done`].
//!
//! The torque sensor: T̂ = J·(π/180)·(D̂ − D̂₀(θ)) (N·m), D̂ the controller's lumped-disturbance
//! estimate of the previous period and D̂₀ the robot's own share, taken from a table against
//! angle (1° bins) per joint, stroke direction and speed. [`Program::new`] fills the table by
//! running the same protocol once on the nominal plant model without a patient: the "handle
//! empty" calibration a clinic would run on the real robot (docs/assessments.md says why a
//! table and what it misses).
//!
//! Directions: index 0 is toward the range's min (θ decreasing: flexion, radial deviation,
//! pronation), index 1 toward its max, as in `[min, max]` ranges.

use crate::controllers::Gains;
use crate::joint::{
    Command, Controller, InputLimits, JOINTS, Joint, LoopSetup, Measurement, PerJoint, Reference,
};
use crate::plant::{Hysteresis, Plant, PlantParams};
use serde::{Deserialize, Serialize};

const DEG: f64 = std::f64::consts::PI / 180.0;
/// Fastest passive-ROM stroke (deg/s).
pub const PASSIVE_SPEED_MAX_DEG_S: f64 = 10.0;
/// Most repeats per direction.
pub const MAX_REPEATS: usize = 10;
/// Most resistance speeds.
pub const MAX_SPEEDS: usize = 6;
/// The moving average on which stop decisions and reported angles rest (s): one period of a
/// 5 Hz tremor, so that tremor neither triggers a stop nor widens a range.
pub const WINDOW_S: f64 = 0.2;
/// Capacity of the moving-average ring (periods).
const RING: usize = 1024;
/// Rest before each stroke or stretch (s): the reflex re-arms and the estimator settles.
pub const HOLD_S: f64 = 1.0;
/// Rest at the start before the first stroke (s): the estimator learns the patient's load.
pub const FIRST_HOLD_S: f64 = 3.0;
/// Passive-ROM strokes stop this far inside the hardware range (deg).
pub const HARDWARE_MARGIN_DEG: f64 = 2.0;
/// A passive stroke whose measured angle lags its reference by more than this (deg) has
/// stalled: the robot lacks the torque to go on.
pub const STALL_LAG_DEG: f64 = 2.0;
/// A resistance stretch lagging its reference by more than this (deg) is abandoned and not
/// counted.
pub const STRETCH_ABORT_LAG_DEG: f64 = 8.0;
/// Peak speed of the positioning moves between strokes (deg/s), capped by the speed limit.
pub const MOVE_SPEED_DEG_S: f64 = 10.0;
/// Largest reference acceleration of a stroke or stretch (deg/s²).
pub const STROKE_ACCEL_DEG_S2: f64 = 600.0;
/// Shortest ramp of a stroke (s).
pub const STROKE_RAMP_MIN_S: f64 = 0.2;
/// Resistance stretches span this fraction of the passive range on each side of the start.
pub const STRETCH_FRACTION: f64 = 0.8;
/// A catch: the velocity-dependent excess resistance of the fastest stretch peaks at least
/// this high (N·m) and falls below half its peak before the stretch ends.
pub const CATCH_MIN_NM: f64 = 0.1;
/// Active ROM: the brake zone inside each end of the hardware range (deg).
pub const BRAKE_ZONE_DEG: f64 = 8.0;
/// Active ROM: the brake's stiffness (bar/deg) and damping (bar per deg/s).
const BRAKE_K_BAR_PER_DEG: f64 = 0.3;
const BRAKE_D_BAR_PER_DEG_S: f64 = 0.02;
/// Active ROM: damping added above this fraction of the speed limit (bar per deg/s).
const SPEED_BRAKE_FRACTION: f64 = 0.7;
const SPEED_BRAKE_BAR_PER_DEG_S: f64 = 0.05;
/// Active ROM: the hold of joints not assessed (bar/deg, bar per deg/s).
const HOLD_K_BAR_PER_DEG: f64 = 0.2;
const HOLD_D_BAR_PER_DEG_S: f64 = 0.005;
/// Angle bins of the empty-run table: 1° from −90° to +90°.
const BIN_LO_DEG: f64 = -90.0;
const BINS: usize = 181;
/// Tables: joint × direction × speed.
const TABLES: usize = JOINTS * 2 * MAX_SPEEDS;
/// The calibration run's noise seed.
const CALIBRATION_SEED: u64 = 0x00e3_b7e1;
/// Resistance: how late the torque estimate follows the torque (s), measured on the
/// simulated robot (docs/assessments.md); each estimate is paired with the angle this long
/// before it.
pub const SENSOR_LAG_S: f64 = 0.04;
/// Low-pass time constant of the live torque estimate (s), as in `torque_sensor`.
pub const TORQUE_LPF_TAU_S: f64 = crate::torque_sensor::ESTIMATE_LPF_TAU_S;

/// Which assessment.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AssessmentKind {
    /// Passive range of motion: the robot moves the relaxed wrist out until a torque threshold.
    PassiveRom,
    /// Active range of motion: the robot is transparent and the patient moves.
    ActiveRom,
    /// Resistance to passive movement at several speeds (spasticity).
    Resistance,
}

fn all_joints() -> [bool; JOINTS] {
    [true; JOINTS]
}
fn default_passive_speed() -> f64 {
    5.0
}
fn default_threshold() -> f64 {
    0.2
}
fn default_repeats() -> usize {
    3
}
fn default_speeds() -> Vec<f64> {
    vec![10.0, 30.0, 60.0]
}
fn default_margin() -> f64 {
    5.0
}
fn default_active_duration() -> f64 {
    20.0
}

/// What to assess and how (JSON/TOML; every unit in the field's name).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AssessmentConfig {
    /// Which assessment.
    pub kind: AssessmentKind,
    /// Which joints (FE, AA, PS) to assess; default all. The others are held at the start.
    #[serde(default = "all_joints")]
    pub joints: [bool; JOINTS],
    /// The hardware range per joint [min, max] (deg); nothing leaves it.
    pub hardware_range_deg: PerJoint<[f64; 2]>,
    /// The speed limit per joint (deg/s): the patient's θ̄v or the hardware's.
    pub speed_limit_deg_s: PerJoint<f64>,
    /// Passive ROM: stroke speed (deg/s), in (0, 10], capped by the speed limit. Default 5.
    #[serde(default = "default_passive_speed")]
    pub passive_speed_deg_s: f64,
    /// Passive ROM: a stroke stops when the resisting torque reaches this (N·m), in
    /// (0, 5]. Default 0.2 (docs/assessments.md says why).
    #[serde(default = "default_threshold")]
    pub threshold_nm: f64,
    /// Repeats per direction (passive ROM) or per direction and speed (resistance), in
    /// 1..=10. Default 3.
    #[serde(default = "default_repeats")]
    pub repeats: usize,
    /// Resistance: stretch speeds (deg/s), each > 0 and capped by the speed limit, at most 6.
    /// Default [10, 30, 60].
    #[serde(default = "default_speeds")]
    pub resistance_speeds_deg_s: Vec<f64>,
    /// Resistance (required there): the passive range [min, max] per joint (deg), e.g. from
    /// a passive-ROM result; the stretches stay inside 80 % of it about the start.
    #[serde(default)]
    pub passive_range_deg: Option<PerJoint<[f64; 2]>>,
    /// The suggested exercise range is the measured range less this on each side (deg),
    /// >= 0. Default 5.
    #[serde(default = "default_margin")]
    pub margin_deg: f64,
    /// Active ROM: how long the patient has (s), in (0, 600]. Default 20.
    #[serde(default = "default_active_duration")]
    pub active_duration_s: f64,
}

impl AssessmentConfig {
    /// The defaults of `kind` for a robot with this hardware range and speed limit.
    pub fn new(
        kind: AssessmentKind,
        hardware_range_deg: PerJoint<[f64; 2]>,
        speed_limit_deg_s: PerJoint<f64>,
    ) -> Self {
        AssessmentConfig {
            kind,
            joints: all_joints(),
            hardware_range_deg,
            speed_limit_deg_s,
            passive_speed_deg_s: default_passive_speed(),
            threshold_nm: default_threshold(),
            repeats: default_repeats(),
            resistance_speeds_deg_s: default_speeds(),
            passive_range_deg: None,
            margin_deg: default_margin(),
            active_duration_s: default_active_duration(),
        }
    }

    /// Check every field; the message names it ("assessment: threshold_nm must be …").
    pub fn validate(&self) -> Result<(), String> {
        let bad = |field: String, want: &str, got: String| {
            Err(format!("assessment: {field} must be {want}, got {got}"))
        };
        if !self.joints.iter().any(|&j| j) {
            return bad(
                "joints".into(),
                "true for at least one joint",
                "none".into(),
            );
        }
        for j in Joint::ALL {
            let i = j.index();
            let [lo, hi] = self.hardware_range_deg[i];
            let f = format!("hardware_range_deg.{}", j.name());
            if !(lo.is_finite() && hi.is_finite()) {
                return bad(f, "finite", format!("[{lo}, {hi}]"));
            }
            if lo >= hi {
                return bad(f, "[min, max] with min < max", format!("[{lo}, {hi}]"));
            }
            if !(lo >= -90.0 && hi <= 90.0) {
                return bad(f, "inside [-90, 90] deg", format!("[{lo}, {hi}]"));
            }
            let v = self.speed_limit_deg_s[i];
            if !(v.is_finite() && v > 0.0) {
                return bad(
                    format!("speed_limit_deg_s.{}", j.name()),
                    "finite and > 0",
                    v.to_string(),
                );
            }
        }
        let p = self.passive_speed_deg_s;
        if !(p.is_finite() && p > 0.0 && p <= PASSIVE_SPEED_MAX_DEG_S) {
            return bad(
                "passive_speed_deg_s".into(),
                "in (0, 10] deg/s",
                p.to_string(),
            );
        }
        let t = self.threshold_nm;
        if !(t.is_finite() && t > 0.0 && t <= 5.0) {
            return bad("threshold_nm".into(), "in (0, 5] N·m", t.to_string());
        }
        if !(1..=MAX_REPEATS).contains(&self.repeats) {
            return bad("repeats".into(), "in 1..=10", self.repeats.to_string());
        }
        let s = &self.resistance_speeds_deg_s;
        if self.kind == AssessmentKind::Resistance && (s.is_empty() || s.len() > MAX_SPEEDS) {
            return bad(
                "resistance_speeds_deg_s".into(),
                "1 to 6 speeds",
                format!("{} speeds", s.len()),
            );
        }
        for (k, &v) in s.iter().enumerate() {
            if !(v.is_finite() && v > 0.0) {
                return bad(
                    format!("resistance_speeds_deg_s[{k}]"),
                    "finite and > 0",
                    v.to_string(),
                );
            }
        }
        if let Some(pr) = &self.passive_range_deg {
            for j in Joint::ALL {
                let [lo, hi] = pr[j.index()];
                let [hlo, hhi] = self.hardware_range_deg[j.index()];
                let f = format!("passive_range_deg.{}", j.name());
                if !(lo.is_finite() && hi.is_finite()) {
                    return bad(f, "finite", format!("[{lo}, {hi}]"));
                }
                if lo >= hi {
                    return bad(f, "[min, max] with min < max", format!("[{lo}, {hi}]"));
                }
                if lo < hlo || hi > hhi {
                    return bad(
                        f,
                        &format!("inside hardware_range_deg [{hlo}, {hhi}]"),
                        format!("[{lo}, {hi}]"),
                    );
                }
            }
        } else if self.kind == AssessmentKind::Resistance {
            return bad(
                "passive_range_deg".into(),
                "given for resistance (e.g. a passive-rom result)",
                "null".into(),
            );
        }
        let m = self.margin_deg;
        if !(m.is_finite() && m >= 0.0) {
            return bad("margin_deg".into(), "finite and >= 0", m.to_string());
        }
        let d = self.active_duration_s;
        if !(d.is_finite() && d > 0.0 && d <= 600.0) {
            return bad("active_duration_s".into(), "in (0, 600] s", d.to_string());
        }
        Ok(())
    }
}

/// A reference profile of one joint: θd, θ̇d, θ̈d as analytic functions of time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Profile {
    /// Stay at an angle.
    Hold {
        /// The angle (deg).
        theta_deg: f64,
    },
    /// A minimum-jerk move (5th-order polynomial, zero velocity and acceleration at both ends).
    MinJerk {
        /// Start time (s).
        t0_s: f64,
        /// From (deg).
        from_deg: f64,
        /// To (deg).
        to_deg: f64,
        /// Duration (s), > 0.
        duration_s: f64,
    },
    /// A stroke from `from_deg` to `to_deg` at a constant speed between two raised-cosine
    /// velocity ramps (acceleration continuous inside each ramp, zero at their ends).
    Stroke {
        /// Start time (s).
        t0_s: f64,
        /// From (deg).
        from_deg: f64,
        /// To (deg).
        to_deg: f64,
        /// Cruise speed (deg/s), > 0.
        speed_deg_s: f64,
        /// Ramp time (s), > 0; shortened when the stroke is too short for two ramps.
        ramp_s: f64,
    },
}

impl Profile {
    /// A minimum-jerk move at a peak speed of at most `peak_deg_s`, at least 0.5 s long.
    pub fn min_jerk(t0_s: f64, from_deg: f64, to_deg: f64, peak_deg_s: f64) -> Profile {
        let duration_s = (1.875 * (to_deg - from_deg).abs() / peak_deg_s).max(0.5);
        Profile::MinJerk {
            t0_s,
            from_deg,
            to_deg,
            duration_s,
        }
    }

    /// A stroke at `speed_deg_s` whose peak acceleration is at most [`STROKE_ACCEL_DEG_S2`],
    /// with ramps of at least [`STROKE_RAMP_MIN_S`].
    pub fn stroke(t0_s: f64, from_deg: f64, to_deg: f64, speed_deg_s: f64) -> Profile {
        let ramp = (speed_deg_s * std::f64::consts::FRAC_PI_2 / STROKE_ACCEL_DEG_S2)
            .max(STROKE_RAMP_MIN_S);
        Profile::Stroke {
            t0_s,
            from_deg,
            to_deg,
            speed_deg_s,
            ramp_s: ramp,
        }
    }

    /// (θd, θ̇d, θ̈d) at `t_s` (deg, deg/s, deg/s²).
    pub fn at(&self, t_s: f64) -> (f64, f64, f64) {
        use std::f64::consts::PI;
        match *self {
            Profile::Hold { theta_deg } => (theta_deg, 0.0, 0.0),
            Profile::MinJerk {
                t0_s,
                from_deg,
                to_deg,
                duration_s: tt,
            } => {
                let s = ((t_s - t0_s) / tt).clamp(0.0, 1.0);
                let d = to_deg - from_deg;
                let p = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s);
                let v = 30.0 * s * s * (1.0 - s) * (1.0 - s) / tt;
                let a = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / (tt * tt);
                (from_deg + d * p, d * v, d * a)
            }
            Profile::Stroke {
                t0_s,
                from_deg,
                to_deg,
                speed_deg_s: vmax,
                ramp_s,
            } => {
                let dist = (to_deg - from_deg).abs();
                let sg = (to_deg - from_deg).signum();
                let ta = ramp_s.min(dist / vmax);
                let tc = (dist - vmax * ta) / vmax;
                let tau = t_s - t0_s;
                let (s, v, a) = if tau <= 0.0 || ta <= 0.0 {
                    (0.0, 0.0, 0.0)
                } else if tau < ta {
                    let w = PI * tau / ta;
                    (
                        vmax * (tau / 2.0 - ta / (2.0 * PI) * w.sin()),
                        vmax * (1.0 - w.cos()) / 2.0,
                        vmax * PI / (2.0 * ta) * w.sin(),
                    )
                } else if tau < ta + tc {
                    (vmax * ta / 2.0 + vmax * (tau - ta), vmax, 0.0)
                } else if tau < 2.0 * ta + tc {
                    let u = tau - ta - tc;
                    let w = PI * u / ta;
                    (
                        vmax * ta / 2.0 + vmax * tc + vmax * (u / 2.0 + ta / (2.0 * PI) * w.sin()),
                        vmax * (1.0 + w.cos()) / 2.0,
                        -vmax * PI / (2.0 * ta) * w.sin(),
                    )
                } else {
                    (dist, 0.0, 0.0)
                };
                (from_deg + sg * s, sg * v, sg * a)
            }
        }
    }

    /// When the profile arrives (s); a hold is there already (−∞).
    pub fn end_s(&self) -> f64 {
        match *self {
            Profile::Hold { .. } => f64::NEG_INFINITY,
            Profile::MinJerk {
                t0_s, duration_s, ..
            } => t0_s + duration_s,
            Profile::Stroke {
                t0_s,
                from_deg,
                to_deg,
                speed_deg_s,
                ramp_s,
            } => {
                let dist = (to_deg - from_deg).abs();
                let ta = ramp_s.min(dist / speed_deg_s);
                t0_s + ta + dist / speed_deg_s
            }
        }
    }
}

/// What ended a passive-ROM stroke.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Limit {
    /// The resisting torque reached the threshold.
    Torque,
    /// The hardware range (less its margin) was reached.
    Hardware,
    /// The robot could no longer follow: it lacks the torque (stall).
    Robot,
}

/// What the program is doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Stage {
    /// Moving to a stroke's start (or back to the start at the end).
    Returning,
    /// Resting before a stroke.
    Holding,
    /// A passive stroke or a resistance stretch, measuring.
    Measuring,
    /// Active ROM: transparent, the patient moves.
    Free,
    /// Finished.
    Done,
}

/// The live view of a program: small and `Copy`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Phase {
    /// What it is doing.
    pub stage: Stage,
    /// The joint being assessed (None in active ROM, which assesses all at once, and at the
    /// end).
    pub joint: Option<Joint>,
    /// 0 toward min, 1 toward max.
    pub direction: Option<usize>,
    /// Repeat (0-based).
    pub repeat: usize,
    /// Stroke or stretch speed (deg/s).
    pub speed_deg_s: Option<f64>,
}

/// What the control thread does this period.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ProgramStep {
    /// Step the controller on this reference and write its command.
    Track(Reference),
    /// Write this ΔP per joint (bar) as it is, open loop (active ROM); the controller is not
    /// stepped.
    Command(PerJoint<f64>),
    /// The program has ended: safe state.
    Done,
}

/// What the suggested range rests on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RangeBasis {
    /// The passive range measured here.
    PassiveRom,
    /// The active range the patient reached here.
    ActiveRom,
    /// The passive range given in the configuration.
    ConfiguredPassiveRange,
}

/// Resistance at one speed, per direction [toward min, toward max] (N·m; positive = opposing
/// the motion).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpeedResistance {
    /// The stretch's cruise speed (deg/s), after the speed limit.
    pub speed_deg_s: f64,
    /// Mean resistance over the cruise part of the stretches, mean over repeats.
    pub mean_nm: [Option<f64>; 2],
    /// Largest resistance over the cruise part, mean over repeats.
    pub peak_nm: [Option<f64>; 2],
    /// Stretches counted (not abandoned).
    pub stretches: [usize; 2],
}

/// One joint's result. Pairs are [toward min, toward max]; `null` = not measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointResult {
    /// Passive ROM: the mean end angle of the repeats; active ROM: the extremes reached
    /// (0.2 s moving average of θ), [min, max] (deg).
    pub rom_deg: [Option<f64>; 2],
    /// Passive ROM: max − min of the repeats' end angles (deg).
    pub rom_spread_deg: [Option<f64>; 2],
    /// Passive ROM: the resisting torque at each end, mean of repeats (N·m).
    pub end_torque_nm: [Option<f64>; 2],
    /// Passive ROM: what ended most of the strokes of each direction.
    pub limited_by: [Option<Limit>; 2],
    /// Passive ROM: the repeats' end angles (deg).
    pub repeat_ends_deg: [Vec<f64>; 2],
    /// Resistance: per speed, slowest first.
    pub resistance: Vec<SpeedResistance>,
    /// Resistance: least-squares slope of the mean resistance against speed, N·m per deg/s.
    pub spasticity_index_nm_per_deg_s: [Option<f64>; 2],
    /// Resistance: the angle where the fastest stretch's excess resistance over the slowest
    /// peaked, when it then released (a catch), mean of the repeats that showed one (deg).
    pub catch_angle_deg: [Option<f64>; 2],
    /// The suggested exercise range [min + margin, max − margin] (deg), each end moved in by
    /// at most as far as the start posture (the range always holds where the wrist rests);
    /// null when not measured or empty.
    pub suggested_range_deg: Option<[f64; 2]>,
}

/// The result of a program: complete, or partial after an abort (what was not measured is
/// null).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AssessmentResult {
    /// Which assessment.
    pub kind: AssessmentKind,
    /// True when the program ran to its end.
    pub complete: bool,
    /// What `suggested_range_deg` rests on.
    pub suggested_range_basis: RangeBasis,
    /// FE, AA, PS; null for joints not assessed.
    pub joints: PerJoint<Option<JointResult>>,
}

/// One unit of work: a stroke (passive) or a stretch (resistance).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Task {
    joint: usize,
    dir: usize,
    repeat: usize,
    speed: usize,
}

/// D̂ against angle per joint, direction and speed (deg/s²), from the empty run.
#[derive(Clone, Debug)]
struct Table {
    sum: Box<[f64]>,
    count: Box<[u32]>,
}

impl Table {
    fn new() -> Self {
        Table {
            sum: vec![0.0; TABLES * BINS].into_boxed_slice(),
            count: vec![0; TABLES * BINS].into_boxed_slice(),
        }
    }

    fn key(j: usize, dir: usize, speed: usize) -> usize {
        (j * 2 + dir) * MAX_SPEEDS + speed
    }

    fn pos(theta_deg: f64) -> f64 {
        (theta_deg - BIN_LO_DEG).clamp(0.0, (BINS - 1) as f64)
    }

    fn add(&mut self, key: usize, theta_deg: f64, v: f64) {
        if !(theta_deg.is_finite() && v.is_finite()) {
            return;
        }
        let b = key * BINS + Self::pos(theta_deg).round() as usize;
        self.sum[b] += v;
        self.count[b] += 1;
    }

    /// Means per bin; empty bins take the nearest filled bin's value (0 if none is).
    fn finish(mut self) -> Self {
        for key in 0..TABLES {
            let (s, c) = (
                &mut self.sum[key * BINS..][..BINS],
                &mut self.count[key * BINS..][..BINS],
            );
            let filled: Vec<usize> = (0..BINS).filter(|&b| c[b] > 0).collect();
            for b in 0..BINS {
                if c[b] > 0 {
                    s[b] /= c[b] as f64;
                }
            }
            if filled.is_empty() {
                continue;
            }
            for b in 0..BINS {
                if c[b] == 0 {
                    let near = *filled
                        .iter()
                        .min_by_key(|&&f| f.abs_diff(b))
                        .expect("non-empty");
                    s[b] = s[near];
                }
            }
            c.fill(1);
        }
        self
    }

    /// Linear interpolation between bin centres (after `finish`).
    fn at(&self, key: usize, theta_deg: f64) -> f64 {
        if !theta_deg.is_finite() {
            return 0.0;
        }
        let x = Self::pos(theta_deg);
        let i = (x.floor() as usize).min(BINS - 2);
        let f = x - i as f64;
        let s = &self.sum[key * BINS..][..BINS];
        s[i] + f * (s[i + 1] - s[i])
    }
}

/// A moving average of (θ, T̂, θd) over the window.
#[derive(Clone, Debug)]
struct Window {
    theta: Box<[f64; RING]>,
    torque: Box<[f64; RING]>,
    reference: Box<[f64; RING]>,
    n: usize,
    len: usize,
    slot: usize,
    sum_theta: f64,
    sum_torque: f64,
    sum_reference: f64,
}

impl Window {
    fn new(n: usize) -> Self {
        Window {
            theta: Box::new([0.0; RING]),
            torque: Box::new([0.0; RING]),
            reference: Box::new([0.0; RING]),
            n: n.clamp(1, RING),
            len: 0,
            slot: 0,
            sum_theta: 0.0,
            sum_torque: 0.0,
            sum_reference: 0.0,
        }
    }

    fn clear(&mut self) {
        self.len = 0;
        self.slot = 0;
        self.sum_theta = 0.0;
        self.sum_torque = 0.0;
        self.sum_reference = 0.0;
    }

    fn push(&mut self, theta: f64, torque: f64, reference: f64) {
        if self.len == self.n {
            self.sum_theta -= self.theta[self.slot];
            self.sum_torque -= self.torque[self.slot];
            self.sum_reference -= self.reference[self.slot];
        } else {
            self.len += 1;
        }
        self.theta[self.slot] = theta;
        self.torque[self.slot] = torque;
        self.reference[self.slot] = reference;
        self.sum_theta += theta;
        self.sum_torque += torque;
        self.sum_reference += reference;
        self.slot = (self.slot + 1) % self.n;
    }

    fn full(&self) -> bool {
        self.len == self.n
    }

    fn theta(&self) -> f64 {
        self.sum_theta / self.len.max(1) as f64
    }

    fn torque(&self) -> f64 {
        self.sum_torque / self.len.max(1) as f64
    }

    fn reference(&self) -> f64 {
        self.sum_reference / self.len.max(1) as f64
    }

    /// θ pushed `k` periods before the last push (k < n; the oldest held if fewer).
    fn theta_ago(&self, k: usize) -> f64 {
        let k = k.min(self.len.saturating_sub(1));
        self.theta[(self.slot + self.n - 1 - k) % self.n]
    }
}

/// What a stroke or stretch measured.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Outcome {
    /// Passive: end angle (deg), resisting torque there (N·m), what ended it.
    end_deg: f64,
    end_nm: f64,
    limit: Option<Limit>,
    /// Resistance: mean and peak resistance over the cruise (N·m), and the catch angle (NaN =
    /// none). `done` = counted.
    mean_nm: f64,
    peak_nm: f64,
    catch_deg: f64,
    done: bool,
}

/// Per-period accumulators of the running stroke.
#[derive(Clone, Copy, Debug, Default)]
struct Running {
    /// Extreme of the windowed θ in the stroke's direction (deg).
    extreme_deg: f64,
    extreme_nm: f64,
    sum_nm: f64,
    n: usize,
    peak_nm: f64,
    /// Excess resistance over the slowest stretch: its peak, the angle there, and the lowest
    /// excess since the peak.
    excess_peak_nm: f64,
    excess_peak_deg: f64,
    excess_after_nm: f64,
    /// Passive: the stroke runs backwards (see [`Program::measure_stroke`]).
    reversed: bool,
}

/// What the program does now.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Seg {
    /// Moving to the task's start (or, past the last task, back to the start).
    Position,
    Hold {
        until_s: f64,
    },
    Measure,
    Free {
        until_s: f64,
    },
    /// Active ROM, after the patient's time: back to the start under the controller, so the
    /// robot never vents a wrist the patient left at an end of its range (it would swing back
    /// faster than the idle supervisor allows).
    Back,
    Done,
}

/// A robot-run assessment, stepped once per control period. See the module's doc.
#[derive(Clone, Debug)]
pub struct Program {
    cfg: AssessmentConfig,
    dt_s: f64,
    start_deg: PerJoint<f64>,
    inertia_kg_m2: PerJoint<f64>,
    /// Speeds after the limit, ascending (resistance); the passive stroke speed per joint.
    speeds_deg_s: [f64; MAX_SPEEDS],
    n_speeds: usize,
    passive_speed_deg_s: PerJoint<f64>,
    /// Resistance: stretch ends per joint [lo, hi] (deg).
    stretch_deg: PerJoint<[f64; 2]>,
    tasks: Vec<Task>,
    task: usize,
    seg: Seg,
    /// Each joint's reference profile.
    profile: PerJoint<Profile>,
    /// The empty-run table: filled in calibration, read otherwise.
    table: Table,
    calibrating: bool,
    /// Resistance: the slowest stretch's resistance against angle, for the catch.
    slow: Table,
    window: Window,
    running: Running,
    outcomes: Box<[[[[Outcome; MAX_REPEATS]; MAX_SPEEDS]; 2]; JOINTS]>,
    /// The previous period's measured θ: where last period's D̂ belongs.
    prev_theta_deg: PerJoint<f64>,
    prev_omega_deg_s: PerJoint<f64>,
    /// The model's valves: the commands written (a ring), their delay (periods), the lag's
    /// factor and the lagged command per joint (bar).
    valve_line: Box<[PerJoint<f64>; crate::plant::MAX_DELAY_STEPS]>,
    valve_delay: usize,
    valve_lag: f64,
    valve_u_bar: PerJoint<f64>,
    periods: usize,
    /// Resistance: the torque estimate's lag (periods) and the part of each end of the
    /// stretch left out (deg).
    sensor_lag: usize,
    ramp_margin_deg: f64,
    started: bool,
    /// Live T̂ (N·m), low-passed.
    torque_nm: PerJoint<f64>,
    lpf: f64,
    /// Active ROM: model, limits, hysteresis mirror, extremes.
    model: PlantParams,
    limits: InputLimits,
    hyst: PerJoint<[Hysteresis; 2]>,
    active_windows: PerJoint<Window>,
    active_extremes: PerJoint<[f64; 2]>,
    duration_bound_s: f64,
}

impl Program {
    /// Build the program for `cfg` (allocates; off the control thread). `plant_model` is the
    /// robot's nominal model (e.g. `PlantParams::nominal()`), `gains` and `setup` exactly
    /// what the session's controller is built with (`gains.build(setup)`), and
    /// `start_theta_deg` the wrist's posture at the start, inside the hardware range: every
    /// stroke starts and ends there. Passive ROM and resistance run their protocol once on
    /// the model without a patient here, to calibrate the torque sensor (about as long as
    /// the protocol, in simulated time).
    pub fn new(
        cfg: &AssessmentConfig,
        plant_model: &PlantParams,
        gains: &Gains,
        setup: LoopSetup,
        start_theta_deg: PerJoint<f64>,
    ) -> Result<Program, String> {
        cfg.validate()?;
        plant_model.validate()?;
        gains.validate_for(&setup)?;
        for j in Joint::ALL {
            let s = start_theta_deg[j.index()];
            let [lo, hi] = cfg.hardware_range_deg[j.index()];
            if !(s.is_finite() && s > lo + HARDWARE_MARGIN_DEG && s < hi - HARDWARE_MARGIN_DEG) {
                return Err(format!(
                    "assessment: start_theta_deg.{} must be inside hardware_range_deg [{lo}, {hi}] by {HARDWARE_MARGIN_DEG} deg, got {s}",
                    j.name()
                ));
            }
            if let Some(pr) = &cfg.passive_range_deg {
                let [plo, phi] = pr[j.index()];
                if cfg.kind == AssessmentKind::Resistance
                    && cfg.joints[j.index()]
                    && !(plo < s && s < phi)
                {
                    return Err(format!(
                        "assessment: passive_range_deg.{} must contain the start ({s} deg), got [{plo}, {phi}]",
                        j.name()
                    ));
                }
            }
        }
        let mut p = Program::raw(cfg, plant_model, setup, start_theta_deg);
        if cfg.kind != AssessmentKind::ActiveRom {
            p.table = calibrate(&p, plant_model, gains, setup)?;
        }
        p.calibrating = false;
        Ok(p)
    }

    /// The program without its calibration (the table empty, `calibrating` set).
    fn raw(
        cfg: &AssessmentConfig,
        model: &PlantParams,
        setup: LoopSetup,
        start_deg: PerJoint<f64>,
    ) -> Program {
        let dt_s = setup.dt_s;
        let mut speeds = [0.0; MAX_SPEEDS];
        let n_speeds = cfg.resistance_speeds_deg_s.len().min(MAX_SPEEDS);
        let mut sorted: Vec<f64> = cfg.resistance_speeds_deg_s[..n_speeds].to_vec();
        sorted.sort_by(f64::total_cmp);
        speeds[..n_speeds].copy_from_slice(&sorted);
        let sel: Vec<usize> = (0..JOINTS).filter(|&j| cfg.joints[j]).collect();
        // Passive ROM: one speed; resistance: every speed, slowest first; active ROM: none.
        let n_task_speeds = match cfg.kind {
            AssessmentKind::PassiveRom => 1,
            AssessmentKind::Resistance => n_speeds,
            AssessmentKind::ActiveRom => 0,
        };
        let mut tasks = Vec::new();
        for &joint in &sel {
            for speed in 0..n_task_speeds {
                for repeat in 0..cfg.repeats {
                    for dir in [1, 0] {
                        tasks.push(Task {
                            joint,
                            dir,
                            repeat,
                            speed,
                        });
                    }
                }
            }
        }
        let stretch_deg = std::array::from_fn(|j| match &cfg.passive_range_deg {
            Some(pr) => {
                let s = start_deg[j];
                [
                    s + STRETCH_FRACTION * (pr[j][0] - s),
                    s + STRETCH_FRACTION * (pr[j][1] - s),
                ]
            }
            None => [start_deg[j]; 2],
        });
        let window_n = ((WINDOW_S / dt_s).round() as usize).clamp(1, RING);
        let p0 = model.p0_bar();
        let limits = setup.limits;
        let mut p = Program {
            cfg: cfg.clone(),
            dt_s,
            start_deg,
            inertia_kg_m2: model.joints.map(|j| j.inertia_kg_m2),
            speeds_deg_s: speeds,
            n_speeds,
            passive_speed_deg_s: std::array::from_fn(|j| {
                cfg.passive_speed_deg_s.min(cfg.speed_limit_deg_s[j])
            }),
            stretch_deg,
            tasks,
            task: 0,
            seg: Seg::Position,
            profile: start_deg.map(|theta_deg| Profile::Hold { theta_deg }),
            table: Table::new(),
            calibrating: true,
            slow: Table::new(),
            window: Window::new(window_n),
            running: Running::default(),
            outcomes: Box::new([[[[Outcome::default(); MAX_REPEATS]; MAX_SPEEDS]; 2]; JOINTS]),
            prev_theta_deg: start_deg,
            prev_omega_deg_s: [0.0; JOINTS],
            valve_line: Box::new([[0.0; JOINTS]; crate::plant::MAX_DELAY_STEPS]),
            valve_delay: ((model.valve.delay_s / dt_s).round() as usize)
                .min(crate::plant::MAX_DELAY_STEPS - 1),
            valve_lag: if model.valve.tau_s > 0.0 {
                1.0 - (-dt_s / model.valve.tau_s).exp()
            } else {
                1.0
            },
            valve_u_bar: [0.0; JOINTS],
            periods: 0,
            sensor_lag: ((SENSOR_LAG_S / dt_s).round() as usize).min(window_n - 1),
            ramp_margin_deg: {
                let fastest = speeds[..n_speeds].iter().copied().fold(0.0, f64::max);
                match Profile::stroke(0.0, 0.0, 1e3, fastest) {
                    Profile::Stroke { ramp_s, .. } => fastest * ramp_s / 2.0 + 1.0,
                    _ => 1.0,
                }
            },
            started: false,
            torque_nm: [0.0; JOINTS],
            lpf: 1.0 - (-dt_s / TORQUE_LPF_TAU_S).exp(),
            model: *model,
            limits,
            hyst: p0.map(|p| [Hysteresis::new(p), Hysteresis::new(p)]),
            active_windows: std::array::from_fn(|_| Window::new(window_n)),
            active_extremes: [[f64::INFINITY, f64::NEG_INFINITY]; JOINTS],
            duration_bound_s: 0.0,
        };
        p.duration_bound_s = p.bound();
        p
    }

    /// The speed of task `t` (deg/s).
    fn speed_of(&self, t: &Task) -> f64 {
        match self.cfg.kind {
            AssessmentKind::Resistance => {
                self.speeds_deg_s[t.speed].min(self.cfg.speed_limit_deg_s[t.joint])
            }
            _ => self.passive_speed_deg_s[t.joint],
        }
    }

    /// Where the measuring stroke of task `t` starts and heads (deg).
    fn stroke_ends(&self, t: &Task) -> (f64, f64) {
        let j = t.joint;
        match self.cfg.kind {
            AssessmentKind::Resistance => {
                let [lo, hi] = self.stretch_deg[j];
                if t.dir == 1 { (lo, hi) } else { (hi, lo) }
            }
            _ => {
                let [lo, hi] = self.cfg.hardware_range_deg[j];
                let end = if t.dir == 1 {
                    hi - HARDWARE_MARGIN_DEG
                } else {
                    lo + HARDWARE_MARGIN_DEG
                };
                (self.start_deg[j], end)
            }
        }
    }

    fn move_speed(&self, j: usize) -> f64 {
        MOVE_SPEED_DEG_S.min(self.cfg.speed_limit_deg_s[j])
    }

    /// An upper bound of the program's length (s).
    fn bound(&self) -> f64 {
        let m = (0..JOINTS)
            .map(|j| self.move_speed(j))
            .fold(f64::INFINITY, f64::min);
        // The first move, from anywhere in ±90°, and its hold.
        let settle = (1.875 * 180.0 / m).max(0.5) + FIRST_HOLD_S;
        match self.cfg.kind {
            // The move back from anywhere in ±90°.
            AssessmentKind::ActiveRom => 2.0 * settle + self.cfg.active_duration_s,
            _ => {
                let mut total = settle;
                for t in &self.tasks {
                    let (from, to) = self.stroke_ends(t);
                    let v = self.speed_of(t);
                    let m = self.move_speed(t.joint);
                    // A passive stroke may run backwards, across the whole range.
                    let [lo, hi] = self.cfg.hardware_range_deg[t.joint];
                    let span = if self.cfg.kind == AssessmentKind::PassiveRom {
                        hi - lo
                    } else {
                        (to - from).abs()
                    };
                    let stroke = Profile::stroke(0.0, 0.0, span, v).end_s() + 1.0;
                    // Back from anywhere in the hardware range to the stroke's start.
                    let back = (1.875 * (hi - lo) / m).max(0.5);
                    total += back + HOLD_S + stroke;
                }
                total + (1.875 * 180.0 / m).max(0.5)
            }
        }
    }

    /// An upper bound of the program's length (s), for the supervisor and the recorder.
    pub fn duration_bound_s(&self) -> f64 {
        self.duration_bound_s
    }

    /// The live torque estimate T̂ per joint (N·m, positive toward +θ), low-passed; 0 for joints
    /// not being measured, and always 0 in active ROM.
    pub fn torque_nm(&self) -> PerJoint<f64> {
        self.torque_nm
    }

    /// What the program is doing.
    pub fn phase(&self) -> Phase {
        let t = self.tasks.get(self.task);
        let stage = match self.seg {
            Seg::Position => Stage::Returning,
            Seg::Hold { .. } => Stage::Holding,
            Seg::Measure => Stage::Measuring,
            Seg::Free { .. } => Stage::Free,
            Seg::Back => Stage::Returning,
            Seg::Done => Stage::Done,
        };
        Phase {
            stage,
            joint: t.map(|t| Joint::ALL[t.joint]),
            direction: t.map(|t| t.dir),
            repeat: t.map_or(0, |t| t.repeat),
            speed_deg_s: t.map(|t| self.speed_of(t)),
        }
    }

    fn reference(&self, t_s: f64) -> Reference {
        let mut r = Reference::default();
        for j in 0..JOINTS {
            let (p, v, a) = self.profile[j].at(t_s);
            r.theta_deg[j] = p;
            r.omega_deg_s[j] = v;
            r.accel_deg_s2[j] = a;
        }
        r
    }

    /// Start moving to task `self.task`'s stroke start, or back to the start after the last.
    fn position(&mut self, t_s: f64, y: &Measurement) {
        self.seg = Seg::Position;
        for j in 0..JOINTS {
            let to = match self.tasks.get(self.task) {
                Some(t) if t.joint == j => self.stroke_ends(t).0,
                _ => self.start_deg[j],
            };
            let from = match self.profile[j] {
                // A finished move or a hold: from where the reference is.
                Profile::Hold { theta_deg } => theta_deg,
                // A stroke cut short: from where the wrist is.
                _ => y.theta_deg[j],
            };
            let from = if from.is_finite() { from } else { to };
            self.profile[j] = if (to - from).abs() < 1e-9 {
                Profile::Hold { theta_deg: to }
            } else {
                Profile::min_jerk(t_s, from, to, self.move_speed(j))
            };
        }
        self.window.clear();
    }

    /// One period. `y` is this period's measurement, `last` the previous period's command
    /// (its D̂ is the torque sensor). Does not allocate, lock, log or block.
    pub fn step(&mut self, t_s: f64, y: &Measurement, last: &Command) -> ProgramStep {
        if !self.started {
            self.started = true;
            // The first move starts from the measured posture.
            self.profile = y.theta_deg.map(|theta_deg| Profile::MinJerk {
                t0_s: t_s,
                from_deg: theta_deg,
                to_deg: theta_deg,
                duration_s: 1.0,
            });
            self.position(t_s, y);
        }
        let out = match self.cfg.kind {
            AssessmentKind::ActiveRom => self.step_active(t_s, y),
            _ => self.step_passive(t_s, y, last),
        };
        self.prev_theta_deg = y.theta_deg;
        self.prev_omega_deg_s = y.omega_deg_s;
        out
    }

    fn step_passive(&mut self, t_s: f64, y: &Measurement, last: &Command) -> ProgramStep {
        self.valves(last);
        let task = self.tasks.get(self.task).copied();
        // The torque sensor on the task's joint (what the previous period's D̂ says).

        if let Some(t) = task {
            let j = t.joint;
            // The table of the direction the stroke moves in.
            let dir = if self.running.reversed {
                1 - t.dir
            } else {
                t.dir
            };
            let key = Table::key(j, dir, t.speed);
            let th = self.prev_theta_deg[j];
            // Passive ROM reads D̂; resistance the muscle torque the model gives for the
            // command through the model's valves (docs/assessments.md, "The torque sensor").
            let resistance = self.cfg.kind == AssessmentKind::Resistance;
            let d = if resistance {
                self.muscle_nm(j)
            } else {
                last.d_hat_deg_s2[j]
            };
            if self.seg == Seg::Measure && self.calibrating {
                self.table.add(key, th, d);
            }
            let mut raw = if self.calibrating {
                0.0
            } else if resistance {
                -(d - self.table.at(key, th)) - self.coupled_nm(j, last)
            } else {
                self.inertia_kg_m2[j] * DEG * (d - self.table.at(key, th))
                    - self.coupled_nm(j, last)
            };
            if !raw.is_finite() {
                raw = 0.0;
            }
            let filtered = self.lpf_step(j, raw);
            self.torque_nm = [0.0; JOINTS];
            self.torque_nm[j] = filtered;
            let (r, _, _) = self.profile[j].at(t_s);
            self.window.push(y.theta_deg[j], raw, r);
        }
        match self.seg {
            Seg::Position => {
                let arrived = (0..JOINTS).all(|j| t_s >= self.profile[j].end_s());
                if arrived {
                    self.profile = std::array::from_fn(|j| Profile::Hold {
                        theta_deg: self.profile[j].at(t_s).0,
                    });
                    if task.is_some() {
                        let hold = if self.task == 0 { FIRST_HOLD_S } else { HOLD_S };
                        self.seg = Seg::Hold {
                            until_s: t_s + hold,
                        };
                    } else {
                        self.seg = Seg::Done;
                        return ProgramStep::Done;
                    }
                }
            }
            Seg::Hold { until_s } => {
                if t_s >= until_s {
                    let t = task.expect("a hold belongs to a task");
                    let (from, to) = self.stroke_ends(&t);
                    self.profile[t.joint] = Profile::stroke(t_s, from, to, self.speed_of(&t));
                    self.running = Running {
                        extreme_deg: from,
                        excess_after_nm: f64::INFINITY,
                        ..Running::default()
                    };
                    self.seg = Seg::Measure;
                }
            }
            Seg::Measure => {
                let t = task.expect("a stroke belongs to a task");
                let r = self.reference(t_s);
                let finished = match self.cfg.kind {
                    AssessmentKind::PassiveRom => self.measure_stroke(t_s, &t, y, &r),
                    _ => self.measure_stretch(t_s, &t, y, &r),
                };
                if finished {
                    self.task += 1;
                    self.position(t_s, y);
                }
            }
            Seg::Free { .. } | Seg::Back | Seg::Done => return ProgramStep::Done,
        }
        ProgramStep::Track(self.reference(t_s))
    }

    /// Advance the model's valves by the command written last period.
    fn valves(&mut self, last: &Command) {
        let n = crate::plant::MAX_DELAY_STEPS;
        let slot = self.periods % n;
        self.valve_line[slot] = last.dp_bar.map(|u| if u.is_finite() { u } else { 0.0 });
        let delayed = if self.periods >= self.valve_delay {
            self.valve_line[(slot + n - self.valve_delay) % n]
        } else {
            [0.0; JOINTS]
        };
        for j in 0..JOINTS {
            self.valve_u_bar[j] += self.valve_lag * (delayed[j] - self.valve_u_bar[j]);
        }
        self.periods += 1;
    }

    /// The model's muscle torque of joint `j` (N·m) at the last measured state and the
    /// command through the model's valves.
    fn muscle_nm(&self, j: usize) -> f64 {
        let m = &self.model;
        let (p0, u) = (m.joints[j].p0_bar, self.valve_u_bar[j]);
        let (lo, hi) = (m.valve.p_min_bar, m.valve.p_max_bar);
        m.muscle_torque_nm(
            j,
            self.prev_theta_deg[j],
            self.prev_omega_deg_s[j],
            (p0 + u).clamp(lo, hi),
            (p0 - u).clamp(lo, hi),
        )
    }

    /// The torque the other hinge's muscles put on joint `j` through the FE–AA coupling (N·m),
    /// from the model at the other joint's angle and last command: the empty run, with the
    /// other joint unloaded, did not see it.
    fn coupled_nm(&self, j: usize, last: &Command) -> f64 {
        let other = match j {
            0 => 1,
            1 => 0,
            _ => return 0.0,
        };
        let m = &self.model;
        let (p0, u) = (m.joints[other].p0_bar, last.dp_bar[other]);
        let t = m.muscle_torque_nm(other, self.prev_theta_deg[other], 0.0, p0 + u, p0 - u);
        if t.is_finite() {
            m.coupling_fe_aa * t
        } else {
            0.0
        }
    }

    fn lpf_step(&mut self, j: usize, raw: f64) -> f64 {
        self.torque_nm[j] + self.lpf * (raw - self.torque_nm[j])
    }

    /// One period of a passive stroke; true when it has ended (and its outcome is stored).
    ///
    /// A stroke that starts with the resisting torque already at the threshold (a wrist at
    /// rest far from the start) runs backwards instead, toward the patient's rest, until the
    /// torque falls below the threshold: that angle is the end, behind the start.
    fn measure_stroke(&mut self, t_s: f64, t: &Task, y: &Measurement, r: &Reference) -> bool {
        let j = t.joint;
        let sgn = if t.dir == 1 { 1.0 } else { -1.0 };
        let th = self.window.theta();
        let resisting = -sgn * self.window.torque();
        let over = self.window.full() && resisting >= self.cfg.threshold_nm;
        if !self.calibrating && over && !self.running.reversed && self.running.n == 0 {
            // At the threshold from the start: go back.
            let (from, _) = self.stroke_ends(t);
            let [lo, hi] = self.cfg.hardware_range_deg[j];
            let back = if t.dir == 1 {
                lo + HARDWARE_MARGIN_DEG
            } else {
                hi - HARDWARE_MARGIN_DEG
            };
            self.profile[j] = Profile::stroke(t_s, from, back, self.speed_of(t));
            self.running.reversed = true;
        }
        self.running.n += 1;
        // The direction the reference moves in.
        let mv = if self.running.reversed { -sgn } else { sgn };
        let limit_deg = match self.profile[j] {
            Profile::Stroke { to_deg, .. } => to_deg,
            _ => r.theta_deg[j],
        };
        if self.window.full() && mv * (th - self.running.extreme_deg) > 0.0 {
            self.running.extreme_deg = th;
            self.running.extreme_nm = resisting;
        }
        let lag = mv * (self.window.reference() - th);
        // Forward: the torque reaches the threshold; backwards: it falls below it again.
        let torque_end = !self.calibrating
            && self.window.full()
            && if self.running.reversed {
                resisting < self.cfg.threshold_nm
            } else {
                over
            };
        let end = if torque_end {
            Some((Limit::Torque, th, resisting))
        } else if mv * (y.theta_deg[j] - limit_deg) >= -0.5 {
            Some((Limit::Hardware, th, resisting))
        } else if (self.window.full() && lag > STALL_LAG_DEG) || t_s > self.profile[j].end_s() + 1.0
        {
            Some((
                Limit::Robot,
                self.running.extreme_deg,
                self.running.extreme_nm,
            ))
        } else {
            None
        };
        let Some((limit, end_deg, end_nm)) = end else {
            return false;
        };
        self.outcomes[j][t.dir][0][t.repeat] = Outcome {
            end_deg,
            end_nm,
            limit: Some(limit),
            done: true,
            ..Outcome::default()
        };
        true
    }

    /// One period of a resistance stretch; true when it has ended.
    fn measure_stretch(&mut self, t_s: f64, t: &Task, y: &Measurement, r: &Reference) -> bool {
        let j = t.joint;
        let sgn = if t.dir == 1 { 1.0 } else { -1.0 };
        let resisting = -sgn * self.torque_nm[j];
        // The angle the estimate belongs to: the sensor's lag ago.
        let th = self.window.theta_ago(self.sensor_lag);
        let th_now = y.theta_deg[j];
        // The same interval at every speed, inside every speed's cruise: the elastic torque
        // then averages alike at every speed and drops out of the slope.
        let [lo, hi] = self.stretch_deg[j];
        let inside = th > lo + self.ramp_margin_deg && th < hi - self.ramp_margin_deg;
        let slow_key = Table::key(j, t.dir, 0);
        if inside && !self.calibrating {
            let run = &mut self.running;
            run.sum_nm += resisting;
            run.n += 1;
            run.peak_nm = if run.n == 1 {
                resisting
            } else {
                run.peak_nm.max(resisting)
            };
            if t.speed == 0 {
                self.slow.add(slow_key, th, resisting);
            } else if t.speed + 1 == self.n_speeds {
                let excess = resisting - self.slow_at(slow_key, th);
                let run = &mut self.running;
                if excess > run.excess_peak_nm {
                    run.excess_peak_nm = excess;
                    run.excess_peak_deg = th;
                    run.excess_after_nm = excess;
                } else {
                    run.excess_after_nm = run.excess_after_nm.min(excess);
                }
            }
        }
        let lag = sgn * (r.theta_deg[j] - th_now);
        let abandoned = lag > STRETCH_ABORT_LAG_DEG;
        let arrived = t_s >= self.profile[j].end_s() + 0.2;
        if !(abandoned || arrived) {
            return false;
        }
        let run = self.running;
        let caught = self.n_speeds > 1
            && t.speed + 1 == self.n_speeds
            && run.excess_peak_nm >= CATCH_MIN_NM
            && run.excess_after_nm <= 0.5 * run.excess_peak_nm;
        self.outcomes[j][t.dir][t.speed][t.repeat] = Outcome {
            mean_nm: run.sum_nm / run.n.max(1) as f64,
            peak_nm: run.peak_nm,
            catch_deg: if caught {
                run.excess_peak_deg
            } else {
                f64::NAN
            },
            done: !abandoned && run.n > 0,
            ..Outcome::default()
        };
        true
    }

    /// The slowest stretch's mean resistance at θ (N·m), from the bins it filled.
    fn slow_at(&self, key: usize, theta_deg: f64) -> f64 {
        let b = key * BINS + Table::pos(theta_deg).round() as usize;
        match self.slow.count[b] {
            0 => 0.0,
            c => self.slow.sum[b] / c as f64,
        }
    }

    /// Active ROM: transparency feed-forward, brakes, extremes.
    fn step_active(&mut self, t_s: f64, y: &Measurement) -> ProgramStep {
        match self.seg {
            Seg::Position => {
                if (0..JOINTS).all(|j| t_s >= self.profile[j].end_s()) {
                    self.profile = std::array::from_fn(|j| Profile::Hold {
                        theta_deg: self.profile[j].at(t_s).0,
                    });
                    self.seg = Seg::Hold {
                        until_s: t_s + HOLD_S,
                    };
                }
                ProgramStep::Track(self.reference(t_s))
            }
            Seg::Hold { until_s } => {
                if t_s >= until_s {
                    self.seg = Seg::Free {
                        until_s: t_s + self.cfg.active_duration_s,
                    };
                }
                ProgramStep::Track(self.reference(t_s))
            }
            Seg::Back => {
                if (0..JOINTS).all(|j| t_s >= self.profile[j].end_s()) {
                    self.seg = Seg::Done;
                    return ProgramStep::Done;
                }
                ProgramStep::Track(self.reference(t_s))
            }
            Seg::Free { until_s } => {
                if t_s >= until_s {
                    self.profile = std::array::from_fn(|j| {
                        Profile::min_jerk(
                            t_s,
                            y.theta_deg[j],
                            self.start_deg[j],
                            self.move_speed(j),
                        )
                    });
                    self.seg = Seg::Back;
                    return ProgramStep::Track(self.reference(t_s));
                }
                let mut dp = [0.0; JOINTS];
                for j in 0..JOINTS {
                    let (th, om) = (y.theta_deg[j], y.omega_deg_s[j]);
                    if !(th.is_finite() && om.is_finite()) {
                        continue;
                    }
                    let mut extra = 0.0;
                    if self.cfg.joints[j] {
                        let w = &mut self.active_windows[j];
                        w.push(th, 0.0, 0.0);
                        if w.full() {
                            let a = w.theta();
                            let e = &mut self.active_extremes[j];
                            e[0] = e[0].min(a);
                            e[1] = e[1].max(a);
                        }
                        let [lo, hi] = self.cfg.hardware_range_deg[j];
                        let (wlo, whi) = (lo + BRAKE_ZONE_DEG, hi - BRAKE_ZONE_DEG);
                        if th > whi {
                            extra -= BRAKE_K_BAR_PER_DEG * (th - whi)
                                + BRAKE_D_BAR_PER_DEG_S * om.max(0.0);
                        } else if th < wlo {
                            extra += BRAKE_K_BAR_PER_DEG * (wlo - th)
                                - BRAKE_D_BAR_PER_DEG_S * om.min(0.0);
                        }
                        let vlim = SPEED_BRAKE_FRACTION * self.cfg.speed_limit_deg_s[j];
                        if om.abs() > vlim {
                            extra -= SPEED_BRAKE_BAR_PER_DEG_S * (om.abs() - vlim) * om.signum();
                        }
                    } else {
                        extra -= HOLD_K_BAR_PER_DEG * (th - self.start_deg[j])
                            + HOLD_D_BAR_PER_DEG_S * om;
                    }
                    dp[j] = self.transparent(j, th, extra);
                }
                ProgramStep::Command(dp)
            }
            Seg::Measure | Seg::Done => ProgramStep::Done,
        }
    }

    /// The ΔP (bar) that, with `extra_bar` of effective pressure difference on top, makes the
    /// model's muscle torque cancel gravity at θ: found by bisection through a mirror of the
    /// model's hysteresis (so the effective pressures, not the commanded ones, balance), then
    /// committed to the mirror.
    fn transparent(&mut self, j: usize, theta_deg: f64, extra_bar: f64) -> f64 {
        let m = &self.model;
        let p0 = m.joints[j].p0_bar;
        let lim = self.limits.dp_max_bar[j];
        let gravity = m.joints[j].mgl_nm * (theta_deg * DEG).sin();
        let dt = self.dt_s;
        let hyst = m.hysteresis;
        let eff = |h: &[Hysteresis; 2], u: f64| -> (f64, f64) {
            match &hyst {
                Some(hp) => {
                    let (mut a, mut b) = (h[0], h[1]);
                    (a.apply(hp, p0 + u, dt), b.apply(hp, p0 - u, dt))
                }
                None => (p0 + u, p0 - u),
            }
        };
        // Net torque at command u, with `extra` added to the effective difference.
        let net = |u: f64| {
            let (pa, pb) = eff(&self.hyst[j], u);
            let e = extra_bar;
            m.muscle_torque_nm(j, theta_deg, 0.0, pa + e, pb - e) - gravity
        };
        let (mut lo, mut hi) = (-lim, lim);
        let u = if net(lo) >= 0.0 {
            lo
        } else if net(hi) <= 0.0 {
            hi
        } else {
            for _ in 0..40 {
                let mid = 0.5 * (lo + hi);
                if net(mid) > 0.0 {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            0.5 * (lo + hi)
        };
        let u = self.limits.clamp(j, u);
        if let Some(hp) = &hyst {
            self.hyst[j][0].apply(hp, p0 + u, dt);
            self.hyst[j][1].apply(hp, p0 - u, dt);
        }
        u
    }

    /// The result so far: complete after [`ProgramStep::Done`], partial (nulls) before.
    /// Allocates: call it off the control thread.
    pub fn result(&self) -> AssessmentResult {
        let kind = self.cfg.kind;
        let basis = match kind {
            AssessmentKind::PassiveRom => RangeBasis::PassiveRom,
            AssessmentKind::ActiveRom => RangeBasis::ActiveRom,
            AssessmentKind::Resistance => RangeBasis::ConfiguredPassiveRange,
        };
        let margin = self.cfg.margin_deg;
        let joints = std::array::from_fn(|j| {
            if !self.cfg.joints[j] {
                return None;
            }
            // Each end moves in by the margin, but never past the start: the wrist rests there,
            // and a range that does not hold it could not be given a session (a start is
            // refused with the wrist outside its range). A stiff wrist measured over a few
            // degrees keeps its rest posture as one end.
            let start = self.start_deg[j];
            let suggest = |r: [Option<f64>; 2]| match r {
                [Some(lo), Some(hi)] => {
                    let (a, b) = ((lo + margin).min(start), (hi - margin).max(start));
                    (b > a).then_some([a, b])
                }
                _ => None,
            };
            let mut jr = JointResult {
                rom_deg: [None; 2],
                rom_spread_deg: [None; 2],
                end_torque_nm: [None; 2],
                limited_by: [None; 2],
                repeat_ends_deg: [Vec::new(), Vec::new()],
                resistance: Vec::new(),
                spasticity_index_nm_per_deg_s: [None; 2],
                catch_angle_deg: [None; 2],
                suggested_range_deg: None,
            };
            match kind {
                AssessmentKind::PassiveRom => {
                    for d in 0..2 {
                        let done: Vec<Outcome> = self.outcomes[j][d][0][..self.cfg.repeats]
                            .iter()
                            .copied()
                            .filter(|o| o.done)
                            .collect();
                        if done.is_empty() {
                            continue;
                        }
                        let ends: Vec<f64> = done.iter().map(|o| o.end_deg).collect();
                        jr.rom_deg[d] = mean(&ends);
                        jr.rom_spread_deg[d] = Some(
                            ends.iter().copied().fold(f64::NEG_INFINITY, f64::max)
                                - ends.iter().copied().fold(f64::INFINITY, f64::min),
                        );
                        jr.end_torque_nm[d] =
                            mean(&done.iter().map(|o| o.end_nm).collect::<Vec<_>>());
                        let count = |l| done.iter().filter(|o| o.limit == Some(l)).count();
                        jr.limited_by[d] = [Limit::Torque, Limit::Hardware, Limit::Robot]
                            .into_iter()
                            .max_by_key(|&l| count(l));
                        jr.repeat_ends_deg[d] = ends;
                    }
                    jr.suggested_range_deg = suggest(jr.rom_deg);
                }
                AssessmentKind::ActiveRom => {
                    let e = self.active_extremes[j];
                    if e[0].is_finite() && e[1].is_finite() {
                        jr.rom_deg = [Some(e[0]), Some(e[1])];
                    }
                    jr.suggested_range_deg = suggest(jr.rom_deg);
                }
                AssessmentKind::Resistance => {
                    for s in 0..self.n_speeds {
                        let mut sr = SpeedResistance {
                            speed_deg_s: self.speeds_deg_s[s].min(self.cfg.speed_limit_deg_s[j]),
                            mean_nm: [None; 2],
                            peak_nm: [None; 2],
                            stretches: [0; 2],
                        };
                        for d in 0..2 {
                            let done: Vec<Outcome> = self.outcomes[j][d][s][..self.cfg.repeats]
                                .iter()
                                .copied()
                                .filter(|o| o.done)
                                .collect();
                            sr.stretches[d] = done.len();
                            sr.mean_nm[d] =
                                mean(&done.iter().map(|o| o.mean_nm).collect::<Vec<_>>());
                            sr.peak_nm[d] =
                                mean(&done.iter().map(|o| o.peak_nm).collect::<Vec<_>>());
                        }
                        jr.resistance.push(sr);
                    }
                    for d in 0..2 {
                        let pts: Vec<(f64, f64)> = jr
                            .resistance
                            .iter()
                            .filter_map(|s| s.mean_nm[d].map(|m| (s.speed_deg_s, m)))
                            .collect();
                        jr.spasticity_index_nm_per_deg_s[d] = slope(&pts);
                        if self.n_speeds > 1 {
                            let last = self.n_speeds - 1;
                            let catches: Vec<f64> = self.outcomes[j][d][last][..self.cfg.repeats]
                                .iter()
                                .filter(|o| o.done && o.catch_deg.is_finite())
                                .map(|o| o.catch_deg)
                                .collect();
                            // A catch in most of the fastest stretches.
                            let counted = self.outcomes[j][d][last][..self.cfg.repeats]
                                .iter()
                                .filter(|o| o.done)
                                .count();
                            if 2 * catches.len() > counted {
                                jr.catch_angle_deg[d] = mean(&catches);
                            }
                        }
                    }
                    let pr = self.cfg.passive_range_deg.map(|p| p[j]);
                    jr.suggested_range_deg = pr.and_then(|[lo, hi]| suggest([Some(lo), Some(hi)]));
                }
            }
            Some(jr)
        });
        AssessmentResult {
            kind,
            complete: self.seg == Seg::Done,
            suggested_range_basis: basis,
            joints,
        }
    }
}

/// The mean; None for no values.
fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Least-squares slope of y against x; None with fewer than two distinct x.
pub fn slope(pts: &[(f64, f64)]) -> Option<f64> {
    let n = pts.len() as f64;
    if pts.len() < 2 {
        return None;
    }
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    (sxx > 1e-12).then(|| sxy / sxx)
}

/// The empty-handle calibration: the protocol once on the model without a patient, D̂ binned
/// by angle per joint, direction and speed.
fn calibrate(
    p: &Program,
    model: &PlantParams,
    gains: &Gains,
    setup: LoopSetup,
) -> Result<Table, String> {
    let mut prog = p.clone();
    prog.calibrating = true;
    let mut plant = Plant::new(model.without_builtin_patient(), CALIBRATION_SEED);
    let mut ctl = gains.build(setup);
    let mut last = Command::default();
    let steps = (p.duration_bound_s / setup.dt_s).ceil() as usize;
    for k in 0..=steps {
        let t = k as f64 * setup.dt_s;
        let y = plant.measure();
        match prog.step(t, &y, &last) {
            ProgramStep::Track(r) => {
                last = ctl.step(&y, &r);
                plant.step(&last.dp_bar, &[0.0; JOINTS]);
            }
            ProgramStep::Command(dp) => plant.step(&dp, &[0.0; JOINTS]),
            ProgramStep::Done => return Ok(prog.table.finish()),
        }
    }
    Err(format!(
        "assessment: the calibration run did not end within its bound of {} s",
        p.duration_bound_s
    ))
}

/// The models' own answers to the assessments, computed from the patient and plant models (not
/// from a run): what the tests hold the programs to (docs/assessments.md, "Ground truths").
pub mod truth {
    use super::{HARDWARE_MARGIN_DEG, Limit};
    use crate::patient::PatientParams;
    use crate::plant::PlantParams;

    /// The passive-ROM truth of joint `j` toward `dir` (0 min, 1 max) from `start_deg`: the
    /// first angle where the patient's elastic torque resists by `threshold_nm` (torque), where
    /// the robot's static capacity no longer beats it (robot), or the hardware range less its
    /// margin. Past the threshold at the start, the angle where it falls below, back from the
    /// start.
    pub fn passive_deg(
        patient: &PatientParams,
        plant: &PlantParams,
        hardware_deg: [f64; 2],
        j: usize,
        dir: usize,
        start_deg: f64,
        threshold_nm: f64,
    ) -> (f64, Limit) {
        let jp = patient.joints[j];
        let sgn = if dir == 1 { 1.0 } else { -1.0 };
        let limit = if dir == 1 {
            hardware_deg[1] - HARDWARE_MARGIN_DEG
        } else {
            hardware_deg[0] + HARDWARE_MARGIN_DEG
        };
        let mut th = start_deg;
        if -sgn * jp.elastic_nm(th) >= threshold_nm {
            while -sgn * jp.elastic_nm(th) >= threshold_nm {
                th -= sgn * 0.01;
            }
            return (th, Limit::Torque);
        }
        loop {
            if -sgn * jp.elastic_nm(th) >= threshold_nm {
                return (th, Limit::Torque);
            }
            if plant.torque_capacity_nm(j, th, dir == 1) + sgn * jp.elastic_nm(th) < 0.0 {
                return (th, Limit::Robot);
            }
            if sgn * (th - limit) >= 0.0 {
                return (th, Limit::Hardware);
            }
            th += sgn * 0.01;
        }
    }

    /// The active-ROM truth of joint `j` toward `dir` from `start_deg`: toward the active limit
    /// `a`, the first angle where the patient's push S·sat((a − θ)/e) no longer beats what the
    /// robot cannot cancel of its own stiffness and gravity (its capacity, where negative), or
    /// the program's brake zone (`brake_margin_deg` inside the hardware range).
    pub fn active_deg(
        patient: &PatientParams,
        plant: &PlantParams,
        hardware_deg: [f64; 2],
        brake_margin_deg: f64,
        j: usize,
        dir: usize,
        start_deg: f64,
    ) -> f64 {
        let (jp, v) = (patient.joints[j], patient.voluntary);
        let sgn = if dir == 1 { 1.0 } else { -1.0 };
        let a = jp.active_range_deg[dir];
        let brake = if dir == 1 {
            hardware_deg[1] - brake_margin_deg
        } else {
            hardware_deg[0] + brake_margin_deg
        };
        let mut th = start_deg;
        loop {
            let push =
                v.strength_nm[j] * (sgn * (a - th) / v.full_effort_error_deg).clamp(-1.0, 1.0);
            let robot = plant.torque_capacity_nm(j, th, dir == 1).min(0.0);
            if push + robot <= 0.0 || sgn * (th - brake) >= 0.0 {
                return th;
            }
            th += sgn * 0.01;
        }
    }
}
