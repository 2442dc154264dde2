//! A completed exercise session's clinical outcomes (issue 13, part 3), computed by the writer
//! off the control thread from the stored samples: per joint the ROM reached, repetitions,
//! active time, SPARC and the resistance against the motion (`carpal_control::outcomes`).
//!
//! The robot has no torque sensor: the patient's torque is the estimator's D̂ less the robot's
//! own share, which a replay of the session on the model without a patient gives
//! ([`Replay`]; `carpal_control::torque_sensor`). On the simulated robot that model is the
//! robot; on a real one its mismatch (gravity, stiffness, hysteresis the model lacks) is
//! counted as the patient's (docs/assessments.md, "Session outcomes").

use crate::model::ByJoint;
use crate::rt::approach::Approach;
use crate::rt::control::{Motion, Run};
use carpal_control::controllers::AnyController;
use carpal_control::outcomes::joint_outcomes;
use carpal_control::plant::PlantParams;
use carpal_control::trajectory::{Disturbance, Trajectory};
use carpal_control::{Controller, JOINTS, PerJoint, torque_sensor};

/// The replay's sensor noise seed (its own, as a second run's would be).
const REPLAY_SEED: u64 = 0x0e_e7_17;

/// What the replay of an exercise on the model needs: the session's controller (reset to its
/// start), its trajectory glided on from where the wrist rested, and its disturbance.
pub struct Replay {
    controller: AnyController,
    trajectory: Trajectory,
    disturbance: Disturbance,
    approach: Approach,
    start_deg: PerJoint<f64>,
}

impl Replay {
    /// The replay of `run`, which started with the wrist at `start_deg` (its first sample's
    /// θ); None for an assessment.
    pub fn of(run: Box<Run>, start_deg: PerJoint<f64>) -> Option<Replay> {
        let Run {
            mut controller,
            motion,
            limits,
            disturbance,
            ..
        } = *run;
        let Motion::Trajectory(trajectory) = motion else {
            return None;
        };
        controller.reset();
        // The glide the control thread made (`ControlThread::start`).
        let approach = Approach::new(
            start_deg,
            &trajectory.reference(0.0),
            limits.omega_max_deg_s,
        );
        Some(Replay {
            controller,
            trajectory,
            disturbance,
            approach,
            start_deg,
        })
    }

    /// D̂ of the robot alone over `periods` (deg/s², per joint). CPU-bound: the caller runs it
    /// off the runtime.
    pub fn robot_share(mut self, periods: usize) -> PerJoint<Vec<f64>> {
        let (trajectory, approach) = (&self.trajectory, self.approach);
        torque_sensor::empty_run(
            &PlantParams::nominal(),
            &mut self.controller,
            |t| approach.apply(t, trajectory.reference(t)),
            &self.disturbance,
            self.start_deg,
            periods,
            REPLAY_SEED,
        )
    }
}

/// One joint's stored signals (deg, deg/s, deg/s²), as the outcomes read them.
pub struct JointSignals<'a> {
    /// θd.
    pub theta_d_deg: &'a [f64],
    /// Measured θ.
    pub theta_deg: &'a [f64],
    /// Measured θ̇.
    pub omega_deg_s: &'a [f64],
    /// D̂.
    pub d_hat_deg_s2: &'a [f64],
}

/// The outcomes of one joint `j` as JSON, with the robot's share `robot_share` of D̂ (as long
/// as the signals) taken out for the resistance; without it the resistance is null.
pub fn joint(j: usize, s: &JointSignals<'_>, robot_share: Option<&[f64]>) -> serde_json::Value {
    let model = PlantParams::nominal();
    let torque = robot_share.and_then(|share| {
        torque_sensor::estimate_nm(
            s.d_hat_deg_s2,
            share,
            model.joints[j].inertia_kg_m2,
            model.dt_s,
        )
    });
    let o = joint_outcomes(
        model.dt_s,
        s.theta_d_deg,
        s.theta_deg,
        s.omega_deg_s,
        torque.as_deref(),
    );
    serde_json::to_value(o).unwrap_or_default()
}

/// The per-joint outcomes keyed by joint name.
pub fn by_joint(per: [serde_json::Value; JOINTS]) -> serde_json::Value {
    serde_json::to_value(ByJoint::from(per)).unwrap_or_default()
}
