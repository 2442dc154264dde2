//! What can be run: the trajectories (with previews) and the controllers (with their default
//! parameters and the parameter checker of `carpal gains`).

use super::auth::CurrentUser;
use super::error::{ApiError, ApiJson, ApiQuery, ApiResult, Problem};
use crate::model::{ByJoint, PerJointRange};
use crate::session::plan::{self, CATALOGUE, Preview};
use axum::Json;
use axum::extract::Path;
use axum::extract::rejection::PathRejection;
use carpal_control::controllers::{ControllerKind, Gains};
use carpal_control::gains::{JointGainReport, check_params};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

/// A catalogue trajectory.
#[derive(Serialize, ToSchema)]
pub struct TrajectoryInfo {
    /// Name to schedule it by.
    pub name: &'static str,
    /// What it is.
    pub description: &'static str,
    /// The trajectory object it stands for.
    #[schema(value_type = Object)]
    pub definition: serde_json::Value,
    /// max |θd| per joint over 60 s (deg).
    pub theta_peak_deg: ByJoint<f64>,
    /// θd's `[min, max]` per joint over 60 s (deg): what a patient's safe range must hold.
    pub theta_range_deg: PerJointRange,
    /// max |θ̇d| per joint over 60 s (deg/s).
    pub omega_peak_deg_s: ByJoint<f64>,
}

/// The trajectory catalogue.
#[utoipa::path(get, path = "/trajectories", tag = "catalogue",
    responses((status = 200, body = Vec<TrajectoryInfo>)))]
pub async fn trajectories(_me: CurrentUser) -> Json<Vec<TrajectoryInfo>> {
    Json(
        CATALOGUE
            .iter()
            .map(|n| {
                let t = (n.trajectory)();
                let (p, v) = plan::extremes(&t, 60.0);
                TrajectoryInfo {
                    name: n.name,
                    description: n.description,
                    definition: serde_json::to_value(&t).unwrap_or_default(),
                    theta_peak_deg: p.map(|[lo, hi]| lo.abs().max(hi.abs())).into(),
                    theta_range_deg: PerJointRange::from_array(p),
                    omega_peak_deg_s: v.into(),
                }
            })
            .collect(),
    )
}

/// Preview settings.
#[derive(Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct PreviewQuery {
    /// Length (s), 1-1800, default 60.
    #[param(minimum = 1.0, maximum = 1800.0)]
    pub duration_s: Option<f64>,
    /// Samples, 2-5000, default 600.
    #[param(minimum = 2, maximum = 5000)]
    pub points: Option<usize>,
}

/// θd and θ̇d of a catalogue trajectory, sampled for plotting.
#[utoipa::path(get, path = "/trajectories/{name}/preview", tag = "catalogue", params(("name" = String, Path, description = "A catalogue name, e.g. group1"), PreviewQuery),
    responses((status = 200, body = Preview), (status = 400, body = Problem), (status = 404, body = Problem), (status = 422, body = Problem)))]
pub async fn preview(
    _me: CurrentUser,
    name: Result<Path<String>, PathRejection>,
    ApiQuery(q): ApiQuery<PreviewQuery>,
) -> ApiResult<Json<Preview>> {
    // Axum's own rejection is plain text; every error here is a problem document.
    let Path(name) =
        name.map_err(|e| ApiError::Malformed(format!("the name in the path: {}", e.body_text())))?;
    let t =
        plan::trajectory(&serde_json::Value::String(name.clone())).map_err(ApiError::NotFound)?;
    let duration = q.duration_s.unwrap_or(60.0);
    let (lo, hi) = plan::DURATION_RANGE_S;
    if !(duration.is_finite() && (lo..=hi).contains(&duration)) {
        return Err(ApiError::Invalid(format!(
            "duration_s must be {lo}-{hi} s, got {duration}"
        )));
    }
    let points = q.points.unwrap_or(600);
    if !(2..=5000).contains(&points) {
        return Err(ApiError::Invalid(format!(
            "points must be 2-5000, got {points}"
        )));
    }
    Ok(Json(plan::preview(&name, &t, duration, points)))
}

/// A controller and its tuned default parameters.
#[derive(Serialize, ToSchema)]
pub struct ControllerInfo {
    /// Name to schedule it by.
    pub name: &'static str,
    /// Display name.
    pub title: &'static str,
    /// Its tuned default parameters (docs/tuning.md).
    #[schema(value_type = Object)]
    pub params: serde_json::Value,
    /// The paper's parameters, where the paper gives them (in the paper's units).
    #[schema(value_type = Object)]
    pub paper_params: serde_json::Value,
}

fn params_of(g: &Gains) -> serde_json::Value {
    serde_json::to_value(g)
        .ok()
        .and_then(|v| v.get("params").cloned())
        .unwrap_or_default()
}

/// The controllers.
#[utoipa::path(get, path = "/controllers", tag = "catalogue",
    responses((status = 200, body = Vec<ControllerInfo>)))]
pub async fn controllers(_me: CurrentUser) -> Json<Vec<ControllerInfo>> {
    Json(
        ControllerKind::ALL
            .iter()
            .map(|&k| ControllerInfo {
                name: k.name(),
                title: k.title(),
                params: params_of(&Gains::default_for(k)),
                paper_params: params_of(&Gains::paper_for(k)),
            })
            .collect(),
    )
}

/// Parameters to check.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CheckRequest {
    /// The controller (the checker covers `dlfnn-ntsmc`).
    pub controller: String,
    /// Its parameters, as `GET /controllers` shows them; default: its tuned defaults.
    #[schema(value_type = Option<Object>)]
    pub params: Option<serde_json::Value>,
}

/// The parameter checker's report (`carpal gains --json`).
#[derive(Serialize, ToSchema)]
pub struct CheckReport {
    /// α.
    pub alpha: f64,
    /// β.
    pub beta: f64,
    /// l (deg).
    pub l_deg: f64,
    /// Per joint: the eq 35 and 38 residuals, T1, T2 and the paper's conditions.
    #[schema(value_type = Object)]
    pub joints: ByJoint<JointGainReport>,
}

/// Check DLFNN-NTSMC parameters against the paper's conditions (eqs 35, 38, T1, T2).
#[utoipa::path(post, path = "/controllers/check", tag = "catalogue", request_body = CheckRequest,
    responses((status = 200, body = CheckReport), (status = 422, body = Problem)))]
pub async fn check(
    _me: CurrentUser,
    ApiJson(body): ApiJson<CheckRequest>,
) -> ApiResult<Json<CheckReport>> {
    let g = plan::gains(&body.controller, body.params.as_ref()).map_err(ApiError::Invalid)?;
    let Gains::DlfnnNtsmc(p) = g else {
        return Err(ApiError::Invalid(format!(
            "the parameter check is for dlfnn-ntsmc; {} has no sliding surface to check",
            body.controller
        )));
    };
    let per: [JointGainReport; 3] = check_params(&p);
    Ok(Json(CheckReport {
        alpha: p.surface.alpha,
        beta: p.surface.beta,
        l_deg: p.surface.l_deg,
        joints: per.into(),
    }))
}
