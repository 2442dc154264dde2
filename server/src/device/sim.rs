//! The simulated robot as a [`Device`]: each `write` advances the plant by one period under the
//! command and the external disturbance, so the control loop's pace is the plant's clock
//! (wall clock when the loop sleeps between periods, virtual when it does not).
//!
//! With a simulated patient (`serve --sim-patient`, issue 13) the patient's torques act on the
//! joints every period, in place of the plant's built-in passive wrist (as `carpal simulate
//! --patient` does). The patient sees the reference the control thread follows
//! ([`Device::observe_reference`]); between sessions, with none, a cooperative patient aims at
//! where the wrist is, i.e. does not push.

use super::{Device, DeviceError, DeviceMeasurement, PatientTask, Status};
use carpal_control::PerJoint;
use carpal_control::patient::{Patient, PatientParams, VoluntaryMode};
use carpal_control::plant::{Plant, PlantParams};
use carpal_control::sim::PATIENT_SEED_SALT;
use carpal_control::trajectory::Disturbance;

/// The simulated robot.
pub struct SimDevice {
    plant: Plant,
    patient: Option<Patient>,
    /// What the patient does when armed: their preset's own mode for an exercise.
    own_mode: VoluntaryMode,
    task: PatientTask,
    /// When the task began (plant time, s): the patient's clock starts there.
    task_t0_s: f64,
    /// θd of this period, if the control thread follows one (deg).
    reference_deg: Option<PerJoint<f64>>,
    disturbance: Disturbance,
    steps: u64,
}

impl SimDevice {
    /// A robot at rest, with sensor noise from `seed` and the external disturbance `d`.
    pub fn new(params: PlantParams, seed: u64, disturbance: Disturbance) -> Self {
        SimDevice::with_patient(params, seed, disturbance, None)
    }

    /// [`SimDevice::new`] with a simulated patient's wrist in the handle, who replaces the
    /// plant's built-in passive wrist.
    pub fn with_patient(
        params: PlantParams,
        seed: u64,
        disturbance: Disturbance,
        patient: Option<PatientParams>,
    ) -> Self {
        let params = match patient {
            Some(_) => params.without_builtin_patient(),
            None => params,
        };
        let mut patient = patient.map(|p| Patient::new(p, params.dt_s, seed ^ PATIENT_SEED_SALT));
        let own_mode = patient
            .as_ref()
            .map_or(VoluntaryMode::Off, |p| p.params().voluntary.mode);
        // The robot starts vented, with the patient relaxed.
        if let Some(p) = &mut patient {
            p.set_voluntary_mode(VoluntaryMode::Off);
        }
        SimDevice {
            plant: Plant::new(params, seed),
            patient,
            own_mode,
            task: PatientTask::Exercise,
            task_t0_s: 0.0,
            reference_deg: None,
            disturbance,
            steps: 0,
        }
    }

    /// The plant, for inspection in tests and reports.
    pub fn plant(&self) -> &Plant {
        &self.plant
    }
}

impl Device for SimDevice {
    fn read(&mut self) -> Result<DeviceMeasurement, DeviceError> {
        let m = self.plant.measure();
        let mut pa = [0.0; 3];
        let mut pb = [0.0; 3];
        for (j, (a, b)) in pa.iter_mut().zip(pb.iter_mut()).enumerate() {
            let s = self.plant.joint_state(j);
            (*a, *b) = (s.pa_bar, s.pb_bar);
        }
        Ok(DeviceMeasurement {
            seq: self.plant.imu_samples(),
            t_s: self.plant.time_s(),
            theta_deg: m.theta_deg,
            omega_deg_s: m.omega_deg_s,
            pa_bar: pa,
            pb_bar: pb,
            status: Status {
                vented: self.plant.is_vented(),
                fault: false,
            },
        })
    }

    fn write(&mut self, dp_bar: &PerJoint<f64>) -> Result<(), DeviceError> {
        let t = self.steps as f64 * self.plant.params().dt_s;
        let theta = self.plant.theta_deg();
        let aim = self.reference_deg.take().unwrap_or(theta);
        let torque = match &mut self.patient {
            Some(p) => p
                .step(
                    self.plant.time_s() - self.task_t0_s,
                    &theta,
                    &self.plant.omega_deg_s(),
                    &aim,
                )
                .total_nm(),
            None => [0.0; 3],
        };
        self.plant
            .step_with_torque(dp_bar, &self.disturbance.d_l_bar(t), &torque);
        self.steps += 1;
        Ok(())
    }

    fn observe_reference(&mut self, theta_d_deg: &PerJoint<f64>) {
        self.reference_deg = Some(*theta_d_deg);
    }

    fn safe_state(&mut self) -> Result<(), DeviceError> {
        self.plant.vent();
        if let Some(p) = &mut self.patient {
            p.set_voluntary_mode(VoluntaryMode::Off);
        }
        Ok(())
    }

    fn arm(&mut self) -> Result<(), DeviceError> {
        self.plant.resume();
        let mode = match self.task {
            PatientTask::Exercise => self.own_mode,
            PatientTask::Relaxed => VoluntaryMode::Off,
            PatientTask::ReachLimits => VoluntaryMode::ReachLimits,
        };
        self.task_t0_s = self.plant.time_s();
        if let Some(p) = &mut self.patient {
            p.set_voluntary_mode(mode);
        }
        Ok(())
    }

    fn set_patient_task(&mut self, task: PatientTask) {
        self.task = task;
    }

    fn set_disturbance(&mut self, d: Disturbance) {
        self.disturbance = d;
        self.steps = 0;
    }

    fn kind(&self) -> &'static str {
        "sim"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_advance_the_robot_and_reads_report_it() {
        let mut d = SimDevice::new(PlantParams::nominal(), 1, Disturbance::None);
        let first = d.read().unwrap();
        for _ in 0..1000 {
            d.write(&[1.0, -1.0, 0.5]).unwrap();
        }
        let m = d.read().unwrap();
        assert!((m.t_s - 1.0).abs() < 1e-9);
        // The nominal IMU samples every 2 ms: 500 new samples in 1000 periods.
        assert_eq!(m.seq - first.seq, 500);
        assert!(m.theta_deg[0] > 3.0 && m.theta_deg[1] < -3.0, "{m:?}");
        assert!((m.pa_bar[0] - 3.4).abs() < 0.01 && (m.pb_bar[0] - 1.4).abs() < 0.01);
        assert!(!m.status.vented);
    }

    /// The spastic patient rests at −15° FE: vented, the simulated wrist settles there, where
    /// the bare robot hangs at 0°.
    #[test]
    fn a_simulated_patient_holds_the_vented_wrist_at_their_rest() {
        use carpal_control::patient::PatientPreset;
        let rest = |patient| {
            let mut d =
                SimDevice::with_patient(PlantParams::nominal(), 1, Disturbance::None, patient);
            d.safe_state().unwrap();
            for _ in 0..5000 {
                d.write(&[0.0; 3]).unwrap();
            }
            d.plant().theta_deg()
        };
        let bare = rest(None);
        let spastic = rest(Some(PatientPreset::StrokeSpastic.params()));
        assert!(bare[0].abs() < 2.0, "{bare:?}");
        assert!(spastic[0] < -8.0, "{spastic:?}");
    }

    /// Issue 13: a cooperative patient's push (0.3 N·m on a 3e-3 kg·m² joint) held on the
    /// vented robot flung the wrist past 300 deg/s after a stop. Vented, the patient relaxes;
    /// armed, they follow the task again.
    #[test]
    fn the_patient_relaxes_when_the_robot_vents_and_follows_the_task_when_armed() {
        use carpal_control::patient::PatientPreset;
        let mut d = SimDevice::with_patient(
            PlantParams::nominal(),
            1,
            Disturbance::None,
            Some(PatientPreset::Healthy.params()),
        );
        d.arm().unwrap();
        // Asked to follow a reference 20° away, the patient pushes toward it.
        for _ in 0..2000 {
            d.observe_reference(&[20.0, 0.0, 0.0]);
            d.write(&[0.0; 3]).unwrap();
        }
        let moved = d.plant().theta_deg()[0];
        assert!(moved > 3.0, "{moved}");
        d.safe_state().unwrap();
        let mut fastest = 0.0f64;
        for _ in 0..3000 {
            d.observe_reference(&[20.0, 0.0, 0.0]);
            d.write(&[0.0; 3]).unwrap();
            fastest = fastest.max(d.plant().omega_deg_s()[0].abs());
        }
        assert!(
            fastest < 100.0,
            "vented, the wrist swung at {fastest} deg/s"
        );
        // Relaxed, the wrist settles back toward the patient's rest (0°).
        assert!(
            d.plant().theta_deg()[0].abs() < moved,
            "{:?}",
            d.plant().theta_deg()
        );
        // A relaxed task keeps the push off even when armed.
        d.set_patient_task(PatientTask::Relaxed);
        d.arm().unwrap();
        let before = d.plant().theta_deg()[0];
        for _ in 0..2000 {
            d.observe_reference(&[20.0, 0.0, 0.0]);
            d.write(&[0.0; 3]).unwrap();
        }
        assert!(
            (d.plant().theta_deg()[0] - before).abs() < 2.0,
            "{before} -> {:?}",
            d.plant().theta_deg()
        );
    }

    #[test]
    fn the_safe_state_vents_whatever_is_commanded_next() {
        let mut d = SimDevice::new(PlantParams::nominal(), 1, Disturbance::None);
        for _ in 0..500 {
            d.write(&[1.5; 3]).unwrap();
        }
        d.safe_state().unwrap();
        for _ in 0..1000 {
            d.write(&[2.0; 3]).unwrap();
        }
        let m = d.read().unwrap();
        assert!(m.status.vented);
        assert!(m.pa_bar.iter().chain(&m.pb_bar).all(|&p| p < 0.01), "{m:?}");
    }
}
