use carpal_control::dlfnn_ntsmc::{DlfnnNtsmc, DlfnnNtsmcParams};
use carpal_control::plant::{Plant, PlantParams};
use carpal_control::sim::SimConfig;
use carpal_control::trajectory::Trajectory;
use carpal_control::{Bounds, Controller};
use std::hint::black_box;
fn main() {
    let cfg = SimConfig {
        plant: PlantParams::nominal(),
        trajectory: Trajectory::Group1,
        disturbance: Trajectory::Group1.default_disturbance(),
        duration_s: 60.0,
        seed: 1,
        bounds: Bounds::PAPER,
    };
    let mut p = Plant::new(cfg.plant, 1);
    let t0 = std::time::Instant::now();
    for k in 0..60000 {
        p.step(&[0.1 * (k as f64 * 1e-3).sin(); 3], &[0.0; 3]);
    }
    println!("plant {:?} per step", t0.elapsed() / 60000);
    let mut c = DlfnnNtsmc::new(DlfnnNtsmcParams::paper(), cfg.loop_setup());
    let y = p.measure();
    let t0 = std::time::Instant::now();
    for k in 0..60000 {
        let r = cfg.trajectory.reference(k as f64 * 1e-3);
        black_box(c.step(black_box(&y), &r));
    }
    println!("ctrl+traj {:?} per step", t0.elapsed() / 60000);
    let t0 = std::time::Instant::now();
    for k in 0..60000 {
        black_box(cfg.trajectory.reference(black_box(k as f64 * 1e-3)));
    }
    println!("traj {:?} per step", t0.elapsed() / 60000);
}
