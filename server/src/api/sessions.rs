//! Sessions: schedule, list, read, reschedule, cancel, start, stop, export.

use super::AppState;
use super::auth::CurrentUser;
use super::error::{ApiError, ApiJson, ApiQuery, ApiResult, Id, Problem};
use super::patients::find as find_patient;
use super::permissions::{
    Allowed, CancelSessions, EditNotes, ExportSamples, RescheduleSessions, ScheduleSessions,
    StartMotion, StopSessions,
};
use crate::model::{SessionBounds, Status};
use crate::rt::control::{Motion, Run, Sample};
use crate::rt::supervisor::SupervisorLimits;
use crate::session::exercise::{ExerciseSpec, PlannedExercise};
use crate::session::plan;
use crate::store::sessions::{Filter, NewSession as StoredSession, Session, SessionNotes};
use axum::Json;
use axum::body::Body;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use carpal_control::controllers::ControllerKind;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use utoipa::{IntoParams, ToSchema};

/// A page of results.
#[derive(Serialize, ToSchema)]
pub struct Page<T> {
    /// This page.
    pub items: Vec<T>,
    /// Matches in all.
    pub total: i64,
    /// Page size.
    pub limit: i64,
    /// Page start.
    pub offset: i64,
}

/// Validated paging.
pub struct Paging {
    /// Page size.
    pub limit: i64,
    /// Page start.
    pub offset: i64,
}

impl Paging {
    /// Defaults 50 and 0; limit 1-500, offset ≥ 0.
    pub fn new(limit: Option<i64>, offset: Option<i64>) -> ApiResult<Paging> {
        let (limit, offset) = (limit.unwrap_or(50), offset.unwrap_or(0));
        if !(1..=500).contains(&limit) {
            return Err(ApiError::Invalid(format!(
                "limit must be 1-500, got {limit}"
            )));
        }
        if offset < 0 {
            return Err(ApiError::Invalid(format!(
                "offset must be >= 0, got {offset}"
            )));
        }
        Ok(Paging { limit, offset })
    }

    /// Wrap a page.
    pub fn page<T>(&self, items: Vec<T>, total: i64) -> Page<T> {
        Page {
            items,
            total,
            limit: self.limit,
            offset: self.offset,
        }
    }
}

/// A session to schedule: from `exercises` (a therapist's way: the trajectory and length
/// follow from them and the patient's range), or from a `trajectory` and `duration_s`.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NewSession {
    /// Whose session.
    pub patient_id: i64,
    /// The exercises, in order (one, or a program of up to 20; `GET /exercises`). Give this
    /// or `trajectory`.
    pub exercises: Option<Vec<ExerciseSpec>>,
    /// A catalogue name (`GET /trajectories`) or a trajectory object. Give this or
    /// `exercises`.
    #[schema(value_type = Option<Object>)]
    pub trajectory: Option<serde_json::Value>,
    /// `dlfnn-ntsmc` (default), `rbfnn-smc`, `do-ismc` or `pid`.
    pub controller: Option<String>,
    /// The controller's parameters (default: its tuned defaults, `GET /controllers`).
    #[schema(value_type = Option<Object>)]
    pub params: Option<serde_json::Value>,
    /// Length (s), 1-1800: required with `trajectory`; with `exercises` it follows from them.
    #[schema(minimum = 1.0, maximum = 1800.0)]
    pub duration_s: Option<f64>,
    /// Constraint bounds (default: on the tracking error, from the patient's range; see
    /// `POST /exercises/plan`).
    pub bounds: Option<SessionBounds>,
    /// When (RFC 3339; default now). More than 5 minutes in the past is refused.
    pub scheduled_for: Option<String>,
    /// For which robot (`GET /robots`); may be left out when there is one.
    pub robot: Option<String>,
}

fn parse_time(what: &str, s: &str) -> ApiResult<String> {
    crate::store::parse_time(s).ok_or_else(|| {
        ApiError::InvalidField(
            what.to_owned(),
            format!("must be an RFC 3339 time, got {s:?}"),
        )
    })
}

/// How far in the past a session may be scheduled (s): a session planned for 10:00 and entered
/// at 10:03 is one about to happen, not a record of the past.
pub const PAST_GRACE_S: i64 = 300;

/// A time to schedule for: RFC 3339, and not more than [`PAST_GRACE_S`] ago.
fn schedule_time(s: &str) -> ApiResult<String> {
    let t = parse_time("scheduled_for", s)?;
    let earliest = crate::store::format_time(
        time::OffsetDateTime::now_utc() - time::Duration::seconds(PAST_GRACE_S),
    );
    if t < earliest {
        return Err(ApiError::InvalidField(
            "scheduled_for".into(),
            format!(
                "{s} is in the past; a session can be scheduled from {} minutes ago on",
                PAST_GRACE_S / 60
            ),
        ));
    }
    Ok(t)
}

/// A session checked against its patient and ready to store (all but who and when).
pub struct Checked {
    trajectory: serde_json::Value,
    exercises: Option<serde_json::Value>,
    controller: String,
    params: serde_json::Value,
    duration_s: f64,
    bounds: SessionBounds,
}

/// Check a session for `patient`: every field as the API documents it, and the trajectory
/// inside the patient's safe range and the bounds. Errors name their field.
pub fn check_session(
    patient: &crate::store::patients::Patient,
    exercises: Option<&[ExerciseSpec]>,
    trajectory: Option<&serde_json::Value>,
    duration_s: Option<f64>,
    controller: Option<&str>,
    params: Option<&serde_json::Value>,
    bounds: Option<SessionBounds>,
) -> ApiResult<Checked> {
    let range = patient
        .range()
        .map_err(|e| ApiError::InvalidField("patient_id".into(), e))?;
    let field = |f: &str| {
        let f = f.to_owned();
        move |e: String| ApiError::InvalidField(f.clone(), e)
    };
    let (trajectory, planned, duration_s, spec) = match (exercises, trajectory) {
        (Some(_), Some(_)) => {
            return Err(ApiError::InvalidField(
                "trajectory".into(),
                "give exercises or a trajectory, not both".into(),
            ));
        }
        (None, None) => {
            return Err(ApiError::InvalidField(
                "exercises".into(),
                "give exercises (GET /exercises) or a trajectory".into(),
            ));
        }
        (Some(specs), None) => {
            if duration_s.is_some() {
                return Err(ApiError::InvalidField(
                    "duration_s".into(),
                    "a session of exercises lasts as long as they do: leave duration_s out".into(),
                ));
            }
            let p = super::exercises::plan_for(patient, specs)?;
            let spec = serde_json::to_value(&p.trajectory).unwrap_or_default();
            let planned = serde_json::to_value(&p.exercises).unwrap_or_default();
            (p.trajectory, Some(planned), p.duration_s, spec)
        }
        (None, Some(spec)) => {
            let d = duration_s.ok_or_else(|| {
                ApiError::InvalidField(
                    "duration_s".into(),
                    "a session with a trajectory needs duration_s".into(),
                )
            })?;
            let (lo, hi) = plan::DURATION_RANGE_S;
            if !(d.is_finite() && (lo..=hi).contains(&d)) {
                return Err(ApiError::InvalidField(
                    "duration_s".into(),
                    format!("must be {lo}-{hi} s, got {d}"),
                ));
            }
            let t = plan::trajectory(spec).map_err(field("trajectory"))?;
            (t, None, d, spec.clone())
        }
    };
    let controller = controller.unwrap_or(ControllerKind::DlfnnNtsmc.name());
    let gains = plan::gains(controller, params).map_err(field("controller"))?;
    let bounds = bounds.unwrap_or_else(|| crate::session::exercise::default_bounds(range));
    bounds.validate(range).map_err(field("bounds"))?;
    gains
        .validate_for(&plan::loop_setup(&bounds))
        .map_err(field("params"))?;
    plan::check_in_range(&trajectory, duration_s, range).map_err(field("trajectory"))?;
    plan::check_in_bounds(&trajectory, duration_s, &bounds).map_err(field("bounds"))?;
    Ok(Checked {
        trajectory: spec,
        exercises: planned,
        controller: controller.to_owned(),
        params: plan::params_of(&gains),
        duration_s,
        bounds,
    })
}

async fn store_session(
    state: &AppState,
    patient_id: i64,
    c: Checked,
    scheduled_for: Option<&str>,
    robot: Option<&str>,
    by: i64,
) -> ApiResult<Session> {
    let scheduled_for = match scheduled_for {
        Some(s) => schedule_time(s)?,
        None => crate::store::now(),
    };
    let robot = super::robots::resolve(state, robot, "robot").await?;
    let mut s = state
        .store
        .create_session(&StoredSession {
            patient_id,
            robot,
            trajectory: c.trajectory,
            exercises: c.exercises,
            controller: c.controller,
            params: c.params,
            duration_s: c.duration_s,
            bounds: c.bounds,
            scheduled_for,
            created_by: by,
        })
        .await?;
    // Nobody has started it or signed its notes yet.
    s.signed = Some(Default::default());
    Ok(s)
}

/// Schedule a session.
#[utoipa::path(post, path = "/sessions", tag = "sessions", request_body = NewSession,
    responses((status = 201, body = Session), (status = 403, body = Problem), (status = 422, body = Problem)))]
pub async fn create(
    State(state): State<AppState>,
    me: Allowed<ScheduleSessions>,
    ApiJson(body): ApiJson<NewSession>,
) -> ApiResult<(StatusCode, Json<Session>)> {
    let patient = super::exercises::patient_in_body(&state, body.patient_id).await?;
    let checked = check_session(
        &patient,
        body.exercises.as_deref(),
        body.trajectory.as_ref(),
        body.duration_s,
        body.controller.as_deref(),
        body.params.as_ref(),
        body.bounds,
    )?;
    let s = store_session(
        &state,
        patient.id,
        checked,
        body.scheduled_for.as_deref(),
        body.robot.as_deref(),
        me.user.id,
    )
    .await?;
    Ok((StatusCode::CREATED, Json(s)))
}

/// When to repeat a session.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Repeat {
    /// When (RFC 3339; default now). More than 5 minutes in the past is refused.
    pub scheduled_for: Option<String>,
    /// For which robot (default: the robot of the session repeated).
    pub robot: Option<String>,
}

/// Schedule a session like session `id`: its exercises planned again in the patient's current
/// range (so "80% of the range" follows the range as it changes), or its trajectory and length;
/// its controller, parameters and bounds. An assessment cannot be repeated here.
#[utoipa::path(post, path = "/sessions/{id}/repeat", params(("id" = i64, Path, description = "The session to repeat")), tag = "sessions",
    request_body = Repeat,
    responses((status = 201, body = Session), (status = 403, body = Problem), (status = 404, body = Problem),
              (status = 409, body = Problem), (status = 422, body = Problem)))]
pub async fn repeat(
    State(state): State<AppState>,
    me: Allowed<ScheduleSessions>,
    Id(id): Id,
    ApiJson(body): ApiJson<Repeat>,
) -> ApiResult<(StatusCode, Json<Session>)> {
    let old = find(&state, id).await?;
    if old.kind != crate::model::Kind::Exercise {
        return Err(ApiError::Conflict(format!(
            "record {id} is an assessment: start a new one with POST /assessments"
        )));
    }
    let patient = super::patients::find(&state, old.patient_id).await?;
    let specs: Option<Vec<ExerciseSpec>> = match &old.exercises {
        Some(v) => {
            let planned: Vec<PlannedExercise> = serde_json::from_value(v.clone())
                .map_err(|e| ApiError::Internal(format!("session {id}'s exercises: {e}")))?;
            Some(planned.into_iter().map(|p| p.spec).collect())
        }
        None => None,
    };
    let checked = check_session(
        &patient,
        specs.as_deref(),
        specs.is_none().then_some(&old.trajectory),
        specs.is_none().then_some(old.duration_s),
        Some(&old.controller),
        Some(&old.params),
        Some(old.bounds),
    )
    .map_err(|e| match e {
        // The old session no longer fits: say so about it, not about a field of this body.
        ApiError::InvalidField(f, m) => ApiError::Invalid(format!(
            "session {id} cannot be repeated as it was: {f}: {m}"
        )),
        e => e,
    })?;
    let s = store_session(
        &state,
        patient.id,
        checked,
        body.scheduled_for.as_deref(),
        body.robot.as_deref().or(old.robot.as_deref()),
        me.user.id,
    )
    .await?;
    Ok((StatusCode::CREATED, Json(s)))
}

/// Session filters.
#[derive(Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct SessionQuery {
    /// Only this patient's.
    pub patient_id: Option<i64>,
    /// Only in this state.
    #[param(value_type = Option<Status>)]
    pub status: Option<String>,
    /// Scheduled at or after (RFC 3339).
    pub from: Option<String>,
    /// Scheduled before (RFC 3339).
    pub to: Option<String>,
    /// Page size (1-500, default 50).
    #[param(minimum = 1, maximum = 500)]
    pub limit: Option<i64>,
    /// Page start.
    #[param(minimum = 0)]
    pub offset: Option<i64>,
}

/// List sessions, newest scheduled first.
#[utoipa::path(get, path = "/sessions", tag = "sessions", params(SessionQuery),
    responses((status = 200, body = Page<Session>), (status = 422, body = Problem)))]
pub async fn list(
    State(state): State<AppState>,
    _me: CurrentUser,
    ApiQuery(q): ApiQuery<SessionQuery>,
) -> ApiResult<Json<Page<Session>>> {
    let p = Paging::new(q.limit, q.offset)?;
    let status = match q.status.as_deref() {
        Some(s) => Some(
            Status::parse(s).ok_or_else(|| ApiError::Invalid(format!("unknown status {s:?}")))?,
        ),
        None => None,
    };
    let f = Filter {
        patient_id: q.patient_id,
        status,
        from: q
            .from
            .as_deref()
            .map(|s| parse_time("from", s))
            .transpose()?,
        to: q.to.as_deref().map(|s| parse_time("to", s)).transpose()?,
        limit: p.limit,
        offset: p.offset,
        assessments: Some(false),
    };
    let (items, total) = state.store.sessions(&f).await?;
    Ok(Json(p.page(items, total)))
}

/// One session, as every answer about one shows it: with who started it and who signed its
/// notes.
async fn find(state: &AppState, id: i64) -> ApiResult<Session> {
    let mut s = state
        .store
        .session(id)
        .await?
        .ok_or_else(|| ApiError::NotFound(format!("no session {id}")))?;
    let target = format!("session:{id}");
    let started = state.store.last_audit(&target, "start").await?;
    let notes = state.store.last_audit(&target, "notes").await?;
    s.signed = Some(crate::store::sessions::Signed {
        started_by: started.and_then(|(_, by)| by),
        notes_by: notes.as_ref().and_then(|(_, by)| by.clone()),
        notes_at: notes.map(|(at, _)| at),
    });
    s.raw_samples_removed_at = state.store.raw_removed_at(id).await?;
    Ok(s)
}

/// One session: configuration, status (while running, the samples stored so far), and once
/// finished its metrics and loop timing. A session that has ended while the database refuses
/// writes shows how it ended (status, reason; `ended_at` still null) before its record does;
/// `GET /device`'s `storage` counts the ends not yet recorded.
#[utoipa::path(get, path = "/sessions/{id}", params(("id" = i64, Path, description = "The id")), tag = "sessions",
    responses((status = 200, body = Session), (status = 404, body = Problem)))]
pub async fn get(
    State(state): State<AppState>,
    _me: CurrentUser,
    Id(id): Id,
) -> ApiResult<Json<Session>> {
    let mut s = find(&state, id).await?;
    if s.status == Status::Running {
        // While it runs: the samples stored so far.
        s.samples = state.store.sample_count(id).await?;
        // Ended, but the failing database has not yet taken the end.
        if let Some((status, reason)) = state.robot.storage.unrecorded_end(id) {
            s.status = status;
            s.reason = reason;
        }
    }
    Ok(Json(s))
}

/// A new time for a scheduled session.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Reschedule {
    /// When (RFC 3339). More than 5 minutes in the past is refused.
    pub scheduled_for: String,
}

fn not_in(s: &Session, want: &str) -> ApiError {
    ApiError::Conflict(format!(
        "session {} is {}, not {want}",
        s.id,
        s.status.as_str()
    ))
}

/// Reschedule a scheduled session.
#[utoipa::path(patch, path = "/sessions/{id}", params(("id" = i64, Path, description = "The id")), tag = "sessions", request_body = Reschedule,
    responses((status = 200, body = Session), (status = 403, body = Problem), (status = 404, body = Problem),
              (status = 409, body = Problem), (status = 422, body = Problem)))]
pub async fn patch(
    State(state): State<AppState>,
    _me: Allowed<RescheduleSessions>,
    Id(id): Id,
    ApiJson(body): ApiJson<Reschedule>,
) -> ApiResult<Json<Session>> {
    let s = find(&state, id).await?;
    let t = schedule_time(&body.scheduled_for)?;
    if !state.store.reschedule(id, &t).await? {
        return Err(not_in(&s, "scheduled"));
    }
    Ok(Json(find(&state, id).await?))
}

/// Cancel a scheduled session.
#[utoipa::path(delete, path = "/sessions/{id}", params(("id" = i64, Path, description = "The id")), tag = "sessions",
    responses((status = 200, body = Session), (status = 403, body = Problem), (status = 404, body = Problem),
              (status = 409, body = Problem)))]
pub async fn cancel(
    State(state): State<AppState>,
    _me: Allowed<CancelSessions>,
    Id(id): Id,
) -> ApiResult<Json<Session>> {
    let s = find(&state, id).await?;
    if !state
        .store
        .transition(id, Status::Scheduled, Status::Cancelled)
        .await?
    {
        return Err(not_in(&s, "scheduled"));
    }
    Ok(Json(find(&state, id).await?))
}

/// Start a scheduled session: answers once the robot is armed and moving.
#[utoipa::path(post, path = "/sessions/{id}/start", params(("id" = i64, Path, description = "The id")), tag = "sessions",
    responses((status = 200, body = Session), (status = 403, body = Problem), (status = 404, body = Problem),
              (status = 409, body = Problem), (status = 503, body = Problem), (status = 507, body = Problem)))]
pub async fn start(
    State(state): State<AppState>,
    me: Allowed<StartMotion>,
    Id(id): Id,
) -> ApiResult<Json<Session>> {
    let s = find(&state, id).await?;
    if s.kind != crate::model::Kind::Exercise {
        return Err(ApiError::Conflict(format!(
            "{id} is an assessment: it starts when it is created (POST /patients/{{id}}/assessments)"
        )));
    }
    if s.status != Status::Scheduled {
        return Err(not_in(&s, "scheduled"));
    }
    super::robots::here(&state, &s, "starts").await?;
    let patient = find_patient(&state, s.patient_id).await?;
    // Accepted at scheduling, so these parse; a failure here is a stored record gone bad.
    let trajectory = plan::trajectory(&s.trajectory).map_err(ApiError::Internal)?;
    let gains = plan::gains(&s.controller, Some(&s.params)).map_err(ApiError::Internal)?;
    // The patient's safe range may have narrowed since scheduling.
    let range = patient.range().map_err(ApiError::Conflict)?;
    plan::check_in_range(&trajectory, s.duration_s, range).map_err(|e| {
        ApiError::Conflict(format!(
            "the patient's safe range changed since scheduling: {e}"
        ))
    })?;
    s.bounds.validate(range).map_err(|e| {
        ApiError::Conflict(format!(
            "the patient's safe range changed since scheduling: {e}"
        ))
    })?;
    // Refused at scheduling since issue 11; a session stored before then may still hold it.
    plan::check_in_bounds(&trajectory, s.duration_s, &s.bounds).map_err(|e| {
        ApiError::Conflict(format!(
            "the session contradicts its own bounds (scheduled before they were checked): {e}"
        ))
    })?;
    let run = Box::new(Run {
        id,
        controller: gains.build(plan::loop_setup(&s.bounds)),
        motion: Motion::Trajectory(trajectory.clone()),
        periods: (s.duration_s * 1000.0).round() as u64,
        limits: SupervisorLimits::new(
            range.range_deg.to_array(),
            range.theta_v_max_deg_s.to_array(),
        ),
        disturbance: plan::disturbance(&trajectory),
        task: crate::device::PatientTask::Exercise,
    });
    let metrics = plan::metrics_config(&s.bounds, s.duration_s, &trajectory);
    storage_takes(&state)?;
    state
        .store
        .check_space(s.duration_s)
        .map_err(ApiError::InsufficientStorage)?;
    let launch = Launch {
        id,
        refused: Status::Scheduled,
        user: me.user.id,
        action: "start",
        target: format!("session:{id}"),
        detail: None,
    };
    if !launch.go(&state, run, Some(metrics)).await? {
        return Err(not_in(&find(&state, id).await?, "scheduled"));
    }
    Ok(Json(find(&state, id).await?))
}

/// Storage: no motion the database cannot record (503 while it refuses writes).
pub fn storage_takes(state: &AppState) -> ApiResult<()> {
    let storage = state.robot.storage.status();
    match &storage.error {
        None => Ok(()),
        Some(e) => Err(ApiError::Unavailable(format!(
            "storage is failing ({} chunks of samples wait for the database: {e}); \
             no session or assessment starts until it recovers",
            storage.pending_chunks
        ))),
    }
}

/// Starting a `scheduled` record on the robot: a session's start, an assessment's creation.
pub struct Launch {
    /// The record.
    pub id: i64,
    /// Where it goes back to if the robot refuses (`scheduled` for a session, which can be
    /// started again; `cancelled` for an assessment, which cannot).
    pub refused: Status,
    /// Who, and the audit log's line for it.
    pub user: i64,
    /// The audit action.
    pub action: &'static str,
    /// The audit target (`session:7`).
    pub target: String,
    /// The audit detail.
    pub detail: Option<&'static str>,
}

impl Launch {
    /// Claim the record (`scheduled` → `running`, so no second request can start it), start
    /// `run` on the robot (back to `refused`, a 409 with the reason, if it does not start) and
    /// audit it. `Ok(false)`: another request had claimed it.
    pub async fn go(
        self,
        state: &AppState,
        run: Box<Run>,
        metrics: Option<carpal_control::metrics::MetricsConfig>,
    ) -> ApiResult<bool> {
        let id = self.id;
        if !state.store.claim(id, &state.node.robot).await? {
            return Ok(false);
        }
        if let Err(why) = state.robot.start(run, metrics).await {
            state
                .store
                .transition(id, Status::Running, self.refused)
                .await?;
            return Err(ApiError::Conflict(format!(
                "the robot did not start: {why}"
            )));
        }
        state
            .store
            .audit(
                Some(self.user),
                self.action,
                Some(&self.target),
                self.detail,
            )
            .await?;
        Ok(true)
    }
}

/// Stop the running session: the robot to its safe state, the session ends `stopped`.
#[utoipa::path(post, path = "/sessions/{id}/stop", params(("id" = i64, Path, description = "The id")), tag = "sessions",
    responses((status = 200, body = Session), (status = 403, body = Problem), (status = 404, body = Problem),
              (status = 409, body = Problem), (status = 503, body = Problem)))]
pub async fn stop(
    State(state): State<AppState>,
    me: Allowed<StopSessions>,
    Id(id): Id,
) -> ApiResult<Json<Session>> {
    let s = find(&state, id).await?;
    if s.status != Status::Running {
        return Err(not_in(&s, "running"));
    }
    super::robots::here(&state, &s, "stops").await?;
    stop_running(&state, me.user.id, id, &format!("session:{id}")).await?;
    Ok(Json(find(&state, id).await?))
}

/// Stop the running record `id` (a session or an assessment; `target` names it in the audit
/// log) and wait until its record is complete.
pub async fn stop_running(state: &AppState, user: i64, id: i64, target: &str) -> ApiResult<()> {
    state.robot.stop(id).await.map_err(|e| match e {
        crate::session::StopError::OtherRunning(other) => ApiError::Conflict(format!(
            "{target} is not on the robot yet (record {other} is running, and its start will \
             be refused); stop record {other}, or E-STOP"
        )),
        crate::session::StopError::Unavailable => {
            ApiError::Unavailable("the control thread did not answer".into())
        }
    })?;
    state
        .store
        .audit(Some(user), "stop", Some(target), None)
        .await?;
    Ok(())
}

/// Write (or rewrite) a session's clinical notes: pain before and after (NRS 0-10), fatigue
/// (0-10), why it ended early, free text. Audited with the old and the new notes.
#[utoipa::path(put, path = "/sessions/{id}/notes", params(("id" = i64, Path, description = "The id")), tag = "sessions",
    request_body = SessionNotes,
    responses((status = 200, body = Session), (status = 403, body = Problem), (status = 404, body = Problem),
              (status = 409, body = Problem), (status = 422, body = Problem)))]
pub async fn notes(
    State(state): State<AppState>,
    me: Allowed<EditNotes>,
    Id(id): Id,
    ApiJson(body): ApiJson<SessionNotes>,
) -> ApiResult<Json<Session>> {
    let s = find(&state, id).await?;
    for (field, v) in [
        ("pain_before", body.pain_before),
        ("pain_after", body.pain_after),
        ("fatigue", body.fatigue),
    ] {
        if let Some(v) = v.filter(|&v| v > 10) {
            return Err(ApiError::Invalid(format!("{field} must be 0-10, got {v}")));
        }
    }
    if body.text.len() > 4000 {
        return Err(ApiError::Invalid("text must be at most 4000 bytes".into()));
    }
    if body.stop_reason.as_ref().is_some_and(|r| r.len() > 1000) {
        return Err(ApiError::Invalid(
            "stop_reason must be at most 1000 bytes".into(),
        ));
    }
    if matches!(s.status, Status::Scheduled | Status::Cancelled) {
        return Err(not_in(&s, "run (notes are on a session that ran)"));
    }
    state.store.set_notes(id, &body, me.user.id).await?;
    Ok(Json(find(&state, id).await?))
}

/// The CSV header: one column per field and joint.
pub fn csv_header() -> String {
    let mut h = String::from("k,t_s");
    for field in Sample::COLUMNS {
        for j in ["FE", "AA", "PS"] {
            let _ = write!(h, ",{field}_{j}");
        }
    }
    h.push('\n');
    h
}

/// A file name part from a patient code: letters, digits, `-` and `_` kept, the rest `_`.
fn file_part(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// What a session ran, in words: its exercises' summaries, or its trajectory's name.
fn what_it_ran(s: &Session) -> String {
    let planned: Option<Vec<PlannedExercise>> = s
        .exercises
        .as_ref()
        .and_then(|v| serde_json::from_value(v.clone()).ok());
    match planned {
        Some(p) => p
            .iter()
            .map(|e| e.summary.as_str())
            .collect::<Vec<_>>()
            .join("; "),
        None => match &s.trajectory {
            serde_json::Value::String(name) => format!("trajectory {name}"),
            t => format!(
                "trajectory {}",
                t.get("kind").and_then(|k| k.as_str()).unwrap_or("object")
            ),
        },
    }
}

/// What an export of a session's samples says about it (patient, start, what ran, controller,
/// units) and its file name without the extension (`CODE_DATE_session-ID`), once the session
/// is found, its raw samples are known kept, and the export is in the audit log as `what`.
async fn export(
    state: &AppState,
    me: &Allowed<ExportSamples>,
    id: i64,
    what: &str,
) -> ApiResult<(String, String)> {
    let session = find(state, id).await?;
    if let Some(at) = &session.raw_samples_removed_at {
        return Err(ApiError::Gone(format!(
            "the raw samples of session {id} were removed on {at} by the retention policy \
             (--keep-raw-samples-days); its metrics, outcomes, notes and decimated series \
             (GET /api/v1/sessions/{id}/samples/decimated) are kept"
        )));
    }
    let code = state
        .store
        .patient(session.patient_id)
        .await?
        .map_or_else(|| format!("patient-{}", session.patient_id), |p| p.code);
    let started = session
        .started_at
        .clone()
        .unwrap_or_else(|| session.scheduled_for.clone());
    let about = format!(
        "Carpal session {id}; patient {code}; started {started}; {}; controller {}; angles in \
         deg, speeds in deg/s, pressures in bar, d_hat in deg/s^2",
        what_it_ran(&session).replace('\n', " "),
        session.controller
    );
    let stem = format!(
        "{}_{}_session-{id}",
        file_part(&code),
        started.get(..10).unwrap_or("undated")
    );
    state
        .store
        .audit(
            Some(me.user.id),
            "export",
            Some(&format!("session:{id}")),
            Some(what),
        )
        .await?;
    Ok((about, stem))
}

/// Export a session's samples at full rate as Apache Parquet, named
/// `CODE_DATE_session-ID.parquet`: one row per sample, the CSV's columns (`k` INT64, the rest
/// DOUBLE, the same values), zstd-compressed, with the CSV's comment as the file's `carpal`
/// metadata. Read it with `pandas.read_parquet(f)` or `polars.read_parquet(f)`.
#[utoipa::path(get, path = "/sessions/{id}/samples.parquet", params(("id" = i64, Path, description = "The id")), tag = "sessions",
    responses((status = 200, content_type = "application/vnd.apache.parquet", body = Vec<u8>), (status = 403, body = Problem),
              (status = 404, body = Problem), (status = 410, body = Problem)))]
pub async fn samples_parquet(
    State(state): State<AppState>,
    me: Allowed<ExportSamples>,
    Id(id): Id,
) -> ApiResult<Response> {
    use crate::session::parquet_file::{ChannelWrite, SamplesParquet};
    let (about, stem) = export(&state, &me, id, "samples.parquet").await?;
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let store = state.store.clone();
    let rt = tokio::runtime::Handle::current();
    // Encoding is CPU work: on a blocking thread, which reads the chunks 10 at a time and
    // sends the file as it is written (a row group at a time), so memory stays flat. An error
    // ends the body early: the client sees a cut-off download, never a complete-looking file.
    tokio::task::spawn_blocking(move || {
        let error_tx = tx.clone();
        let written = (|| -> Result<(), Box<dyn std::error::Error>> {
            let mut file = SamplesParquet::new(ChannelWrite::new(tx), &about)?;
            let mut seq = 0;
            loop {
                let chunks = rt.block_on(store.chunks(id, seq, 10))?;
                let Some(last) = chunks.last() else { break };
                seq = last.seq + 1;
                for c in &chunks {
                    file.push(&c.samples()?)?;
                }
            }
            std::io::Write::flush(&mut file.finish()?)?;
            Ok(())
        })();
        if let Err(e) = written {
            tracing::warn!(session = id, "the Parquet export was cut off: {e}");
            let _ = error_tx.blocking_send(Err(std::io::Error::other(e.to_string())));
        }
    });
    let body = futures_util::stream::unfold(rx, |mut rx| async move {
        rx.recv().await.map(|piece| (piece, rx))
    });
    Ok((
        [
            (
                header::CONTENT_TYPE,
                "application/vnd.apache.parquet".to_owned(),
            ),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{stem}.parquet\""),
            ),
        ],
        Body::from_stream(body),
    )
        .into_response())
}

/// Export a session's samples at full rate as CSV, named `CODE_DATE_session-ID.csv`. Its first
/// line is a comment (`# ...`: patient, start, what ran, controller, units); read it with
/// `pandas.read_csv(f, comment="#")` or `polars.read_csv(f, comment_prefix="#")`.
#[utoipa::path(get, path = "/sessions/{id}/samples.csv", params(("id" = i64, Path, description = "The id")), tag = "sessions",
    responses((status = 200, content_type = "text/csv", body = String), (status = 403, body = Problem),
              (status = 404, body = Problem), (status = 410, body = Problem)))]
pub async fn samples_csv(
    State(state): State<AppState>,
    me: Allowed<ExportSamples>,
    Id(id): Id,
) -> ApiResult<Response> {
    let (about, stem) = export(&state, &me, id, "samples.csv").await?;
    let comment = format!("# {about}\n");
    let filename = format!("{stem}.csv");
    let store = state.store.clone();
    // Chunks are read 10 at a time and written as they come: memory stays flat.
    let body = futures_util::stream::unfold(Some(-1i64), move |next| {
        let store = store.clone();
        let comment = comment.clone();
        async move {
            let seq = next?;
            if seq < 0 {
                return Some((Ok::<_, std::io::Error>(comment + &csv_header()), Some(0)));
            }
            let rows = async {
                let chunks = store.chunks(id, seq, 10).await?;
                let mut out = String::new();
                for c in &chunks {
                    for s in c.samples()? {
                        let _ = write!(out, "{},{}", s.k, s.t_s);
                        for col in s.columns() {
                            for x in col {
                                let _ = write!(out, ",{x}");
                            }
                        }
                        out.push('\n');
                    }
                }
                Ok::<_, crate::store::Error>((out, chunks.last().map(|c| c.seq)))
            };
            match rows.await {
                Ok((_, None)) => None,
                Ok((out, Some(last))) => Some((Ok(out), Some(last + 1))),
                // The client sees a cut-off download, not a complete-looking file.
                Err(e) => Some((Err(std::io::Error::other(e.to_string())), None)),
            }
        }
    });
    Ok((
        [
            (header::CONTENT_TYPE, "text/csv; charset=utf-8".to_owned()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{filename}\""),
            ),
        ],
        // Fused: the gzip encoder polls its source again after the end, which `unfold`
        // answers with a panic.
        Body::from_stream(futures_util::StreamExt::fuse(body)),
    )
        .into_response())
}

/// Decimation settings.
#[derive(Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct DecimatedQuery {
    /// Columns (pixels) to draw, 2-4000, default 1200.
    #[param(minimum = 2, maximum = 4000)]
    pub columns: Option<usize>,
}

/// A session's samples decimated for plotting.
#[derive(Serialize, ToSchema)]
pub struct Decimated {
    /// Samples it stands for.
    pub samples: usize,
    /// Samples per column: as few as fill the columns asked for, and a multiple of 250 once
    /// that is 250 or more (then read from the session's stored series).
    pub per_column: usize,
    /// Per column its first and last time (s): two values per column.
    pub t_s: Vec<f64>,
    /// Per channel (`theta_deg_FE`, ... as the CSV's columns), per column its minimum and
    /// maximum, the earlier of the two first: two values per column.
    pub channels: std::collections::BTreeMap<String, Vec<f64>>,
}

/// A session's samples as min/max per column, for a report's plots: every excursion of the
/// full-rate series, without downloading it.
#[utoipa::path(get, path = "/sessions/{id}/samples/decimated", params(("id" = i64, Path, description = "The id"), DecimatedQuery), tag = "sessions",
    responses((status = 200, body = Decimated), (status = 400, body = Problem), (status = 403, body = Problem),
              (status = 404, body = Problem), (status = 422, body = Problem)))]
pub async fn samples_decimated(
    State(state): State<AppState>,
    _me: Allowed<ExportSamples>,
    Id(id): Id,
    ApiQuery(q): ApiQuery<DecimatedQuery>,
) -> ApiResult<Json<Decimated>> {
    let columns = q.columns.unwrap_or(1200);
    if !(2..=4000).contains(&columns) {
        return Err(ApiError::InvalidField(
            "columns".into(),
            format!("must be 2-4000, got {columns}"),
        ));
    }
    use crate::store::envelope::{PER, per_column};
    let session = find(&state, id).await?;
    // An ended record's stored series (made now if it has none yet) answers any plot of
    // columns of PER samples or more; a finer plot, or a running record, reads the samples.
    let stored = match session.status {
        Status::Running => None,
        _ => match state.store.envelope(id).await? {
            Some(e) => Some(e),
            None => state.store.make_envelope(id).await?,
        },
    };
    let (samples, d) = match stored {
        Some(e) if per_column(e.samples, columns) >= PER || e.raw_removed_at.is_some() => {
            let per = per_column(e.samples, columns).max(PER);
            (e.samples, e.series.coarsen(per / e.series.per_column()))
        }
        _ => {
            let total = state.store.sample_count(id).await?;
            state
                .store
                .decimate_raw(id, per_column(total, columns))
                .await?
        }
    };
    let names = Sample::COLUMNS
        .iter()
        .flat_map(|f| ["FE", "AA", "PS"].map(|j| format!("{f}_{j}")));
    Ok(Json(Decimated {
        samples: samples.max(0) as usize,
        per_column: d.per_column(),
        t_s: d.t_s,
        channels: names.zip(d.channels).collect(),
    }))
}
