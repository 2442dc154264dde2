//! Speed of the control core (`cargo bench -p carpal-control`):
//! - one controller step for all three joints, for every controller (goal for DLFNN-NTSMC:
//!   ≤ 1 µs);
//! - one plant step;
//! - a 60 s closed-loop run (60 000 periods, nominal plant, Group 1) per controller (goal:
//!   ≥ 1000× faster than real time, i.e. ≤ 60 ms);
//! - one member of a population study: the clinical plant ±30 % with the healthy patient, the
//!   four controllers × 60 s, metrics online (issue 12's goal, 250 members in ≤ 45 s on two
//!   cores, is ≤ 360 ms per member per core; `carpal robustness` adds only the threads).

use carpal_control::controllers::{ControllerKind, GainPreset, Gains};
use carpal_control::patient::PatientPreset;
use carpal_control::plant::{Plant, PlantParams};
use carpal_control::population::StudySpec;
use carpal_control::sim::{SimConfig, run};
use carpal_control::trajectory::Trajectory;
use carpal_control::{Bounds, Controller, Measurement};
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::Duration;

fn config() -> SimConfig {
    SimConfig::new(
        PlantParams::nominal(),
        Trajectory::Group1,
        60.0,
        2026,
        Bounds::PAPER,
    )
}

/// Measurements and references along a real run, so each step sees realistic, changing inputs.
fn inputs(cfg: &SimConfig, n: usize) -> Vec<(Measurement, carpal_control::Reference)> {
    let mut plant = Plant::new(cfg.plant, 1);
    let mut c = Gains::default_for(ControllerKind::Pid).build(cfg.loop_setup());
    (0..n)
        .map(|k| {
            let t = k as f64 * 1e-3;
            let y = plant.measure();
            let r = cfg.trajectory.reference(t);
            let u = c.step(&y, &r);
            plant.step(&u.dp_bar, &[0.0; 3]);
            (y, r)
        })
        .collect()
}

fn controller_steps(c: &mut Criterion) {
    let cfg = config();
    let data = inputs(&cfg, 4096);
    let mut group = c.benchmark_group("controller_step_3_joints");
    for kind in ControllerKind::ALL {
        for preset in [GainPreset::Default, GainPreset::Paper] {
            if kind == ControllerKind::Pid && preset == GainPreset::Paper {
                continue;
            }
            let mut ctrl = Gains::preset(kind, preset).build(cfg.loop_setup());
            let mut k = 0;
            let name = format!("{}/{:?}", kind.name(), preset).to_lowercase();
            group.bench_function(name, |b| {
                b.iter(|| {
                    let (y, r) = &data[k & 4095];
                    k += 1;
                    black_box(ctrl.step(black_box(y), black_box(r)))
                })
            });
        }
    }
    group.finish();
}

fn plant_step(c: &mut Criterion) {
    let mut plant = Plant::new(PlantParams::nominal(), 1);
    let mut k = 0u64;
    c.bench_function("plant_step_nominal", |b| {
        b.iter(|| {
            k += 1;
            let u = 0.5 * ((k % 6000) as f64 * 1e-3).sin();
            plant.step(black_box(&[u, -u, 0.3 * u]), black_box(&[0.1; 3]));
            black_box(plant.measure())
        })
    });
}

fn closed_loop_60s(c: &mut Criterion) {
    let cfg = config();
    let mut group = c.benchmark_group("closed_loop_60s_nominal_group1");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(8));
    for kind in ControllerKind::ALL {
        let gains = Gains::default_for(kind);
        group.bench_function(kind.name(), |b| {
            b.iter(|| {
                let mut ctrl = gains.build(cfg.loop_setup());
                black_box(run(&cfg, &mut ctrl).len())
            })
        });
    }
    group.finish();
}

fn population_member(c: &mut Criterion) {
    let spec = StudySpec {
        label: "bench".into(),
        plant: PlantParams::clinical(),
        patient: Some(PatientPreset::Healthy.params()),
        trajectory: Trajectory::Group2,
        duration_s: 60.0,
        bounds: Bounds::PAPER,
        members: 1000,
        seed: 2026,
        spread: 0.3,
        gains: ControllerKind::ALL.map(Gains::default_for).to_vec(),
    };
    let mut group = c.benchmark_group("population_member_4_controllers_60s");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(10));
    let mut i = 0;
    group.bench_function("clinical_healthy_group2", |b| {
        b.iter(|| {
            i += 1;
            black_box(spec.run_member(i % spec.members).unwrap())
        })
    });
    group.finish();
}

criterion_group!(
    benches,
    controller_steps,
    plant_step,
    closed_loop_60s,
    population_member
);
criterion_main!(benches);
