//! An offline experiment from command-line arguments, and its JSON report.

use crate::model::ByJoint;
use carpal_control::controllers::{ControllerKind, Gains};
use carpal_control::metrics::JointMetrics;
use carpal_control::patient::{PatientParams, PatientPreset};
use carpal_control::plant::{PlantParams, Preset};
use carpal_control::sim::{SimConfig, Trace, run, run_summary};
use carpal_control::trajectory::Trajectory;
use carpal_control::{BoundTarget, Bounds, JOINTS, PerJoint};
use clap::Args;
use serde::Serialize;
use std::path::Path;

/// The seed every report uses unless told otherwise.
pub const DEFAULT_SEED: u64 = 2026;
/// The seed the tuning procedure uses (different from the reporting seed).
pub const TUNING_SEED: u64 = 7;
/// Longest offline run (s).
pub const MAX_DURATION_S: f64 = 3600.0;
/// Most control periods an offline run may have: an hour at 1 kHz. The trace keeps 24
/// signals of every period (192 bytes), so this bounds it at 691 MB; a plant file's shorter
/// dt_s must come with a shorter --duration.
pub const MAX_STEPS: usize = 3_600_000;

/// Plant preset on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PlantArg {
    /// No non-idealities.
    Ideal,
    /// Every non-ideality at its nominal size.
    Nominal,
    /// The non-idealities at the size published for small pneumatic muscles, and a
    /// mis-calibrated M*.
    Clinical,
}

impl From<PlantArg> for Preset {
    fn from(p: PlantArg) -> Self {
        match p {
            PlantArg::Ideal => Preset::Ideal,
            PlantArg::Nominal => Preset::Nominal,
            PlantArg::Clinical => Preset::Clinical,
        }
    }
}

/// Patient preset on the command line (docs/patient.md).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PatientArg {
    /// A relaxed healthy wrist, cooperating gently.
    Healthy,
    /// Mild post-stroke: stiffer, less extension, mild spasticity, weaker, fatigues.
    StrokeMild,
    /// Spastic post-stroke: flexed at rest, little extension, a reflex with a catch.
    StrokeSpastic,
    /// Parkinsonian: rigid, 5 Hz rest tremor, no voluntary torque.
    Parkinsonian,
}

impl From<PatientArg> for PatientPreset {
    fn from(p: PatientArg) -> Self {
        match p {
            PatientArg::Healthy => PatientPreset::Healthy,
            PatientArg::StrokeMild => PatientPreset::StrokeMild,
            PatientArg::StrokeSpastic => PatientPreset::StrokeSpastic,
            PatientArg::Parkinsonian => PatientPreset::Parkinsonian,
        }
    }
}

/// What the bounds constrain.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TargetArg {
    /// The joint state (θ, θ̇).
    State,
    /// The tracking errors (e1, e2).
    Error,
}

/// A controller name on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ControllerArg {
    /// DLFNN-NTSMC, the paper's controller.
    DlfnnNtsmc,
    /// RBFNN-SMC.
    RbfnnSmc,
    /// DO-ISMC.
    DoIsmc,
    /// PID.
    Pid,
}

impl From<ControllerArg> for ControllerKind {
    fn from(c: ControllerArg) -> Self {
        match c {
            ControllerArg::DlfnnNtsmc => ControllerKind::DlfnnNtsmc,
            ControllerArg::RbfnnSmc => ControllerKind::RbfnnSmc,
            ControllerArg::DoIsmc => ControllerKind::DoIsmc,
            ControllerArg::Pid => ControllerKind::Pid,
        }
    }
}

fn parse_duration(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .parse()
        .map_err(|_| format!("'{s}' is not a number of seconds"))?;
    if !(v.is_finite() && v > 0.0 && v <= MAX_DURATION_S) {
        return Err(format!(
            "the duration must be > 0 and <= {MAX_DURATION_S} s, got {s}"
        ));
    }
    Ok(v)
}

fn parse_bound(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("'{s}' is not a number"))?;
    if !(v.is_finite() && v > 0.0) {
        return Err(format!("a bound must be finite and > 0, got {s}"));
    }
    Ok(v)
}

/// The experiment: trajectory group, plant, length, seed and constraint bounds.
#[derive(Args, Clone, Debug)]
pub struct ExperimentArgs {
    /// Trajectory group of the paper (1: irregular, 2: variable amplitude + d_L, 3: variable
    /// frequency + d_L).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=3))]
    pub group: u8,
    /// Simulated plant preset.
    #[arg(long, value_enum, default_value = "nominal")]
    pub plant: PlantArg,
    /// A plant parameter file (TOML, the fields of `PlantParams`, see docs/plant.md) instead of
    /// the preset.
    #[arg(long, value_name = "FILE", conflicts_with = "plant")]
    pub plant_file: Option<std::path::PathBuf>,
    /// Length of the run (s).
    #[arg(long = "duration", value_parser = parse_duration, default_value = "60", allow_negative_numbers = true)]
    pub duration_s: f64,
    /// Seed of the plant's sensor noise.
    #[arg(long, default_value_t = DEFAULT_SEED)]
    pub seed: u64,
    /// Angle bound θ̄ for every joint (deg).
    #[arg(long = "theta-max-deg", value_parser = parse_bound, default_value = "5", allow_negative_numbers = true)]
    pub theta_max_deg: f64,
    /// Rate bound θ̄v for every joint (deg/s).
    #[arg(long = "theta-v-max-deg-s", value_parser = parse_bound, default_value = "10", allow_negative_numbers = true)]
    pub theta_v_max_deg_s: f64,
    /// What the bounds constrain.
    #[arg(long = "bound-target", value_enum, default_value = "error")]
    pub bound_target: TargetArg,
    /// A simulated patient (docs/patient.md), who replaces the plant's built-in passive wrist.
    #[arg(long, value_enum)]
    pub patient: Option<PatientArg>,
    /// A patient parameter file (TOML, as `carpal patient` prints it) instead of a preset.
    #[arg(long, value_name = "FILE", conflicts_with = "patient")]
    pub patient_file: Option<std::path::PathBuf>,
}

impl ExperimentArgs {
    /// The plant: the preset, or the parameter file.
    pub fn plant_params(&self) -> Result<PlantParams, String> {
        let Some(path) = &self.plant_file else {
            return Ok(Preset::from(self.plant).params());
        };
        let p: PlantParams = read_toml("plant file", path)?;
        p.validate()
            .map_err(|e| format!("plant file {}: {e}", path.display()))?;
        Ok(p)
    }

    /// The patient: the preset, the file, or none.
    pub fn patient_params(&self) -> Result<Option<PatientParams>, String> {
        match (&self.patient_file, self.patient) {
            (Some(path), _) => load_patient(path).map(Some),
            (None, Some(p)) => Ok(Some(PatientPreset::from(p).params())),
            (None, None) => Ok(None),
        }
    }

    /// The patient's name in reports, if there is one.
    pub fn patient_name(&self) -> Option<String> {
        match (&self.patient_file, self.patient) {
            (Some(path), _) => Some(path.display().to_string()),
            (None, Some(p)) => Some(PatientPreset::from(p).name().to_owned()),
            (None, None) => None,
        }
    }

    /// The plant's name in reports.
    pub fn plant_name(&self) -> String {
        match &self.plant_file {
            Some(p) => p.display().to_string(),
            None => Preset::from(self.plant).name().to_owned(),
        }
    }

    /// The closed-loop experiment these arguments describe.
    pub fn sim_config(&self) -> Result<SimConfig, String> {
        let trajectory = Trajectory::group(self.group).expect("clap keeps the group in 1..=3");
        let plant = self.plant_params()?;
        check_steps(self.duration_s, plant.dt_s)?;
        let sim = SimConfig::new(
            plant,
            trajectory,
            self.duration_s,
            self.seed,
            Bounds {
                target: match self.bound_target {
                    TargetArg::State => BoundTarget::State,
                    TargetArg::Error => BoundTarget::Error,
                },
                theta_max_deg: [self.theta_max_deg; JOINTS],
                theta_v_max_deg_s: [self.theta_v_max_deg_s; JOINTS],
            },
        );
        let patient = self.patient_params()?;
        if let Some(p) = &patient {
            p.validate_for_period(sim.plant.dt_s)?;
        }
        Ok(match patient {
            Some(p) => sim.with_patient(p),
            None => sim,
        })
    }
}

/// Refuse a run of more than [`MAX_STEPS`] periods (SimConfig::steps rounds duration/dt the
/// same way), before anything is allocated for it, or of none (which would report zeros).
fn check_steps(duration_s: f64, dt_s: f64) -> Result<(), String> {
    let periods = (duration_s / dt_s).round();
    if periods < 1.0 {
        return Err(format!(
            "--duration {duration_s} s at the plant's dt_s = {dt_s} s is {periods:.0} periods: a run needs at least 1"
        ));
    }
    if periods.is_finite() && periods <= MAX_STEPS as f64 {
        return Ok(());
    }
    Err(format!(
        "--duration {duration_s} s at the plant's dt_s = {dt_s} s is {periods:.0} periods, more than the {MAX_STEPS} a run may have: shorten --duration or lengthen dt_s"
    ))
}

/// Read and parse a TOML file; the error is one line that names the file, the place and the
/// reason ("gains file g.toml does not parse: line 1, column 1: missing field `controller`").
/// toml's own message puts the reason on a later line, after a quote of the source.
fn read_toml<T: serde::de::DeserializeOwned>(what: &str, path: &Path) -> Result<T, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {what} {}: {e}", path.display()))?;
    toml::from_str(&text).map_err(|e| {
        let place = e.span().map_or(String::new(), |span| {
            let before = &text[..span.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
            format!("line {line}, column {column}: ")
        });
        let reason = e.message().trim_end().replace('\n', "; ");
        format!("{what} {} does not parse: {place}{reason}", path.display())
    })
}

/// Read a gains file (TOML, as `carpal tune` writes it) and check its parameters.
pub fn load_gains(path: &Path) -> Result<Gains, String> {
    let g: Gains = read_toml("gains file", path)?;
    g.validate()
        .map_err(|e| format!("gains file {}: {e}", path.display()))?;
    Ok(g)
}

/// Read a patient file (TOML, as `carpal patient` prints it) and check its parameters.
pub fn load_patient(path: &Path) -> Result<PatientParams, String> {
    let p: PatientParams = read_toml("patient file", path)?;
    p.validate()
        .map_err(|e| format!("patient file {}: {e}", path.display()))?;
    Ok(p)
}

/// The gains to use for `kind`: from one of `files` if any is for `kind`, else the default.
pub fn gains_for(kind: ControllerKind, files: &[Gains]) -> Gains {
    files
        .iter()
        .find(|g| g.kind() == kind)
        .cloned()
        .unwrap_or_else(|| Gains::default_for(kind))
}

/// The JSON report of one run (`carpal simulate --json`). Field names are a contract.
#[derive(Clone, Debug, Serialize)]
pub struct RunReport {
    /// Controller name.
    pub controller: &'static str,
    /// Trajectory group.
    pub group: u8,
    /// Plant preset (or parameter file).
    pub plant: String,
    /// Patient preset (or parameter file); null without a patient.
    pub patient: Option<String>,
    /// Length (s).
    pub duration_s: f64,
    /// Control periods run.
    pub steps: usize,
    /// Seed.
    pub seed: u64,
    /// The bounds.
    pub bounds: Bounds,
    /// Per-joint metrics.
    pub joints: ByJoint<JointMetrics>,
}

/// One controller run of an experiment, with its trace.
pub struct Run {
    /// Which controller.
    pub kind: ControllerKind,
    /// The trace.
    pub trace: Trace,
    /// Its metrics.
    pub metrics: PerJoint<JointMetrics>,
}

/// What a report needs of a run: its metrics, not its trace.
#[derive(Clone, Copy, Debug)]
pub struct Scored {
    /// Which controller.
    pub kind: ControllerKind,
    /// Control periods run.
    pub steps: usize,
    /// Its metrics.
    pub metrics: PerJoint<JointMetrics>,
}

/// Build the controller from `gains` and run it on `sim`, recording the trace.
pub fn run_one(sim: &SimConfig, gains: &Gains) -> Result<Run, String> {
    let setup = sim.loop_setup();
    gains.validate_for(&setup)?;
    let mut c = gains.build(setup);
    let trace = run(sim, &mut c);
    let metrics = trace.metrics(&sim.metrics_config());
    Ok(Run {
        kind: gains.kind(),
        trace,
        metrics,
    })
}

/// Build the controller from `gains` and score it on `sim` without keeping a trace (memory
/// independent of the run's length); `true_angle` scores e1 on the true angle.
pub fn score_one(sim: &SimConfig, gains: &Gains, true_angle: bool) -> Result<Scored, String> {
    let setup = sim.loop_setup();
    gains.validate_for(&setup)?;
    let s = run_summary(sim, &mut gains.build(setup));
    Ok(Scored {
        kind: gains.kind(),
        steps: s.steps,
        metrics: if true_angle {
            s.metrics_true
        } else {
            s.metrics
        },
    })
}

impl Run {
    /// The run's score; `true_angle` scores e1 on the true angle.
    pub fn scored(&self, sim: &SimConfig, true_angle: bool) -> Scored {
        Scored {
            kind: self.kind,
            steps: self.trace.len(),
            metrics: if true_angle {
                self.trace.metrics_true(&sim.metrics_config())
            } else {
                self.metrics
            },
        }
    }
}

impl Scored {
    /// The JSON report of this run.
    pub fn report(&self, args: &ExperimentArgs, sim: &SimConfig) -> RunReport {
        RunReport {
            controller: self.kind.name(),
            group: args.group,
            plant: args.plant_name(),
            patient: args.patient_name(),
            duration_s: sim.duration_s,
            steps: self.steps,
            seed: sim.seed,
            bounds: sim.bounds,
            joints: self.metrics.into(),
        }
    }
}
