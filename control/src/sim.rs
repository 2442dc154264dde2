//! The closed-loop runner: plant + controller + trajectory → full-rate trace + metrics.
//!
//! Period k (t = k·dt): the IMU sample y_k and the reference r(t_k) go to the controller, its
//! command u_k is recorded with the tracking errors, then the plant advances one period under
//! u_k and d_L(t_k). Errors and metrics use the measured angle (what the hardware would see),
//! so simulated and real sessions are scored alike.

use crate::joint::{
    Bounds, Command, Controller, InputLimits, JOINTS, LoopSetup, Measurement, PerJoint, Reference,
};
use crate::metrics::{JointMetrics, JointTrace, MetricsConfig, OnlineMetrics, joint_metrics};
use crate::patient::{Patient, PatientParams, PatientTorque};
use crate::plant::{Plant, PlantParams};
use crate::trajectory::{Disturbance, Trajectory};

/// One closed-loop experiment.
#[derive(Clone, Debug)]
pub struct SimConfig {
    /// The simulated robot.
    pub plant: PlantParams,
    /// The desired motion.
    pub trajectory: Trajectory,
    /// The external disturbance d_L.
    pub disturbance: Disturbance,
    /// Length (s).
    pub duration_s: f64,
    /// Seed of the plant's noise.
    pub seed: u64,
    /// Constraint bounds (controller terms and violation counting).
    pub bounds: Bounds,
    /// The simulated patient; `None` = the plant's built-in passive wrist only.
    pub patient: Option<PatientParams>,
}

impl SimConfig {
    /// The experiment with the trajectory's own disturbance (the paper's d_L for Groups 2 and
    /// 3, none otherwise).
    pub fn new(
        plant: PlantParams,
        trajectory: Trajectory,
        duration_s: f64,
        seed: u64,
        bounds: Bounds,
    ) -> Self {
        SimConfig {
            plant,
            disturbance: trajectory.default_disturbance(),
            trajectory,
            duration_s,
            seed,
            bounds,
            patient: None,
        }
    }

    /// The experiment with a simulated patient, who replaces the plant's built-in passive
    /// wrist (so the wrist is not counted twice).
    pub fn with_patient(self, patient: PatientParams) -> Self {
        SimConfig {
            plant: self.plant.without_builtin_patient(),
            patient: Some(patient),
            ..self
        }
    }

    /// The loop a controller for this experiment is built for.
    pub fn loop_setup(&self) -> LoopSetup {
        LoopSetup {
            dt_s: self.plant.dt_s,
            m_star_deg_s2_per_bar: self.plant.calibrated_m_star_deg_s2_per_bar(),
            limits: InputLimits::from_p0(
                self.plant.p0_bar(),
                self.plant.valve.p_min_bar,
                self.plant.valve.p_max_bar,
            ),
            bounds: self.bounds,
        }
    }

    /// Number of control periods.
    pub fn steps(&self) -> usize {
        (self.duration_s / self.plant.dt_s).round() as usize
    }

    /// The metric settings for this experiment.
    pub fn metrics_config(&self) -> MetricsConfig {
        MetricsConfig::paper(
            self.plant.dt_s,
            self.disturbance.pulse_window_s(),
            self.bounds,
        )
    }
}

/// Signals recorded per joint, the fields of [`JointSignals`].
const SIGNALS: usize = 8;

/// The full-rate signals of one joint, borrowed from a [`Trace`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointSignals<'a> {
    /// θd (deg).
    pub theta_d_deg: &'a [f64],
    /// Measured θ (deg).
    pub theta_deg: &'a [f64],
    /// Measured θ̇ (deg/s).
    pub omega_deg_s: &'a [f64],
    /// e1 = θ − θd (deg).
    pub e1_deg: &'a [f64],
    /// The true error θ_true − θd (deg), which only a simulation knows (no sensor noise or
    /// quantisation).
    pub e1_true_deg: &'a [f64],
    /// e2 = θ̇ − θ̇d (deg/s).
    pub e2_deg_s: &'a [f64],
    /// u = ΔP (bar).
    pub u_bar: &'a [f64],
    /// D̂ (deg/s²).
    pub d_hat_deg_s2: &'a [f64],
}

/// A whole run.
///
/// The 24 signals (8 per joint, in [`JointSignals`] field order, FE then AA then PS) live
/// column after column in one buffer. One allocation instead of 24: glibc's malloc keeps a
/// single freed 11.5 MB block and hands it to the next run, while 24 separate 480 kB
/// columns went back to the kernel after every run and the next run page-faulted them in
/// again, about 2 900 faults and 5 ms per 60 s run (docs/reproduction.md, Speed).
#[derive(Clone, Debug, PartialEq)]
pub struct Trace {
    /// Sampling period (s); sample k is at t = k·dt_s.
    pub dt_s: f64,
    /// Constraint-term hits reported by the controller (periods).
    pub constraint_hits: usize,
    /// Samples per signal.
    n: usize,
    /// Signal `s` of joint `j` is `data[(j·SIGNALS + s)·n..][..n]`.
    data: Vec<f64>,
}

impl Trace {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.n
    }

    /// True when no sample was taken.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The signals of joint `j` (0 FE, 1 AA, 2 PS).
    pub fn joint(&self, j: usize) -> JointSignals<'_> {
        let n = self.n;
        let col = |s: usize| &self.data[(j * SIGNALS + s) * n..][..n];
        JointSignals {
            theta_d_deg: col(0),
            theta_deg: col(1),
            omega_deg_s: col(2),
            e1_deg: col(3),
            e1_true_deg: col(4),
            e2_deg_s: col(5),
            u_bar: col(6),
            d_hat_deg_s2: col(7),
        }
    }

    /// The signals of every joint, FE, AA, PS.
    pub fn joints(&self) -> PerJoint<JointSignals<'_>> {
        std::array::from_fn(|j| self.joint(j))
    }

    /// The metrics of every joint, on the measured angle (as hardware would score it).
    pub fn metrics(&self, cfg: &MetricsConfig) -> PerJoint<JointMetrics> {
        self.metrics_of(cfg, false)
    }

    /// The metrics of every joint with e1 taken from the true angle instead of the IMU's
    /// (rates and violations stay on the measurement).
    pub fn metrics_true(&self, cfg: &MetricsConfig) -> PerJoint<JointMetrics> {
        self.metrics_of(cfg, true)
    }

    fn metrics_of(&self, cfg: &MetricsConfig, truth: bool) -> PerJoint<JointMetrics> {
        std::array::from_fn(|j| {
            let s = self.joint(j);
            joint_metrics(
                cfg,
                &JointTrace {
                    joint: crate::Joint::ALL[j],
                    e1_deg: if truth { s.e1_true_deg } else { s.e1_deg },
                    e2_deg_s: s.e2_deg_s,
                    theta_deg: s.theta_deg,
                    omega_deg_s: s.omega_deg_s,
                    u_bar: s.u_bar,
                },
            )
        })
    }
}

/// `data` cut into the trace's columns of `n` samples, per joint in [`JointSignals`] order.
fn columns_mut<T>(data: &mut [T], n: usize) -> PerJoint<[&mut [T]; SIGNALS]> {
    let mut rest = data;
    std::array::from_fn(|_| {
        std::array::from_fn(|_| {
            let (col, tail) = std::mem::take(&mut rest).split_at_mut(n);
            rest = tail;
            col
        })
    })
}

/// What one period of a run hands to its recorder.
#[derive(Clone, Copy, Debug)]
pub struct Period {
    /// Index of the period; t = k·dt.
    pub k: usize,
    /// The IMU sample the controller saw.
    pub y: Measurement,
    /// The reference.
    pub r: Reference,
    /// The controller's command.
    pub c: Command,
    /// The true joint angles (deg).
    pub truth_deg: PerJoint<f64>,
    /// The patient's torques this period (zero without a patient).
    pub patient: PatientTorque,
}

/// Mixed into the run's seed for the patient's noise.
pub const PATIENT_SEED_SALT: u64 = 0x7061_7469_656e_7421;

/// Run the loop for the experiment's length and hand every period to `record`.
pub fn drive(cfg: &SimConfig, controller: &mut impl Controller, mut record: impl FnMut(&Period)) {
    let mut plant = Plant::new(cfg.plant, cfg.seed);
    let dt = cfg.plant.dt_s;
    // The patient's own noise is seeded apart from the sensor's.
    let mut patient = cfg
        .patient
        .map(|p| Patient::new(p, dt, cfg.seed ^ PATIENT_SEED_SALT));
    for k in 0..cfg.steps() {
        let t = k as f64 * dt;
        let y = plant.measure();
        let r = cfg.trajectory.reference(t);
        let c = controller.step(&y, &r);
        let truth_deg = plant.theta_deg();
        let torque = match &mut patient {
            Some(p) => p.step(t, &truth_deg, &plant.omega_deg_s(), &r.theta_deg),
            None => PatientTorque::default(),
        };
        record(&Period {
            k,
            y,
            r,
            c,
            truth_deg,
            patient: torque,
        });
        plant.step_with_torque(&c.dp_bar, &cfg.disturbance.d_l_bar(t), &torque.total_nm());
    }
}

/// A run's figures without its trace: what a population study keeps of each run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Summary {
    /// Periods run.
    pub steps: usize,
    /// Metrics on the measured angle.
    pub metrics: PerJoint<JointMetrics>,
    /// Metrics with e1 from the true angle.
    pub metrics_true: PerJoint<JointMetrics>,
    /// Periods in which the command sat at its limit, × dt (s), per joint.
    pub saturation_s: PerJoint<f64>,
    /// Periods in which a constraint term was capped.
    pub constraint_hits: usize,
    /// The largest true |θ| reached (deg), per joint.
    pub max_abs_theta_deg: PerJoint<f64>,
}

/// Run `controller` on the experiment keeping only its metrics, online: memory does not
/// grow with the run's length ([`OnlineMetrics`]). Equal to [`Trace::metrics`] and
/// [`Trace::metrics_true`] of [`run`] (a test holds them equal).
pub fn run_summary(cfg: &SimConfig, controller: &mut impl Controller) -> Summary {
    let mc = cfg.metrics_config();
    let joints = crate::Joint::ALL;
    let mut measured = joints.map(|j| OnlineMetrics::new(&mc, j));
    let mut truth = joints.map(|j| OnlineMetrics::new(&mc, j));
    let limits = cfg.loop_setup().limits;
    let mut saturated = [0usize; JOINTS];
    let mut max_abs_theta_deg = [0.0f64; JOINTS];
    let mut constraint_hits = 0;
    let mut steps = 0;
    drive(cfg, controller, |p| {
        steps += 1;
        if p.c.constraint_hit.iter().any(|&h| h) {
            constraint_hits += 1;
        }
        for j in 0..JOINTS {
            let (e2, u) = (p.y.omega_deg_s[j] - p.r.omega_deg_s[j], p.c.dp_bar[j]);
            let (th, om) = (p.y.theta_deg[j], p.y.omega_deg_s[j]);
            measured[j].push(p.y.theta_deg[j] - p.r.theta_deg[j], e2, th, om, u);
            truth[j].push(p.truth_deg[j] - p.r.theta_deg[j], e2, th, om, u);
            if u.abs() >= limits.dp_max_bar[j] * (1.0 - 1e-9) {
                saturated[j] += 1;
            }
            let a = p.truth_deg[j].abs();
            max_abs_theta_deg[j] = if a.is_finite() {
                max_abs_theta_deg[j].max(a)
            } else {
                f64::INFINITY
            };
        }
    });
    Summary {
        steps,
        metrics: measured.map(|m| m.finish()),
        metrics_true: truth.map(|m| m.finish()),
        saturation_s: saturated.map(|n| n as f64 * cfg.plant.dt_s),
        constraint_hits,
        max_abs_theta_deg,
    }
}

/// Run `controller` on the experiment and record every period.
pub fn run(cfg: &SimConfig, controller: &mut impl Controller) -> Trace {
    let n = cfg.steps();
    let len = JOINTS * SIGNALS * n;
    // Written in place, never zeroed first: zeroing 11.5 MB costs about 2 % of a 60 s run
    // when the allocator hands back the previous run's block.
    let mut data: Vec<f64> = Vec::with_capacity(len);
    let mut constraint_hits = 0;
    let dt = cfg.plant.dt_s;
    {
        let mut cols = columns_mut(&mut data.spare_capacity_mut()[..len], n);
        drive(cfg, controller, |p| {
            let (k, y, r, c) = (p.k, &p.y, &p.r, &p.c);
            if c.constraint_hit.iter().any(|&h| h) {
                constraint_hits += 1;
            }
            for j in 0..JOINTS {
                let [theta_d, theta, omega, e1, e1_true, e2, u, d_hat] = &mut cols[j];
                theta_d[k].write(r.theta_deg[j]);
                theta[k].write(y.theta_deg[j]);
                omega[k].write(y.omega_deg_s[j]);
                e1[k].write(y.theta_deg[j] - r.theta_deg[j]);
                e1_true[k].write(p.truth_deg[j] - r.theta_deg[j]);
                e2[k].write(y.omega_deg_s[j] - r.omega_deg_s[j]);
                u[k].write(c.dp_bar[j]);
                d_hat[k].write(c.d_hat_deg_s2[j]);
            }
        });
    }
    // SAFETY: `columns_mut` tiles `data`'s first `len` slots with the 24 columns of `n`
    // slots each, and the loop above wrote slot k of every column for every k in 0..n, so all
    // `len` elements are initialised (a panic before here drops `data` with length 0).
    // `len` ≤ capacity by `with_capacity(len)`.
    unsafe { data.set_len(len) };
    Trace {
        dt_s: dt,
        constraint_hits,
        n,
        data,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controllers::{ControllerKind, Gains};

    /// Every signal lands in its own column: the trace equals a hand-run loop, bit for bit.
    #[test]
    fn each_signal_is_in_its_column() {
        let trajectory = Trajectory::Group2;
        let cfg = SimConfig::new(PlantParams::nominal(), trajectory, 0.5, 7, Bounds::PAPER);
        let gains = Gains::default_for(ControllerKind::DlfnnNtsmc);
        let trace = run(&cfg, &mut gains.build(cfg.loop_setup()));
        assert_eq!(trace.len(), 500);
        let mut plant = Plant::new(cfg.plant, cfg.seed);
        let mut c = gains.build(cfg.loop_setup());
        let same = |a: f64, b: f64| a.to_bits() == b.to_bits();
        for k in 0..trace.len() {
            let t = k as f64 * cfg.plant.dt_s;
            let (y, r) = (plant.measure(), cfg.trajectory.reference(t));
            let u = c.step(&y, &r);
            let truth = plant.theta_deg();
            for (j, s) in trace.joints().iter().enumerate() {
                let want = [
                    r.theta_deg[j],
                    y.theta_deg[j],
                    y.omega_deg_s[j],
                    y.theta_deg[j] - r.theta_deg[j],
                    truth[j] - r.theta_deg[j],
                    y.omega_deg_s[j] - r.omega_deg_s[j],
                    u.dp_bar[j],
                    u.d_hat_deg_s2[j],
                ];
                let got = [
                    s.theta_d_deg[k],
                    s.theta_deg[k],
                    s.omega_deg_s[k],
                    s.e1_deg[k],
                    s.e1_true_deg[k],
                    s.e2_deg_s[k],
                    s.u_bar[k],
                    s.d_hat_deg_s2[k],
                ];
                for (i, (g, w)) in got.into_iter().zip(want).enumerate() {
                    assert!(same(g, w), "joint {j} signal {i} at k = {k}: {g} vs {w}");
                }
            }
            plant.step(&u.dp_bar, &cfg.disturbance.d_l_bar(t));
        }
    }

    #[test]
    fn the_online_summary_equals_the_traces_metrics() {
        for (trajectory, plant) in [
            (Trajectory::Group1, PlantParams::nominal()),
            (Trajectory::Group2, PlantParams::clinical()),
        ] {
            let cfg = SimConfig::new(plant, trajectory, 45.0, 3, Bounds::PAPER);
            let gains = Gains::default_for(ControllerKind::DlfnnNtsmc);
            let trace = run(&cfg, &mut gains.build(cfg.loop_setup()));
            let summary = run_summary(&cfg, &mut gains.build(cfg.loop_setup()));
            let mc = cfg.metrics_config();
            assert_eq!(summary.metrics, trace.metrics(&mc));
            assert_eq!(summary.metrics_true, trace.metrics_true(&mc));
            assert_eq!(summary.constraint_hits, trace.constraint_hits);
            assert_eq!(summary.steps, trace.len());
        }
    }

    #[test]
    fn an_empty_run_has_empty_signals() {
        let trajectory = Trajectory::Group1;
        let cfg = SimConfig::new(PlantParams::nominal(), trajectory, 0.0, 1, Bounds::PAPER);
        let trace = run(
            &cfg,
            &mut Gains::default_for(ControllerKind::Pid).build(cfg.loop_setup()),
        );
        assert!(trace.is_empty());
        assert!(trace.joints().iter().all(|s| s.u_bar.is_empty()));
    }
}
