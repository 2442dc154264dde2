//! The command line. Subcommand names, flags and JSON fields are a contract (issue 2).

use crate::experiment::{
    ControllerArg, ExperimentArgs, PatientArg, PlantArg, Run, Scored, TUNING_SEED, gains_for,
    load_gains, run_one, score_one,
};
use crate::report;
use carpal_control::controllers::{ControllerKind, GainPreset, Gains};
use carpal_control::gains::{JointGainReport, check_params};
use carpal_control::patient::{PatientParams, PatientPreset};
use carpal_control::plant::Preset;
use carpal_control::population::StudySpec;
use carpal_control::torque_sensor::{self, TorqueFit};
use carpal_control::trajectory::Trajectory;
use carpal_control::tune::{Statistic, TuneConfig, tune};
use carpal_control::{Bounds, Joint};
use clap::{Parser, Subcommand};
use serde::Serialize;
use std::path::PathBuf;

/// Carpal: pneumatic-muscle wrist rehabilitation — controller, simulator and session server.
#[derive(Parser, Debug)]
#[command(name = "carpal", version, about)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// Subcommands.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run the session server: REST/WebSocket API, control thread, SQLite or PostgreSQL history.
    Serve(crate::serve::ServeArgs),
    /// Back up a database while the server runs: SQLite's `VACUUM INTO` a new file, or
    /// `pg_dump --format=custom` of a PostgreSQL one (docs/operations.md).
    Backup {
        /// The database, as `serve --db` names it.
        #[arg(long, env = "CARPAL_DB", default_value = "carpal.db")]
        db: std::path::PathBuf,
        /// The backup file to write (it must not exist).
        #[arg(long, value_name = "FILE")]
        to: std::path::PathBuf,
    },
    /// Make a database from a backup: a new SQLite file, or an empty PostgreSQL database; then
    /// apply this version's migrations.
    Restore {
        /// The backup file.
        #[arg(long, value_name = "FILE")]
        from: std::path::PathBuf,
        /// The database to make, as `serve --db` names it.
        #[arg(long)]
        db: std::path::PathBuf,
    },
    /// Serve the simulated robot over a pseudo-terminal with the bridge's serial protocol
    /// (faults on request: see docs/device-protocol.md).
    Devsim {
        /// Create a pty and print its path.
        #[arg(long, conflicts_with = "port")]
        pty: bool,
        /// Create a pty and a symlink to it at PATH (which survives `disappear`/`reappear`).
        #[arg(long, value_name = "PATH")]
        port: Option<PathBuf>,
        /// Seed of the simulated robot's sensor noise.
        #[arg(long, default_value_t = crate::serve::SIM_SEED)]
        seed: u64,
    },
    /// Run one controller on the simulated robot and report the paper's metrics.
    Simulate {
        /// The controller.
        #[arg(long, value_enum)]
        controller: ControllerArg,
        /// The experiment.
        #[command(flatten)]
        exp: ExperimentArgs,
        /// Controller parameters (TOML, as `carpal tune` saves them); default: tuned defaults.
        #[arg(long, value_name = "FILE")]
        gains: Option<PathBuf>,
        /// Print one JSON object instead of the text summary.
        #[arg(long)]
        json: bool,
        /// Write the full-rate trace (t, θd, θ, e1, e2, u, D̂ per joint) as CSV.
        #[arg(long, value_name = "FILE")]
        csv: Option<PathBuf>,
        /// Draw tracking, errors with bounds and control input as SVG.
        #[arg(long, value_name = "FILE.svg")]
        plot: Option<PathBuf>,
    },
    /// Run every controller on the same experiment; print a table like the paper's.
    Compare {
        /// The experiment.
        #[command(flatten)]
        exp: ExperimentArgs,
        /// Parameters for one controller (repeatable, one file per controller).
        #[arg(long, value_name = "FILE")]
        gains: Vec<PathBuf>,
        /// Print JSON (one report per controller) instead of the table.
        #[arg(long)]
        json: bool,
        /// Score e1 on the simulation's true angle instead of the IMU's (no sensor floor).
        #[arg(long)]
        true_angle: bool,
        /// Draw every controller into one SVG figure.
        #[arg(long, value_name = "FILE.svg")]
        plot: Option<PathBuf>,
    },
    /// A population study: N plants (and patients) sampled around their presets, every
    /// controller on each; medians, 90th percentiles, bootstrap intervals and paired win rates
    /// (docs/robustness.md). `merge` combines the shards of a study.
    Robustness(crate::robustness::RobustnessArgs),
    /// The disturbance estimators read as a patient-torque sensor: T̂ from D̂ against the
    /// simulated patient's true torque (docs/robustness.md).
    TorqueEstimate {
        /// The experiment; it needs --patient or --patient-file.
        #[command(flatten)]
        exp: ExperimentArgs,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// The fair tuning procedure (docs/tuning.md) on Group 1; prints and saves the gains.
    Tune {
        /// The controller.
        #[arg(long, value_enum)]
        controller: ControllerArg,
        /// Number of closed-loop evaluations.
        #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(1..=100_000))]
        budget: u64,
        /// Simulated plant preset.
        #[arg(long, value_enum, default_value = "nominal")]
        plant: PlantArg,
        /// A simulated patient in the tuning runs.
        #[arg(long, value_enum)]
        patient: Option<PatientArg>,
        /// A patient parameter file (TOML, as `carpal patient` prints it) instead of a preset.
        #[arg(long, value_name = "FILE", conflicts_with = "patient")]
        patient_file: Option<PathBuf>,
        /// Robust tuning: minimise a statistic of the cost over this many plants (and
        /// patients) sampled around the presets, the same members for every controller.
        #[arg(long, value_parser = clap::value_parser!(u64).range(1..=10_000))]
        population: Option<u64>,
        /// The statistic robust tuning minimises.
        #[arg(long, value_enum, default_value = "median", requires = "population")]
        statistic: StatisticArg,
        /// Relative spread of the population's parameters.
        #[arg(long, default_value_t = 0.3, requires = "population")]
        spread: f64,
        /// Seed of the search (the plant uses the tuning seed).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Start from these parameters instead of the documented starting point.
        #[arg(long, value_name = "FILE")]
        gains: Option<PathBuf>,
        /// Where to save the gains (TOML); default `gains-<controller>.toml`.
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
    },
    /// Benchmarks of this machine.
    Bench {
        /// Which benchmark.
        #[command(subcommand)]
        what: BenchCommand,
    },
    /// Print a plant preset as a parameter file (TOML) to edit and pass as --plant-file.
    Plant {
        /// The preset.
        #[arg(long, value_enum, default_value = "nominal")]
        preset: PlantArg,
    },
    /// Print a simulated patient preset as a parameter file (TOML), or with --json also its
    /// true passive and active ranges (docs/patient.md).
    Patient {
        /// The preset.
        #[arg(long, value_enum)]
        preset: PatientArg,
        /// Print JSON: the parameters, `passive_range_deg` and `active_range_deg` by joint.
        #[arg(long)]
        json: bool,
    },
    /// Check DLFNN-NTSMC parameters against the paper's conditions (eqs 35, 38) and bounds
    /// (eqs 39-40).
    Gains {
        /// Which parameter set.
        #[arg(long, value_enum, default_value = "default")]
        preset: PresetArg,
        /// Check this gains file instead of a preset.
        #[arg(long, value_name = "FILE", conflicts_with = "preset")]
        gains: Option<PathBuf>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
        /// Print the parameter set as a gains file (TOML) instead of checking it; with
        /// --controller, any controller's preset.
        #[arg(long, conflicts_with = "json")]
        toml: bool,
        /// The controller whose preset --toml prints.
        #[arg(long, value_enum, default_value = "dlfnn-ntsmc", requires = "toml")]
        controller: ControllerArg,
    },
}

/// `carpal bench …`.
#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// Run the control loop's timing and work (simulated robot) at 1 kHz and report wake-up latency
    /// p50/p99/p99.9/max and overruns, beside a plain tokio::time::interval loop.
    Rt {
        /// Length of each of the two loops (s).
        #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=3600))]
        seconds: u64,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Time the serial link to a bridge (or `carpal devsim`): GET_DIAG round trips, then the
    /// 1 kHz loop's wake-up latency and the share of periods with fresh data. Prints JSON.
    Serial {
        /// The port.
        #[arg(long)]
        port: String,
        /// Round trips to time.
        #[arg(long, default_value_t = 2000)]
        round_trips: usize,
        /// Length of the 1 kHz run (s).
        #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=3600))]
        seconds: u64,
    },
}

/// The population statistic of `tune --population`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum StatisticArg {
    /// The median cost.
    Median,
    /// The 90th-percentile cost.
    P90,
}

/// A parameter preset on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PresetArg {
    /// The paper's Group 1 values.
    Paper,
    /// The tuned defaults.
    Default,
}

/// A small runtime for the database commands.
fn store_runtime() -> Result<tokio::runtime::Runtime, String> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the async runtime: {e}"))
}

/// Run the parsed command.
pub fn run(cli: Cli) -> Result<(), String> {
    match cli.command {
        Command::Devsim { pty, port, seed } => {
            if !pty && port.is_none() {
                return Err("devsim needs --pty or --port PATH".into());
            }
            crate::device::emulator::run(port.as_deref(), seed)
        }
        Command::Backup { db, to } => {
            let done = store_runtime()?.block_on(crate::store::backup::backup(&db, &to))?;
            println!("{done}");
            Ok(())
        }
        Command::Restore { from, db } => {
            let done = store_runtime()?.block_on(crate::store::backup::restore(&from, &db))?;
            println!("{done}");
            Ok(())
        }
        Command::Serve(args) => tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .build()
            .map_err(|e| format!("cannot start the async runtime: {e}"))?
            .block_on(crate::serve::serve(args)),
        Command::Simulate {
            controller,
            exp,
            gains,
            json,
            csv,
            plot,
        } => simulate(controller.into(), &exp, gains, json, csv, plot),
        Command::Compare {
            exp,
            gains,
            json,
            true_angle,
            plot,
        } => compare(&exp, &gains, json, true_angle, plot),
        Command::Robustness(args) => crate::robustness::run(args),
        Command::TorqueEstimate { exp, json } => torque_cmd(&exp, json),
        Command::Tune {
            controller,
            budget,
            plant,
            patient,
            patient_file,
            population,
            statistic,
            spread,
            seed,
            gains,
            out,
        } => tune_cmd(
            controller.into(),
            budget as usize,
            TuneTarget {
                plant,
                patient: match (patient_file, patient) {
                    (Some(path), _) => Some((
                        format!("--patient-file {}", path.display()),
                        crate::experiment::load_patient(&path)?,
                    )),
                    (None, Some(p)) => {
                        let p = PatientPreset::from(p);
                        Some((format!("--patient {}", p.name()), p.params()))
                    }
                    (None, None) => None,
                },
                population: population.map(|n| (n as usize, statistic, spread)),
            },
            seed,
            gains,
            out,
        ),
        Command::Gains {
            preset,
            gains,
            toml: true,
            controller,
            ..
        } => {
            let g = match gains {
                Some(p) => load_gains(&p)?,
                None => Gains::preset(controller.into(), gain_preset(preset)),
            };
            let text = toml::to_string(&g).map_err(|e| format!("cannot encode the gains: {e}"))?;
            print!("{text}");
            Ok(())
        }
        Command::Gains {
            preset,
            gains,
            json,
            ..
        } => gains_cmd(preset, gains, json),
        Command::Bench {
            what: BenchCommand::Rt { seconds, json },
        } => {
            let r = crate::rt::bench::run(seconds)?;
            if json {
                println!("{}", to_json(&r)?);
            } else {
                print!("{}", crate::rt::bench::text(&r));
            }
            Ok(())
        }
        Command::Bench {
            what:
                BenchCommand::Serial {
                    port,
                    round_trips,
                    seconds,
                },
        } => {
            let plant = carpal_control::plant::PlantParams::nominal();
            let cfg = crate::device::serial::SerialConfig::new(
                &port,
                plant.p0_bar(),
                plant.valve.p_max_bar,
            );
            let r = crate::device::serial::bench(cfg, round_trips, seconds)?;
            println!("{}", to_json(&r)?);
            Ok(())
        }
        Command::Patient { preset, json } => patient_cmd(preset.into(), json),
        Command::Plant { preset } => {
            let p = Preset::from(preset);
            let text = toml::to_string(&p.params())
                .map_err(|e| format!("cannot encode the plant: {e}"))?;
            print!(
                "# carpal plant --preset {} (docs/plant.md)\n{text}",
                p.name()
            );
            Ok(())
        }
    }
}

/// `[min, max]` per joint, keyed by joint name.
#[derive(Serialize)]
#[allow(non_snake_case)]
struct RangeByJoint {
    FE: [f64; 2],
    AA: [f64; 2],
    PS: [f64; 2],
}

impl From<[[f64; 2]; 3]> for RangeByJoint {
    fn from([fe, aa, ps]: [[f64; 2]; 3]) -> Self {
        RangeByJoint {
            FE: fe,
            AA: aa,
            PS: ps,
        }
    }
}

/// `carpal patient --json`: the preset's name, its parameters and its true ranges.
#[derive(Serialize)]
struct PatientReport {
    preset: &'static str,
    #[serde(flatten)]
    params: PatientParams,
    passive_range_deg: RangeByJoint,
    active_range_deg: RangeByJoint,
}

fn patient_cmd(preset: PatientPreset, json: bool) -> Result<(), String> {
    let params = preset.params();
    if json {
        let rep = PatientReport {
            preset: preset.name(),
            params,
            passive_range_deg: params.passive_range_deg().into(),
            active_range_deg: params.active_range_deg().into(),
        };
        println!("{}", to_json(&rep)?);
    } else {
        let text =
            toml::to_string(&params).map_err(|e| format!("cannot encode the patient: {e}"))?;
        print!(
            "# carpal patient --preset {} (docs/patient.md)\n{text}",
            preset.name()
        );
    }
    Ok(())
}

fn simulate(
    kind: ControllerKind,
    exp: &ExperimentArgs,
    gains: Option<PathBuf>,
    json: bool,
    csv: Option<PathBuf>,
    plot: Option<PathBuf>,
) -> Result<(), String> {
    let g = match gains {
        Some(path) => {
            let g = load_gains(&path)?;
            if g.kind() != kind {
                return Err(format!(
                    "gains file {} is for {}, not {}",
                    path.display(),
                    g.kind().name(),
                    kind.name()
                ));
            }
            g
        }
        None => Gains::default_for(kind),
    };
    let sim = exp.sim_config()?;
    // The trace is kept only when a file needs it: an hour's trace is 700 MB.
    let scored = if csv.is_some() || plot.is_some() {
        let run = run_one(&sim, &g)?;
        if let Some(path) = &csv {
            report::write_csv(path, &run.trace)?;
        }
        if let Some(path) = &plot {
            let title = format!(
                "Group {} — {} on the {} plant",
                exp.group,
                kind.title(),
                exp.plant_name()
            );
            report::write_svg(path, &title, &sim, &[&run])?;
        }
        run.scored(&sim, false)
    } else {
        score_one(&sim, &g, false)?
    };
    let rep = scored.report(exp, &sim);
    if json {
        println!("{}", to_json(&rep)?);
    } else {
        println!(
            "{} on group {} ({} plant, {} s, seed {}): {} steps",
            kind.title(),
            exp.group,
            rep.plant,
            rep.duration_s,
            rep.seed,
            rep.steps
        );
        for j in Joint::ALL {
            let m = &scored.metrics[j.index()];
            println!(
                "  {}: e_m {:.3} deg, t_s {:.3} s, RMSE {:.4} deg, band {:.3} deg, violations {}, max|u| {:.3} bar",
                j.name(),
                m.e_m_deg,
                m.t_s_s,
                m.rmse_deg,
                m.band_deg,
                m.violations,
                m.max_abs_u_bar
            );
        }
    }
    Ok(())
}

fn compare(
    exp: &ExperimentArgs,
    gains: &[PathBuf],
    json: bool,
    true_angle: bool,
    plot: Option<PathBuf>,
) -> Result<(), String> {
    let files = gains
        .iter()
        .map(|p| load_gains(p))
        .collect::<Result<Vec<_>, _>>()?;
    let sim = exp.sim_config()?;
    // Traces only for the figure; the table's metrics are computed online.
    let scored: Vec<Scored> = if let Some(path) = &plot {
        let runs = ControllerKind::ALL
            .iter()
            .map(|&k| run_one(&sim, &gains_for(k, &files)))
            .collect::<Result<Vec<Run>, _>>()?;
        let title = format!(
            "Group {} — every controller on the {} plant (seed {})",
            exp.group,
            exp.plant_name(),
            exp.seed
        );
        let refs: Vec<&Run> = runs.iter().collect();
        report::write_svg(path, &title, &sim, &refs)?;
        runs.iter().map(|r| r.scored(&sim, true_angle)).collect()
    } else {
        ControllerKind::ALL
            .iter()
            .map(|&k| score_one(&sim, &gains_for(k, &files), true_angle))
            .collect::<Result<_, _>>()?
    };
    if json {
        let reps: Vec<_> = scored.iter().map(|r| r.report(exp, &sim)).collect();
        println!("{}", to_json(&reps)?);
    } else {
        println!(
            "Group {} — {} plant, {} s, seed {}; bounds θ̄ = {}°, θ̄v = {}°/s on the {}; e1 from the {}",
            exp.group,
            exp.plant_name(),
            exp.duration_s,
            exp.seed,
            exp.theta_max_deg,
            exp.theta_v_max_deg_s,
            match exp.bound_target {
                crate::experiment::TargetArg::Error => "tracking errors",
                crate::experiment::TargetArg::State => "joint state",
            },
            if true_angle { "true angle" } else { "IMU" }
        );
        print!("{}", report::table(exp.group, &scored));
    }
    Ok(())
}

/// What `carpal tune` tunes on.
struct TuneTarget {
    plant: PlantArg,
    /// The patient's flag (`--patient NAME` or `--patient-file FILE`) and parameters.
    patient: Option<(String, PatientParams)>,
    /// Members, statistic and spread of a robust tuning.
    population: Option<(usize, StatisticArg, f64)>,
}

fn tune_cmd(
    kind: ControllerKind,
    budget: usize,
    target: TuneTarget,
    seed: u64,
    start: Option<PathBuf>,
    out: Option<PathBuf>,
) -> Result<(), String> {
    let base = match start {
        Some(p) => load_gains(&p)?,
        None => Gains::tuning_start(kind),
    };
    if base.kind() != kind {
        return Err(format!(
            "the starting gains are for {}, not {}",
            base.kind().name(),
            kind.name()
        ));
    }
    let plant = target.plant;
    let patient = target.patient.as_ref().map(|(_, p)| *p);
    let mut sim = carpal_control::sim::SimConfig::new(
        Preset::from(plant).params(),
        Trajectory::Group1,
        60.0,
        TUNING_SEED,
        Bounds::PAPER,
    );
    if let Some(p) = patient {
        sim = sim.with_patient(p);
    }
    let (population, statistic) = match target.population {
        None => (Vec::new(), Statistic::Median),
        Some((members, statistic, spread)) => {
            if !(spread.is_finite() && (0.0..1.0).contains(&spread)) {
                return Err(format!("--spread must be in [0, 1), got {spread}"));
            }
            let spec = StudySpec {
                label: format!(
                    "tuning population around the {} plant",
                    Preset::from(plant).name()
                ),
                plant: Preset::from(plant).params(),
                patient,
                trajectory: Trajectory::Group1,
                duration_s: 60.0,
                bounds: Bounds::PAPER,
                members,
                seed: TUNING_SEED,
                spread,
                gains: vec![base.clone()],
            };
            spec.validate()?;
            let sims = (0..members)
                .map(|i| spec.member(i))
                .collect::<Result<Vec<_>, _>>()?;
            let statistic = match statistic {
                StatisticArg::Median => Statistic::Median,
                StatisticArg::P90 => Statistic::P90,
            };
            (sims, statistic)
        }
    };
    let cfg = TuneConfig {
        sim,
        population,
        statistic,
        budget,
        seed,
        threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let on = match target.population {
        Some((n, s, spread)) => format!(
            "the {} cost over {n} plants ± {:.0} % around the {} plant",
            match s {
                StatisticArg::Median => "median",
                StatisticArg::P90 => "90th-percentile",
            },
            spread * 100.0,
            Preset::from(plant).name()
        ),
        None => format!("the {} plant", Preset::from(plant).name()),
    };
    let out = out.unwrap_or_else(|| PathBuf::from(format!("gains-{}.toml", kind.name())));
    eprintln!(
        "tuning {} on group 1 ({on}{}, seed {}), budget {budget} evaluations",
        kind.title(),
        target
            .patient
            .as_ref()
            .map_or(String::new(), |(flag, _)| format!(", {flag}")),
        TUNING_SEED
    );
    let mut last_report = 0;
    let r = tune(&base, &cfg, |n, c| {
        if n == 1 || n >= last_report + 20 || n == budget {
            eprintln!("  {n:>5}/{budget} evaluations, best cost {c:.4}");
            last_report = n;
        }
    });
    let text = toml::to_string(&r.gains).map_err(|e| format!("cannot encode the gains: {e}"))?;
    let mut flags = format!("--plant {}", Preset::from(plant).name());
    if let Some((flag, _)) = &target.patient {
        flags += &format!(" {flag}");
    }
    if let Some((n, s, spread)) = target.population {
        flags += &format!(
            " --population {n} --statistic {} --spread {spread}",
            match s {
                StatisticArg::Median => "median",
                StatisticArg::P90 => "p90",
            }
        );
    }
    let header = format!(
        "# carpal tune --controller {} --budget {budget} {flags} --seed {seed}\n# cost {:.4} (start {:.4}); see docs/tuning.md\n",
        kind.name(),
        r.cost,
        r.start_cost
    );
    std::fs::write(&out, format!("{header}{text}"))
        .map_err(|e| format!("cannot write {}: {e}", out.display()))?;
    print!("{header}{text}");
    eprintln!("saved {}", out.display());
    Ok(())
}

/// `carpal torque-estimate`: every controller that estimates a disturbance, read as a torque
/// sensor on the experiment's patient.
fn torque_cmd(exp: &ExperimentArgs, json: bool) -> Result<(), String> {
    let sim = exp.sim_config()?;
    if sim.patient.is_none() {
        return Err("torque-estimate needs --patient PRESET or --patient-file FILE".into());
    }
    #[derive(Serialize)]
    struct Row {
        controller: &'static str,
        joints: crate::model::ByJoint<TorqueFit>,
    }
    let rows = [
        ControllerKind::DlfnnNtsmc,
        ControllerKind::DoIsmc,
        ControllerKind::RbfnnSmc,
    ]
    .iter()
    .map(|&k| {
        let f = torque_sensor::fit(&torque_sensor::traces(&sim, &Gains::default_for(k))?);
        Ok(Row {
            controller: k.name(),
            joints: f.into(),
        })
    })
    .collect::<Result<Vec<_>, String>>()?;
    if json {
        println!("{}", to_json(&rows)?);
        return Ok(());
    }
    println!(
        "T̂ = J·(D̂ − D̂ of an empty run) against the patient's torque; group {}, {} plant, patient {}, {} s, scored from {} s",
        exp.group,
        exp.plant_name(),
        exp.patient_name().unwrap_or_default(),
        exp.duration_s,
        torque_sensor::SCORE_FROM_S
    );
    println!(
        "{:<14}{:>4}{:>8}{:>12}{:>12}{:>9}{:>9}",
        "", "", "corr", "RMS err", "true RMS", "lag", "corr@lag"
    );
    println!(
        "{:<14}{:>4}{:>8}{:>12}{:>12}{:>9}{:>9}",
        "", "", "", "[N·m]", "[N·m]", "[s]", ""
    );
    for r in &rows {
        let title = ControllerKind::parse(r.controller).map_or(r.controller, |k| k.title());
        for (name, f) in [("FE", &r.joints.FE), ("AA", &r.joints.AA)] {
            println!(
                "{title:<14}{name:>4}{:>8.3}{:>12.4}{:>12.4}{:>9.3}{:>9.3}",
                f.correlation, f.rms_error_nm, f.true_rms_nm, f.lag_s, f.correlation_at_lag
            );
        }
    }
    Ok(())
}

#[derive(Serialize)]
#[allow(non_snake_case)]
struct GainsReport {
    preset: String,
    /// What T1 and T2 are (and are not): the paper's errata, one line.
    note: &'static str,
    alpha: f64,
    beta: f64,
    l_deg: f64,
    joints: GainsByJoint,
}

#[derive(Serialize)]
#[allow(non_snake_case)]
struct GainsByJoint {
    FE: JointGainReport,
    AA: JointGainReport,
    PS: JointGainReport,
}

fn gains_cmd(preset: PresetArg, file: Option<PathBuf>, json: bool) -> Result<(), String> {
    let (name, g) = match file {
        Some(p) => (p.display().to_string(), load_gains(&p)?),
        None => {
            let pr = gain_preset(preset);
            let name = match preset {
                PresetArg::Paper => "paper",
                PresetArg::Default => "default",
            };
            (
                name.to_owned(),
                Gains::preset(ControllerKind::DlfnnNtsmc, pr),
            )
        }
    };
    let Gains::DlfnnNtsmc(p) = g else {
        return Err(format!(
            "the parameter check is for dlfnn-ntsmc gains; {name} holds {} gains",
            g.kind().name()
        ));
    };
    let per: [JointGainReport; 3] = check_params(&p);
    let [fe, aa, ps] = per;
    let rep = GainsReport {
        preset: name,
        note: T_NOTE,
        alpha: p.surface.alpha,
        beta: p.surface.beta,
        l_deg: p.surface.l_deg,
        joints: GainsByJoint {
            FE: fe,
            AA: aa,
            PS: ps,
        },
    };
    if json {
        println!("{}", to_json(&rep)?);
        return Ok(());
    }
    println!(
        "DLFNN-NTSMC parameters '{}': α = {}, β = {}, l = {} deg",
        rep.preset, rep.alpha, rep.beta, rep.l_deg
    );
    for (j, r) in Joint::ALL.iter().zip(per) {
        println!(
            "  {}: eq 35 residual {:+.3e} ({}), eq 38 residual {:+.3e} ({}), T1 = {:.4} s, T2 = {:.4} s (as printed, not bounds*); 1<α<2: {}, β>1: {}, l>0: {}, gains > 0: {}",
            j.name(),
            r.continuity_residual,
            if r.continuous {
                "continuous"
            } else {
                "NOT continuous"
            },
            r.differentiability_residual,
            if r.differentiable {
                "differentiable"
            } else {
                "not differentiable"
            },
            r.t1_s,
            r.t2_s,
            yes(r.alpha_ok),
            yes(r.beta_ok),
            yes(r.l_ok),
            yes(r.gains_positive)
        );
    }
    println!("  * {T_NOTE}");
    Ok(())
}

/// Beside T1 and T2 in `carpal gains` (text and JSON `note`).
const T_NOTE: &str = "T1 (eq 39) and T2 (eq 40) are computed as printed but are not fixed-time bounds (docs/paper-errata.md): eqs 45/49 need k3·tanh|s| >= |D~|, which fails near s = 0, so s only reaches a neighbourhood |s| <= artanh(D0/k3) (practical convergence); eqs 54/57 take e1·tanh(e1) = |e1| (tanh as sgn), so inside |e1| <= l the decay is exponential and T_B, hence T2, bounds nothing";

fn gain_preset(p: PresetArg) -> GainPreset {
    match p {
        PresetArg::Paper => GainPreset::Paper,
        PresetArg::Default => GainPreset::Default,
    }
}

fn yes(b: bool) -> &'static str {
    if b { "yes" } else { "NO" }
}

fn to_json<T: Serialize>(v: &T) -> Result<String, String> {
    serde_json::to_string_pretty(v).map_err(|e| format!("cannot encode JSON: {e}"))
}
