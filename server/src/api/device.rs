//! The robot: its state and loop timing, e-stop, reset; and the unauthenticated health check.

use super::AppState;
use super::auth::CurrentUser;
use super::error::{ApiError, ApiResult, Problem};
use super::permissions::{Allowed, ResetDevice};
use crate::model::LoopTiming;
use crate::session::device_timing;
use axum::Json;
use axum::extract::State;
use serde::Serialize;
use utoipa::ToSchema;

/// The robot and its control loop.
#[derive(Serialize, ToSchema)]
pub struct DeviceInfo {
    /// `sim` or `serial`.
    pub mode: &'static str,
    /// `wall` or `virtual`.
    pub clock: &'static str,
    /// Whether the control thread talks to the device.
    pub connected: bool,
    /// `idle`, `running`, `estop` (latched until reset), `faulted` (latched until reset) or
    /// `stopped` (the control thread has ended).
    pub state: &'static str,
    /// The running session.
    pub session_id: Option<i64>,
    /// Why the robot is latched in its safe state (`estop`, `faulted`), until a reset.
    pub fault: Option<String>,
    /// Every valve is venting: the robot is in its safe state (from the device's last
    /// measurement).
    pub safe_state: bool,
    /// The last measured posture θ per joint (deg).
    pub theta_deg: crate::model::PerJointF64,
    /// The last measured rates θ̇ per joint (deg/s).
    pub omega_deg_s: crate::model::PerJointF64,
    /// The loop's timing since the server started (refreshed every second).
    pub timing: LoopTiming,
    /// The serial link's counters since the server started (zero for the simulated robot),
    /// refreshed every second.
    pub link: Link,
    /// Whether the database takes the sessions' samples: a storage fault shows here (`ok`
    /// false, chunks of samples kept in memory, the database's error).
    pub storage: crate::session::writer::StorageStatus,
    /// When the control thread last commanded the safe state for an e-stop (CLOCK_MONOTONIC,
    /// ns), if it has.
    pub last_estop_at_ns: Option<u64>,
    /// What the running assessment is doing; null unless one runs.
    pub assessment_phase: Option<AssessmentPhase>,
}

/// A running assessment's phase, as the control thread last published it.
#[derive(Serialize, ToSchema)]
pub struct AssessmentPhase {
    /// `returning` (to a stroke's start, or to the start at the end), `holding` (resting
    /// before a stroke), `measuring` (a stroke or a stretch), `free` (active ROM: the patient
    /// moves) or `done`.
    #[schema(value_type = String)]
    pub stage: carpal_control::assessment::Stage,
    /// The joint being assessed (null in active ROM, which takes all at once).
    pub joint: Option<&'static str>,
    /// `min` or `max`: which way the stroke goes (null in active ROM).
    pub toward: Option<&'static str>,
    /// The repeat, from 1.
    pub repeat: usize,
    /// The stroke's or stretch's speed (deg/s).
    pub speed_deg_s: Option<f64>,
}

impl From<carpal_control::assessment::Phase> for AssessmentPhase {
    fn from(p: carpal_control::assessment::Phase) -> Self {
        AssessmentPhase {
            // Its serde names are the API's (kebab-case).
            stage: p.stage,
            joint: p.joint.map(|j| j.name()),
            toward: p.direction.map(|d| if d == 0 { "min" } else { "max" }),
            repeat: p.repeat + 1,
            speed_deg_s: p.speed_deg_s,
        }
    }
}

/// The serial link's counters.
#[derive(Serialize, ToSchema)]
pub struct Link {
    /// Measurement frames received.
    pub measurements: u64,
    /// Measurement frames lost (sequence gaps).
    pub lost: u64,
    /// Chunks of bytes thrown away (bad CRC, bad framing, unknown frames).
    pub rejected: u64,
    /// Times the link was reopened after it went down.
    pub reconnects: u64,
}

/// The device's state now.
pub fn info(state: &AppState) -> DeviceInfo {
    let s = state.robot.status();
    DeviceInfo {
        mode: state.robot.device,
        clock: state.robot.clock,
        connected: s.state != crate::rt::control::ThreadState::Stopped,
        state: s.state.as_str(),
        session_id: s.session_id,
        fault: state.robot.fault(),
        safe_state: s.vented,
        theta_deg: crate::model::PerJointF64::from_array(s.theta_deg),
        omega_deg_s: crate::model::PerJointF64::from_array(s.omega_deg_s),
        timing: device_timing(&s),
        link: Link {
            measurements: s.link.measurements,
            lost: s.link.lost,
            rejected: s.link.rejected,
            reconnects: s.link.reconnects,
        },
        storage: state.robot.storage.status(),
        last_estop_at_ns: Some(state.robot.last_estop_ns()).filter(|&t| t > 0),
        assessment_phase: s.assessment_phase.map(AssessmentPhase::from),
    }
}

/// The robot's mode, connection, state and loop timing.
#[utoipa::path(get, path = "/device", tag = "device", responses((status = 200, body = DeviceInfo)))]
pub async fn device(State(state): State<AppState>, _me: CurrentUser) -> Json<DeviceInfo> {
    Json(info(&state))
}

/// The e-stop's answer.
#[derive(Serialize, ToSchema)]
pub struct EStopReply {
    /// The device after the e-stop (`estop`).
    pub device: DeviceInfo,
    /// From the handler's start to the safe state commanded (ms).
    pub latency_ms: f64,
    /// When the control thread commanded the safe state (CLOCK_MONOTONIC, ns: a client on the
    /// same machine can time its request against it).
    pub safe_state_at_ns: u64,
}

/// Emergency stop, in every state, for every role: the robot to its safe state at once; a running
/// session ends `stopped` with reason `e-stop`; latched until `POST /device/reset`. Answered as
/// soon as the control thread has commanded the safe state; the audit entry is queued and
/// written after (retried while the database is busy or full).
#[utoipa::path(post, path = "/estop", tag = "device",
    responses((status = 200, body = EStopReply), (status = 503, body = Problem)))]
pub async fn estop(State(state): State<AppState>, me: CurrentUser) -> ApiResult<Json<EStopReply>> {
    let (latency, at_ns) = state
        .robot
        .estop()
        .await
        .map_err(|_| ApiError::Unavailable("the control thread did not answer".into()))?;
    state.audits.push(Some(me.user.id), "estop", None, None);
    Ok(Json(EStopReply {
        device: info(&state),
        latency_ms: latency.as_secs_f64() * 1e3,
        safe_state_at_ns: at_ns,
    }))
}

/// Clear a latched e-stop or fault. Never starts motion.
#[utoipa::path(post, path = "/device/reset", tag = "device",
    responses((status = 200, body = DeviceInfo), (status = 403, body = Problem), (status = 409, body = Problem)))]
pub async fn reset(
    State(state): State<AppState>,
    me: Allowed<ResetDevice>,
) -> ApiResult<Json<DeviceInfo>> {
    state
        .robot
        .reset()
        .map_err(|_| ApiError::Unavailable("the control thread did not answer".into()))?;
    // The thread takes the reset within a period or two.
    for _ in 0..200 {
        let s = state.robot.status().state;
        if s.as_str() == "idle" || s.as_str() == "running" {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(1)).await;
    }
    state
        .store
        .audit(Some(me.user.id), "reset", None, None)
        .await?;
    Ok(Json(info(&state)))
}

/// Health.
#[derive(Serialize, ToSchema)]
pub struct Health {
    /// `ok`.
    pub status: &'static str,
}

/// Liveness, without authentication.
#[utoipa::path(get, path = "/healthz", tag = "device", security(()),
    responses((status = 200, body = Health)))]
pub async fn healthz() -> Json<Health> {
    Json(Health { status: "ok" })
}
