//! The disturbance estimators as a patient-torque sensor (issue 12, item 5).
//!
//! A PM wrist has no torque sensor; DLFNN-NTSMC's D̂ and DO-ISMC's observer estimate the
//! lumped disturbance D of θ̈ = M*·u + D (deg/s²), and the patient's torque T (N·m) enters D as
//! T/J. D also holds the robot's own unmodelled dynamics (gravity, muscle stiffness,
//! hysteresis, calibration error), which move with the trajectory, so the estimate needs the
//! robot's own share taken out. The method, as a clinic would run it:
//!
//! 1. run the exercise once without the patient (the hand out of the handle): D̂₀(t);
//! 2. run it with the patient: D̂(t);
//! 3. T̂(t) = J·(π/180)·(D̂(t) − D̂₀(t)) (N·m), low-passed with [`ESTIMATE_LPF_TAU_S`], J the
//!    handle's inertia from its design (its error is not modelled here).
//!
//! The empty run uses a different noise seed from the patient's run (as a second session
//! would), so the sensor noise does not cancel between them. Scored over t ≥
//! [`SCORE_FROM_S`] (the estimators' transient excluded): Pearson correlation, RMS error, the
//! true torque's RMS for scale, and the lag that maximises the cross-correlation within
//! ±[`MAX_LAG_S`].

use crate::controllers::Gains;
use crate::joint::{Controller, JOINTS, PerJoint, Reference};
use crate::plant::{Plant, PlantParams};
use crate::sim::{SimConfig, drive};
use crate::trajectory::Disturbance;
use serde::{Deserialize, Serialize};

const DEG: f64 = std::f64::consts::PI / 180.0;
/// Time constant of the first-order low-pass on T̂ (s).
pub const ESTIMATE_LPF_TAU_S: f64 = 0.02;
/// Scoring starts here (s).
pub const SCORE_FROM_S: f64 = 10.0;
/// The largest lag searched (s).
pub const MAX_LAG_S: f64 = 0.3;
/// Added to the run's seed for the empty run's noise.
const EMPTY_RUN_SEED_OFFSET: u64 = 1_000_003;

/// How well T̂ follows the patient's true torque on one joint.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TorqueFit {
    /// Pearson correlation of T̂ and T over the scored window (at lag 0).
    pub correlation: f64,
    /// RMS of T̂ − T (N·m).
    pub rms_error_nm: f64,
    /// RMS of the true T (N·m), for scale.
    pub true_rms_nm: f64,
    /// The lag of T̂ behind T that maximises their correlation (s; positive = T̂ late).
    pub lag_s: f64,
    /// The correlation at that lag.
    pub correlation_at_lag: f64,
}

/// The estimated and the true patient torque of a run, per period (N·m).
#[derive(Clone, Debug, PartialEq)]
pub struct TorqueTraces {
    /// Sampling period (s).
    pub dt_s: f64,
    /// T̂ per joint.
    pub estimate_nm: PerJoint<Vec<f64>>,
    /// T per joint.
    pub truth_nm: PerJoint<Vec<f64>>,
    /// The measured θ̇ per joint (deg/s), against which a torque resists.
    pub omega_deg_s: PerJoint<Vec<f64>>,
}

/// Run `gains` on `cfg` (which must have a patient) with and without the patient and return
/// T̂ and T.
pub fn traces(cfg: &SimConfig, gains: &Gains) -> Result<TorqueTraces, String> {
    if cfg.patient.is_none() {
        return Err("the torque estimate needs a run with a patient".into());
    }
    let setup = cfg.loop_setup();
    gains.validate_for(&setup)?;
    let n = cfg.steps();
    let d0 = empty_run(
        &cfg.plant,
        &mut gains.build(setup),
        |t| cfg.trajectory.reference(t),
        &cfg.disturbance,
        [0.0; JOINTS],
        n,
        cfg.seed.wrapping_add(EMPTY_RUN_SEED_OFFSET),
    );
    let inertia = cfg.plant.joints.map(|j| j.inertia_kg_m2);
    let mut d_hat: PerJoint<Vec<f64>> = std::array::from_fn(|_| Vec::with_capacity(n));
    let mut truth_nm: PerJoint<Vec<f64>> = std::array::from_fn(|_| Vec::with_capacity(n));
    let mut omega_deg_s: PerJoint<Vec<f64>> = std::array::from_fn(|_| Vec::with_capacity(n));
    drive(cfg, &mut gains.build(setup), |p| {
        let t = p.patient.total_nm();
        for j in 0..JOINTS {
            d_hat[j].push(p.c.d_hat_deg_s2[j]);
            truth_nm[j].push(t[j]);
            omega_deg_s[j].push(p.y.omega_deg_s[j]);
        }
    });
    let estimate_nm = std::array::from_fn(|j| {
        estimate_nm(&d_hat[j], &d0[j], inertia[j], cfg.plant.dt_s).unwrap_or_default()
    });
    Ok(TorqueTraces {
        dt_s: cfg.plant.dt_s,
        estimate_nm,
        truth_nm,
        omega_deg_s,
    })
}

/// D̂ of the robot alone (deg/s², per joint and period): `controller` drives the model `plant`
/// without a patient along `reference` (a function of session time, s) for `periods`, from
/// rest at `start_deg`, under the external disturbance `disturbance`, with sensor noise from
/// `seed`. Step 1 of the method above, on the model instead of the robot.
pub fn empty_run(
    plant: &PlantParams,
    controller: &mut impl Controller,
    reference: impl Fn(f64) -> Reference,
    disturbance: &Disturbance,
    start_deg: PerJoint<f64>,
    periods: usize,
    seed: u64,
) -> PerJoint<Vec<f64>> {
    let mut robot = Plant::at_posture(plant.without_builtin_patient(), seed, start_deg);
    let dt = plant.dt_s;
    let mut d0: PerJoint<Vec<f64>> = std::array::from_fn(|_| Vec::with_capacity(periods));
    for k in 0..periods {
        let t = k as f64 * dt;
        let c = controller.step(&robot.measure(), &reference(t));
        for j in 0..JOINTS {
            d0[j].push(c.d_hat_deg_s2[j]);
        }
        robot.step(&c.dp_bar, &disturbance.d_l_bar(t));
    }
    d0
}

/// Step 3: T̂ = J·(π/180)·(D̂ − D̂₀) (N·m) per period, low-passed with
/// [`ESTIMATE_LPF_TAU_S`]; `inertia_kg_m2` is J, `dt_s` the period. None when the traces differ
/// in length or J or dt is bad.
pub fn estimate_nm(
    d_hat_deg_s2: &[f64],
    d_hat_empty_deg_s2: &[f64],
    inertia_kg_m2: f64,
    dt_s: f64,
) -> Option<Vec<f64>> {
    if d_hat_deg_s2.len() != d_hat_empty_deg_s2.len()
        || !(inertia_kg_m2.is_finite() && inertia_kg_m2 > 0.0)
        || !(dt_s.is_finite() && dt_s > 0.0)
    {
        return None;
    }
    let a = 1.0 - (-dt_s / ESTIMATE_LPF_TAU_S).exp();
    let mut filtered = 0.0;
    Some(
        d_hat_deg_s2
            .iter()
            .zip(d_hat_empty_deg_s2)
            .map(|(d, d0)| {
                let raw = inertia_kg_m2 * DEG * (d - d0);
                // A non-finite D̂ (a faulted controller) does not poison what follows.
                if raw.is_finite() {
                    filtered += a * (raw - filtered);
                }
                filtered
            })
            .collect(),
    )
}

/// Score T̂ against T per joint.
pub fn fit(tr: &TorqueTraces) -> PerJoint<TorqueFit> {
    let k0 = (SCORE_FROM_S / tr.dt_s).round() as usize;
    let max_lag = (MAX_LAG_S / tr.dt_s).round() as usize;
    std::array::from_fn(|j| {
        let (e, t) = (&tr.estimate_nm[j], &tr.truth_nm[j]);
        let n = e.len().min(t.len());
        let (e, t) = (&e[k0.min(n)..n], &t[k0.min(n)..n]);
        let rms = |x: &mut dyn Iterator<Item = f64>, len: usize| {
            (x.map(|v| v * v).sum::<f64>() / len.max(1) as f64).sqrt()
        };
        let rms_error_nm = rms(&mut e.iter().zip(t).map(|(a, b)| a - b), e.len());
        let true_rms_nm = rms(&mut t.iter().copied(), t.len());
        // T̂(k + lag) against T(k).
        let at_lag = |lag: usize| {
            let m = e.len().saturating_sub(lag);
            correlation(&e[lag..lag + m], &t[..m])
        };
        let (best_lag, best) = (0..=max_lag.min(e.len().saturating_sub(2)))
            .map(|l| (l, at_lag(l)))
            .fold(
                (0, f64::NEG_INFINITY),
                |b, (l, c)| if c > b.1 { (l, c) } else { b },
            );
        TorqueFit {
            correlation: at_lag(0),
            rms_error_nm,
            true_rms_nm,
            lag_s: best_lag as f64 * tr.dt_s,
            correlation_at_lag: best,
        }
    })
}

/// Pearson correlation; 0 when either side is constant or empty.
fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    if n < 2 {
        return 0.0;
    }
    let (ma, mb) = (
        a[..n].iter().sum::<f64>() / n as f64,
        b[..n].iter().sum::<f64>() / n as f64,
    );
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for k in 0..n {
        let (x, y) = (a[k] - ma, b[k] - mb);
        sab += x * y;
        saa += x * x;
        sbb += y * y;
    }
    if saa > 0.0 && sbb > 0.0 {
        sab / (saa * sbb).sqrt()
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn correlation_and_lag_of_known_signals() {
        let dt = 1e-3;
        let n = 40_000;
        let truth: Vec<f64> = (0..n).map(|k| (k as f64 * dt * 2.0).sin()).collect();
        // The estimate: the truth 50 ms late, at 0.8 of its size.
        let est: Vec<f64> = (0..n)
            .map(|k| 0.8 * ((k as f64 * dt - 0.05) * 2.0).sin())
            .collect();
        let tr = TorqueTraces {
            dt_s: dt,
            estimate_nm: [est.clone(), est.clone(), vec![0.0; n]],
            truth_nm: [truth.clone(), truth.clone(), truth],
            omega_deg_s: Default::default(),
        };
        let f = fit(&tr);
        assert!((f[0].lag_s - 0.05).abs() < 1.5e-3, "{:?}", f[0]);
        assert!(f[0].correlation_at_lag > 0.999);
        assert!(f[0].correlation < f[0].correlation_at_lag);
        assert!((f[0].true_rms_nm - 0.5f64.sqrt()).abs() < 0.01);
        assert_eq!(f[2].correlation, 0.0);
    }

    /// The session outcome's resistance (mean and peak of the torque against the motion) from
    /// T̂ of an empty run on the model, against the same from the simulated patient's true
    /// torque: the figure docs/assessments.md, "Session outcomes", reports.
    #[test]
    fn session_resistance_from_the_estimate_follows_the_patients() {
        use crate::outcomes::resistance;
        use crate::patient::PatientPreset;
        use crate::trajectory::Trajectory;
        let gains = Gains::default_for(crate::controllers::ControllerKind::DlfnnNtsmc);
        let mut peaks: PerJoint<Vec<f64>> = Default::default();
        for preset in [
            PatientPreset::Healthy,
            PatientPreset::StrokeMild,
            PatientPreset::StrokeSpastic,
        ] {
            let cfg = SimConfig::new(
                PlantParams::nominal(),
                Trajectory::Group1,
                20.0,
                1,
                crate::joint::Bounds::PAPER,
            )
            .with_patient(preset.params());
            let tr = traces(&cfg, &gains).unwrap();
            for j in 0..JOINTS {
                let (est, w) = (&tr.estimate_nm[j], &tr.omega_deg_s[j]);
                let Some(t) = resistance(&tr.truth_nm[j], w) else {
                    continue;
                };
                let e = resistance(est, w).unwrap();
                println!(
                    "{} joint {j}: mean {:.4} (true {:.4}) N·m, peak {:.4} (true {:.4}) N·m",
                    preset.name(),
                    e.mean_nm,
                    t.mean_nm,
                    e.peak_nm,
                    t.peak_nm
                );
                // Within 20 % of the truth, or 0.025 N·m where the truth is that small.
                for (est, truth) in [(e.mean_nm, t.mean_nm), (e.peak_nm, t.peak_nm)] {
                    let tol = (0.2 * truth.abs()).max(0.025);
                    assert!(
                        (est - truth).abs() <= tol,
                        "{} joint {j}: {est} against {truth}",
                        preset.name()
                    );
                }
                peaks[j].push(e.peak_nm);
            }
        }
        // FE's peak resistance sets both stroke presets above the healthy one (stroke-mild and
        // stroke-spastic are within 4 % of each other in truth: their order is not asserted).
        assert!(peaks[0][0] < peaks[0][1].min(peaks[0][2]), "{peaks:?}");
    }
}
