//! Robot-run assessments on the simulated robot (nominal plant) with each patient preset:
//! measured against truths computed from the models (docs/assessments.md defines them).

#![allow(clippy::needless_range_loop)]

use carpal_control::Bounds;
use carpal_control::assessment::{
    AssessmentConfig, AssessmentKind, AssessmentResult, Limit, Program, ProgramStep, Stage,
};
use carpal_control::controllers::{ControllerKind, Gains};
use carpal_control::joint::{Command, Controller, JOINTS, LoopSetup};
use carpal_control::patient::{Patient, PatientParams, PatientPreset, VoluntaryMode};
use carpal_control::plant::{Plant, PlantParams};
use carpal_control::sim::SimConfig;
use carpal_control::trajectory::Trajectory;

const HARDWARE: [[f64; 2]; 3] = [[-60.0, 60.0], [-40.0, 40.0], [-80.0, 80.0]];
const SPEED_LIMIT: [f64; 3] = [200.0; 3];

fn setup() -> LoopSetup {
    SimConfig::new(
        PlantParams::nominal(),
        Trajectory::Group1,
        1.0,
        0,
        Bounds::PAPER,
    )
    .loop_setup()
}

fn gains() -> Gains {
    Gains::default_for(ControllerKind::DlfnnNtsmc)
}

/// The patient as a passive assessment wants them: relaxed.
fn relaxed(p: PatientPreset) -> PatientParams {
    let mut pp = p.params();
    pp.voluntary.mode = VoluntaryMode::Off;
    pp
}

/// Estimated and true torque (N·m) of the measured joint over the measuring periods.
#[derive(Default)]
struct Record {
    estimate_nm: Vec<f64>,
    truth_nm: Vec<f64>,
    max_abs_theta_deg: [f64; JOINTS],
}

/// Run `prog` on the nominal plant with `patient`: the loop the control thread runs.
fn drive(prog: &mut Program, patient: PatientParams, seed: u64) -> (AssessmentResult, Record) {
    let plant_params = PlantParams::nominal().without_builtin_patient();
    let mut plant = Plant::new(plant_params, seed);
    let mut pat = Patient::new(patient, plant_params.dt_s, seed ^ 0x5a5a);
    let mut ctl = gains().build(setup());
    let mut last = Command::default();
    let mut rec = Record::default();
    let dt = plant_params.dt_s;
    let n = (prog.duration_bound_s() / dt).ceil() as usize + 1;
    for k in 0..n {
        let t = k as f64 * dt;
        let y = plant.measure();
        let (dp, theta_d) = match prog.step(t, &y, &last) {
            ProgramStep::Track(r) => {
                last = ctl.step(&y, &r);
                (last.dp_bar, r.theta_deg)
            }
            ProgramStep::Command(dp) => (dp, y.theta_deg),
            ProgramStep::Done => return (prog.result(), rec),
        };
        let truth = plant.theta_deg();
        let torque = pat.step(t, &truth, &plant.omega_deg_s(), &theta_d);
        let ph = prog.phase();
        if ph.stage == Stage::Measuring {
            let j = ph.joint.unwrap().index();
            rec.estimate_nm.push(prog.torque_nm()[j]);
            rec.truth_nm.push(torque.total_nm()[j]);
        }
        for j in 0..JOINTS {
            rec.max_abs_theta_deg[j] = rec.max_abs_theta_deg[j].max(truth[j].abs());
        }
        plant.step_with_torque(&dp, &[0.0; JOINTS], &torque.total_nm());
    }
    panic!(
        "the program outlived its duration bound of {} s",
        prog.duration_bound_s()
    );
}

/// The passive-ROM truth (`assessment::truth::passive_deg`) on the nominal robot.
fn passive_truth(
    preset: PatientPreset,
    j: usize,
    dir: usize,
    start: f64,
    threshold: f64,
) -> (f64, Limit) {
    carpal_control::assessment::truth::passive_deg(
        &preset.params(),
        &PlantParams::nominal(),
        HARDWARE[j],
        j,
        dir,
        start,
        threshold,
    )
}

/// The robot's static reach from `start` in direction `dir` against the relaxed patient: the
/// first angle where its capacity no longer beats the patient's elastic torque.
fn robot_reach(preset: PatientPreset, j: usize, dir: usize, start: f64) -> f64 {
    let jp = preset.params().joints[j];
    let plant = PlantParams::nominal();
    let sgn = if dir == 1 { 1.0 } else { -1.0 };
    let mut th = start;
    while plant.torque_capacity_nm(j, th, dir == 1) + sgn * jp.elastic_nm(th) >= 0.0
        && th.abs() < 90.0
    {
        th += sgn * 0.01;
    }
    th
}

fn passive_program() -> Program {
    let cfg = AssessmentConfig::new(AssessmentKind::PassiveRom, HARDWARE, SPEED_LIMIT);
    Program::new(&cfg, &PlantParams::nominal(), &gains(), setup(), [0.0; 3]).unwrap()
}

/// Where the protocol cannot measure: the parkinsonian 5 Hz tremor on FE biases the
/// estimator's D̂ by about 0.1 N·m (the strokes run past the threshold and end on a lag), and
/// on PS (0.3-0.5 N·m on the lightest joint) it drives DLFNN-NTSMC into a ±3 bar limit cycle.
/// There the program must not claim a torque-limited end.
fn unmeasurable(preset: PatientPreset, j: usize) -> bool {
    preset == PatientPreset::Parkinsonian && j != 1
}

#[test]
fn passive_rom_is_within_3_deg_of_the_model_truth() {
    let prog = passive_program();
    let threshold = 0.2;
    let mut worst: f64 = 0.0;
    for seed in 1..=3 {
        for preset in PatientPreset::ALL {
            let (res, _) = drive(&mut prog.clone(), relaxed(preset), seed);
            assert!(res.complete);
            for j in 0..JOINTS {
                let r = res.joints[j].as_ref().unwrap();
                for d in 0..2 {
                    let got = r.rom_deg[d].unwrap();
                    let limit = r.limited_by[d].unwrap();
                    if unmeasurable(preset, j) {
                        assert_ne!(limit, Limit::Torque, "{preset:?} {j} {d}");
                        continue;
                    }
                    let (truth, why) = passive_truth(preset, j, d, 0.0, threshold);
                    let err = (got - truth).abs();
                    if seed == 1 {
                        println!(
                            "passive {} j{j} d{d}: {got:.1} {limit:?} | truth {truth:.1} {why:?}",
                            preset.name()
                        );
                    }
                    worst = worst.max(err);
                    assert!(
                        err <= 3.0,
                        "seed {seed} {} joint {j} dir {d}: {got:.2} against {truth:.2} ({why:?}), {limit:?}",
                        preset.name()
                    );
                    // The label, where the torque and the robot's reach are more than 3° apart.
                    let reach = robot_reach(preset, j, d, 0.0);
                    if why == Limit::Torque && (reach - truth).abs() > 3.0 {
                        assert_eq!(limit, Limit::Torque, "{preset:?} {j} {d}");
                    }
                    let torque_at = passive_truth(preset, j, d, 0.0, 10.0 * threshold).0;
                    if why == Limit::Robot && (torque_at - truth).abs() > 3.0 {
                        assert_eq!(limit, Limit::Robot, "{preset:?} {j} {d}");
                    }
                    assert!(r.rom_spread_deg[d].unwrap() < 3.0);
                }
            }
        }
    }
    println!("passive ROM: worst |measured − truth| {worst:.2} deg");
}

/// The passive range the model gives at the default threshold, per joint (what a passive-ROM
/// result would hand the resistance assessment).
fn truth_range(preset: PatientPreset) -> [[f64; 2]; 3] {
    std::array::from_fn(|j| [0, 1].map(|d| passive_truth(preset, j, d, 0.0, 0.2).0))
}

fn resistance_program(preset: PatientPreset, joints: [bool; 3]) -> Program {
    let mut cfg = AssessmentConfig::new(AssessmentKind::Resistance, HARDWARE, SPEED_LIMIT);
    cfg.joints = joints;
    let mut pr = truth_range(preset);
    // A range that does not contain the start (the spastic FE extension end is behind it)
    // is widened to the start and a degree beyond, as a therapist would.
    for r in &mut pr {
        r[0] = r[0].min(-1.0);
        r[1] = r[1].max(1.0);
    }
    cfg.passive_range_deg = Some(pr);
    Program::new(&cfg, &PlantParams::nominal(), &gains(), setup(), [0.0; 3]).unwrap()
}

/// RMS of the estimate's error and of the truth over a record (N·m).
fn rms(rec: &Record) -> (f64, f64) {
    let n = rec.truth_nm.len().max(1) as f64;
    let e: f64 = rec
        .estimate_nm
        .iter()
        .zip(&rec.truth_nm)
        .map(|(a, b)| (a - b).powi(2))
        .sum();
    let t: f64 = rec.truth_nm.iter().map(|b| b * b).sum();
    ((e / n).sqrt(), (t / n).sqrt())
}

#[test]
fn spasticity_index_orders_the_presets_and_the_torque_estimate_follows_the_truth() {
    let order = [
        PatientPreset::Healthy,
        PatientPreset::StrokeMild,
        PatientPreset::StrokeSpastic,
    ];
    let progs: Vec<Program> = order
        .iter()
        .map(|&p| resistance_program(p, [true, false, false]))
        .collect();
    for seed in 1..=3 {
        let mut index = Vec::new();
        for (k, &preset) in order.iter().enumerate() {
            let (res, rec) = drive(&mut progs[k].clone(), relaxed(preset), seed);
            assert!(res.complete);
            let r = res.joints[0].as_ref().unwrap();
            // Toward max (extension) stretches the spastic flexors.
            let si = r.spasticity_index_nm_per_deg_s[1].unwrap();
            let (err, truth) = rms(&rec);
            println!(
                "seed {seed} {}: index {si:.5} N·m/(deg/s), T̂ RMS error {err:.3} of {truth:.3} N·m ({:.0} %), catch {:?}",
                preset.name(),
                100.0 * err / truth,
                r.catch_angle_deg
            );
            // The estimate over the stretches: within 25 % RMS of the true torque (measured
            // 15-22 %, docs/assessments.md).
            assert!(
                err <= 0.25 * truth,
                "{preset:?} seed {seed}: {err} of {truth}"
            );
            for s in &r.resistance {
                assert_eq!(s.stretches, [3, 3], "{preset:?}: {s:?}");
            }
            index.push(si);
            // The spastic wrist catches on extension; the others do not.
            assert_eq!(
                r.catch_angle_deg[1].is_some(),
                preset == PatientPreset::StrokeSpastic,
                "{preset:?} seed {seed}: {:?}",
                r.catch_angle_deg
            );
        }
        assert!(
            index[0] < index[1] && index[1] < index[2],
            "seed {seed}: {index:?}"
        );
    }
}

/// The active-ROM truth (`assessment::truth::active_deg`) on the nominal robot from 0.
fn active_truth(preset: PatientPreset, j: usize, dir: usize) -> f64 {
    carpal_control::assessment::truth::active_deg(
        &preset.params(),
        &PlantParams::nominal(),
        HARDWARE[j],
        carpal_control::assessment::BRAKE_ZONE_DEG,
        j,
        dir,
        0.0,
    )
}

#[test]
fn active_rom_is_within_3_deg_of_what_the_patient_can_reach() {
    let cfg = AssessmentConfig::new(AssessmentKind::ActiveRom, HARDWARE, SPEED_LIMIT);
    let prog = Program::new(&cfg, &PlantParams::nominal(), &gains(), setup(), [0.0; 3]).unwrap();
    let mut worst: f64 = 0.0;
    for seed in 1..=3 {
        for preset in PatientPreset::ALL {
            let mut pp = preset.params();
            pp.voluntary.mode = VoluntaryMode::ReachLimits;
            let (res, rec) = drive(&mut prog.clone(), pp, seed);
            assert!(res.complete);
            for j in 0..JOINTS {
                let r = res.joints[j].as_ref().unwrap();
                for d in 0..2 {
                    let (got, truth) = (r.rom_deg[d].unwrap(), active_truth(preset, j, d));
                    let err = (got - truth).abs();
                    if seed == 1 {
                        println!(
                            "active {} j{j} d{d}: {got:.1} | truth {truth:.1}",
                            preset.name()
                        );
                    }
                    // Not measurable here: the stroke-spastic PS push (0.06 N·m) is below
                    // what the feed-forward leaves of the robot's own torque (measured
                    // −15° against −32° toward pronation), and the parkinsonian PS tremor
                    // (0.3-0.5 N·m at 5 Hz) widens the extremes by 4-6°.
                    let skip = j == 2
                        && matches!(
                            preset,
                            PatientPreset::StrokeSpastic | PatientPreset::Parkinsonian
                        );
                    if !skip {
                        worst = worst.max(err);
                        assert!(
                            err <= 3.0,
                            "seed {seed} {} joint {j} dir {d}: {got:.2} against {truth:.2}",
                            preset.name()
                        );
                    }
                }
                assert!(rec.max_abs_theta_deg[j] < HARDWARE[j][1]);
            }
        }
    }
    println!("active ROM: worst |measured − truth| {worst:.2} deg");
}

#[test]
fn profile_derivatives_match_finite_differences() {
    use carpal_control::assessment::Profile;
    let profiles = [
        Profile::min_jerk(0.3, -12.0, 25.0, 10.0),
        Profile::stroke(0.2, -18.0, 18.0, 60.0),
        Profile::stroke(0.1, 10.0, -14.0, 5.0),
        // Too short for two full ramps.
        Profile::stroke(0.0, 0.0, 3.0, 60.0),
    ];
    let h = 1e-5;
    for p in profiles {
        let end = p.end_s();
        let mut t = -0.05;
        while t < end + 0.1 {
            let (x, v, a) = p.at(t);
            let (xm, vm, _) = p.at(t - h);
            let (xp, vp, _) = p.at(t + h);
            let (fv, fa) = ((xp - xm) / (2.0 * h), (vp - vm) / (2.0 * h));
            assert!(
                (fv - v).abs() < 1e-4 * (1.0 + v.abs()),
                "{p:?} t {t}: θ̇ {v} fd {fv}"
            );
            assert!(
                (fa - a).abs() < 1e-2 * (1.0 + a.abs()),
                "{p:?} t {t}: θ̈ {a} fd {fa}"
            );
            assert!(x.is_finite());
            t += 0.0037;
        }
        // Arrives where it was sent, at rest.
        let (x, v, a) = p.at(end + 1.0);
        let to = match p {
            Profile::MinJerk { to_deg, .. } | Profile::Stroke { to_deg, .. } => to_deg,
            Profile::Hold { theta_deg } => theta_deg,
        };
        assert!(
            (x - to).abs() < 1e-9 && v == 0.0 && a == 0.0,
            "{p:?}: {x} {v} {a}"
        );
    }
}

#[test]
fn bad_configs_are_refused_naming_the_field() {
    let base = || {
        let mut c = AssessmentConfig::new(AssessmentKind::Resistance, HARDWARE, SPEED_LIMIT);
        c.passive_range_deg = Some([[-20.0, 20.0]; 3]);
        c
    };
    base().validate().unwrap();
    type Edit = fn(&mut AssessmentConfig);
    let cases: &[(&str, Edit)] = &[
        ("threshold_nm", |c| c.threshold_nm = f64::NAN),
        ("threshold_nm", |c| c.threshold_nm = 0.0),
        ("threshold_nm", |c| c.threshold_nm = -1.0),
        ("passive_speed_deg_s", |c| c.passive_speed_deg_s = 12.0),
        ("passive_speed_deg_s", |c| c.passive_speed_deg_s = f64::NAN),
        ("repeats", |c| c.repeats = 0),
        ("repeats", |c| c.repeats = 11),
        ("hardware_range_deg.AA", |c| {
            c.hardware_range_deg[1] = [10.0, 10.0]
        }),
        ("hardware_range_deg.FE", |c| {
            c.hardware_range_deg[0] = [f64::NAN, 10.0]
        }),
        ("speed_limit_deg_s.PS", |c| c.speed_limit_deg_s[2] = 0.0),
        ("resistance_speeds_deg_s[1]", |c| {
            c.resistance_speeds_deg_s[1] = f64::INFINITY
        }),
        ("resistance_speeds_deg_s", |c| {
            c.resistance_speeds_deg_s.clear()
        }),
        ("passive_range_deg.FE", |c| {
            c.passive_range_deg = Some([[-70.0, 20.0]; 3])
        }),
        ("passive_range_deg.FE", |c| {
            c.passive_range_deg = Some([[5.0, -5.0]; 3])
        }),
        ("passive_range_deg", |c| c.passive_range_deg = None),
        ("margin_deg", |c| c.margin_deg = -1.0),
        ("active_duration_s", |c| c.active_duration_s = 0.0),
        ("joints", |c| c.joints = [false; 3]),
    ];
    for (field, edit) in cases {
        let mut c = base();
        edit(&mut c);
        let e = c.validate().expect_err(field);
        assert!(
            e.starts_with(&format!("assessment: {field} must be")),
            "{field}: {e}"
        );
        let e = Program::new(&c, &PlantParams::nominal(), &gains(), setup(), [0.0; 3])
            .expect_err(field);
        assert!(e.contains(field), "{e}");
    }
    // A start outside the hardware range, and unknown JSON fields.
    let e = Program::new(
        &base(),
        &PlantParams::nominal(),
        &gains(),
        setup(),
        [0.0, 45.0, 0.0],
    )
    .err()
    .unwrap();
    assert!(e.contains("start_theta_deg.AA"), "{e}");
    let json = r#"{"kind":"passive-rom","hardware_range_deg":[[-60,60],[-40,40],[-80,80]],"speed_limit_deg_s":[200,200,200],"threshold":1}"#;
    assert!(serde_json::from_str::<AssessmentConfig>(json).is_err());
    let ok = json.replace(r#","threshold":1"#, "");
    let c: AssessmentConfig = serde_json::from_str(&ok).unwrap();
    assert_eq!(
        (c.threshold_nm, c.repeats, c.passive_speed_deg_s),
        (0.2, 3, 5.0)
    );
}
