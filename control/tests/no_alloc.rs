//! The hot path does not allocate: a counting global allocator proves it for every
//! controller's `step` and for the plant's `step`.

use carpal_control::controllers::{ControllerKind, GainPreset, Gains};
use carpal_control::patient::{Patient, PatientPreset, VoluntaryMode};
use carpal_control::plant::{Plant, PlantParams};
use carpal_control::sim::SimConfig;
use carpal_control::trajectory::Trajectory;
use carpal_control::{Bounds, Controller};
mod common {
    pub mod counting_alloc;
}
use common::counting_alloc::allocations_during;

#[test]
fn controller_and_plant_steps_do_not_allocate() {
    let trajectory = Trajectory::Group2;
    let cfg = SimConfig::new(PlantParams::nominal(), trajectory, 2.0, 3, Bounds::PAPER);
    for kind in ControllerKind::ALL {
        for preset in [GainPreset::Default, GainPreset::Paper] {
            let mut c = Gains::preset(kind, preset).build(cfg.loop_setup());
            let mut plant = Plant::new(cfg.plant, 3);
            // Sanity: the counter sees allocations at all.
            assert!(allocations_during(|| drop(std::hint::black_box(vec![1u8; 64]))).1 >= 1);
            let (_, n) = allocations_during(|| {
                for k in 0..2000 {
                    let t = k as f64 * 1e-3;
                    let y = plant.measure();
                    let r = cfg.trajectory.reference(t);
                    let u = c.step(&y, &r);
                    plant.step(&u.dp_bar, &cfg.disturbance.d_l_bar(t));
                }
                c.reset();
            });
            assert_eq!(
                n, 0,
                "{kind:?} {preset:?} allocated {n} times in 2000 periods"
            );
        }
    }
}

#[test]
fn patient_steps_do_not_allocate() {
    let modes = [
        VoluntaryMode::Off,
        VoluntaryMode::Cooperative,
        VoluntaryMode::Resistive,
        VoluntaryMode::Random,
        VoluntaryMode::ReachLimits,
    ];
    for preset in PatientPreset::ALL {
        for mode in modes {
            let mut params = preset.params();
            params.voluntary.mode = mode;
            let mut p = Patient::new(params, 1e-3, 3);
            let (_, n) = allocations_during(|| {
                for k in 0..2000 {
                    let t = k as f64 * 1e-3;
                    let th = [30.0 * (3.0 * t).sin(), 10.0 * t.sin(), -20.0 * t.cos()];
                    let om = [90.0 * (3.0 * t).cos(), 10.0 * t.cos(), 20.0 * t.sin()];
                    std::hint::black_box(p.step(t, &th, &om, &[0.0; 3]));
                }
            });
            assert_eq!(
                n, 0,
                "{preset:?} {mode:?} allocated {n} times in 2000 periods"
            );
        }
    }
}

#[test]
fn assessment_program_steps_do_not_allocate() {
    use carpal_control::assessment::{AssessmentConfig, AssessmentKind, Program, ProgramStep};
    use carpal_control::joint::Command;
    let hardware = [[-60.0, 60.0], [-40.0, 40.0], [-80.0, 80.0]];
    let cfg = SimConfig::new(
        PlantParams::nominal(),
        Trajectory::Group1,
        1.0,
        0,
        Bounds::PAPER,
    );
    let gains = Gains::default_for(ControllerKind::DlfnnNtsmc);
    for kind in [
        AssessmentKind::PassiveRom,
        AssessmentKind::ActiveRom,
        AssessmentKind::Resistance,
    ] {
        let mut a = AssessmentConfig::new(kind, hardware, [200.0; 3]);
        a.passive_range_deg = Some([[-15.0, 15.0]; 3]);
        a.repeats = 1;
        let mut prog = Program::new(&a, &cfg.plant, &gains, cfg.loop_setup(), [0.0; 3]).unwrap();
        let mut c = gains.build(cfg.loop_setup());
        let mut plant = Plant::new(cfg.plant, 3);
        let mut last = Command::default();
        let mut periods = 0;
        let (_, n) = allocations_during(|| {
            for k in 0..200_000 {
                let y = plant.measure();
                let dp = match prog.step(k as f64 * 1e-3, &y, &last) {
                    ProgramStep::Track(r) => {
                        last = c.step(&y, &r);
                        last.dp_bar
                    }
                    ProgramStep::Command(dp) => dp,
                    ProgramStep::Done => break,
                };
                std::hint::black_box(prog.phase());
                plant.step(&dp, &[0.0; 3]);
                periods += 1;
            }
        });
        assert_eq!(n, 0, "{kind:?} allocated {n} times in {periods} periods");
        assert!(periods > 5000, "{kind:?}: {periods} periods");
    }
}
