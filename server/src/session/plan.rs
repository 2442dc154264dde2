//! From a stored session to what the control thread runs: the trajectory (a catalogue name or
//! a trajectory object), the controller and its parameters, the bounds and the loop set-up.
//! The same parsing validates a session when it is scheduled, so a session that was accepted
//! can always be started.

use crate::model::{ByJoint, SafeRange, SessionBounds, Target};
use carpal_control::controllers::{ControllerKind, Gains};
use carpal_control::joint::LoopSetup;
use carpal_control::metrics::MetricsConfig;
use carpal_control::plant::PlantParams;
use carpal_control::sim::SimConfig;
use carpal_control::trajectory::{Disturbance, Trajectory};
use carpal_control::{JOINTS, Joint};
use serde::Serialize;
use utoipa::ToSchema;

/// Shortest and longest session (s).
pub const DURATION_RANGE_S: (f64, f64) = (1.0, 1800.0);

/// A catalogue trajectory.
pub struct Named {
    /// Its name in the API.
    pub name: &'static str,
    /// What it is.
    pub description: &'static str,
    /// The trajectory.
    pub trajectory: fn() -> Trajectory,
}

/// The named trajectories.
pub const CATALOGUE: [Named; 5] = [
    Named {
        name: "group1",
        description: "The paper's Group 1: FE = -16 g(t), AA = 10 g(t) deg, \
                      g = 0.7 tanh(0.5 t) + 0.4 sin(0.1 pi t)",
        trajectory: || Trajectory::Group1,
    },
    Named {
        name: "group2",
        description: "The paper's Group 2: Group 1 with a decaying amplitude e^(-0.01 t); on \
                      the simulated robot with the paper's disturbance d_L",
        trajectory: || Trajectory::Group2,
    },
    Named {
        name: "group3",
        description: "The paper's Group 3: Group 1 with a rising frequency; on the simulated \
                      robot with the paper's disturbance d_L",
        trajectory: || Trajectory::Group3,
    },
    Named {
        name: "hold",
        description: "Hold the neutral posture (0 deg on every joint)",
        trajectory: || Trajectory::Hold {
            theta_deg: [0.0; JOINTS],
        },
    },
    Named {
        name: "sweep",
        description: "A gentle chirp over 60 s: FE 10 deg, AA 6 deg, PS 0, 0.05 to 0.25 Hz",
        trajectory: || Trajectory::SineSweep {
            amplitude_deg: [10.0, 6.0, 0.0],
            f0_hz: 0.05,
            f1_hz: 0.25,
            duration_s: 60.0,
        },
    },
];

/// Parse a trajectory spec: a catalogue name, or a trajectory object
/// (`{"kind": "min-jerk", "waypoints": [...]}`).
pub fn trajectory(spec: &serde_json::Value) -> Result<Trajectory, String> {
    let t = match spec {
        serde_json::Value::String(name) => CATALOGUE
            .iter()
            .find(|n| n.name == name)
            .map(|n| (n.trajectory)())
            .ok_or_else(|| {
                let names: Vec<_> = CATALOGUE.iter().map(|n| n.name).collect();
                format!(
                    "unknown trajectory {name:?}; known: {}, or a trajectory object",
                    names.join(", ")
                )
            })?,
        obj @ serde_json::Value::Object(fields) => {
            let t: Trajectory = serde_json::from_value(obj.clone())
                .map_err(|e| format!("bad trajectory object: {e}"))?;
            // An internally tagged enum cannot deny unknown fields: every field sent must be
            // one the trajectory has (its serialised form names them all).
            let known = serde_json::to_value(&t).unwrap_or_default();
            if let Some(k) = fields.keys().find(|k| known.get(k.as_str()).is_none()) {
                return Err(format!(
                    "bad trajectory object: unknown field `{k}` for kind {:?}",
                    t.name()
                ));
            }
            t
        }
        _ => return Err("trajectory must be a name or a trajectory object".to_owned()),
    };
    t.validate()?;
    Ok(t)
}

/// θd's range `[min, max]` and the largest |θ̇d| per joint over `[0, duration_s]`, sampled at
/// 1 kHz (and for min-jerk moves taken from the waypoints too).
pub fn extremes(t: &Trajectory, duration_s: f64) -> ([[f64; 2]; JOINTS], [f64; JOINTS]) {
    let n = (duration_s * 1000.0).round() as usize;
    let mut p = [[f64::INFINITY, f64::NEG_INFINITY]; JOINTS];
    let mut v = [0.0f64; JOINTS];
    let widen = |r: &mut [f64; 2], theta: f64| *r = [r[0].min(theta), r[1].max(theta)];
    for k in 0..=n {
        let r = t.reference(k as f64 * 1e-3);
        for (j, (pj, vj)) in p.iter_mut().zip(&mut v).enumerate() {
            widen(pj, r.theta_deg[j]);
            *vj = vj.max(r.omega_deg_s[j].abs());
        }
    }
    // A min-jerk move shorter than a period can fall between samples: take its end postures
    // and its peak speed (15/8 |Δθ| / T, mid-move) from the waypoints of every move made
    // within the session.
    if let Trajectory::MinJerk { waypoints } = t {
        for w in waypoints.windows(2) {
            let span_s = w[1].t_s - w[0].t_s;
            if w[0].t_s < 0.0 || w[1].t_s > duration_s || span_s <= 0.0 {
                continue;
            }
            for (j, (pj, vj)) in p.iter_mut().zip(&mut v).enumerate() {
                let (a, b) = (w[0].theta_deg[j], w[1].theta_deg[j]);
                widen(pj, a);
                widen(pj, b);
                *vj = vj.max(1.875 * (b - a).abs() / span_s);
            }
        }
    }
    (p, v)
}

/// Check that θd and θ̇d stay inside the patient's safe range for the whole session.
pub fn check_in_range(t: &Trajectory, duration_s: f64, range: &SafeRange) -> Result<(), String> {
    check_within(
        t,
        duration_s,
        range.range_deg.to_array(),
        range.theta_v_max_deg_s.to_array(),
        false,
        "the patient's safe range",
    )
}

/// With state-target bounds, check that θd and θ̇d stay strictly inside them for the whole
/// session: at the bound the constraint term is infinite, beyond it the controller is asked to
/// track a reference its own constraint forbids (issue 11, defect 10: group1 under θ̄ FE = 5°
/// ran with 122 violations). Error-target bounds constrain the tracking error, not θd: nothing
/// to check.
pub fn check_in_bounds(
    t: &Trajectory,
    duration_s: f64,
    bounds: &SessionBounds,
) -> Result<(), String> {
    if bounds.target != Target::State {
        return Ok(());
    }
    check_within(
        t,
        duration_s,
        bounds.theta_max_deg.to_array().map(|b| [-b, b]),
        bounds.theta_v_max_deg_s.to_array(),
        true,
        "the session's state bounds",
    )
}

/// θd within `range` (deg) and |θ̇d| within `vmax` (deg/s) per joint; `strict`: inside them.
fn check_within(
    t: &Trajectory,
    duration_s: f64,
    range: [[f64; 2]; JOINTS],
    vmax: [f64; JOINTS],
    strict: bool,
    what: &str,
) -> Result<(), String> {
    let (p, v) = extremes(t, duration_s);
    let beyond = |x: f64, max: f64| if strict { x >= max } else { x > max };
    let how = if strict {
        "reaching or beyond"
    } else {
        "beyond"
    };
    for j in Joint::ALL {
        let i = j.index();
        let ([lo, hi], [min, max]) = (range[i], p[i]);
        let at = if beyond(max, hi) {
            Some(max)
        } else if beyond(-min, -lo) {
            Some(min)
        } else {
            None
        };
        if let Some(x) = at {
            return Err(format!(
                "the trajectory reaches {x:.2} deg on {}, {how} {what} of [{lo}, {hi}] deg",
                j.name()
            ));
        }
        if beyond(v[i], vmax[i]) {
            return Err(format!(
                "the trajectory moves {} at {:.2} deg/s, {how} {what} of {} deg/s",
                j.name(),
                v[i],
                vmax[i]
            ));
        }
    }
    Ok(())
}

/// The controller's parameters: the posted `params` for `controller`, or its tuned defaults.
pub fn gains(controller: &str, params: Option<&serde_json::Value>) -> Result<Gains, String> {
    let kind = ControllerKind::parse(controller).ok_or_else(|| {
        let names: Vec<_> = ControllerKind::ALL.iter().map(|k| k.name()).collect();
        format!(
            "unknown controller {controller:?}; known: {}",
            names.join(", ")
        )
    })?;
    let g = match params {
        None | Some(serde_json::Value::Null) => Gains::default_for(kind),
        Some(p) => {
            serde_json::from_value(serde_json::json!({"controller": kind.name(), "params": p}))
                .map_err(|e| format!("bad params for {}: {e}", kind.name()))?
        }
    };
    g.validate()?;
    Ok(g)
}

/// The controller's parameters as the record keeps them (the `params` of its serialised form).
pub fn params_of(gains: &Gains) -> serde_json::Value {
    serde_json::to_value(gains)
        .ok()
        .and_then(|v| v.get("params").cloned())
        .unwrap_or_default()
}

/// The model the controllers are built for (the nominal robot).
fn sim_config(bounds: &SessionBounds, duration_s: f64, trajectory: &Trajectory) -> SimConfig {
    SimConfig::new(
        PlantParams::nominal(),
        trajectory.clone(),
        duration_s,
        0,
        bounds.to_bounds(),
    )
}

/// The loop set-up a controller is built for.
pub fn loop_setup(bounds: &SessionBounds) -> LoopSetup {
    sim_config(bounds, 1.0, &Trajectory::Group1).loop_setup()
}

/// How a session's metrics are computed.
pub fn metrics_config(bounds: &SessionBounds, duration_s: f64, t: &Trajectory) -> MetricsConfig {
    sim_config(bounds, duration_s, t).metrics_config()
}

/// The disturbance a simulated robot applies in a session with this trajectory.
pub fn disturbance(t: &Trajectory) -> Disturbance {
    t.default_disturbance()
}

/// A sampled preview of a trajectory, for plotting.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct Preview {
    /// The trajectory's name.
    pub name: String,
    /// Sample times (s).
    pub t_s: Vec<f64>,
    /// θd per joint (deg).
    pub theta_d_deg: ByJoint<Vec<f64>>,
    /// θ̇d per joint (deg/s).
    pub omega_d_deg_s: ByJoint<Vec<f64>>,
}

/// `points` samples of `t` evenly over `[0, duration_s]`.
pub fn preview(name: &str, t: &Trajectory, duration_s: f64, points: usize) -> Preview {
    let n = points.max(2);
    let ts: Vec<f64> = (0..n)
        .map(|i| duration_s * i as f64 / (n - 1) as f64)
        .collect();
    let refs: Vec<_> = ts.iter().map(|&x| t.reference(x)).collect();
    let col = |f: &dyn Fn(&carpal_control::Reference) -> [f64; JOINTS]| -> ByJoint<Vec<f64>> {
        ByJoint::from(std::array::from_fn(|j| {
            refs.iter().map(|r| f(r)[j]).collect()
        }))
    };
    Preview {
        name: name.to_owned(),
        t_s: ts.clone(),
        theta_d_deg: col(&|r| r.theta_deg),
        omega_d_deg_s: col(&|r| r.omega_deg_s),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::PerJointF64;

    fn range(p: f64, v: f64) -> SafeRange {
        SafeRange {
            range_deg: crate::model::PerJointRange::symmetric([p; 3]),
            theta_v_max_deg_s: PerJointF64 {
                FE: v,
                AA: v,
                PS: v,
            },
        }
    }

    #[test]
    fn group1_fits_the_example_patient_and_not_a_narrow_one() {
        let t = trajectory(&serde_json::json!("group1")).unwrap();
        // θd_FE reaches about −16·1.1 = −17.6 deg, and goes a little positive at the start.
        let (p, _) = extremes(&t, 60.0);
        assert!(p[0][0] < -17.0 && p[0][0] > -17.7, "{p:?}");
        assert!(p[0][1] < 1.0, "{p:?}");
        assert!(check_in_range(&t, 60.0, &range(30.0, 60.0)).is_ok());
        let e = check_in_range(&t, 60.0, &range(10.0, 60.0)).unwrap_err();
        assert!(e.contains("FE") && e.contains("[-10, 10] deg"), "{e}");
        // Asymmetric: a range open to flexion and closed to extension takes it.
        let mut r = range(30.0, 60.0);
        r.range_deg.FE = [-20.0, p[0][1] + 0.5];
        assert!(check_in_range(&t, 60.0, &r).is_ok());
        r.range_deg.FE = [-17.0, 30.0];
        let e = check_in_range(&t, 60.0, &r).unwrap_err();
        assert!(e.contains("reaches -17.") && e.contains("[-17, 30]"), "{e}");
    }

    #[test]
    fn specs_parse_or_say_what_is_wrong() {
        assert!(
            trajectory(&serde_json::json!("group9"))
                .unwrap_err()
                .contains("group1")
        );
        assert!(trajectory(&serde_json::json!(7)).is_err());
        let t = trajectory(&serde_json::json!({"kind": "hold", "theta_deg": [5, 0, 0]})).unwrap();
        assert_eq!(t.reference(3.0).theta_deg, [5.0, 0.0, 0.0]);
        assert!(gains("pid", None).is_ok());
        assert!(gains("nope", None).unwrap_err().contains("dlfnn-ntsmc"));
        assert!(gains("pid", Some(&serde_json::json!({"kp": "x"}))).is_err());
    }
}
