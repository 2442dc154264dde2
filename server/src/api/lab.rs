//! The controller lab: `carpal compare` on the simulated robot, from the API. It runs closed-loop
//! simulations off the control thread and never moves the robot.

use super::AppState;
use super::error::{ApiError, ApiJson, ApiResult, Problem};
use super::permissions::{Allowed, CompareControllers};
use crate::experiment::{DEFAULT_SEED, run_one};
use crate::model::{ByJoint, SessionBounds};
use crate::session::plan;
use axum::Json;
use axum::extract::State;
use carpal_control::PerJoint;
use carpal_control::metrics::JointMetrics;
use carpal_control::plant::Preset;
use carpal_control::sim::{SimConfig, Trace};
use carpal_control::trajectory::Trajectory;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use utoipa::ToSchema;

/// Longest comparison run (s): four controllers of 120 s take about half a second.
pub const MAX_DURATION_S: f64 = 120.0;
/// Plot columns, least and most.
pub const COLUMNS_RANGE: (usize, usize) = (50, 2000);

/// A comparison to run.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CompareRequest {
    /// The paper's trajectory group, 1-3 (Groups 2 and 3 carry the d_L pulse).
    pub group: u8,
    /// Simulated plant preset: `nominal` (default), `ideal` or `clinical` (docs/plant.md).
    pub plant: Option<String>,
    /// Length of each run (s), 1-120, default 60.
    pub duration_s: Option<f64>,
    /// Seed of the plant's sensor noise; default 2026, as `carpal compare`.
    pub seed: Option<u64>,
    /// Constraint bounds; default the paper's (5 deg, 10 deg/s on the tracking errors).
    pub bounds: Option<SessionBounds>,
    /// Which controllers, in order, each at most once; default all four.
    pub controllers: Option<Vec<String>>,
    /// Parameters per controller name, as `GET /controllers` shows them; default the tuned ones.
    #[schema(value_type = Option<Object>)]
    pub params: Option<BTreeMap<String, serde_json::Value>>,
    /// Plot columns (min and max of each, so twice as many points), 50-2000, default 600.
    pub columns: Option<usize>,
}

/// One joint of one run, decimated for plotting: per column its min and max, in time order.
#[derive(Serialize, ToSchema)]
pub struct JointPlot {
    /// θ (deg), measured.
    pub theta_deg: Vec<f32>,
    /// e1 = θ − θd (deg), measured.
    pub e1_deg: Vec<f32>,
    /// u = ΔP (bar).
    pub u_bar: Vec<f32>,
}

/// One controller's run.
#[derive(Serialize, ToSchema)]
pub struct CompareRun {
    /// Controller name.
    pub controller: &'static str,
    /// Display name.
    pub title: &'static str,
    /// The paper's table metrics per joint, as `carpal compare --json`.
    #[schema(value_type = Object)]
    pub joints: ByJoint<JointMetrics>,
    /// Periods in which a constraint term acted.
    pub constraint_hits: usize,
    /// The plot columns.
    pub plot: ByJoint<JointPlot>,
}

/// The comparison.
#[derive(Serialize, ToSchema)]
pub struct CompareReport {
    /// Trajectory group.
    pub group: u8,
    /// Plant preset.
    pub plant: &'static str,
    /// Length of each run (s).
    pub duration_s: f64,
    /// Control periods per run.
    pub steps: usize,
    /// Seed.
    pub seed: u64,
    /// The bounds every controller ran with.
    pub bounds: SessionBounds,
    /// Time of each plot point (s), shared by every run.
    pub t_s: Vec<f32>,
    /// θd per joint at each plot point (deg).
    pub theta_d_deg: ByJoint<Vec<f32>>,
    /// The runs, in the requested order.
    pub runs: Vec<CompareRun>,
    /// Wall time the simulations took (ms).
    pub elapsed_ms: f64,
}

/// What was asked, checked.
struct Plan {
    group: u8,
    sim: SimConfig,
    plant: &'static str,
    bounds: SessionBounds,
    gains: Vec<carpal_control::controllers::Gains>,
    columns: usize,
}

fn plan_of(req: CompareRequest) -> Result<Plan, String> {
    let trajectory = Trajectory::group(req.group)
        .ok_or_else(|| format!("group must be 1, 2 or 3, got {}", req.group))?;
    let plant_name = req.plant.as_deref().unwrap_or("nominal");
    let preset = Preset::parse(plant_name).ok_or_else(|| {
        let known: Vec<&str> = Preset::ALL.iter().map(|p| p.name()).collect();
        format!("unknown plant {plant_name:?}; known: {}", known.join(", "))
    })?;
    let duration_s = req.duration_s.unwrap_or(60.0);
    if !(duration_s.is_finite() && (1.0..=MAX_DURATION_S).contains(&duration_s)) {
        return Err(format!(
            "duration_s must be 1-{MAX_DURATION_S} s, got {duration_s}"
        ));
    }
    let bounds = req.bounds.unwrap_or_else(SessionBounds::paper);
    // A simulation has no patient: the bounds are held to the hardware's range only.
    bounds.validate(&crate::model::SafeRange::hardware())?;
    let columns = req.columns.unwrap_or(600);
    let (lo, hi) = COLUMNS_RANGE;
    if !(lo..=hi).contains(&columns) {
        return Err(format!("columns must be {lo}-{hi}, got {columns}"));
    }
    let names = req.controllers.unwrap_or_else(|| {
        carpal_control::controllers::ControllerKind::ALL
            .iter()
            .map(|k| k.name().to_owned())
            .collect()
    });
    if names.is_empty() {
        return Err("controllers must name at least one controller".into());
    }
    let mut params = req.params.unwrap_or_default();
    let mut gains = Vec::with_capacity(names.len());
    for (i, name) in names.iter().enumerate() {
        if names[..i].contains(name) {
            return Err(format!("controllers names {name:?} twice"));
        }
        gains.push(plan::gains(name, params.remove(name).as_ref())?);
    }
    if let Some(extra) = params.keys().next() {
        return Err(format!(
            "params given for {extra:?}, which is not among the controllers to run"
        ));
    }
    let sim = SimConfig::new(
        preset.params(),
        trajectory,
        duration_s,
        req.seed.unwrap_or(DEFAULT_SEED),
        bounds.to_bounds(),
    );
    // The same check a run makes, before any run starts.
    let setup = sim.loop_setup();
    for g in &gains {
        g.validate_for(&setup)?;
    }
    Ok(Plan {
        group: req.group,
        sim,
        plant: preset.name(),
        bounds,
        gains,
        columns,
    })
}

/// Min and max of `x` over `columns` equal runs of samples, each pair in the order the two
/// occur, so a plot of the pairs shows every excursion of the full-rate signal.
pub fn min_max_columns(x: &[f64], columns: usize) -> Vec<f32> {
    let per = x.len().div_ceil(columns.max(1)).max(1);
    let mut out = Vec::with_capacity(2 * x.len().div_ceil(per));
    for chunk in x.chunks(per) {
        let (mut lo, mut hi) = (0, 0);
        for (i, v) in chunk.iter().enumerate() {
            if v < &chunk[lo] {
                lo = i;
            }
            if v > &chunk[hi] {
                hi = i;
            }
        }
        let (a, b) = if lo <= hi { (lo, hi) } else { (hi, lo) };
        out.extend([chunk[a] as f32, chunk[b] as f32]);
    }
    out
}

/// The time of each point of [`min_max_columns`]: a column's first and last sample.
fn column_times(n: usize, dt_s: f64, columns: usize) -> Vec<f32> {
    let per = n.div_ceil(columns.max(1)).max(1);
    (0..n)
        .step_by(per)
        .flat_map(|k| {
            let last = (k + per).min(n) - 1;
            [(k as f64 * dt_s) as f32, (last as f64 * dt_s) as f32]
        })
        .collect()
}

fn joint_plot(trace: &Trace, j: usize, columns: usize) -> JointPlot {
    let s = trace.joint(j);
    JointPlot {
        theta_deg: min_max_columns(s.theta_deg, columns),
        e1_deg: min_max_columns(s.e1_deg, columns),
        u_bar: min_max_columns(s.u_bar, columns),
    }
}

fn by_joint<T>(f: impl FnMut(usize) -> T) -> ByJoint<T> {
    let a: PerJoint<T> = std::array::from_fn(f);
    a.into()
}

fn compare(p: Plan) -> Result<CompareReport, String> {
    let started = std::time::Instant::now();
    let mut runs = Vec::with_capacity(p.gains.len());
    let mut reference: Option<(Vec<f32>, ByJoint<Vec<f32>>)> = None;
    for g in &p.gains {
        let run = run_one(&p.sim, g)?;
        let tr = &run.trace;
        reference.get_or_insert_with(|| {
            (
                column_times(tr.len(), tr.dt_s, p.columns),
                by_joint(|j| min_max_columns(tr.joint(j).theta_d_deg, p.columns)),
            )
        });
        runs.push(CompareRun {
            controller: run.kind.name(),
            title: run.kind.title(),
            joints: run.metrics.into(),
            constraint_hits: tr.constraint_hits,
            plot: by_joint(|j| joint_plot(tr, j, p.columns)),
        });
    }
    let (t_s, theta_d_deg) = reference.ok_or("no controller to run")?;
    Ok(CompareReport {
        group: p.group,
        plant: p.plant,
        duration_s: p.sim.duration_s,
        steps: p.sim.steps(),
        seed: p.sim.seed,
        bounds: p.bounds,
        t_s,
        theta_d_deg,
        runs,
        elapsed_ms: started.elapsed().as_secs_f64() * 1e3,
    })
}

/// Run controllers side by side on the simulated robot (`carpal compare`): every one on the same
/// trajectory, plant, seed and bounds. The robot does not move; one comparison runs at a time
/// and others wait for it.
#[utoipa::path(post, path = "/compare", tag = "lab", request_body = CompareRequest,
    responses((status = 200, body = CompareReport), (status = 403, body = Problem),
        (status = 422, body = Problem), (status = 503, body = Problem)))]
pub async fn compare_controllers(
    State(state): State<AppState>,
    _me: Allowed<CompareControllers>,
    ApiJson(req): ApiJson<CompareRequest>,
) -> ApiResult<Json<CompareReport>> {
    let plan = plan_of(req).map_err(ApiError::Invalid)?;
    let _turn = state
        .lab
        .acquire()
        .await
        .map_err(|_| ApiError::Unavailable("the server is shutting down".into()))?;
    let report = tokio::task::spawn_blocking(move || compare(plan))
        .await
        .map_err(|e| ApiError::Internal(format!("comparison panicked: {e}")))?
        .map_err(ApiError::Invalid)?;
    Ok(Json(report))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn columns_keep_every_excursion_in_time_order() {
        let x: Vec<f64> = (0..10).map(|k| [0.0, 5.0, -3.0, 1.0, 2.0][k % 5]).collect();
        // Columns of 5: max 5 at 1 comes before min -3 at 2.
        assert_eq!(min_max_columns(&x, 2), vec![5.0, -3.0, 5.0, -3.0]);
        // A rising column gives min then max; a last short column its own pair.
        assert_eq!(
            min_max_columns(&[1.0, 2.0, 3.0], 2),
            vec![1.0, 2.0, 3.0, 3.0]
        );
        assert_eq!(column_times(3, 0.5, 2), vec![0.0, 0.5, 1.0, 1.0]);
        assert!(min_max_columns(&[], 10).is_empty());
    }

    fn req(json: serde_json::Value) -> Result<Plan, String> {
        plan_of(serde_json::from_value(json).map_err(|e| e.to_string())?)
    }

    #[test]
    fn a_plan_refuses_what_it_cannot_run() {
        for (body, needle) in [
            (serde_json::json!({"group": 4}), "group"),
            (serde_json::json!({"group": 1, "plant": "rough"}), "plant"),
            (
                serde_json::json!({"group": 1, "duration_s": 0.5}),
                "duration_s",
            ),
            (
                serde_json::json!({"group": 1, "duration_s": 121}),
                "duration_s",
            ),
            (serde_json::json!({"group": 1, "columns": 10}), "columns"),
            (
                serde_json::json!({"group": 1, "controllers": []}),
                "at least one",
            ),
            (
                serde_json::json!({"group": 1, "controllers": ["pid", "pid"]}),
                "twice",
            ),
            (
                serde_json::json!({"group": 1, "controllers": ["lqr"]}),
                "unknown controller",
            ),
            (
                serde_json::json!({"group": 1, "controllers": ["pid"], "params": {"do-ismc": {}}}),
                "not among",
            ),
            (
                serde_json::json!({"group": 1, "controllers": ["pid"], "params": {"pid": {"kp": 1}}}),
                "bad params for pid",
            ),
        ] {
            let e = req(body.clone())
                .err()
                .unwrap_or_else(|| panic!("{body} passed"));
            assert!(e.contains(needle), "{body}: {e}");
        }
        let p = req(serde_json::json!({"group": 2})).unwrap();
        assert_eq!(p.gains.len(), 4);
        assert_eq!(
            (p.sim.duration_s, p.sim.seed, p.columns),
            (60.0, DEFAULT_SEED, 600)
        );
    }

    /// The lab's runs are the CLI's: the same metrics as `run_one` on the same experiment.
    #[test]
    fn a_comparison_reports_what_the_runs_measure() {
        let p = req(serde_json::json!({
            "group": 1, "duration_s": 2, "controllers": ["pid", "dlfnn-ntsmc"], "columns": 50
        }))
        .unwrap();
        let sim = p.sim.clone();
        let r = compare(p).unwrap();
        assert_eq!(r.steps, 2000);
        assert_eq!(r.t_s.len(), 100);
        assert_eq!(r.theta_d_deg.FE.len(), 100);
        let names: Vec<_> = r.runs.iter().map(|x| x.controller).collect();
        assert_eq!(names, ["pid", "dlfnn-ntsmc"]);
        let direct = run_one(&sim, &plan::gains("dlfnn-ntsmc", None).unwrap()).unwrap();
        assert_eq!(r.runs[1].joints.AA, direct.metrics[1]);
        assert_eq!(r.runs[1].plot.AA.e1_deg.len(), 100);
        // The plotted extremes are the trace's.
        let max = direct
            .trace
            .joint(1)
            .e1_deg
            .iter()
            .fold(f64::MIN, |m, &v| m.max(v));
        let plotted = r.runs[1]
            .plot
            .AA
            .e1_deg
            .iter()
            .fold(f32::MIN, |m, &v| m.max(v));
        assert_eq!(plotted, max as f32);
    }
}
