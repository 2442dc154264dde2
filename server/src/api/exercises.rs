//! Exercises in clinical terms (docs/exercises.md): the catalogue, a plan for a patient (what a
//! session of these exercises would run, for the form to show before anything is scheduled),
//! and each patient's program (the ordered exercises a therapist schedules them by).

use super::AppState;
use super::auth::CurrentUser;
use super::error::{ApiError, ApiJson, ApiResult, Id, Problem};
use super::permissions::{Allowed, EditPatients};
use crate::model::SessionBounds;
use crate::session::exercise::{self, CATALOGUE, DIRECTIONS, ExerciseSpec, PlannedExercise};
use crate::session::plan::DURATION_RANGE_S;
use crate::store::patients::Patient;
use axum::Json;
use axum::extract::State;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// A catalogue exercise.
#[derive(Serialize, ToSchema)]
pub struct ExerciseInfo {
    /// Name to schedule it by.
    pub name: &'static str,
    /// In a therapist's words.
    pub title: &'static str,
    /// What it does.
    pub description: &'static str,
    /// The joints it moves (`hold-stretch`: the one given as `joint`, FE by default).
    pub joints: Vec<&'static str>,
    /// Its settings when none are given (the speed then also depends on the patient).
    pub defaults: ExerciseSpec,
}

/// The joints' directions in plain words.
#[derive(Serialize, ToSchema)]
#[allow(non_snake_case)]
pub struct Directions {
    /// Per joint (FE, AA, PS): `[toward min, toward max]`, e.g. `["flexion", "extension"]`.
    pub FE: [&'static str; 2],
    /// Radial (min) and ulnar (max) deviation.
    pub AA: [&'static str; 2],
    /// Pronation (min) and supination (max).
    pub PS: [&'static str; 2],
}

/// The exercise catalogue.
#[derive(Serialize, ToSchema)]
pub struct Catalogue {
    /// The exercises.
    pub exercises: Vec<ExerciseInfo>,
    /// What `amplitude_pct`'s two numbers mean on each joint.
    pub directions: Directions,
}

/// The exercises a session can be scheduled from.
#[utoipa::path(get, path = "/exercises", tag = "catalogue",
    responses((status = 200, body = Catalogue)))]
pub async fn exercises(_me: CurrentUser) -> Json<Catalogue> {
    let [fe, aa, ps] = DIRECTIONS;
    Json(Catalogue {
        exercises: CATALOGUE
            .iter()
            .map(|e| ExerciseInfo {
                name: e.name,
                title: e.title,
                description: e.description,
                joints: e.joints(),
                defaults: e.defaults(),
            })
            .collect(),
        directions: Directions {
            FE: fe,
            AA: aa,
            PS: ps,
        },
    })
}

/// Exercises to plan for a patient.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PlanRequest {
    /// Whose range to plan in.
    pub patient_id: i64,
    /// The exercises, in order (1-20).
    pub exercises: Vec<ExerciseSpec>,
}

/// What a session of these exercises would run.
#[derive(Serialize, ToSchema)]
pub struct PlanAnswer {
    /// The exercises as planned, in order.
    pub exercises: Vec<PlannedExercise>,
    /// The session's length (s).
    pub duration_s: f64,
    /// The generated trajectory (a `min-jerk` trajectory object).
    #[schema(value_type = Object)]
    pub trajectory: serde_json::Value,
    /// The constraint bounds a session takes when none are given (from the patient's range).
    pub default_bounds: SessionBounds,
}

/// Plan `specs` in `patient`'s range; a bad setting is a 422 naming its field.
pub fn plan_for(patient: &Patient, specs: &[ExerciseSpec]) -> ApiResult<exercise::Plan> {
    let range = patient
        .range()
        .map_err(|e| ApiError::InvalidField("patient_id".into(), e))?;
    exercise::plan(specs, range, DURATION_RANGE_S.1)
        .map_err(|e| ApiError::InvalidField(e.field, e.message))
}

/// A patient by id for a body that names one: an unknown one is a 422 on `patient_id`.
pub async fn patient_in_body(state: &AppState, id: i64) -> ApiResult<Patient> {
    state
        .store
        .patient(id)
        .await?
        .ok_or_else(|| ApiError::InvalidField("patient_id".into(), format!("no patient {id}")))
}

/// What a session of these exercises would run for this patient: the settings resolved, the
/// length, the trajectory and the default bounds. Nothing is stored.
#[utoipa::path(post, path = "/exercises/plan", tag = "catalogue", request_body = PlanRequest,
    responses((status = 200, body = PlanAnswer), (status = 422, body = Problem)))]
pub async fn plan(
    State(state): State<AppState>,
    _me: CurrentUser,
    ApiJson(body): ApiJson<PlanRequest>,
) -> ApiResult<Json<PlanAnswer>> {
    let patient = patient_in_body(&state, body.patient_id).await?;
    let p = plan_for(&patient, &body.exercises)?;
    Ok(Json(PlanAnswer {
        trajectory: serde_json::to_value(&p.trajectory).unwrap_or_default(),
        exercises: p.exercises,
        duration_s: p.duration_s,
        default_bounds: exercise::default_bounds(patient.range().map_err(ApiError::Invalid)?),
    }))
}

/// A patient's program: the exercises a therapist schedules them by, in order.
#[derive(Serialize, ToSchema)]
pub struct Program {
    /// The patient.
    pub patient_id: i64,
    /// The exercises, in order; empty when none is set.
    pub exercises: Vec<ExerciseSpec>,
    /// As planned in the patient's current range (empty when there is no program, or no safe
    /// range yet, or the range no longer holds them: see `problem`).
    pub planned: Vec<PlannedExercise>,
    /// A session of it would last (s); null when it cannot be planned.
    pub duration_s: Option<f64>,
    /// Why it cannot be planned in the current range, if it cannot.
    pub problem: Option<String>,
    /// When the patient's record last changed (RFC 3339).
    pub updated_at: String,
}

/// A new program.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ProgramInput {
    /// The exercises, in order (0-20; none clears the program).
    pub exercises: Vec<ExerciseSpec>,
}

async fn program_of(state: &AppState, id: i64) -> ApiResult<Program> {
    let patient = super::patients::find(state, id).await?;
    let (stored, updated_at) = state
        .store
        .program(id)
        .await?
        .ok_or_else(|| ApiError::NotFound(format!("no patient {id}")))?;
    let exercises: Vec<ExerciseSpec> = match stored {
        Some(v) => serde_json::from_value(v)
            .map_err(|e| ApiError::Internal(format!("patient {id}'s program: {e}")))?,
        None => Vec::new(),
    };
    let (planned, duration_s, problem) = if exercises.is_empty() {
        (Vec::new(), None, None)
    } else {
        match plan_for(&patient, &exercises) {
            Ok(p) => (p.exercises, Some(p.duration_s), None),
            Err(e) => (Vec::new(), None, Some(e.problem().detail)),
        }
    };
    Ok(Program {
        patient_id: id,
        exercises,
        planned,
        duration_s,
        problem,
        updated_at,
    })
}

/// A patient's program.
#[utoipa::path(get, path = "/patients/{id}/program", tag = "patients", params(("id" = i64, Path, description = "The id")),
    responses((status = 200, body = Program), (status = 404, body = Problem)))]
pub async fn get_program(
    State(state): State<AppState>,
    _me: CurrentUser,
    Id(id): Id,
) -> ApiResult<Json<Program>> {
    Ok(Json(program_of(&state, id).await?))
}

/// Set a patient's program. It must plan in their current safe range (422 naming the field
/// otherwise); an empty list clears it.
#[utoipa::path(put, path = "/patients/{id}/program", tag = "patients", params(("id" = i64, Path, description = "The id")),
    request_body = ProgramInput,
    responses((status = 200, body = Program), (status = 403, body = Problem), (status = 404, body = Problem),
              (status = 422, body = Problem)))]
pub async fn put_program(
    State(state): State<AppState>,
    me: Allowed<EditPatients>,
    Id(id): Id,
    ApiJson(body): ApiJson<ProgramInput>,
) -> ApiResult<Json<Program>> {
    let patient = super::patients::find(&state, id).await?;
    let stored = if body.exercises.is_empty() {
        None
    } else {
        plan_for(&patient, &body.exercises)?;
        Some(serde_json::to_value(&body.exercises).unwrap_or_default())
    };
    if !state
        .store
        .set_program(id, stored.as_ref(), me.user.id)
        .await?
    {
        return Err(ApiError::NotFound(format!("no patient {id}")));
    }
    Ok(Json(program_of(&state, id).await?))
}
