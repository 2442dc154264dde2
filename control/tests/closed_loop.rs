//! Closed-loop behaviour of every controller on the simulated robot.

use carpal_control::controllers::{ControllerKind, Gains};
use carpal_control::metrics::JointMetrics;
use carpal_control::plant::Preset;
use carpal_control::sim::{SimConfig, Trace, run};
use carpal_control::trajectory::Trajectory;
use carpal_control::{Bounds, PerJoint};

fn config(preset: Preset, group: u8, seed: u64) -> SimConfig {
    SimConfig::new(
        preset.params(),
        Trajectory::group(group).unwrap(),
        60.0,
        seed,
        Bounds::PAPER,
    )
}

fn simulate(cfg: &SimConfig, kind: ControllerKind) -> (Trace, PerJoint<JointMetrics>) {
    let mut c = Gains::default_for(kind).build(cfg.loop_setup());
    let trace = run(cfg, &mut c);
    let m = trace.metrics(&cfg.metrics_config());
    (trace, m)
}

#[test]
fn every_controller_tracks_group1_on_the_ideal_plant() {
    let cfg = config(Preset::Ideal, 1, 1);
    for kind in ControllerKind::ALL {
        let (_, m) = simulate(&cfg, kind);
        for (j, jm) in m.iter().enumerate().take(2) {
            // Group 1 moves FE over ±17.6° and AA over ±11°; tracking means a steady error
            // far below that.
            assert!(
                jm.rmse_deg < 0.3 && jm.band_deg < 1.0,
                "{kind:?} joint {j}: {jm:?}"
            );
        }
    }
}

#[test]
fn dlfnn_ntsmc_converges_on_the_ideal_plant() {
    let cfg = config(Preset::Ideal, 1, 1);
    let (trace, m) = simulate(&cfg, ControllerKind::DlfnnNtsmc);
    for jm in &m[..2] {
        assert!(jm.t_s_s < 10.0 && jm.violations == 0, "{jm:?}");
    }
    // Converges: the error of the last 10 s is well inside the band reached after 10 s.
    for s in &trace.joints()[..2] {
        let tail = &s.e1_deg[50_000..];
        let tail_max = tail.iter().fold(0.0f64, |a, e| a.max(e.abs()));
        assert!(tail_max < 0.2, "tail error {tail_max}");
    }
}

#[test]
fn a_run_is_bit_identical_for_the_same_seed_and_differs_for_another() {
    for kind in ControllerKind::ALL {
        let a = simulate(&config(Preset::Nominal, 2, 11), kind).0;
        let b = simulate(&config(Preset::Nominal, 2, 11), kind).0;
        let c = simulate(&config(Preset::Nominal, 2, 12), kind).0;
        assert!(a == b, "{kind:?}: same seed, different run");
        assert!(a != c, "{kind:?}: the seed has no effect");
    }
}

/// The goal on the nominal plant, as far as it holds (docs/reproduction.md has the
/// whole comparison, including where DLFNN-NTSMC does not win).
#[test]
fn dlfnn_ntsmc_on_the_nominal_plant_groups_1_to_3() {
    for group in 1..=3 {
        let cfg = config(Preset::Nominal, group, 2026);
        let (trace, m) = simulate(&cfg, ControllerKind::DlfnnNtsmc);
        let (_, rbf) = simulate(&cfg, ControllerKind::RbfnnSmc);
        for j in 0..2 {
            assert!(m[j].rmse_deg <= 0.2, "group {group} joint {j}: {:?}", m[j]);
            assert!(
                m[j].rmse_deg < rbf[j].rmse_deg,
                "group {group} joint {j}: RMSE {} vs RBFNN-SMC {}",
                m[j].rmse_deg,
                rbf[j].rmse_deg
            );
            // Inside the bounds except at the edges of the disturbance pulse, where the
            // plant's dead time makes a rate-error excursion unavoidable (docs/reproduction.md).
            let s = trace.joint(j);
            for k in 0..trace.len() {
                let t = k as f64 * trace.dt_s;
                let out = s.e1_deg[k].abs() >= 5.0 || s.e2_deg_s[k].abs() >= 10.0;
                let at_pulse_edge = (41.5..41.8).contains(&t) || (42.5..42.8).contains(&t);
                assert!(
                    !out || at_pulse_edge,
                    "group {group} joint {j}: outside at t = {t}"
                );
            }
        }
        if group == 1 {
            assert!(m.iter().all(|jm| jm.violations == 0), "{m:?}");
        }
    }
}
