//! Patients: create, list and search, read, edit, delete; and their session history.

use super::AppState;
use super::auth::CurrentUser;
use super::error::{ApiError, ApiJson, ApiQuery, ApiResult, Id, Problem};
use super::permissions::{Allowed, CreatePatients, DeletePatients, EditPatients};
use super::sessions::{Page, Paging};
use crate::model::{SafeRangeInput, Side};
use crate::store::patients::{DeleteError, Patient, RangeChange};
use crate::store::sessions::{Filter, Session};
use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde::Deserialize;
use utoipa::{IntoParams, ToSchema};

/// A patient to create.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NewPatient {
    /// Pseudonymous code (1-32 characters, unique), never a name.
    #[schema(min_length = 1, max_length = 32)]
    pub code: String,
    /// Notes (at most 4000 bytes as UTF-8).
    #[serde(default)]
    #[schema(max_length = 4000)]
    pub notes: String,
    /// The affected side.
    pub side: Option<Side>,
    /// The safe range, if measured; without it no session can be scheduled (there is no
    /// default).
    pub limits: Option<SafeRangeInput>,
}

/// Changes to a patient; absent fields stay.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PatientPatch {
    /// New code (1-32 characters).
    #[schema(min_length = 1, max_length = 32)]
    pub code: Option<String>,
    /// New notes (at most 4000 bytes as UTF-8).
    #[schema(max_length = 4000)]
    pub notes: Option<String>,
    /// The affected side.
    pub side: Option<Side>,
    /// New safe range (recorded in the range history).
    pub limits: Option<SafeRangeInput>,
}

fn check_code(code: &str) -> ApiResult<()> {
    let n = code.chars().count();
    if n == 0 || n > 32 || code.chars().any(char::is_control) {
        return Err(ApiError::Invalid(
            "code must be 1-32 printable characters".into(),
        ));
    }
    Ok(())
}

fn check_notes(notes: &str) -> ApiResult<()> {
    if notes.len() > 4000 {
        return Err(ApiError::Invalid("notes must be at most 4000 bytes".into()));
    }
    Ok(())
}

fn taken(code: &str) -> ApiError {
    ApiError::Conflict(format!("a patient with the code {code:?} exists"))
}

/// Create a patient.
#[utoipa::path(post, path = "/patients", tag = "patients", request_body = NewPatient,
    responses((status = 201, body = Patient), (status = 403, body = Problem), (status = 409, body = Problem), (status = 422, body = Problem)))]
pub async fn create(
    State(state): State<AppState>,
    me: Allowed<CreatePatients>,
    ApiJson(body): ApiJson<NewPatient>,
) -> ApiResult<(StatusCode, Json<Patient>)> {
    check_code(&body.code)?;
    check_notes(&body.notes)?;
    let limits = body
        .limits
        .map(SafeRangeInput::into_range)
        .transpose()
        .map_err(ApiError::Invalid)?;
    match state
        .store
        .create_patient(
            &body.code,
            &body.notes,
            body.side,
            limits.as_ref(),
            me.user.id,
        )
        .await
    {
        Ok(p) => Ok((StatusCode::CREATED, Json(p))),
        Err(e) if crate::store::is_unique_violation(&e) => Err(taken(&body.code)),
        Err(e) => Err(e.into()),
    }
}

/// Patient search.
#[derive(Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct Search {
    /// Part of the code or notes (case-insensitive).
    pub q: Option<String>,
    /// Page size (1-500, default 50).
    #[param(minimum = 1, maximum = 500)]
    pub limit: Option<i64>,
    /// Page start (default 0).
    #[param(minimum = 0)]
    pub offset: Option<i64>,
}

/// List patients, by code.
#[utoipa::path(get, path = "/patients", tag = "patients", params(Search),
    responses((status = 200, body = Page<Patient>), (status = 422, body = Problem)))]
pub async fn list(
    State(state): State<AppState>,
    _me: CurrentUser,
    ApiQuery(s): ApiQuery<Search>,
) -> ApiResult<Json<Page<Patient>>> {
    let p = Paging::new(s.limit, s.offset)?;
    let (items, total) = state
        .store
        .patients(s.q.as_deref(), p.limit, p.offset)
        .await?;
    Ok(Json(p.page(items, total)))
}

/// The patient `id`, or 404.
pub async fn find(state: &AppState, id: i64) -> ApiResult<Patient> {
    state
        .store
        .patient(id)
        .await?
        .ok_or_else(|| ApiError::NotFound(format!("no patient {id}")))
}

/// One patient.
#[utoipa::path(get, path = "/patients/{id}", params(("id" = i64, Path, description = "The id")), tag = "patients",
    responses((status = 200, body = Patient), (status = 404, body = Problem)))]
pub async fn get(
    State(state): State<AppState>,
    _me: CurrentUser,
    Id(id): Id,
) -> ApiResult<Json<Patient>> {
    Ok(Json(find(&state, id).await?))
}

/// Change a patient.
#[utoipa::path(patch, path = "/patients/{id}", params(("id" = i64, Path, description = "The id")), tag = "patients", request_body = PatientPatch,
    responses((status = 200, body = Patient), (status = 403, body = Problem), (status = 404, body = Problem),
              (status = 409, body = Problem), (status = 422, body = Problem)))]
pub async fn patch(
    State(state): State<AppState>,
    me: Allowed<EditPatients>,
    Id(id): Id,
    ApiJson(body): ApiJson<PatientPatch>,
) -> ApiResult<Json<Patient>> {
    let mut p = find(&state, id).await?;
    if let Some(code) = body.code {
        check_code(&code)?;
        p.code = code;
    }
    if let Some(notes) = body.notes {
        check_notes(&notes)?;
        p.notes = notes;
    }
    if let Some(side) = body.side {
        p.side = Some(side);
    }
    if let Some(limits) = body.limits {
        p.limits = Some(limits.into_range().map_err(ApiError::Invalid)?);
    }
    match state.store.update_patient(&p, me.user.id, "entered").await {
        Ok(Some(p)) => Ok(Json(p)),
        Ok(None) => Err(ApiError::NotFound(format!("no patient {id}"))),
        Err(e) if crate::store::is_unique_violation(&e) => Err(taken(&p.code)),
        Err(e) => Err(e.into()),
    }
}

/// Delete a patient without session history.
#[utoipa::path(delete, path = "/patients/{id}", params(("id" = i64, Path, description = "The id")), tag = "patients",
    responses((status = 204), (status = 403, body = Problem), (status = 404, body = Problem),
              (status = 409, body = Problem)))]
pub async fn delete(
    State(state): State<AppState>,
    _me: Allowed<DeletePatients>,
    Id(id): Id,
) -> ApiResult<StatusCode> {
    match state.store.delete_patient(id).await {
        Ok(()) => Ok(StatusCode::NO_CONTENT),
        Err(DeleteError::NotFound) => Err(ApiError::NotFound(format!("no patient {id}"))),
        Err(DeleteError::HasHistory(n)) => Err(ApiError::Conflict(format!(
            "patient {id} has {n} sessions on record; the history is kept"
        ))),
        Err(DeleteError::Store(e)) => Err(e.into()),
    }
}

/// History paging.
#[derive(Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct HistoryQuery {
    /// Page size (1-500, default 50).
    #[param(minimum = 1, maximum = 500)]
    pub limit: Option<i64>,
    /// Page start (default 0).
    #[param(minimum = 0)]
    pub offset: Option<i64>,
}

/// A patient's sessions with their metrics, newest first.
#[utoipa::path(get, path = "/patients/{id}/sessions", tag = "patients", params(("id" = i64, Path, description = "The id"), HistoryQuery),
    responses((status = 200, body = Page<Session>), (status = 404, body = Problem),
              (status = 422, body = Problem)))]
pub async fn history(
    State(state): State<AppState>,
    _me: CurrentUser,
    Id(id): Id,
    ApiQuery(q): ApiQuery<HistoryQuery>,
) -> ApiResult<Json<Page<Session>>> {
    find(&state, id).await?;
    let p = Paging::new(q.limit, q.offset)?;
    let f = Filter {
        patient_id: Some(id),
        limit: p.limit,
        offset: p.offset,
        ..Filter::default()
    };
    let (items, total) = state.store.sessions(&f).await?;
    Ok(Json(p.page(items, total)))
}

/// Every change to a patient's safe range, oldest first, with the old and the new value.
#[utoipa::path(get, path = "/patients/{id}/range-history", tag = "patients", params(("id" = i64, Path, description = "The id")),
    responses((status = 200, body = Vec<RangeChange>), (status = 404, body = Problem)))]
pub async fn range_history(
    State(state): State<AppState>,
    _me: CurrentUser,
    Id(id): Id,
) -> ApiResult<Json<Vec<RangeChange>>> {
    find(&state, id).await?;
    Ok(Json(state.store.range_history(id).await?))
}

/// A patient's progress: the series of session outcomes and assessment results over dates,
/// oldest first (`GET /patients/{id}/progress`).
#[derive(serde::Serialize, ToSchema)]
pub struct Progress {
    /// Whose.
    pub patient_id: i64,
    /// Every exercise session that ran and ended. `outcomes` is null for one that did not
    /// complete (a stop, an e-stop, a fault, an interruption): plot the completed ones, or
    /// mark the others.
    pub sessions: Vec<SessionPoint>,
    /// Every assessment that ran and ended; `complete` false for a partial one.
    pub assessments: Vec<AssessmentPoint>,
}

/// One exercise session in a patient's progress.
#[derive(serde::Serialize, ToSchema)]
pub struct SessionPoint {
    /// The session (`GET /sessions/{id}`).
    pub session_id: i64,
    /// Started (RFC 3339).
    pub started_at: String,
    /// How it ended.
    pub status: crate::model::Status,
    /// The trajectory's kind (`group1`, `min-jerk`, …).
    pub trajectory_kind: String,
    /// The exercises it ran, by name (`flexion-extension`, …), in order; empty for a session
    /// given a trajectory.
    pub exercises: Vec<String>,
    /// Planned length (s).
    pub duration_s: f64,
    /// Per joint (FE, AA, PS): `rom_reached_deg` [min, max], `repetitions`, `active_time_s`,
    /// `sparc_median`, `resistance` {`mean_nm`, `peak_nm`}; each null when it could not be
    /// computed (docs/assessments.md, "Session outcomes"). Null unless completed.
    #[schema(value_type = Option<Object>)]
    pub outcomes: Option<serde_json::Value>,
    /// Pain before, NRS 0-10, from the notes.
    pub pain_before: Option<u8>,
    /// Pain after, NRS 0-10.
    pub pain_after: Option<u8>,
    /// Fatigue after, 0-10.
    pub fatigue: Option<u8>,
}

/// One assessment in a patient's progress.
#[derive(serde::Serialize, ToSchema)]
pub struct AssessmentPoint {
    /// The assessment (`GET /assessments/{id}`).
    pub assessment_id: i64,
    /// Which.
    pub kind: crate::model::Kind,
    /// Started (RFC 3339).
    pub started_at: String,
    /// How it ended.
    pub status: crate::model::Status,
    /// False for a partial result (it was stopped); null without a result.
    pub complete: Option<bool>,
    /// When its suggestion became the safe range, if it did.
    pub accepted_at: Option<String>,
    /// Per joint (FE, AA, PS; null where not assessed): `rom_deg` [min, max],
    /// `spasticity_index_nm_per_deg_s` and `catch_angle_deg` [toward min, toward max].
    #[schema(value_type = Object)]
    pub joints: serde_json::Value,
}

impl AssessmentPoint {
    fn of(s: Session) -> Self {
        let result = s.result.unwrap_or_default();
        let mut joints = serde_json::Map::new();
        for j in carpal_control::Joint::ALL {
            let r = &result["joints"][j.name()];
            let v = if r.is_object() {
                serde_json::json!({
                    "rom_deg": r["rom_deg"],
                    "spasticity_index_nm_per_deg_s": r["spasticity_index_nm_per_deg_s"],
                    "catch_angle_deg": r["catch_angle_deg"],
                })
            } else {
                serde_json::Value::Null
            };
            joints.insert(j.name().to_owned(), v);
        }
        AssessmentPoint {
            assessment_id: s.id,
            kind: s.kind,
            started_at: s.started_at.unwrap_or_default(),
            status: s.status,
            complete: result["complete"].as_bool(),
            accepted_at: s.accepted_at,
            joints: joints.into(),
        }
    }
}

impl SessionPoint {
    fn of(s: Session) -> Self {
        let notes = s.notes.as_ref();
        SessionPoint {
            session_id: s.id,
            started_at: s.started_at.clone().unwrap_or_default(),
            status: s.status,
            trajectory_kind: crate::session::plan::trajectory(&s.trajectory)
                .map_or("", |t| t.name())
                .to_owned(),
            exercises: s
                .exercises
                .as_ref()
                .and_then(|v| v.as_array())
                .map(|a| {
                    a.iter()
                        .filter_map(|e| e["spec"]["exercise"].as_str().map(str::to_owned))
                        .collect()
                })
                .unwrap_or_default(),
            duration_s: s.duration_s,
            pain_before: notes.and_then(|n| n.pain_before),
            pain_after: notes.and_then(|n| n.pain_after),
            fatigue: notes.and_then(|n| n.fatigue),
            outcomes: s.outcomes,
        }
    }
}

/// A patient's progress over dates: the outcomes of each exercise session and the results of
/// each assessment, oldest first, for the dashboard's trends and for researchers.
#[utoipa::path(get, path = "/patients/{id}/progress", tag = "patients", params(("id" = i64, Path, description = "The id")),
    responses((status = 200, body = Progress), (status = 404, body = Problem)))]
pub async fn progress(
    State(state): State<AppState>,
    _me: CurrentUser,
    Id(id): Id,
) -> ApiResult<Json<Progress>> {
    find(&state, id).await?;
    let (mut sessions, mut assessments) = (Vec::new(), Vec::new());
    for s in state.store.ended_records(id).await? {
        if s.kind == crate::model::Kind::Exercise {
            sessions.push(SessionPoint::of(s));
        } else {
            assessments.push(AssessmentPoint::of(s));
        }
    }
    Ok(Json(Progress {
        patient_id: id,
        sessions,
        assessments,
    }))
}
