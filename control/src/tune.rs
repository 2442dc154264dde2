//! The fair tuning procedure (DESIGN §3.5, docs/tuning.md): the same search, the same budget
//! and the same objective for every controller.
//!
//! - Experiment: Group 1 on the given plant (the nominal one by default), 60 s, a tuning seed
//!   that differs from the reporting seed, the paper's bounds; run twice: as it is, and as a
//!   robustness check on a perturbed plant (valve dead time × [`DELAY_FACTOR`]) under a generic
//!   load on every joint, d_L = +[`LOAD_BAR`] from the start and −[`LOAD_BAR`] from
//!   [`LOAD_STEP_AT_S`] on (the classic load-disturbance and delay-margin checks of controller
//!   tuning: a constant load and a step of 2·LOAD_BAR; it is not the Group 2/3 profile).
//! - Objective: for each run, Σ over FE and AA of (RMSE + 0.1·e_m) in degrees, plus 1 per
//!   constraint violation (entries, both joints); the two runs' costs add. A run with any
//!   non-finite metric costs +∞.
//! - Search: a (1+λ) evolution strategy in the unit cube of each controller's tunable
//!   parameters (log-scaled where the parameter is a gain), started from the controller's
//!   default, λ = 4 candidates per generation from a seeded Gaussian with step σ (0.1 of the
//!   range at the start, ×1.3 after an improving generation, ×0.85 after a failed one, kept in
//!   [0.005, 0.3]). Every evaluation counts against the budget, the starting point included.
//!   Per-joint gains are tuned as one value shared by the joints, for every controller.

use crate::controllers::{ControllerKind, Gains};
use crate::joint::JOINTS;
use crate::metrics::JointMetrics;
use crate::sim::{SimConfig, run_summary};
use crate::trajectory::Disturbance;
use rand_chacha::ChaCha8Rng;
use rand_core::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

/// One tunable parameter and its search range.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dim {
    /// The parameter's name in the gains file.
    pub name: &'static str,
    /// Lower end of the range.
    pub lo: f64,
    /// Upper end of the range.
    pub hi: f64,
    /// Search in log space.
    pub log: bool,
}

const fn dim(name: &'static str, lo: f64, hi: f64, log: bool) -> Dim {
    Dim { name, lo, hi, log }
}

/// The tunable parameters of `kind`, in a fixed order.
pub fn space(kind: ControllerKind) -> &'static [Dim] {
    const DLFNN: &[Dim] = &[
        dim("surface.a", 0.1, 100.0, true),
        dim("surface.b", 0.1, 100.0, true),
        dim("surface.b_hat", 0.1, 100.0, true),
        dim("surface.l_deg", 0.05, 1.0, true),
        dim("surface.alpha", 1.1, 1.9, false),
        dim("surface.beta", 1.05, 2.0, false),
        dim("k1", 1.0, 1e4, true),
        dim("k2", 1.0, 1e4, true),
        dim("k3", 1.0, 1e4, true),
        dim("kp", 1e-3, 10.0, true),
        dim("kv", 1e-3, 10.0, true),
        dim("dlfnn.eta_w", 1e-4, 1.0, true),
        dim("dlfnn.eta_f", 1e-5, 1.0, true),
        dim("dlfnn.eta_r", 1e-5, 1.0, true),
        dim("dlfnn.width_theta_deg", 2.0, 100.0, true),
        dim("dlfnn.width_omega_deg_s", 2.0, 100.0, true),
    ];
    const RBFNN: &[Dim] = &[
        dim("lambda", 0.5, 100.0, true),
        dim("gamma", 1e-4, 10.0, true),
        dim("k_s", 1.0, 1e4, true),
        dim("eps_n", 0.1, 1e4, true),
        dim("a_d", 1e-4, 10.0, true),
        dim("boundary_l", 0.01, 100.0, true),
        dim("width_delta", 1.0, 50.0, true),
    ];
    const DOISMC: &[Dim] = &[
        dim("lambda1", 0.5, 100.0, true),
        dim("lambda2", 0.1, 1000.0, true),
        dim("observer_gain_l", 1.0, 500.0, true),
        dim("k", 1.0, 1e4, true),
        dim("d_m", 0.1, 1e4, true),
        dim("phi", 0.01, 100.0, true),
    ];
    const PID: &[Dim] = &[
        dim("kp", 0.01, 10.0, true),
        dim("ki", 0.01, 100.0, true),
        dim("kd", 1e-4, 1.0, true),
    ];
    match kind {
        ControllerKind::DlfnnNtsmc => DLFNN,
        ControllerKind::RbfnnSmc => RBFNN,
        ControllerKind::DoIsmc => DOISMC,
        ControllerKind::Pid => PID,
    }
}

/// The value of tunable parameter `i` (the FE value for per-joint gains).
pub fn get(g: &Gains, i: usize) -> f64 {
    match g {
        Gains::DlfnnNtsmc(p) => match i {
            0 => p.surface.a,
            1 => p.surface.b,
            2 => p.surface.b_hat,
            3 => p.surface.l_deg,
            4 => p.surface.alpha,
            5 => p.surface.beta,
            6 => p.k1[0],
            7 => p.k2[0],
            8 => p.k3[0],
            9 => p.kp,
            10 => p.kv,
            11 => p.dlfnn.eta_w,
            12 => p.dlfnn.eta_f,
            13 => p.dlfnn.eta_r1,
            14 => p.dlfnn.width_theta_deg,
            _ => p.dlfnn.width_omega_deg_s,
        },
        Gains::RbfnnSmc(p) => match i {
            0 => p.lambda[0],
            1 => p.gamma[0],
            2 => p.k_s[0],
            3 => p.eps_n[0],
            4 => p.a_d[0],
            5 => p.boundary_l[0],
            _ => p.width_delta,
        },
        Gains::DoIsmc(p) => match i {
            0 => p.lambda1[0],
            1 => p.lambda2[0],
            2 => p.observer_gain_l[0],
            3 => p.k[0],
            4 => p.d_m[0],
            _ => p.phi[0],
        },
        Gains::Pid(p) => match i {
            0 => p.kp[0],
            1 => p.ki[0],
            _ => p.kd[0],
        },
    }
}

/// Set tunable parameter `i` (on every joint for per-joint gains). For DLFNN-NTSMC, â follows
/// from eq 35 so the surface stays continuous.
pub fn set(g: &mut Gains, i: usize, v: f64) {
    let all = |a: &mut [f64; JOINTS]| *a = [v; JOINTS];
    match g {
        Gains::DlfnnNtsmc(p) => {
            match i {
                0 => p.surface.a = v,
                1 => p.surface.b = v,
                2 => p.surface.b_hat = v,
                3 => p.surface.l_deg = v,
                4 => p.surface.alpha = v,
                5 => p.surface.beta = v,
                6 => all(&mut p.k1),
                7 => all(&mut p.k2),
                8 => all(&mut p.k3),
                9 => p.kp = v,
                10 => p.kv = v,
                11 => p.dlfnn.eta_w = v,
                12 => p.dlfnn.eta_f = v,
                13 => {
                    p.dlfnn.eta_r1 = v;
                    p.dlfnn.eta_r2 = v;
                }
                14 => p.dlfnn.width_theta_deg = v,
                _ => p.dlfnn.width_omega_deg_s = v,
            }
            p.surface.a_hat = p.surface.continuous_a_hat();
        }
        Gains::RbfnnSmc(p) => match i {
            0 => all(&mut p.lambda),
            1 => all(&mut p.gamma),
            2 => all(&mut p.k_s),
            3 => all(&mut p.eps_n),
            4 => all(&mut p.a_d),
            5 => all(&mut p.boundary_l),
            _ => p.width_delta = v,
        },
        Gains::DoIsmc(p) => match i {
            0 => all(&mut p.lambda1),
            1 => all(&mut p.lambda2),
            2 => all(&mut p.observer_gain_l),
            3 => all(&mut p.k),
            4 => all(&mut p.d_m),
            _ => all(&mut p.phi),
        },
        Gains::Pid(p) => match i {
            0 => all(&mut p.kp),
            1 => all(&mut p.ki),
            _ => all(&mut p.kd),
        },
    }
}

fn to_unit(d: &Dim, v: f64) -> f64 {
    let u = if d.log {
        (v.max(d.lo).ln() - d.lo.ln()) / (d.hi.ln() - d.lo.ln())
    } else {
        (v - d.lo) / (d.hi - d.lo)
    };
    u.clamp(0.0, 1.0)
}

fn from_unit(d: &Dim, u: f64) -> f64 {
    if d.log {
        (d.lo.ln() + u * (d.hi.ln() - d.lo.ln())).exp()
    } else {
        d.lo + u * (d.hi - d.lo)
    }
}

/// `base` with the tunable parameters taken from the unit-cube point `x`.
pub fn decode(base: &Gains, x: &[f64]) -> Gains {
    let mut g = base.clone();
    for (i, d) in space(base.kind()).iter().enumerate() {
        set(&mut g, i, from_unit(d, x[i]));
    }
    g
}

/// The unit-cube point of `g`'s tunable parameters (clamped into the ranges).
pub fn encode(g: &Gains) -> Vec<f64> {
    space(g.kind())
        .iter()
        .enumerate()
        .map(|(i, d)| to_unit(d, get(g, i)))
        .collect()
}

/// The tuning objective of a run's metrics (lower is better).
pub fn cost(m: &[JointMetrics; JOINTS]) -> f64 {
    let mut c = 0.0;
    for jm in &m[..2] {
        c += jm.rmse_deg + 0.1 * jm.e_m_deg + jm.violations as f64;
    }
    if c.is_finite() { c } else { f64::INFINITY }
}

/// The load of the robustness run (bar): +LOAD_BAR, then −LOAD_BAR.
pub const LOAD_BAR: f64 = 0.3;
/// The robustness run's valve dead time relative to the experiment's.
pub const DELAY_FACTOR: f64 = 1.5;
/// Time of the load step (s).
pub const LOAD_STEP_AT_S: f64 = 30.0;

/// The cost of one run of `g` on `sim` (+∞ for parameters the loop refuses).
pub fn run_cost(g: &Gains, sim: &SimConfig) -> f64 {
    if g.validate_for(&sim.loop_setup()).is_err() {
        return f64::INFINITY;
    }
    cost(&run_summary(sim, &mut g.build(sim.loop_setup())).metrics)
}

/// Evaluate one parameter set: the cost of the experiment plus that of the robustness run.
pub fn evaluate(g: &Gains, sim: &SimConfig) -> f64 {
    let mut plant = sim.plant;
    plant.valve.delay_s *= DELAY_FACTOR;
    let stepped = SimConfig {
        plant,
        disturbance: Disturbance::Step {
            at_s: LOAD_STEP_AT_S,
            before_bar: LOAD_BAR,
            after_bar: -LOAD_BAR,
        },
        ..sim.clone()
    };
    run_cost(g, sim) + run_cost(g, &stepped)
}

/// The population statistic a robust tuning minimises.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Statistic {
    /// The median of the members' costs.
    Median,
    /// Their 90th percentile.
    P90,
}

/// The objective of one parameter set: [`evaluate`] on the experiment, or, with a
/// population, the statistic of [`run_cost`] over its members. The population is the
/// robustness check then: [`evaluate`]'s extra run (×[`DELAY_FACTOR`] dead time and a load
/// step) on top of a member already ±30 % from the preset detuned every controller on the
/// clinical plant (docs/robustness.md, "Robust tuning").
pub fn objective(g: &Gains, cfg: &TuneConfig) -> f64 {
    if cfg.population.is_empty() {
        return evaluate(g, &cfg.sim);
    }
    let mut costs: Vec<f64> = cfg.population.iter().map(|m| run_cost(g, m)).collect();
    costs.sort_by(f64::total_cmp);
    let q = match cfg.statistic {
        Statistic::Median => 0.5,
        Statistic::P90 => 0.9,
    };
    crate::population::quantile(&costs, q)
}

/// Settings of one tuning run.
#[derive(Clone, Debug)]
pub struct TuneConfig {
    /// The experiment (Group 1 by default).
    pub sim: SimConfig,
    /// Robust tuning: the members whose cost statistic is minimised instead of `sim`'s cost
    /// (empty = tune on `sim`). Every controller gets the same members and budget.
    pub population: Vec<SimConfig>,
    /// The statistic over `population`.
    pub statistic: Statistic,
    /// Number of evaluations.
    pub budget: usize,
    /// Seed of the search.
    pub seed: u64,
    /// Worker threads for the evaluations of one generation.
    pub threads: usize,
}

/// What a tuning run found.
#[derive(Clone, Debug)]
pub struct TuneResult {
    /// The best parameters.
    pub gains: Gains,
    /// Their cost.
    pub cost: f64,
    /// The cost of the starting point.
    pub start_cost: f64,
    /// Evaluations spent.
    pub evaluations: usize,
}

/// Candidates per generation.
pub const LAMBDA: usize = 4;

/// Run the search from `base`. `progress(evaluations, best_cost)` is called after every
/// generation.
pub fn tune(base: &Gains, cfg: &TuneConfig, mut progress: impl FnMut(usize, f64)) -> TuneResult {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut x = encode(base);
    let mut best = decode(base, &x);
    let mut best_cost = objective(&best, cfg);
    let start_cost = best_cost;
    let mut used = 1;
    let mut sigma = 0.1;
    progress(used, best_cost);
    while used < cfg.budget {
        let n = LAMBDA.min(cfg.budget - used);
        let cands: Vec<(Vec<f64>, Gains)> = (0..n)
            .map(|_| {
                let y: Vec<f64> = x
                    .iter()
                    .map(|&xi| {
                        let z: f64 = StandardNormal.sample(&mut rng);
                        (xi + sigma * z).clamp(0.0, 1.0)
                    })
                    .collect();
                let g = decode(base, &y);
                (y, g)
            })
            .collect();
        let costs = evaluate_all(&cands, cfg);
        used += n;
        let (i, &c) = costs
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))
            .expect("at least one candidate");
        if c < best_cost {
            best_cost = c;
            x = cands[i].0.clone();
            best = cands[i].1.clone();
            sigma = (sigma * 1.3).min(0.3);
        } else {
            sigma = (sigma * 0.85).max(0.005);
        }
        progress(used, best_cost);
    }
    TuneResult {
        gains: best,
        cost: best_cost,
        start_cost,
        evaluations: used,
    }
}

fn evaluate_all(cands: &[(Vec<f64>, Gains)], cfg: &TuneConfig) -> Vec<f64> {
    let mut costs = vec![f64::INFINITY; cands.len()];
    let chunk = cands.len().div_ceil(cfg.threads.max(1));
    std::thread::scope(|s| {
        for (cs, out) in cands.chunks(chunk).zip(costs.chunks_mut(chunk)) {
            s.spawn(move || {
                for ((_, g), o) in cs.iter().zip(out.iter_mut()) {
                    *o = objective(g, cfg);
                }
            });
        }
    });
    costs
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::joint::Bounds;
    use crate::plant::PlantParams;
    use crate::trajectory::Trajectory;

    /// The tuning experiment (nominal plant, Group 1, the tuning seed 7), `seconds` long.
    fn experiment(seconds: f64) -> SimConfig {
        SimConfig::new(
            PlantParams::nominal(),
            Trajectory::Group1,
            seconds,
            7,
            Bounds::PAPER,
        )
    }

    fn metrics(rmse_deg: f64, e_m_deg: f64, violations: u32) -> JointMetrics {
        JointMetrics {
            e_m_deg,
            t_s_s: 1.0,
            rmse_deg,
            band_deg: 0.2,
            violations,
            violation_time_s: 0.1 * f64::from(violations),
            max_abs_u_bar: 2.0,
            recovery_s: None,
            pulse_max_dev_deg: None,
        }
    }

    #[test]
    fn cost_is_rmse_a_tenth_of_e_m_and_one_per_violation_over_fe_and_aa() {
        // PS does not count, however bad.
        let m = [
            metrics(0.5, 2.0, 1),
            metrics(0.25, 1.0, 0),
            metrics(100.0, 50.0, 7),
        ];
        assert_eq!(cost(&m), (0.5 + 0.2 + 1.0) + (0.25 + 0.1));
        assert_eq!(cost(&[metrics(0.0, 0.0, 0); 3]), 0.0);
        let mut bad = m;
        bad[0].rmse_deg = f64::NAN;
        assert_eq!(cost(&bad), f64::INFINITY);
        let mut bad = m;
        bad[1].e_m_deg = f64::INFINITY;
        assert_eq!(cost(&bad), f64::INFINITY);
        let mut bad = m;
        bad[2].rmse_deg = f64::NAN;
        assert_eq!(cost(&bad), cost(&m), "PS is left out, NaN or not");
    }

    #[test]
    fn evaluate_adds_the_experiment_and_the_robustness_run() {
        // 35 s: past the robustness run's load step at 30 s.
        let sim = experiment(35.0);
        let g = Gains::tuning_start(ControllerKind::Pid);
        let run_cost = |s: &SimConfig| {
            let mut c = g.build(s.loop_setup());
            cost(&crate::sim::run(s, &mut c).metrics(&s.metrics_config()))
        };
        // docs/tuning.md: the same run with 1.5x the valve dead time, under +0.3 bar on every
        // joint from the start and -0.3 bar from 30 s on.
        let mut robust = sim.clone();
        robust.plant.valve.delay_s *= 1.5;
        robust.disturbance = Disturbance::Step {
            at_s: 30.0,
            before_bar: 0.3,
            after_bar: -0.3,
        };
        let (nominal, perturbed) = (run_cost(&sim), run_cost(&robust));
        assert!(nominal.is_finite() && perturbed.is_finite());
        assert_ne!(nominal, perturbed, "the robustness run is another run");
        assert_eq!(evaluate(&g, &sim), nominal + perturbed);
        // Parameters that fail validation are not run.
        let Gains::Pid(mut p) = g else { unreachable!() };
        p.kp[1] = -1.0;
        assert_eq!(evaluate(&Gains::Pid(p), &sim), f64::INFINITY);
    }

    #[test]
    fn tune_spends_its_budget_keeps_the_best_and_does_not_depend_on_the_threads() {
        let base = Gains::tuning_start(ControllerKind::Pid);
        let cfg = |threads| TuneConfig {
            sim: experiment(12.0),
            population: Vec::new(),
            statistic: Statistic::Median,
            budget: 7, // the start, a generation of 4, one of 2
            seed: 3,
            threads,
        };
        let mut calls = Vec::new();
        let r = tune(&base, &cfg(2), |n, best| calls.push((n, best)));
        assert_eq!(r.evaluations, 7);
        let ns: Vec<usize> = calls.iter().map(|c| c.0).collect();
        assert_eq!(
            ns,
            [1, 5, 7],
            "progress after the start and each generation"
        );
        assert!(calls.windows(2).all(|w| w[1].1 <= w[0].1), "{calls:?}");
        // The start is the base's own point, and what is reported is what the gains cost.
        let start = decode(&base, &encode(&base));
        assert_eq!(r.start_cost, evaluate(&start, &cfg(2).sim));
        assert_eq!(calls[0].1, r.start_cost);
        assert_eq!(r.cost, evaluate(&r.gains, &cfg(2).sim));
        assert_eq!(r.cost, calls[2].1);
        assert!(r.cost <= r.start_cost);
        // Deterministic, and the same on one thread as on several (docs/tuning.md).
        let one = tune(&base, &cfg(1), |_, _| {});
        assert_eq!(one.gains, r.gains);
        assert_eq!(one.cost, r.cost);
        // A budget of one evaluates the start only.
        let r1 = tune(
            &base,
            &TuneConfig {
                budget: 1,
                ..cfg(2)
            },
            |_, _| {},
        );
        assert_eq!((r1.evaluations, &r1.gains), (1, &start));
        assert_eq!(r1.cost, r.start_cost);
    }

    #[test]
    fn encode_decode_round_trips_inside_the_ranges() {
        for k in ControllerKind::ALL {
            let g = Gains::default_for(k);
            let x = encode(&g);
            assert_eq!(x.len(), space(k).len());
            let back = decode(&g, &x);
            for (i, d) in space(k).iter().enumerate() {
                let v = get(&g, i).clamp(d.lo, d.hi);
                assert!(
                    (get(&back, i) - v).abs() <= 1e-9 * v.abs(),
                    "{k:?} {}: {} vs {v}",
                    d.name,
                    get(&back, i)
                );
            }
        }
    }

    #[test]
    fn set_keeps_the_surface_continuous() {
        let mut g = Gains::default_for(ControllerKind::DlfnnNtsmc);
        set(&mut g, 0, 3.3);
        let Gains::DlfnnNtsmc(p) = &g else {
            unreachable!()
        };
        assert!((p.surface.a_hat - p.surface.continuous_a_hat()).abs() < 1e-15);
    }

    #[test]
    fn a_population_objective_is_the_statistic_of_the_members_costs() {
        let g = Gains::default_for(ControllerKind::Pid);
        let members: Vec<SimConfig> = (0..3)
            .map(|i| {
                let mut s = experiment(6.0);
                s.plant.valve.delay_s *= 1.0 + 0.5 * i as f64;
                s.seed += i as u64;
                s
            })
            .collect();
        let mut costs: Vec<f64> = members.iter().map(|m| run_cost(&g, m)).collect();
        costs.sort_by(f64::total_cmp);
        assert!(costs[0] < costs[2]);
        let cfg = |statistic| TuneConfig {
            sim: experiment(6.0),
            population: members.clone(),
            statistic,
            budget: 1,
            seed: 1,
            threads: 1,
        };
        assert_eq!(objective(&g, &cfg(Statistic::Median)), costs[1]);
        let p90 = costs[1] + 0.8 * (costs[2] - costs[1]);
        assert!((objective(&g, &cfg(Statistic::P90)) - p90).abs() < 1e-12);
        let single = TuneConfig {
            population: Vec::new(),
            ..cfg(Statistic::P90)
        };
        assert_eq!(objective(&g, &single), evaluate(&g, &single.sim));
    }
}
