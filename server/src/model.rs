//! The server's domain types: what the API accepts and returns and the store keeps. Parsing into
//! these types is the validation: a value that exists is a valid one (see each `validate`).
//! Units are in every field name.

use carpal_control::{BoundTarget, Bounds, JOINTS, Joint, PerJoint};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// One number per joint, as a JSON object keyed by joint name.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[allow(non_snake_case)]
pub struct PerJointF64 {
    /// Flexion/extension.
    pub FE: f64,
    /// Abduction/adduction (radial/ulnar deviation).
    pub AA: f64,
    /// Pronation/supination.
    pub PS: f64,
}

impl PerJointF64 {
    /// In joint order.
    pub fn to_array(self) -> PerJoint<f64> {
        [self.FE, self.AA, self.PS]
    }

    /// From joint order.
    pub fn from_array(a: PerJoint<f64>) -> Self {
        PerJointF64 {
            FE: a[0],
            AA: a[1],
            PS: a[2],
        }
    }
}

/// What the hardware can do at most: no safe range or bound may exceed it.
pub const HARDWARE_THETA_MAX_DEG: PerJoint<f64> = [60.0, 40.0, 80.0];
/// The hardware's speed limit (deg/s), every joint.
pub const HARDWARE_THETA_V_MAX_DEG_S: f64 = 200.0;

/// Check θ̄ per joint: finite, > 0, and within the hardware's range.
fn check_theta_max(what: &str, theta: &PerJointF64) -> Result<(), String> {
    for j in Joint::ALL {
        let (i, at) = (j.index(), format!("{what}.theta_max_deg.{}", j.name()));
        let p = theta.to_array()[i];
        if !(p.is_finite() && p > 0.0) {
            return Err(format!("{at} must be a finite number > 0, got {p}"));
        }
        if p > HARDWARE_THETA_MAX_DEG[i] {
            return Err(format!(
                "{at} = {p} deg is beyond the hardware's range of {} deg",
                HARDWARE_THETA_MAX_DEG[i]
            ));
        }
    }
    Ok(())
}

/// Check θ̄v per joint: finite, > 0, within the hardware's limit.
fn check_speeds(what: &str, theta_v: &PerJointF64) -> Result<(), String> {
    for j in Joint::ALL {
        let v = theta_v.to_array()[j.index()];
        if !(v.is_finite() && v > 0.0) {
            return Err(format!(
                "{what}.theta_v_max_deg_s.{} must be a finite number > 0, got {v}",
                j.name()
            ));
        }
        if v > HARDWARE_THETA_V_MAX_DEG_S {
            return Err(format!(
                "{what}.theta_v_max_deg_s.{} = {v} deg/s is beyond the hardware's limit of \
                 {HARDWARE_THETA_V_MAX_DEG_S} deg/s",
                j.name()
            ));
        }
    }
    Ok(())
}

/// An interval `[min, max]` per joint (deg), as a JSON object keyed by joint name. Angles are
/// anatomical (docs/api.md, "Angles"): `min` is flexion, radial deviation or pronation
/// (negative), `max` extension, ulnar deviation or supination (positive).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[allow(non_snake_case)]
pub struct PerJointRange {
    /// Flexion (min) to extension (max).
    pub FE: [f64; 2],
    /// Radial (min) to ulnar (max) deviation.
    pub AA: [f64; 2],
    /// Pronation (min) to supination (max).
    pub PS: [f64; 2],
}

impl PerJointRange {
    /// In joint order.
    pub fn to_array(self) -> PerJoint<[f64; 2]> {
        [self.FE, self.AA, self.PS]
    }

    /// From joint order.
    pub fn from_array(a: PerJoint<[f64; 2]>) -> Self {
        PerJointRange {
            FE: a[0],
            AA: a[1],
            PS: a[2],
        }
    }

    /// `[−θ̄, θ̄]` per joint.
    pub fn symmetric(theta_max_deg: PerJoint<f64>) -> Self {
        PerJointRange::from_array(theta_max_deg.map(|t| [-t, t]))
    }
}

/// A patient's safe range: `min ≤ θ ≤ max` and `|θ̇| ≤ θ̄v` per joint, enforced by the
/// supervisor in every session and assessment of theirs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SafeRange {
    /// `[min, max]` per joint (deg).
    pub range_deg: PerJointRange,
    /// θ̄v per joint (deg/s).
    pub theta_v_max_deg_s: PerJointF64,
}

impl SafeRange {
    /// The hardware's whole range: what a simulation, which has no patient, is held to.
    pub fn hardware() -> Self {
        SafeRange {
            range_deg: PerJointRange::symmetric(HARDWARE_THETA_MAX_DEG),
            theta_v_max_deg_s: PerJointF64::from_array([HARDWARE_THETA_V_MAX_DEG_S; JOINTS]),
        }
    }

    /// Finite, `min < max`, within the hardware's range; speeds finite, > 0, within the
    /// hardware's limit.
    pub fn validate(&self) -> Result<(), String> {
        for j in Joint::ALL {
            let i = j.index();
            let [lo, hi] = self.range_deg.to_array()[i];
            let hw = HARDWARE_THETA_MAX_DEG[i];
            let at = format!("limits.range_deg.{}", j.name());
            if !(lo.is_finite() && hi.is_finite()) {
                return Err(format!("{at} must be two finite numbers, got [{lo}, {hi}]"));
            }
            if lo >= hi {
                return Err(format!("{at} = [{lo}, {hi}] deg: min must be below max"));
            }
            if lo < -hw || hi > hw {
                return Err(format!(
                    "{at} = [{lo}, {hi}] deg is beyond the hardware's range of [{}, {hw}] deg",
                    -hw
                ));
            }
        }
        check_speeds("limits", &self.theta_v_max_deg_s)
    }

    /// Whether `theta_deg` lies inside the range on every joint.
    pub fn contains(&self, theta_deg: &PerJoint<f64>) -> bool {
        self.range_deg
            .to_array()
            .iter()
            .zip(theta_deg)
            .all(|([lo, hi], t)| (*lo..=*hi).contains(t))
    }
}

/// A safe range as a client sends it: `range_deg`, or `theta_max_deg` as shorthand for the
/// symmetric range `[−θ̄, θ̄]` (the form of the first API), with `theta_v_max_deg_s`.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SafeRangeInput {
    /// `[min, max]` per joint (deg); exactly one of this and `theta_max_deg`.
    pub range_deg: Option<PerJointRange>,
    /// θ̄ per joint (deg): shorthand for `range_deg` = `[−θ̄, θ̄]`.
    pub theta_max_deg: Option<PerJointF64>,
    /// θ̄v per joint (deg/s).
    pub theta_v_max_deg_s: PerJointF64,
}

impl SafeRangeInput {
    /// The range it gives, validated.
    pub fn into_range(self) -> Result<SafeRange, String> {
        let range_deg = match (self.range_deg, self.theta_max_deg) {
            (Some(r), None) => r,
            (None, Some(t)) => {
                // Refused in the shorthand's own terms, as the first API did.
                check_theta_max("limits", &t)?;
                PerJointRange::symmetric(t.to_array())
            }
            (Some(_), Some(_)) => {
                return Err(
                    "limits: give range_deg or its shorthand theta_max_deg, not both".to_owned(),
                );
            }
            (None, None) => {
                return Err("limits: range_deg (or theta_max_deg) is required".to_owned());
            }
        };
        let r = SafeRange {
            range_deg,
            theta_v_max_deg_s: self.theta_v_max_deg_s,
        };
        r.validate()?;
        Ok(r)
    }
}

/// The arm the robot treats: the affected side.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// The left wrist.
    Left,
    /// The right wrist.
    Right,
}

impl Side {
    /// As stored and serialised.
    pub fn as_str(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }

    /// Parse a stored side.
    pub fn parse(s: &str) -> Option<Side> {
        [Side::Left, Side::Right]
            .into_iter()
            .find(|x| x.as_str() == s)
    }
}

/// What a session's constraint bounds apply to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Target {
    /// The joint state (θ, θ̇): range-of-motion and speed limits (paper eq 13).
    State,
    /// The tracking errors (e1, e2), as in the paper's experiments.
    Error,
}

/// A session's constraint bounds θ̄, θ̄v (the controller's exponential terms).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SessionBounds {
    /// What the bounds apply to.
    pub target: Target,
    /// θ̄ per joint (deg).
    pub theta_max_deg: PerJointF64,
    /// θ̄v per joint (deg/s).
    pub theta_v_max_deg_s: PerJointF64,
}

impl SessionBounds {
    /// The paper's experimental bounds: 5° and 10°/s on the tracking errors.
    pub fn paper() -> Self {
        SessionBounds::from(Bounds::PAPER)
    }

    /// Finite, positive, within the hardware; with `state`, `[−θ̄, θ̄]` inside the patient's
    /// safe range and θ̄v within its speed limit (the controller then keeps the joint inside
    /// both).
    pub fn validate(&self, patient: &SafeRange) -> Result<(), String> {
        check_theta_max("bounds", &self.theta_max_deg)?;
        check_speeds("bounds", &self.theta_v_max_deg_s)?;
        if self.target == Target::State {
            for j in Joint::ALL {
                let i = j.index();
                let b = self.theta_max_deg.to_array()[i];
                let [lo, hi] = patient.range_deg.to_array()[i];
                let (bv, sv) = (
                    self.theta_v_max_deg_s.to_array()[i],
                    patient.theta_v_max_deg_s.to_array()[i],
                );
                if -b < lo || b > hi {
                    return Err(format!(
                        "bounds.theta_max_deg.{} = {b} deg: [-{b}, {b}] deg reaches beyond the \
                         patient's safe range of [{lo}, {hi}] deg",
                        j.name()
                    ));
                }
                if bv > sv {
                    return Err(format!(
                        "bounds.theta_v_max_deg_s.{} = {bv} deg/s is beyond the patient's safe \
                         range of {sv} deg/s",
                        j.name()
                    ));
                }
            }
        }
        Ok(())
    }

    /// For the controller.
    pub fn to_bounds(&self) -> Bounds {
        Bounds {
            target: match self.target {
                Target::State => BoundTarget::State,
                Target::Error => BoundTarget::Error,
            },
            theta_max_deg: self.theta_max_deg.to_array(),
            theta_v_max_deg_s: self.theta_v_max_deg_s.to_array(),
        }
    }
}

impl From<Bounds> for SessionBounds {
    fn from(b: Bounds) -> Self {
        SessionBounds {
            target: match b.target {
                BoundTarget::State => Target::State,
                BoundTarget::Error => Target::Error,
            },
            theta_max_deg: PerJointF64::from_array(b.theta_max_deg),
            theta_v_max_deg_s: PerJointF64::from_array(b.theta_v_max_deg_s),
        }
    }
}

/// A user's role.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Everything, including user management.
    Admin,
    /// Runs sessions: patients, scheduling, start, stop, reset.
    Therapist,
    /// Schedules sessions; never starts motion.
    Scheduler,
    /// Reads history and compares controllers; changes nothing.
    Researcher,
}

impl Role {
    /// As stored and serialised.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Admin => "admin",
            Role::Therapist => "therapist",
            Role::Scheduler => "scheduler",
            Role::Researcher => "researcher",
        }
    }

    /// Parse a stored role.
    pub fn parse(s: &str) -> Option<Role> {
        [
            Role::Admin,
            Role::Therapist,
            Role::Scheduler,
            Role::Researcher,
        ]
        .into_iter()
        .find(|r| r.as_str() == s)
    }
}

/// Where a session is in its life.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// Waiting to be started.
    Scheduled,
    /// Moving the robot now.
    Running,
    /// Ran its full length.
    Completed,
    /// Stopped early by a therapist, an e-stop or a server shutdown.
    Stopped,
    /// Ended by a fault (see `reason`).
    Faulted,
    /// The server died while it ran (found so at the next start).
    Interrupted,
    /// Cancelled before it started.
    Cancelled,
}

impl Status {
    /// As stored and serialised.
    pub fn as_str(self) -> &'static str {
        match self {
            Status::Scheduled => "scheduled",
            Status::Running => "running",
            Status::Completed => "completed",
            Status::Stopped => "stopped",
            Status::Faulted => "faulted",
            Status::Interrupted => "interrupted",
            Status::Cancelled => "cancelled",
        }
    }

    /// Parse a stored or queried status.
    pub fn parse(s: &str) -> Option<Status> {
        [
            Status::Scheduled,
            Status::Running,
            Status::Completed,
            Status::Stopped,
            Status::Faulted,
            Status::Interrupted,
            Status::Cancelled,
        ]
        .into_iter()
        .find(|x| x.as_str() == s)
    }
}

/// What a record of the sessions table is: an exercise session, or one of the assessments.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum Kind {
    /// An exercise: a trajectory under a controller.
    Exercise,
    /// Passive range of motion.
    PassiveRom,
    /// Active range of motion.
    ActiveRom,
    /// Resistance to passive movement (spasticity).
    Resistance,
}

impl Kind {
    /// As stored and serialised.
    pub fn as_str(self) -> &'static str {
        match self {
            Kind::Exercise => "exercise",
            Kind::PassiveRom => "passive-rom",
            Kind::ActiveRom => "active-rom",
            Kind::Resistance => "resistance",
        }
    }

    /// Parse a stored kind.
    pub fn parse(s: &str) -> Option<Kind> {
        [
            Kind::Exercise,
            Kind::PassiveRom,
            Kind::ActiveRom,
            Kind::Resistance,
        ]
        .into_iter()
        .find(|k| k.as_str() == s)
    }
}

/// The control loop's timing over one session (or the device's lifetime).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct LoopTiming {
    /// Periods run.
    pub periods: u64,
    /// Wake-up latency past the deadline, median (µs).
    pub wake_p50_us: f64,
    /// Wake-up latency, 99th percentile (µs).
    pub wake_p99_us: f64,
    /// Wake-up latency, 99.9th percentile (µs).
    pub wake_p999_us: f64,
    /// Wake-up latency, maximum (µs).
    pub wake_max_us: f64,
    /// Periods that woke more than 1 ms late.
    pub overruns: u64,
    /// Time from wake-up to the command written, 99th percentile (µs).
    pub compute_p99_us: f64,
    /// The same, maximum (µs).
    pub compute_max_us: f64,
}

/// Per-joint values of any kind, keyed by joint name (metrics, gain reports).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[allow(non_snake_case)]
pub struct ByJoint<T> {
    /// Flexion/extension.
    pub FE: T,
    /// Abduction/adduction.
    pub AA: T,
    /// Pronation/supination.
    pub PS: T,
}

impl<T> From<[T; JOINTS]> for ByJoint<T> {
    fn from(a: [T; JOINTS]) -> Self {
        let [fe, aa, ps] = a;
        ByJoint {
            FE: fe,
            AA: aa,
            PS: ps,
        }
    }
}
