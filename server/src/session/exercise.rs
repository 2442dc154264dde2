//! Exercises in clinical terms (issue 14, docs/exercises.md): a catalogue of wrist exercises,
//! each generated as minimum-jerk strokes inside the patient's safe range. A therapist gives
//! the amplitude as % of the patient's range per direction, the speed (peak °/s or cycles per
//! minute), the dose (repetitions or minutes, in sets) and the rest between sets; a program is
//! several exercises run in order. The generated trajectory ([`Trajectory::MinJerk`]) is what
//! the record keeps and what runs, so a record shows exactly what moved the wrist.

use crate::model::{PerJointF64, PerJointRange, SafeRange, SessionBounds, Target};
use carpal_control::trajectory::{Trajectory, Waypoint};
use carpal_control::{JOINTS, Joint, PerJoint};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// Peak speed of a minimum-jerk stroke per (Δθ / T): 15/8, reached mid-stroke.
const MIN_JERK_PEAK: f64 = 1.875;
/// Pause between two exercises of a program (s), the wrist at neutral.
const BETWEEN_EXERCISES_S: f64 = 2.0;
/// Time at neutral after the last stroke, before the session ends (s).
const SETTLE_S: f64 = 1.0;
/// Shortest stroke (s): faster than this is not a rehabilitation movement.
const SHORTEST_STROKE_S: f64 = 0.3;
/// Default peak speed's ceiling (deg/s).
const DEFAULT_SPEED_CAP_DEG_S: f64 = 30.0;

/// How an exercise moves.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Pattern {
    /// One joint: neutral, toward min, toward max (through neutral), back to neutral.
    Swing(Joint),
    /// FE and AA together: neutral, then the four extremes in turn (flexion, radial
    /// deviation, extension, ulnar deviation), then neutral.
    Circumduction,
    /// One joint: a slow move to the end of the range, held, then back to neutral; in each
    /// direction with a non-zero amplitude.
    Stretch,
}

/// A catalogue exercise.
pub struct Entry {
    /// Its name in the API.
    pub name: &'static str,
    /// In a therapist's words.
    pub title: &'static str,
    /// What it does.
    pub description: &'static str,
    pattern: Pattern,
    /// Default amplitude per direction (% of range).
    amplitude_pct: [f64; 2],
    /// Default hold at each end (s).
    hold_s: f64,
    /// Default repetitions per set.
    repetitions: u32,
    /// Default peak speed ceiling (deg/s).
    speed_cap_deg_s: f64,
}

impl Entry {
    /// The joints it moves (a stretch: FE unless told otherwise).
    pub fn joints(&self) -> Vec<&'static str> {
        match self.pattern {
            Pattern::Swing(j) => vec![j.name()],
            Pattern::Circumduction => vec!["FE", "AA"],
            Pattern::Stretch => vec!["FE"],
        }
    }

    /// Its settings when none are given (the speed, which also depends on the patient's
    /// limit, is its ceiling).
    pub fn defaults(&self) -> ExerciseSpec {
        ExerciseSpec {
            exercise: self.name.to_owned(),
            joint: (self.pattern == Pattern::Stretch).then(|| "FE".to_owned()),
            amplitude_pct: Some(self.amplitude_pct),
            peak_speed_deg_s: Some(self.speed_cap_deg_s),
            cycles_per_min: None,
            repetitions: Some(self.repetitions),
            minutes: None,
            sets: Some(1),
            rest_s: Some(DEFAULT_REST_S),
            hold_s: Some(self.hold_s),
        }
    }
}

/// Rest between sets when none is given (s).
const DEFAULT_REST_S: f64 = 30.0;

/// The exercises.
pub const CATALOGUE: [Entry; 5] = [
    Entry {
        name: "flexion-extension",
        title: "Wrist flexion and extension",
        description: "Bend the wrist down (flexion) and up (extension) through neutral",
        pattern: Pattern::Swing(Joint::FE),
        amplitude_pct: [80.0, 80.0],
        hold_s: 0.0,
        repetitions: 10,
        speed_cap_deg_s: DEFAULT_SPEED_CAP_DEG_S,
    },
    Entry {
        name: "radial-ulnar-deviation",
        title: "Radial and ulnar deviation",
        description: "Tilt the hand toward the thumb (radial) and the little finger (ulnar)",
        pattern: Pattern::Swing(Joint::AA),
        amplitude_pct: [80.0, 80.0],
        hold_s: 0.0,
        repetitions: 10,
        speed_cap_deg_s: DEFAULT_SPEED_CAP_DEG_S,
    },
    Entry {
        name: "pronation-supination",
        title: "Forearm pronation and supination",
        description: "Turn the palm down (pronation) and up (supination)",
        pattern: Pattern::Swing(Joint::PS),
        amplitude_pct: [80.0, 80.0],
        hold_s: 0.0,
        repetitions: 10,
        speed_cap_deg_s: DEFAULT_SPEED_CAP_DEG_S,
    },
    Entry {
        name: "circumduction",
        title: "Wrist circles (circumduction)",
        description: "Flexion, radial deviation, extension and ulnar deviation in turn, each a \
                      smooth stroke from one to the next",
        pattern: Pattern::Circumduction,
        amplitude_pct: [70.0, 70.0],
        hold_s: 0.0,
        repetitions: 8,
        speed_cap_deg_s: DEFAULT_SPEED_CAP_DEG_S,
    },
    Entry {
        name: "hold-stretch",
        title: "Slow stretch and hold",
        description: "A slow move to the end of the range, held there, then back to neutral \
                      (default: toward extension, which stretches the wrist flexors)",
        pattern: Pattern::Stretch,
        amplitude_pct: [0.0, 90.0],
        hold_s: 20.0,
        repetitions: 3,
        speed_cap_deg_s: 10.0,
    },
];

/// An exercise as a therapist asks for it. Every field but `exercise` has a default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ExerciseSpec {
    /// A catalogue name (`GET /exercises`).
    pub exercise: String,
    /// The joint, for `hold-stretch` only: `FE` (default), `AA` or `PS`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint: Option<String>,
    /// How far to go from neutral, as % of the patient's range in each direction: `[toward
    /// min, toward max]` = [flexion, extension], [radial, ulnar] or [pronation, supination].
    /// 0-100 each, not both 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub amplitude_pct: Option<[f64; 2]>,
    /// Peak speed of each stroke (deg/s), within the patient's speed limit. Default: half that
    /// limit, at most 30 (10 for `hold-stretch`). Give this or `cycles_per_min`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub peak_speed_deg_s: Option<f64>,
    /// Repetitions per minute, 1-60, instead of a peak speed (holds included).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cycles_per_min: Option<f64>,
    /// Repetitions per set, 1-500. Give this or `minutes`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub repetitions: Option<u32>,
    /// Minutes per set, 0.1-30: as many whole repetitions as fit (at least one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub minutes: Option<f64>,
    /// Sets, 1-20 (default 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sets: Option<u32>,
    /// Rest between sets, the wrist at neutral (s), 0-600 (default 30).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rest_s: Option<f64>,
    /// Hold at each end of the movement (s), 0-120 (default 0; 20 for `hold-stretch`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hold_s: Option<f64>,
}

/// An exercise as it was planned for a patient: every setting resolved, with the postures it
/// reaches and where it sits in the session.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct PlannedExercise {
    /// The settings, with every default filled in.
    pub spec: ExerciseSpec,
    /// Its title.
    pub title: String,
    /// In plain words, e.g. "Wrist flexion and extension: 80% of flexion (to -40 deg) and 80%
    /// of extension (to 48 deg), peak 20 deg/s, 2 sets of 10, 30 s rest".
    pub summary: String,
    /// The joints it moves.
    pub joints: Vec<String>,
    /// The posture reached toward min and toward max per joint (deg), `[min, max]`; the
    /// neutral posture on joints it does not move.
    pub targets_deg: PerJointRange,
    /// Where it starts in the session (s).
    pub start_s: f64,
    /// How long it lasts (s), rests and holds included.
    pub duration_s: f64,
}

/// A session's plan from exercises: what it runs, and for how long.
#[derive(Clone, Debug)]
pub struct Plan {
    /// The exercises, in order.
    pub exercises: Vec<PlannedExercise>,
    /// The session's length (s).
    pub duration_s: f64,
    /// The generated trajectory.
    pub trajectory: Trajectory,
}

/// An error in the exercises: which field (`exercises[0].amplitude_pct`) and what is wrong.
#[derive(Debug, PartialEq)]
pub struct SpecError {
    /// The field's path.
    pub field: String,
    /// In plain words.
    pub message: String,
}

impl std::fmt::Display for SpecError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.field, self.message)
    }
}

/// Anatomical names per joint, `[toward min, toward max]`.
pub const DIRECTIONS: [[&str; 2]; JOINTS] = [
    ["flexion", "extension"],
    ["radial deviation", "ulnar deviation"],
    ["pronation", "supination"],
];

/// The neutral posture of a range: 0 when it lies inside, else the range's middle.
pub fn neutral(range: &SafeRange) -> PerJoint<f64> {
    range.range_deg.to_array().map(|[lo, hi]| {
        if lo < 0.0 && hi > 0.0 {
            0.0
        } else {
            (lo + hi) / 2.0
        }
    })
}

/// Constraint bounds from the patient's range, on the tracking error: θ̄ is a tenth of the
/// shorter side of the range from neutral, 3-10 deg; θ̄v a quarter of the speed limit, 5-20
/// deg/s.
pub fn default_bounds(range: &SafeRange) -> SessionBounds {
    let n = neutral(range);
    let sides = range.range_deg.to_array();
    let theta: PerJoint<f64> = std::array::from_fn(|j| {
        (0.1 * (n[j] - sides[j][0]).min(sides[j][1] - n[j])).clamp(3.0, 10.0)
    });
    let speed = range
        .theta_v_max_deg_s
        .to_array()
        .map(|v| (0.25 * v).clamp(5.0, 20.0));
    SessionBounds {
        target: Target::Error,
        theta_max_deg: PerJointF64::from_array(theta.map(round1)),
        theta_v_max_deg_s: PerJointF64::from_array(speed.map(round1)),
    }
}

fn round1(x: f64) -> f64 {
    (x * 10.0).round() / 10.0
}

/// Plan a session of `specs`, in order, for a patient with `range`; the longest session is
/// `max_s`.
pub fn plan(specs: &[ExerciseSpec], range: &SafeRange, max_s: f64) -> Result<Plan, SpecError> {
    if specs.is_empty() {
        return Err(SpecError {
            field: "exercises".into(),
            message: "give at least one exercise".into(),
        });
    }
    if specs.len() > 20 {
        return Err(SpecError {
            field: "exercises".into(),
            message: format!("at most 20 exercises in a session, got {}", specs.len()),
        });
    }
    let home = neutral(range);
    let mut w = Waypoints::new(home);
    let mut planned = Vec::with_capacity(specs.len());
    for (i, spec) in specs.iter().enumerate() {
        if i > 0 {
            w.hold(BETWEEN_EXERCISES_S);
        }
        let start_s = w.t;
        let p = plan_one(spec, range, home, max_s, &mut w).map_err(|(f, message)| SpecError {
            // A length too long is the whole list's.
            field: if f.is_empty() {
                "exercises".to_owned()
            } else {
                format!("exercises[{i}].{f}")
            },
            message,
        })?;
        planned.push(PlannedExercise {
            start_s: round3(start_s),
            duration_s: round3(w.t - start_s),
            ..p
        });
    }
    let duration_s = round3(w.t + SETTLE_S);
    Ok(Plan {
        exercises: planned,
        duration_s,
        trajectory: Trajectory::MinJerk { waypoints: w.list },
    })
}

fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

/// "4 min 20 s".
fn minutes_text(s: f64) -> String {
    let s = s.round() as i64;
    match (s / 60, s % 60) {
        (0, r) => format!("{r} s"),
        (m, 0) => format!("{m} min"),
        (m, r) => format!("{m} min {r} s"),
    }
}

/// The waypoints being generated, and the time reached.
struct Waypoints {
    list: Vec<Waypoint>,
    at: PerJoint<f64>,
    t: f64,
}

impl Waypoints {
    fn new(home: PerJoint<f64>) -> Self {
        Waypoints {
            list: vec![Waypoint {
                t_s: 0.0,
                theta_deg: home,
            }],
            at: home,
            t: 0.0,
        }
    }

    /// A minimum-jerk stroke to `to` taking `span_s`.
    fn stroke(&mut self, to: PerJoint<f64>, span_s: f64) {
        self.t += span_s;
        self.at = to;
        self.list.push(Waypoint {
            t_s: round3(self.t),
            theta_deg: to,
        });
    }

    /// Stay where the wrist is for `span_s` (a millisecond at least: waypoint times are kept
    /// to the millisecond and must increase).
    fn hold(&mut self, span_s: f64) {
        if span_s >= 1e-3 {
            self.stroke(self.at, span_s);
        }
    }
}

type FieldError = (&'static str, String);

fn check(
    ok: bool,
    field: &'static str,
    message: impl FnOnce() -> String,
) -> Result<(), FieldError> {
    if ok { Ok(()) } else { Err((field, message())) }
}

fn in_range(x: f64, lo: f64, hi: f64) -> bool {
    x.is_finite() && (lo..=hi).contains(&x)
}

/// Plan one exercise from the wrist at `home`, appending its strokes to `w`.
fn plan_one(
    spec: &ExerciseSpec,
    range: &SafeRange,
    home: PerJoint<f64>,
    max_s: f64,
    w: &mut Waypoints,
) -> Result<PlannedExercise, FieldError> {
    let entry = CATALOGUE
        .iter()
        .find(|e| e.name == spec.exercise)
        .ok_or_else(|| {
            let names: Vec<_> = CATALOGUE.iter().map(|e| e.name).collect();
            (
                "exercise",
                format!(
                    "there is no exercise {:?}; the exercises are {}",
                    spec.exercise,
                    names.join(", ")
                ),
            )
        })?;
    let joint = match (entry.pattern, spec.joint.as_deref()) {
        (Pattern::Stretch, None) => Joint::FE,
        (Pattern::Stretch, Some(name)) => Joint::ALL
            .into_iter()
            .find(|j| j.name() == name)
            .ok_or_else(|| {
                (
                    "joint",
                    format!("the joint must be FE, AA or PS, got {name:?}"),
                )
            })?,
        (_, Some(_)) => {
            return Err((
                "joint",
                format!("{} moves its own joints: leave joint out", entry.title),
            ));
        }
        (Pattern::Swing(j), None) => j,
        (Pattern::Circumduction, None) => Joint::FE,
    };
    let joints: Vec<Joint> = match entry.pattern {
        Pattern::Circumduction => vec![Joint::FE, Joint::AA],
        _ => vec![joint],
    };
    let pct = spec.amplitude_pct.unwrap_or(entry.amplitude_pct);
    check(
        pct.iter().all(|&p| in_range(p, 0.0, 100.0)) && pct.iter().any(|&p| p > 0.0),
        "amplitude_pct",
        || format!("each amplitude must be 0-100 % of the range, not both 0; got {pct:?}"),
    )?;
    if entry.pattern == Pattern::Circumduction {
        check(pct.iter().all(|&p| p > 0.0), "amplitude_pct", || {
            "wrist circles go both ways: both amplitudes must be above 0 %".into()
        })?;
    }
    let sides = range.range_deg.to_array();
    // Joints it does not move stay at neutral.
    let mut targets: PerJoint<[f64; 2]> = home.map(|n| [n, n]);
    for &j in &joints {
        let i = j.index();
        targets[i] = [
            home[i] + pct[0] / 100.0 * (sides[i][0] - home[i]),
            home[i] + pct[1] / 100.0 * (sides[i][1] - home[i]),
        ]
        .map(round3);
    }
    let limit = joints
        .iter()
        .map(|j| range.theta_v_max_deg_s.to_array()[j.index()])
        .fold(f64::INFINITY, f64::min);
    let hold_s = spec.hold_s.unwrap_or(entry.hold_s);
    check(in_range(hold_s, 0.0, 120.0), "hold_s", || {
        format!("the hold must be 0-120 s, got {hold_s}")
    })?;
    let sets = spec.sets.unwrap_or(1);
    check((1..=20).contains(&sets), "sets", || {
        format!("sets must be 1-20, got {sets}")
    })?;
    let rest_s = spec.rest_s.unwrap_or(DEFAULT_REST_S);
    check(in_range(rest_s, 0.0, 600.0), "rest_s", || {
        format!("the rest between sets must be 0-600 s, got {rest_s}")
    })?;

    // One repetition: its postures in turn, each reached by a stroke and then held `hold`.
    let posture = |j: Joint, dir: usize| {
        let mut p = home;
        p[j.index()] = targets[j.index()][dir];
        p
    };
    let ends: Vec<(PerJoint<f64>, bool)> = match entry.pattern {
        Pattern::Swing(j) => [(0, pct[0]), (1, pct[1])]
            .into_iter()
            .filter(|(_, p)| *p > 0.0)
            .map(|(d, _)| (posture(j, d), true))
            .chain([(home, false)])
            .collect(),
        Pattern::Stretch => [(0, pct[0]), (1, pct[1])]
            .into_iter()
            .filter(|(_, p)| *p > 0.0)
            .flat_map(|(d, _)| [(posture(joint, d), true), (home, false)])
            .collect(),
        Pattern::Circumduction => [
            (Joint::FE, 0),
            (Joint::AA, 0),
            (Joint::FE, 1),
            (Joint::AA, 1),
        ]
        .into_iter()
        .map(|(j, d)| (posture(j, d), true))
        .chain([(home, false)])
        .collect(),
    };
    // Stroke lengths: the largest joint excursion of each.
    let mut from = home;
    let lengths: Vec<f64> = ends
        .iter()
        .map(|(to, _)| {
            let d = (0..JOINTS)
                .map(|j| (to[j] - from[j]).abs())
                .fold(0.0, f64::max);
            from = *to;
            d
        })
        .collect();
    let travel: f64 = lengths.iter().sum();
    check(travel > 0.1, "amplitude_pct", || {
        "the movement is under 0.1 deg: the range or the amplitude is too small".into()
    })?;
    let holds = hold_s * ends.iter().filter(|(_, h)| *h).count() as f64;
    let speed = match (spec.peak_speed_deg_s, spec.cycles_per_min) {
        (Some(_), Some(_)) => {
            return Err((
                "cycles_per_min",
                "give a peak speed or cycles per minute, not both".into(),
            ));
        }
        (Some(v), None) => {
            check(v.is_finite() && v > 0.0, "peak_speed_deg_s", || {
                format!("the peak speed must be above 0 deg/s, got {v}")
            })?;
            v
        }
        (None, Some(c)) => {
            check(in_range(c, 1.0, 60.0), "cycles_per_min", || {
                format!("cycles per minute must be 1-60, got {c}")
            })?;
            let moving_s = 60.0 / c - holds;
            check(moving_s > 0.0, "cycles_per_min", || {
                format!(
                    "{c} per minute leaves no time to move: the holds alone take {holds} s of \
                     each repetition"
                )
            })?;
            MIN_JERK_PEAK * travel / moving_s
        }
        (None, None) => (0.5 * limit).min(entry.speed_cap_deg_s),
    };
    let speed_field = if spec.cycles_per_min.is_some() {
        "cycles_per_min"
    } else {
        "peak_speed_deg_s"
    };
    check(speed <= limit + 1e-9, speed_field, || {
        format!(
            "this moves at {speed:.1} deg/s at its fastest, beyond the patient's speed limit of \
             {limit} deg/s"
        )
    })?;
    let spans: Vec<f64> = lengths.iter().map(|d| MIN_JERK_PEAK * d / speed).collect();
    check(
        spans
            .iter()
            .zip(&lengths)
            .all(|(s, d)| *d == 0.0 || *s >= SHORTEST_STROKE_S),
        speed_field,
        || {
            format!(
                "a stroke would take under {SHORTEST_STROKE_S} s: slow down or widen the \
                 amplitude"
            )
        },
    )?;
    let rep_s: f64 = spans.iter().sum::<f64>() + holds;
    let repetitions = match (spec.repetitions, spec.minutes) {
        (Some(_), Some(_)) => {
            return Err(("minutes", "give repetitions or minutes, not both".into()));
        }
        (Some(n), None) => {
            check((1..=500).contains(&n), "repetitions", || {
                format!("repetitions must be 1-500, got {n}")
            })?;
            n
        }
        (None, Some(m)) => {
            check(in_range(m, 0.1, 30.0), "minutes", || {
                format!("minutes must be 0.1-30, got {m}")
            })?;
            ((m * 60.0 / rep_s).floor() as u32).max(1)
        }
        (None, None) => entry.repetitions,
    };
    // Checked before a waypoint is made: a request for hours of exercise is refused at once.
    let ends_at = w.t
        + f64::from(sets) * f64::from(repetitions) * rep_s
        + f64::from(sets - 1) * rest_s
        + SETTLE_S;
    if ends_at > max_s + 1e-6 {
        return Err((
            "",
            format!(
                "these exercises take {} (rests and holds included), longer than a session's \
                 {}: lower the repetitions, minutes or sets",
                minutes_text(ends_at),
                minutes_text(max_s)
            ),
        ));
    }
    for set in 0..sets {
        if set > 0 {
            w.hold(rest_s);
        }
        for _ in 0..repetitions {
            for ((to, held), span) in ends.iter().zip(&spans) {
                if *span > 0.0 {
                    w.stroke(*to, *span);
                }
                if *held {
                    w.hold(hold_s);
                }
            }
        }
    }
    let resolved = ExerciseSpec {
        exercise: entry.name.to_owned(),
        joint: (entry.pattern == Pattern::Stretch).then(|| joint.name().to_owned()),
        amplitude_pct: Some(pct),
        peak_speed_deg_s: Some(round1(speed)),
        cycles_per_min: spec.cycles_per_min,
        repetitions: Some(repetitions),
        minutes: spec.minutes,
        sets: Some(sets),
        rest_s: Some(rest_s),
        hold_s: Some(hold_s),
    };
    Ok(PlannedExercise {
        summary: summary(entry, &resolved, &joints, &targets),
        title: entry.title.to_owned(),
        joints: joints.iter().map(|j| j.name().to_owned()).collect(),
        targets_deg: PerJointRange::from_array(targets),
        spec: resolved,
        start_s: 0.0,
        duration_s: 0.0,
    })
}

/// The exercise in plain words.
fn summary(
    entry: &Entry,
    s: &ExerciseSpec,
    joints: &[Joint],
    targets: &PerJoint<[f64; 2]>,
) -> String {
    let pct = s.amplitude_pct.unwrap_or_default();
    let mut reach = Vec::new();
    for &j in joints {
        for d in 0..2 {
            if pct[d] > 0.0 {
                reach.push(format!(
                    "{}% of {} (to {} deg)",
                    pct[d],
                    DIRECTIONS[j.index()][d],
                    round1(targets[j.index()][d])
                ));
            }
        }
    }
    let mut parts = vec![reach.join(", ")];
    parts.push(format!(
        "peak {} deg/s",
        s.peak_speed_deg_s.unwrap_or_default()
    ));
    let hold = s.hold_s.unwrap_or_default();
    if hold > 0.0 {
        parts.push(format!("held {hold} s"));
    }
    let (sets, reps) = (s.sets.unwrap_or(1), s.repetitions.unwrap_or(1));
    parts.push(if sets > 1 {
        format!(
            "{sets} sets of {reps}, {} s rest",
            s.rest_s.unwrap_or_default()
        )
    } else {
        format!("{reps} repetition{}", if reps == 1 { "" } else { "s" })
    });
    format!("{}: {}", entry.title, parts.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn range() -> SafeRange {
        SafeRange {
            range_deg: PerJointRange {
                FE: [-50.0, 60.0],
                AA: [-20.0, 30.0],
                PS: [-60.0, 60.0],
            },
            theta_v_max_deg_s: PerJointF64::from_array([60.0, 40.0, 60.0]),
        }
    }

    fn spec(name: &str) -> ExerciseSpec {
        ExerciseSpec {
            exercise: name.into(),
            joint: None,
            amplitude_pct: None,
            peak_speed_deg_s: None,
            cycles_per_min: None,
            repetitions: None,
            minutes: None,
            sets: None,
            rest_s: None,
            hold_s: None,
        }
    }

    fn one(s: ExerciseSpec) -> Result<Plan, SpecError> {
        plan(&[s], &range(), 1800.0)
    }

    /// θd and θ̇d of the plan sampled at 1 kHz: (min, max) of θd and max |θ̇d| per joint.
    fn sampled(p: &Plan) -> ([[f64; 2]; JOINTS], [f64; JOINTS]) {
        crate::session::plan::extremes(&p.trajectory, p.duration_s)
    }

    #[test]
    fn every_catalogue_exercise_plans_with_its_defaults_inside_the_range() {
        for e in &CATALOGUE {
            let p = one(spec(e.name)).unwrap();
            let (pos, vel) = sampled(&p);
            let r = range();
            for j in 0..JOINTS {
                let [lo, hi] = r.range_deg.to_array()[j];
                assert!(pos[j][0] >= lo && pos[j][1] <= hi, "{}: {pos:?}", e.name);
                assert!(
                    vel[j] <= r.theta_v_max_deg_s.to_array()[j] + 1e-9,
                    "{}",
                    e.name
                );
            }
            assert!(
                p.duration_s > 5.0 && p.duration_s < 600.0,
                "{}: {}",
                e.name,
                p.duration_s
            );
            assert!(
                p.exercises[0].summary.starts_with(e.title),
                "{}",
                p.exercises[0].summary
            );
        }
    }

    #[test]
    fn amplitude_is_a_share_of_each_side_and_the_peak_speed_is_what_was_asked() {
        let mut s = spec("flexion-extension");
        s.amplitude_pct = Some([50.0, 100.0]);
        s.peak_speed_deg_s = Some(20.0);
        s.repetitions = Some(3);
        let p = one(s).unwrap();
        let (pos, vel) = sampled(&p);
        // FE range [-50, 60]: 50% toward flexion is -25 deg, 100% toward extension 60 deg.
        assert!(
            (pos[0][0] + 25.0).abs() < 1e-6 && (pos[0][1] - 60.0).abs() < 1e-6,
            "{pos:?}"
        );
        assert!((vel[0] - 20.0).abs() < 0.01, "{vel:?}");
        assert_eq!(pos[1], [0.0, 0.0]);
        assert_eq!(pos[2], [0.0, 0.0]);
        // 3 repetitions of strokes 25 + 85 + 60 deg at 20 deg/s peak: T = 1.875 d / v.
        let expected = 3.0 * 1.875 * (25.0 + 85.0 + 60.0) / 20.0 + SETTLE_S;
        assert!(
            (p.duration_s - expected).abs() < 0.01,
            "{} vs {expected}",
            p.duration_s
        );
        assert!(
            p.exercises[0]
                .summary
                .contains("50% of flexion (to -25 deg)"),
            "{}",
            p.exercises[0].summary
        );
    }

    #[test]
    fn cycles_per_minute_sets_the_repetition_time_and_minutes_the_count() {
        let mut s = spec("radial-ulnar-deviation");
        s.cycles_per_min = Some(12.0);
        s.minutes = Some(1.0);
        s.sets = Some(2);
        s.rest_s = Some(15.0);
        let p = one(s).unwrap();
        assert_eq!(p.exercises[0].spec.repetitions, Some(12));
        // 2 sets of 12 repetitions of 5 s, 15 s between them.
        assert!(
            (p.duration_s - (2.0 * 60.0 + 15.0 + SETTLE_S)).abs() < 0.01,
            "{}",
            p.duration_s
        );
    }

    #[test]
    fn a_stretch_holds_at_the_end_of_the_range() {
        let mut s = spec("hold-stretch");
        s.repetitions = Some(1);
        let p = one(s).unwrap();
        let t = &p.trajectory;
        // Default: toward extension, 90% of 60 deg = 54 deg, reached at 10 deg/s and held 20 s.
        let reach_s = 1.875 * 54.0 / 10.0;
        for dt in [0.5, 10.0, 19.5] {
            let r = t.reference(reach_s + dt);
            assert!(
                (r.theta_deg[0] - 54.0).abs() < 1e-9 && r.omega_deg_s[0] == 0.0,
                "{dt}: {r:?}"
            );
        }
        assert!(t.reference(reach_s / 2.0).theta_deg[0] > 20.0);
        assert_eq!(t.reference(p.duration_s).theta_deg, [0.0; 3]);
    }

    #[test]
    fn circumduction_visits_the_four_extremes_and_a_program_runs_in_order() {
        let p = plan(
            &[spec("circumduction"), spec("pronation-supination")],
            &range(),
            1800.0,
        )
        .unwrap();
        let (pos, _) = sampled(&p);
        // 70% of [-50, 60] and [-20, 30].
        assert!(
            (pos[0][0] + 35.0).abs() < 1e-6 && (pos[0][1] - 42.0).abs() < 1e-6,
            "{pos:?}"
        );
        assert!(
            (pos[1][0] + 14.0).abs() < 1e-6 && (pos[1][1] - 21.0).abs() < 1e-6,
            "{pos:?}"
        );
        let [a, b] = [&p.exercises[0], &p.exercises[1]];
        assert_eq!(a.start_s, 0.0);
        assert!((b.start_s - (a.duration_s + BETWEEN_EXERCISES_S)).abs() < 1e-6);
        // PS does not move during the circles, FE and AA not during pronation-supination.
        let t = &p.trajectory;
        let mid_a = t.reference(a.duration_s / 2.0);
        let mid_b = t.reference(b.start_s + b.duration_s / 3.0);
        assert_eq!(mid_a.theta_deg[2], 0.0);
        assert_eq!((mid_b.theta_deg[0], mid_b.theta_deg[1]), (0.0, 0.0));
    }

    #[test]
    fn a_range_without_zero_swings_about_its_middle() {
        let mut r = range();
        r.range_deg.FE = [10.0, 50.0];
        let p = plan(&[spec("flexion-extension")], &r, 1800.0).unwrap();
        let (pos, _) = sampled(&p);
        // Neutral 30 deg, 80% of 20 deg each way.
        assert!(
            (pos[0][0] - 14.0).abs() < 1e-6 && (pos[0][1] - 46.0).abs() < 1e-6,
            "{pos:?}"
        );
        assert_eq!(p.trajectory.reference(0.0).theta_deg[0], 30.0);
    }

    #[test]
    fn bad_settings_name_their_field_in_plain_words() {
        type Edit = Box<dyn Fn(&mut ExerciseSpec)>;
        let cases: Vec<(Edit, &str, &str)> = vec![
            (
                Box::new(|s| s.exercise = "yoga".into()),
                "exercise",
                "flexion-extension",
            ),
            (
                Box::new(|s| s.amplitude_pct = Some([120.0, 50.0])),
                "amplitude_pct",
                "0-100",
            ),
            (
                Box::new(|s| s.amplitude_pct = Some([0.0, 0.0])),
                "amplitude_pct",
                "both 0",
            ),
            (
                Box::new(|s| s.peak_speed_deg_s = Some(90.0)),
                "peak_speed_deg_s",
                "speed limit of 60",
            ),
            (
                Box::new(|s| s.peak_speed_deg_s = Some(-1.0)),
                "peak_speed_deg_s",
                "above 0",
            ),
            (
                Box::new(|s| {
                    s.peak_speed_deg_s = Some(10.0);
                    s.cycles_per_min = Some(5.0)
                }),
                "cycles_per_min",
                "not both",
            ),
            (
                Box::new(|s| s.cycles_per_min = Some(60.0)),
                "cycles_per_min",
                "speed limit",
            ),
            (
                Box::new(|s| s.repetitions = Some(0)),
                "repetitions",
                "1-500",
            ),
            (
                Box::new(|s| {
                    s.repetitions = Some(3);
                    s.minutes = Some(1.0)
                }),
                "minutes",
                "not both",
            ),
            (Box::new(|s| s.sets = Some(30)), "sets", "1-20"),
            (Box::new(|s| s.rest_s = Some(f64::NAN)), "rest_s", "0-600"),
            (
                Box::new(|s| s.joint = Some("FE".into())),
                "joint",
                "leave joint out",
            ),
            (
                Box::new(|s| s.repetitions = Some(500)),
                "",
                "longer than a session",
            ),
        ];
        for (edit, field, words) in cases {
            let mut s = spec("flexion-extension");
            edit(&mut s);
            let e = one(s).unwrap_err();
            let want = if field.is_empty() {
                "exercises".to_owned()
            } else {
                format!("exercises[0].{field}")
            };
            assert_eq!(e.field, want, "{e}");
            assert!(e.message.contains(words), "{e}");
        }
        let mut s = spec("hold-stretch");
        s.joint = Some("XX".into());
        assert_eq!(one(s).unwrap_err().field, "exercises[0].joint");
        assert_eq!(plan(&[], &range(), 1800.0).unwrap_err().field, "exercises");
    }

    #[test]
    fn default_bounds_follow_the_range_and_validate_against_it() {
        let r = range();
        let b = default_bounds(&r);
        assert_eq!(b.target, Target::Error);
        // Shorter sides 50, 20, 60 deg: a tenth, within 3-10.
        assert_eq!(b.theta_max_deg.to_array(), [5.0, 3.0, 6.0]);
        assert_eq!(b.theta_v_max_deg_s.to_array(), [15.0, 10.0, 15.0]);
        assert!(b.validate(&r).is_ok());
    }
}
