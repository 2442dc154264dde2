use carpal_control::Bounds;
use carpal_control::controllers::{ControllerKind, Gains};
use carpal_control::plant::PlantParams;
use carpal_control::sim::SimConfig;
use carpal_control::trajectory::Trajectory;
use carpal_control::tune::{TuneConfig, tune};
fn main() {
    let kind = ControllerKind::parse(&std::env::args().nth(1).unwrap()).unwrap();
    let budget: usize = std::env::args().nth(2).unwrap().parse().unwrap();
    let sim = SimConfig {
        plant: PlantParams::nominal(),
        trajectory: Trajectory::Group1,
        disturbance: Trajectory::Group1.default_disturbance(),
        duration_s: 60.0,
        seed: 7,
        bounds: Bounds::PAPER,
    };
    let cfg = TuneConfig {
        sim,
        budget,
        seed: 1,
        threads: 2,
    };
    let r = tune(&Gains::default_for(kind), &cfg, |n, c| {
        eprintln!("{n} {c:.4}")
    });
    println!("start {} best {}", r.start_cost, r.cost);
    println!("{}", serde_json::to_string_pretty(&r.gains).unwrap());
}
