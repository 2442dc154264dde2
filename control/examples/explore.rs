use carpal_control::dlfnn::OuterLoop;
use carpal_control::dlfnn_ntsmc::{DlfnnNtsmc, DlfnnNtsmcParams};
use carpal_control::plant::PlantParams;
use carpal_control::sim::{SimConfig, run};
use carpal_control::trajectory::Trajectory;
use carpal_control::{Bounds, Controller};

fn rmse(v: &[f64], from: usize) -> f64 {
    (v[from..].iter().map(|e| e * e).sum::<f64>() / (v.len() - from) as f64).sqrt()
}
fn maxabs(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |m, e| f64::max(m, e.abs()))
}

fn main() {
    let args: Vec<f64> = std::env::args()
        .skip(1)
        .map(|a| a.parse().unwrap())
        .collect();
    let g = |i: usize, d: f64| args.get(i).copied().unwrap_or(d);
    let group = g(0, 1.0) as u8;
    let mut plant = if g(1, 1.0) > 0.5 {
        PlantParams::nominal()
    } else {
        PlantParams::ideal()
    };
    let off = std::env::var("OFF").unwrap_or_default();
    let nom = PlantParams::nominal();
    let ideal = PlantParams::ideal();
    if off.contains("delay") {
        plant.valve.delay_s = 0.0;
    }
    if off.contains("lag") {
        plant.valve.tau_s = 0.0;
    }
    if off.contains("hyst") {
        plant.hysteresis = None;
    }
    if off.contains("creep") {
        plant.creep = None;
    }
    if off.contains("coup") {
        plant.coupling_fe_aa = 0.0;
    }
    if off.contains("imu") {
        plant.imu = ideal.imu;
    }
    if off.contains("patient") {
        plant.joints = ideal.joints;
    }
    let _ = nom;
    let traj = Trajectory::group(group).unwrap();
    let cfg = SimConfig {
        plant,
        disturbance: traj.default_disturbance(),
        trajectory: traj,
        duration_s: 60.0,
        seed: 1,
        bounds: Bounds::PAPER,
    };
    let mut p = DlfnnNtsmcParams::paper();
    p.surface.a = g(2, 2.0);
    p.surface.b = g(3, 4.0);
    p.surface.b_hat = g(4, 2.0);
    p.surface.a_hat = p.surface.continuous_a_hat();
    p.k1 = [g(5, 20.0); 3];
    p.k2 = [g(6, 20.0); 3];
    p.k3 = [g(7, 20.0); 3];
    p.kp = g(8, 0.1);
    p.kv = g(9, 0.1);
    p.dlfnn.eta_w = g(10, 0.01);
    p.dlfnn.eta_f = g(11, 0.0);
    p.dlfnn.eta_r1 = g(12, 0.0);
    p.dlfnn.eta_r2 = g(12, 0.0);
    p.dlfnn.w_init = 0.0;
    p.dlfnn.feedback_init = 0.1;
    p.dlfnn.y4_init_bar = 0.0;
    p.dlfnn.outer_loop = if g(13, 1.0) > 0.5 {
        OuterLoop::Additive
    } else {
        OuterLoop::Multiplicative
    };
    println!("a_hat {}", p.surface.a_hat);
    let mut c = DlfnnNtsmc::new(p, cfg.loop_setup());
    let t0 = std::time::Instant::now();
    let tr = run(&cfg, &mut c);
    let el = t0.elapsed();
    for j in 0..3 {
        let s = &tr.joints[j];
        println!(
            "j{j}: rmse {:.3} e_m {:.3} band {:.3} max|u| {:.2} max|e2| {:.2}",
            rmse(&s.e1_deg, 10000),
            maxabs(&s.e1_deg[..5000]),
            maxabs(&s.e1_deg[10000..]),
            maxabs(&s.u_bar),
            maxabs(&s.e2_deg_s)
        );
    }
    println!("hits {} in {:?}", tr.constraint_hits, el);
    c.reset();
}
