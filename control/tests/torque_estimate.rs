//! The estimators as a patient-torque sensor (issue 12, item 5): the next issue's resistance
//! index reads the patient's torque from D̂, so it must follow the simulated patient's true
//! torque. Figures and method: docs/robustness.md, "The estimators as a torque sensor".

use carpal_control::Bounds;
use carpal_control::controllers::{ControllerKind, Gains};
use carpal_control::patient::PatientPreset;
use carpal_control::plant::Preset;
use carpal_control::sim::SimConfig;
use carpal_control::torque_sensor::{fit, traces};
use carpal_control::trajectory::Trajectory;

/// (plant, patient, least correlation, largest RMS error as a share of the true RMS), on FE
/// and AA of Group 1. Measured at this commit (40 s, seed 3): correlation 0.94–0.99 on the
/// nominal plant, 0.84–0.98 on the clinical one; the thresholds sit below the least of them.
/// The parkinsonian preset is left out on purpose: its 5 Hz tremor is not followed (FE
/// correlation 0.23–0.68, docs/robustness.md), and a test that asserted otherwise would lie.
const CASES: &[(Preset, PatientPreset, f64, f64)] = &[
    (Preset::Nominal, PatientPreset::Healthy, 0.9, 0.3),
    (Preset::Nominal, PatientPreset::StrokeMild, 0.9, 0.3),
    (Preset::Nominal, PatientPreset::StrokeSpastic, 0.9, 0.3),
    (Preset::Clinical, PatientPreset::StrokeSpastic, 0.85, 0.35),
];

#[test]
fn the_estimators_follow_the_patients_torque() {
    for &(plant, patient, min_corr, max_err) in CASES {
        for kind in [ControllerKind::DlfnnNtsmc, ControllerKind::DoIsmc] {
            let cfg = SimConfig::new(plant.params(), Trajectory::Group1, 40.0, 3, Bounds::PAPER)
                .with_patient(patient.params());
            let f = fit(&traces(&cfg, &Gains::default_for(kind)).unwrap());
            for (j, x) in f.iter().take(2).enumerate() {
                let what = format!(
                    "{} on {} with {}, joint {j}: {x:?}",
                    kind.name(),
                    plant.name(),
                    patient.name()
                );
                assert!(x.true_rms_nm > 0.05, "the patient does push: {what}");
                assert!(x.correlation >= min_corr, "{what}");
                assert!(x.rms_error_nm <= max_err * x.true_rms_nm, "{what}");
            }
        }
    }
}

#[test]
fn without_a_patient_there_is_nothing_to_estimate() {
    let cfg = SimConfig::new(
        Preset::Nominal.params(),
        Trajectory::Group1,
        1.0,
        3,
        Bounds::PAPER,
    );
    assert!(traces(&cfg, &Gains::default_for(ControllerKind::DlfnnNtsmc)).is_err());
}
