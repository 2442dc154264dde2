//! Robots (issue 15): `GET /robots`, and which robot a record is for. Every node drives one
//! robot; sessions and assessments are for a robot, and only its node starts them.

use super::AppState;
use super::auth::CurrentUser;
use super::error::{ApiError, ApiResult, Problem};
use crate::store::robots::RobotRow;
use crate::store::sessions::Session;
use axum::Json;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use utoipa::ToSchema;

/// A robot and the node that drives it.
#[derive(Serialize, ToSchema)]
pub struct RobotInfo {
    /// Its name (`--robot` of its node).
    pub name: String,
    /// `idle`, `running`, `estop`, `faulted` (as its node last said), or `offline`: its node's
    /// heartbeat is older than the lapse (`--heartbeat-lapse-s`).
    pub state: String,
    /// Its running record (session or assessment).
    pub session_id: Option<i64>,
    /// That record's patient.
    pub patient_id: Option<i64>,
    /// Where its node's API answers.
    pub node_url: String,
    /// Whether it is the robot of the node answering.
    pub this_node: bool,
    /// Its node's last heartbeat (RFC 3339).
    pub heartbeat_at: String,
    /// How old that heartbeat is (s, on the database's clock).
    pub heartbeat_age_s: f64,
    /// When its node started (RFC 3339).
    pub node_started_at: String,
}

/// Every robot on this database, by name: state, running record and patient, and its node.
/// This node's robot shows its state now; the others as their last heartbeat (every second)
/// said.
#[utoipa::path(get, path = "/robots", tag = "robots",
    responses((status = 200, body = Vec<RobotInfo>), (status = 401, body = Problem)))]
pub async fn robots(
    State(state): State<AppState>,
    _me: CurrentUser,
) -> ApiResult<Json<Vec<RobotInfo>>> {
    let rows = state.store.robots().await?;
    let mine = state.robot.status();
    let mut out = Vec::with_capacity(rows.len());
    for (r, age) in rows {
        let this_node = r.name == state.node.robot && r.node == state.node.id;
        let (st, session_id, patient_id) = if this_node {
            let patient = match mine.session_id {
                Some(id) if Some(id) == r.session_id => r.patient_id,
                Some(id) => state.store.session(id).await?.map(|s| s.patient_id),
                None => None,
            };
            (mine.state.as_str().to_owned(), mine.session_id, patient)
        } else if age > state.node.lapse_s as f64 {
            ("offline".to_owned(), None, None)
        } else {
            (r.state, r.session_id, r.patient_id)
        };
        out.push(RobotInfo {
            name: r.name,
            state: st,
            session_id,
            patient_id,
            node_url: r.url,
            this_node,
            heartbeat_at: r.heartbeat_at,
            heartbeat_age_s: age,
            node_started_at: r.started_at,
        });
    }
    Ok(Json(out))
}

/// The robot a new record is for: `named` if there is such a robot; left out, the one robot
/// there is. A 422 on `field` otherwise.
pub async fn resolve(state: &AppState, named: Option<&str>, field: &str) -> ApiResult<String> {
    let robots: Vec<RobotRow> = state
        .store
        .robots()
        .await?
        .into_iter()
        .map(|(r, _)| r)
        .collect();
    let names = || {
        robots
            .iter()
            .map(|r| r.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    };
    match named {
        Some(n) if robots.iter().any(|r| r.name == n) => Ok(n.to_owned()),
        Some(n) => Err(ApiError::InvalidField(
            field.to_owned(),
            format!("there is no robot named {n:?}; the robots are: {}", names()),
        )),
        None if robots.len() <= 1 => Ok(state.node.robot.clone()),
        None => Err(ApiError::InvalidField(
            field.to_owned(),
            format!("name the robot: there are {} ({})", robots.len(), names()),
        )),
    }
}

/// A 409 unless record `s` is for this node's robot (or for no robot named, a record from
/// before robots were): only a robot's own node starts or stops its records.
pub async fn here(state: &AppState, s: &Session, doing: &str) -> ApiResult<()> {
    match &s.robot {
        Some(r) if *r != state.node.robot => {
            let at = state
                .store
                .robot(r)
                .await?
                .map(|row| format!(" at {}", row.url))
                .unwrap_or_default();
            Err(ApiError::Conflict(format!(
                "record {} is for robot {r}, whose node{at} {doing} it; this node drives {}",
                s.id, state.node.robot
            )))
        }
        _ => Ok(()),
    }
}

/// E-stop robot `name` from any node. This node's robot stops at once, as `POST /estop`;
/// another robot is stopped by its own node, asked here with your credentials
/// (`POST {node_url}/api/v1/estop`), and the answer is that node's (`X-Carpal-Relayed-To`
/// names it). 502 when that node does not answer within 2 s: the robot may still be moving,
/// use its own E-STOP.
#[utoipa::path(post, path = "/robots/{name}/estop", tag = "robots",
    params(("name" = String, Path, description = "The robot")),
    responses((status = 200, body = super::device::EStopReply), (status = 401, body = Problem),
              (status = 404, body = Problem), (status = 502, body = Problem),
              (status = 503, body = Problem)))]
pub async fn estop(
    State(state): State<AppState>,
    me: CurrentUser,
    Path(name): Path<String>,
    headers: HeaderMap,
) -> ApiResult<Response> {
    if name == state.node.robot {
        return super::device::estop(State(state), me)
            .await
            .map(IntoResponse::into_response);
    }
    let row = state
        .store
        .robot(&name)
        .await?
        .ok_or_else(|| ApiError::NotFound(format!("no robot named {name:?}")))?;
    let t0 = std::time::Instant::now();
    let (status, body) = super::relay::post(&row.url, "/api/v1/estop", &headers)
        .await
        .map_err(|why| {
            ApiError::BadGateway(format!(
                "robot {name}'s node at {} did not take the e-stop: {why}. The robot may still \
                 be moving: use its own E-STOP",
                row.url
            ))
        })?;
    tracing::info!(
        robot = name,
        status = status.as_u16(),
        "e-stop relayed to {} in {:.1} ms",
        row.url,
        t0.elapsed().as_secs_f64() * 1e3
    );
    let kind = if status.is_success() {
        "application/json"
    } else {
        "application/problem+json"
    };
    let mut res = (status, body).into_response();
    res.headers_mut()
        .insert(header::CONTENT_TYPE, HeaderValue::from_static(kind));
    if let Ok(v) = HeaderValue::from_str(&row.url) {
        res.headers_mut().insert("x-carpal-relayed-to", v);
    }
    Ok(res)
}
