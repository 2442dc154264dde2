//! Assessments (issue 13): passive range of motion, active range of motion and resistance to
//! passive movement, run by the control thread like a session (the same supervisor, e-stop in
//! every state, samples recorded) with a program of `carpal_control::assessment` in place of a
//! trajectory. An assessment is not a session: it is not scheduled and `GET /sessions` does not
//! list it; it shares the sessions table and its id with the session records, so its samples
//! export (`GET /sessions/{id}/samples.csv`) and its live view are a session's, and it appears
//! in the patient's history with its `kind`.

use super::AppState;
use super::auth::CurrentUser;
use super::error::{ApiError, ApiJson, ApiResult, Id, Problem};
use super::patients::find as find_patient;
use super::permissions::{Allowed, EditPatients, StartMotion, StopSessions};
use super::sessions::{Launch, Page, Paging};
use crate::device::PatientTask;
use crate::model::{
    HARDWARE_THETA_MAX_DEG, HARDWARE_THETA_V_MAX_DEG_S, Kind, PerJointF64, PerJointRange,
    SafeRange, SessionBounds, Status,
};
use crate::rt::control::{Motion, Run};
use crate::rt::supervisor::SupervisorLimits;
use crate::session::plan;
use crate::store::patients::Patient;
use crate::store::sessions::{Filter, NewSession, Session};
use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use carpal_control::assessment::{AssessmentConfig, AssessmentKind, Program};
use carpal_control::controllers::{ControllerKind, Gains};
use carpal_control::plant::PlantParams;
use carpal_control::{JOINTS, Joint, PerJoint};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

/// The longest an assessment may take (s).
pub const MAX_DURATION_S: f64 = 3600.0;
/// The slowest speed limit (θ̄v, deg/s) an assessment can work within.
pub const MIN_SPEED_DEG_S: f64 = 1.0;

/// Which assessment.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum Which {
    /// Passive range of motion: the relaxed wrist moved slowly out until it resists.
    PassiveRom,
    /// Active range of motion: the robot transparent, the patient moves.
    ActiveRom,
    /// Resistance to passive movement at several speeds (spasticity).
    Resistance,
}

impl Which {
    fn program(self) -> AssessmentKind {
        match self {
            Which::PassiveRom => AssessmentKind::PassiveRom,
            Which::ActiveRom => AssessmentKind::ActiveRom,
            Which::Resistance => AssessmentKind::Resistance,
        }
    }

    fn kind(self) -> Kind {
        match self {
            Which::PassiveRom => Kind::PassiveRom,
            Which::ActiveRom => Kind::ActiveRom,
            Which::Resistance => Kind::Resistance,
        }
    }
}

/// An assessment to run now; absent settings take their defaults (docs/assessments.md).
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NewAssessment {
    /// Which assessment.
    pub kind: Which,
    /// The joints to assess, by name (default all three).
    pub joints: Option<Vec<String>>,
    /// Passive ROM: a stroke ends when the resisting torque reaches this (N·m, in (0, 5];
    /// default 0.2).
    pub threshold_nm: Option<f64>,
    /// Passive ROM: stroke speed (deg/s, in (0, 10]; default 5).
    pub passive_speed_deg_s: Option<f64>,
    /// Repeats per direction (and speed), 1-10 (default 3).
    pub repeats: Option<usize>,
    /// Resistance: stretch speeds (deg/s; default 10, 30, 60, each capped by θ̄v).
    pub resistance_speeds_deg_s: Option<Vec<f64>>,
    /// Resistance: the passive range the stretches stay within 80 % of (default: the
    /// patient's last completed passive-ROM result).
    pub passive_range_deg: Option<PerJointRange>,
    /// The suggested range is the measured one less this on each side (deg, ≥ 0; default 5).
    pub margin_deg: Option<f64>,
    /// Active ROM: how long the patient has (s, in (0, 600]; default 20).
    pub active_duration_s: Option<f64>,
    /// On which robot (`GET /robots`): the robot of the node asked, which runs it now; may be
    /// left out when there is one.
    pub robot: Option<String>,
}

/// An assessment's record.
#[derive(Serialize, ToSchema)]
pub struct Assessment {
    /// Its id (shared with the session records: its samples are at
    /// `GET /sessions/{id}/samples.csv`).
    pub id: i64,
    /// Whose.
    pub patient_id: i64,
    /// On which robot (`null` for a record from before robots were named).
    pub robot: Option<String>,
    /// Which assessment.
    pub kind: Kind,
    /// `running`, then `completed`, `stopped` (a stop or an e-stop; see `reason`), `faulted`
    /// or `interrupted`; `cancelled` if the robot refused to start it.
    pub status: Status,
    /// Why it ended so, if not completed.
    pub reason: Option<String>,
    /// The program's configuration, defaults filled in, with `start_deg`: the posture
    /// (FE, AA, PS, deg) it started from, where every stroke starts and ends.
    #[schema(value_type = Object)]
    pub config: serde_json::Value,
    /// Started (RFC 3339).
    pub started_at: Option<String>,
    /// Ended (RFC 3339).
    pub ended_at: Option<String>,
    /// Once ended: `rom_deg` and `suggested_range_deg` per joint ([min, max] deg, null where
    /// not measured), `complete` (false after an abort: partial), and per joint the whole
    /// result (`joints`: ends, spreads, torques, what limited each end, resistance per speed,
    /// `spasticity_index_nm_per_deg_s`, `catch_angle_deg`). docs/assessments.md.
    #[schema(value_type = Option<Object>)]
    pub result: Option<serde_json::Value>,
    /// Samples stored.
    pub samples: i64,
    /// Samples lost.
    pub dropped_samples: i64,
    /// When its suggested range was accepted as the patient's safe range.
    pub accepted_at: Option<String>,
    /// Who accepted it.
    pub accepted_by: Option<i64>,
}

impl From<Session> for Assessment {
    fn from(s: Session) -> Self {
        Assessment {
            id: s.id,
            patient_id: s.patient_id,
            robot: s.robot,
            kind: s.kind,
            status: s.status,
            reason: s.reason,
            config: s.assessment.unwrap_or_default(),
            started_at: s.started_at,
            ended_at: s.ended_at,
            result: s.result,
            samples: s.samples,
            dropped_samples: s.dropped_samples,
            accepted_at: s.accepted_at,
            accepted_by: s.accepted_by,
        }
    }
}

/// The controller an assessment's program tracks with, and its loop set-up: DLFNN-NTSMC's
/// tuned defaults under the paper's error bounds (the program's 2° stall lag lies inside the
/// 5° bound; docs/assessments.md).
fn controller() -> (Gains, carpal_control::joint::LoopSetup) {
    (
        Gains::default_for(ControllerKind::DlfnnNtsmc),
        plan::loop_setup(&SessionBounds::paper()),
    )
}

/// The configuration of `body` for `patient`: held to the hardware's range (an assessment
/// measures the range, so it cannot be held to the one on record) and the patient's speed
/// limit, or the hardware's without one.
async fn config(
    state: &AppState,
    patient: &Patient,
    body: NewAssessment,
) -> ApiResult<AssessmentConfig> {
    let speeds = patient
        .limits
        .map_or([HARDWARE_THETA_V_MAX_DEG_S; JOINTS], |l| {
            l.theta_v_max_deg_s.to_array()
        });
    // A speed limit near 0 makes every protocol endless, its calibration run included
    // (schemathesis: a patient with θ̄v of 5e-324 deg/s gave an infinite length, then a 507).
    if let Some(j) = Joint::ALL
        .into_iter()
        .find(|j| speeds[j.index()] < MIN_SPEED_DEG_S)
    {
        return Err(ApiError::Conflict(format!(
            "{}'s speed limit on {} ({} deg/s) is below the {MIN_SPEED_DEG_S} deg/s an \
             assessment needs",
            patient.code,
            j.name(),
            speeds[j.index()]
        )));
    }
    let mut c = AssessmentConfig::new(
        body.kind.program(),
        HARDWARE_THETA_MAX_DEG.map(|t| [-t, t]),
        speeds,
    );
    if let Some(names) = &body.joints {
        let mut joints = [false; JOINTS];
        for n in names {
            let j = Joint::ALL
                .into_iter()
                .find(|j| j.name() == n)
                .ok_or_else(|| {
                    ApiError::Invalid(format!("joints: unknown joint {n:?}; known: FE, AA, PS"))
                })?;
            joints[j.index()] = true;
        }
        c.joints = joints;
    }
    if let Some(x) = body.threshold_nm {
        c.threshold_nm = x;
    }
    if let Some(x) = body.passive_speed_deg_s {
        c.passive_speed_deg_s = x;
    }
    if let Some(x) = body.repeats {
        c.repeats = x;
    }
    if let Some(x) = body.resistance_speeds_deg_s {
        c.resistance_speeds_deg_s = x;
    }
    if let Some(x) = body.margin_deg {
        c.margin_deg = x;
    }
    if let Some(x) = body.active_duration_s {
        c.active_duration_s = x;
    }
    if body.kind == Which::Resistance {
        c.passive_range_deg = Some(match body.passive_range_deg {
            Some(r) => r.to_array(),
            None => last_passive_range(state, patient, &c.joints).await?,
        });
    } else if body.passive_range_deg.is_some() {
        return Err(ApiError::Invalid(
            "passive_range_deg is for a resistance assessment only".into(),
        ));
    }
    c.validate().map_err(ApiError::Invalid)?;
    // As for θ̄v: a crawl makes the protocol (and its calibration run) endless.
    let slowest = c
        .resistance_speeds_deg_s
        .iter()
        .copied()
        .fold(c.passive_speed_deg_s, f64::min);
    if slowest < MIN_SPEED_DEG_S {
        return Err(ApiError::Invalid(format!(
            "passive_speed_deg_s and resistance_speeds_deg_s must be at least \
             {MIN_SPEED_DEG_S} deg/s, got {slowest}"
        )));
    }
    Ok(c)
}

/// The passive range of the patient's newest completed passive-ROM assessment, for the joints
/// asked (the others take the hardware's range, unused).
async fn last_passive_range(
    state: &AppState,
    patient: &Patient,
    joints: &[bool; JOINTS],
) -> ApiResult<PerJoint<[f64; 2]>> {
    let f = Filter {
        patient_id: Some(patient.id),
        status: Some(Status::Completed),
        limit: 500,
        offset: 0,
        assessments: Some(true),
        ..Filter::default()
    };
    let (items, _) = state.store.sessions(&f).await?;
    let last = items.iter().find(|s| s.kind == Kind::PassiveRom);
    let missing = |j: Joint| {
        ApiError::Conflict(format!(
            "{} has no measured passive range on {}: run a passive-rom assessment first, or give \
             passive_range_deg",
            patient.code,
            j.name()
        ))
    };
    let mut out = HARDWARE_THETA_MAX_DEG.map(|t| [-t, t]);
    for j in Joint::ALL {
        if !joints[j.index()] {
            continue;
        }
        let rom = last
            .and_then(|s| s.result.as_ref())
            .and_then(|r| r["rom_deg"][j.name()].as_array())
            .and_then(|a| Some([a.first()?.as_f64()?, a.get(1)?.as_f64()?]))
            .ok_or_else(|| missing(j))?;
        out[j.index()] = rom;
    }
    Ok(out)
}

/// Run an assessment now: answers 201 once the robot is armed and the program running.
#[utoipa::path(post, path = "/patients/{id}/assessments", tag = "assessments", request_body = NewAssessment,
    params(("id" = i64, Path, description = "The patient's id")),
    responses((status = 201, body = Assessment), (status = 403, body = Problem), (status = 404, body = Problem),
              (status = 409, body = Problem), (status = 422, body = Problem), (status = 503, body = Problem),
              (status = 507, body = Problem)))]
pub async fn create(
    State(state): State<AppState>,
    me: Allowed<StartMotion>,
    Id(id): Id,
    ApiJson(body): ApiJson<NewAssessment>,
) -> ApiResult<(StatusCode, Json<Assessment>)> {
    let patient = find_patient(&state, id).await?;
    let which = body.kind;
    let robot = super::robots::resolve(&state, body.robot.as_deref(), "robot").await?;
    if robot != state.node.robot {
        let at = state
            .store
            .robot(&robot)
            .await?
            .map(|r| r.url)
            .unwrap_or_default();
        return Err(ApiError::Conflict(format!(
            "an assessment runs at once on its robot: ask robot {robot}'s node ({at}); this \
             node drives {}",
            state.node.robot
        )));
    }
    let cfg = config(&state, &patient, body).await?;
    if state.robot.status().session_id.is_some() {
        return Err(ApiError::Conflict(
            "a session or assessment is running; one runs at a time".into(),
        ));
    }
    super::sessions::storage_takes(&state)?;
    // The program starts from the posture it is built at: the wrist at rest.
    state.robot.wait_for_rest().await;
    let start_deg = state.robot.status().theta_deg;
    let (gains, setup) = controller();
    let built = {
        let (cfg, gains) = (cfg.clone(), gains.clone());
        // The empty-handle calibration runs the protocol once on the model: off the runtime.
        tokio::task::spawn_blocking(move || {
            Program::new(&cfg, &PlantParams::nominal(), &gains, setup, start_deg)
        })
        .await
        .map_err(|e| ApiError::Internal(format!("the program's calibration failed: {e}")))?
    };
    let program =
        built.map_err(|e| ApiError::Conflict(format!("the assessment cannot start here: {e}")))?;
    let duration_s = program.duration_bound_s();
    // A backstop: no protocol may run for hours.
    if !(duration_s.is_finite() && duration_s <= MAX_DURATION_S) {
        return Err(ApiError::Conflict(format!(
            "the assessment would take up to {duration_s:.0} s, more than {MAX_DURATION_S} s: \
             the patient's speed limit ({:?} deg/s) is too low for it",
            cfg.speed_limit_deg_s
        )));
    }
    state
        .store
        .check_space(duration_s)
        .map_err(ApiError::InsufficientStorage)?;
    let mut config = serde_json::to_value(&cfg).unwrap_or_default();
    // Where it started: every stroke starts and ends there, and the truths depend on it.
    config["start_deg"] = serde_json::json!(start_deg);
    let params = plan::params_of(&gains);
    let record = state
        .store
        .create_assessment(
            &NewSession {
                patient_id: patient.id,
                robot,
                trajectory: serde_json::Value::Null,
                exercises: None,
                controller: gains.kind().name().to_owned(),
                params,
                duration_s,
                bounds: SessionBounds::paper(),
                scheduled_for: crate::store::now(),
                created_by: me.user.id,
            },
            which.kind(),
            &config,
        )
        .await?;
    let aid = record.id;
    let run = Box::new(Run {
        id: aid,
        controller: gains.build(setup),
        motion: Motion::Assessment(Box::new(program)),
        // The program says when it is done; this is a backstop a little beyond its bound.
        periods: ((duration_s + 10.0) * 1000.0).ceil() as u64,
        limits: SupervisorLimits::new(cfg.hardware_range_deg, cfg.speed_limit_deg_s),
        disturbance: carpal_control::trajectory::Disturbance::None,
        task: match which {
            Which::ActiveRom => PatientTask::ReachLimits,
            _ => PatientTask::Relaxed,
        },
    });
    let launch = Launch {
        id: aid,
        refused: Status::Cancelled,
        user: me.user.id,
        action: "assess",
        target: format!("assessment:{aid}"),
        detail: Some(which.kind().as_str()),
    };
    if !launch.go(&state, run, None).await? {
        return Err(ApiError::Conflict(format!(
            "assessment {aid} was taken by another request"
        )));
    }
    Ok((StatusCode::CREATED, Json(find(&state, aid).await?)))
}

/// The assessment `id`, or 404.
async fn find(state: &AppState, id: i64) -> ApiResult<Assessment> {
    let s = state
        .store
        .session(id)
        .await?
        .filter(|s| s.kind != Kind::Exercise)
        .ok_or_else(|| ApiError::NotFound(format!("no assessment {id}")))?;
    let mut a = Assessment::from(s);
    if a.status == Status::Running {
        a.samples = state.store.sample_count(id).await?;
        if let Some((status, reason)) = state.robot.storage.unrecorded_end(id) {
            a.status = status;
            a.reason = reason;
        }
    }
    Ok(a)
}

/// One assessment: status while it runs, and its result once it ended.
#[utoipa::path(get, path = "/assessments/{id}", tag = "assessments", params(("id" = i64, Path, description = "The id")),
    responses((status = 200, body = Assessment), (status = 404, body = Problem)))]
pub async fn get(
    State(state): State<AppState>,
    _me: CurrentUser,
    Id(id): Id,
) -> ApiResult<Json<Assessment>> {
    Ok(Json(find(&state, id).await?))
}

/// Paging of a patient's assessments.
#[derive(Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct AssessmentQuery {
    /// Page size (1-500, default 50).
    #[param(minimum = 1, maximum = 500)]
    pub limit: Option<i64>,
    /// Page start (default 0).
    #[param(minimum = 0)]
    pub offset: Option<i64>,
}

/// A patient's assessments, newest first.
#[utoipa::path(get, path = "/patients/{id}/assessments", tag = "assessments",
    params(("id" = i64, Path, description = "The patient's id"), AssessmentQuery),
    responses((status = 200, body = Page<Assessment>), (status = 404, body = Problem), (status = 422, body = Problem)))]
pub async fn list(
    State(state): State<AppState>,
    _me: CurrentUser,
    Id(id): Id,
    super::error::ApiQuery(q): super::error::ApiQuery<AssessmentQuery>,
) -> ApiResult<Json<Page<Assessment>>> {
    find_patient(&state, id).await?;
    let p = Paging::new(q.limit, q.offset)?;
    let f = Filter {
        patient_id: Some(id),
        limit: p.limit,
        offset: p.offset,
        assessments: Some(true),
        ..Filter::default()
    };
    let (items, total) = state.store.sessions(&f).await?;
    Ok(Json(p.page(
        items.into_iter().map(Assessment::from).collect(),
        total,
    )))
}

/// Stop a running assessment: the robot to its safe state; it ends `stopped` with the part it
/// measured (`result.complete` false).
#[utoipa::path(post, path = "/assessments/{id}/stop", tag = "assessments", params(("id" = i64, Path, description = "The id")),
    responses((status = 200, body = Assessment), (status = 403, body = Problem), (status = 404, body = Problem),
              (status = 409, body = Problem), (status = 503, body = Problem)))]
pub async fn stop(
    State(state): State<AppState>,
    me: Allowed<StopSessions>,
    Id(id): Id,
) -> ApiResult<Json<Assessment>> {
    let a = find(&state, id).await?;
    if a.status != Status::Running {
        return Err(ApiError::Conflict(format!(
            "assessment {id} is {}, not running",
            a.status.as_str()
        )));
    }
    if let Some(r) = a.robot.as_deref().filter(|r| *r != state.node.robot) {
        return Err(ApiError::Conflict(format!(
            "assessment {id} runs on robot {r}: stop it at that robot's node (GET /robots); \
             this node drives {}",
            state.node.robot
        )));
    }
    super::sessions::stop_running(&state, me.user.id, id, &format!("assessment:{id}")).await?;
    Ok(Json(find(&state, id).await?))
}

/// What a therapist accepts: the suggestion as it is (empty body), or edited.
#[derive(Deserialize, ToSchema, Default)]
#[serde(deny_unknown_fields)]
pub struct Accept {
    /// The range to take instead of the suggestion (deg), per joint.
    pub range_deg: Option<PerJointRange>,
    /// θ̄v per joint (deg/s); default the patient's current one (required when they have
    /// none).
    pub theta_v_max_deg_s: Option<PerJointF64>,
}

/// Accept a completed assessment's suggested range (or an edit of it) as the patient's safe
/// range: recorded in the range history as `assessment:{id}`. Joints without a suggestion
/// keep the patient's current range.
#[utoipa::path(post, path = "/assessments/{id}/accept", tag = "assessments", request_body = Accept,
    params(("id" = i64, Path, description = "The id")),
    responses((status = 200, body = Patient), (status = 403, body = Problem), (status = 404, body = Problem),
              (status = 409, body = Problem), (status = 422, body = Problem)))]
pub async fn accept(
    State(state): State<AppState>,
    me: Allowed<EditPatients>,
    Id(id): Id,
    ApiJson(body): ApiJson<Accept>,
) -> ApiResult<Json<Patient>> {
    let a = find(&state, id).await?;
    if a.status != Status::Completed {
        return Err(ApiError::Conflict(format!(
            "assessment {id} is {}: only a completed assessment's range can be accepted",
            a.status.as_str()
        )));
    }
    if a.accepted_at.is_some() {
        return Err(ApiError::Conflict(format!(
            "assessment {id} was accepted already"
        )));
    }
    let mut patient = find_patient(&state, a.patient_id).await?;
    let current = patient.limits;
    let suggested = a.result.as_ref().map(|r| r["suggested_range_deg"].clone());
    let mut range = [[0.0; 2]; JOINTS];
    for j in Joint::ALL {
        let i = j.index();
        let pick = body
            .range_deg
            .map(|r| r.to_array()[i])
            .or_else(|| {
                let s = suggested.as_ref()?.get(j.name())?.as_array()?;
                Some([s.first()?.as_f64()?, s.get(1)?.as_f64()?])
            })
            .or_else(|| current.map(|c| c.range_deg.to_array()[i]));
        range[i] = pick.ok_or_else(|| {
            ApiError::Conflict(format!(
                "assessment {id} suggests no range on {} and {} has none: give range_deg",
                j.name(),
                patient.code
            ))
        })?;
    }
    let speeds = body
        .theta_v_max_deg_s
        .or(current.map(|c| c.theta_v_max_deg_s))
        .ok_or_else(|| {
            ApiError::Invalid(format!(
                "{} has no speed limit yet: give theta_v_max_deg_s",
                patient.code
            ))
        })?;
    let limits = SafeRange {
        range_deg: PerJointRange::from_array(range),
        theta_v_max_deg_s: speeds,
    };
    limits.validate().map_err(ApiError::Invalid)?;
    patient.limits = Some(limits);
    match state
        .store
        .update_patient_accepting(&patient, me.user.id, &format!("assessment:{id}"), Some(id))
        .await?
    {
        Some((p, true)) => Ok(Json(p)),
        Some((_, false)) => Err(ApiError::Conflict(format!(
            "assessment {id} was accepted already"
        ))),
        None => Err(ApiError::NotFound(format!("no patient {}", a.patient_id))),
    }
}
