//! The Recorder (DESIGN §2): drains the control thread's samples and events, writes samples to
//! the store in chunks of one second, fans them out to live subscribers in frames of
//! [`FRAME_SAMPLES`], and completes each session's record when it ends (status, reason,
//! metrics from the stored samples, loop timing). Slow subscribers lose frames; they never slow
//! the recorder, and the recorder never slows the control thread on the wall clock.

use super::writer::{self, SessionWriter};
use super::{Pending, Robot};
use crate::model::{ByJoint, Status};
use crate::rt::control::{End, Event, Motion, Run, Sample, ToControl};
use crate::rt::supervisor::Fault;
use crate::store::Store;
use crate::store::samples::CHUNK;
use axum::extract::ws::Utf8Bytes;
use carpal_control::metrics::{JointTrace, MetricsConfig, joint_metrics};
use carpal_control::{JOINTS, Joint, PerJoint};
use rtrb::Consumer;
use serde_json::json;
use std::sync::Arc;
use std::time::Duration;

/// Samples per live frame: 50 ms of motion, so 20 frames/s on the wall clock.
pub const FRAME_SAMPLES: usize = 50;
/// How often the recorder drains the rings.
pub const TICK: Duration = Duration::from_millis(5);

/// The rings the recorder drains.
pub struct Inputs {
    /// Samples of the running session.
    pub samples: Consumer<Sample>,
    /// Events.
    pub events: Consumer<Event>,
}

/// The session being recorded.
struct Recording {
    id: i64,
    metrics: Option<MetricsConfig>,
    chunk: Vec<Sample>,
    /// The next chunk's number. A chunk that could not be kept still takes its number, so the
    /// stored numbers show the gap.
    seq: i64,
    /// Samples received from the control thread.
    received: i64,
    /// Samples received but not kept (the writer's buffer was full).
    lost: i64,
    writer: SessionWriter,
    frame: Vec<Sample>,
    /// The first sample's θ (deg): where the wrist rested when the session started.
    start_deg: Option<PerJoint<f64>>,
}

impl Recording {
    /// The writer's buffer was found full: the session is faulted and nothing more is kept.
    fn storage_failed(&self) -> bool {
        self.lost > 0
    }
}

/// Run the recorder until the control thread has ended and its rings are empty.
pub async fn run(robot: Arc<Robot>, store: Store, mut inputs: Inputs) {
    let mut current: Option<Recording> = None;
    let mut tick = tokio::time::interval(TICK);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        drain_samples(&robot, &mut inputs, &mut current).await;
        while let Ok(ev) = inputs.events.pop() {
            // Samples pushed before the event belong to the session it may end.
            drain_samples(&robot, &mut inputs, &mut current).await;
            handle(&robot, &store, ev, &mut current).await;
            // A session that just started may have samples waiting.
            drain_samples(&robot, &mut inputs, &mut current).await;
        }
        if inputs.events.is_abandoned() && inputs.events.is_empty() && inputs.samples.is_empty() {
            return;
        }
    }
}

async fn drain_samples(robot: &Robot, inputs: &mut Inputs, current: &mut Option<Recording>) {
    let Some(rec) = current.as_mut() else {
        // Samples wait in the ring until their session's `Started` has been handled.
        return;
    };
    let live = robot.frames.receiver_count() > 0;
    loop {
        // A session's samples count k = 0, 1, …: a 0 after others is the next session's first,
        // which waits for this one's `Done`.
        match inputs.samples.peek() {
            Ok(s) if s.k == 0 && rec.received > 0 => return,
            Ok(_) => {}
            Err(_) => return,
        }
        let Ok(s) = inputs.samples.pop() else { return };
        rec.start_deg.get_or_insert(s.theta_deg);
        rec.received += 1;
        rec.chunk.push(s);
        if live {
            rec.frame.push(s);
            if rec.frame.len() == FRAME_SAMPLES {
                send_frame(robot, rec);
            }
        }
        if rec.chunk.len() == CHUNK {
            room(robot, rec).await;
            flush(robot, rec);
        }
    }
}

/// Off the wall clock nothing is real-time, and the simulated robot outruns any database: while
/// the database takes writes (no error), wait for room in the writer's buffer rather than fault
/// the session (the control thread then waits for the sample ring). A database that refuses
/// writes still faults it.
async fn room(robot: &Robot, rec: &Recording) {
    if robot.clock != "virtual" {
        return;
    }
    while !rec.storage_failed() && !rec.writer.has_room() && robot.storage.status().error.is_none()
    {
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
}

/// Hand the buffered samples to the writer as the next chunk; when its buffer is full, fault
/// the session (robot to its safe state) and count the samples as lost.
fn flush(robot: &Robot, rec: &mut Recording) {
    if rec.chunk.is_empty() {
        return;
    }
    let samples = std::mem::replace(&mut rec.chunk, Vec::with_capacity(CHUNK));
    if rec.storage_failed() || !rec.writer.has_room() {
        if !rec.storage_failed() {
            tracing::error!(
                session = rec.id,
                "{} s of samples wait for the database: faulting the session",
                writer::MAX_PENDING_CHUNKS
            );
            if robot.send(ToControl::Fault(Fault::Storage)).is_err() {
                tracing::error!(
                    session = rec.id,
                    "the control thread did not take the fault"
                );
            }
        }
        rec.lost += samples.len() as i64;
    } else {
        rec.writer.chunk(rec.seq, samples);
    }
    rec.seq += 1;
}

fn send_frame(robot: &Robot, rec: &mut Recording) {
    if rec.frame.is_empty() {
        return;
    }
    let f = &rec.frame;
    let col = |get: fn(&Sample) -> [f64; JOINTS]| -> ByJoint<Vec<f64>> {
        ByJoint::from(std::array::from_fn(|j| {
            f.iter().map(|s| get(s)[j]).collect()
        }))
    };
    let frame = json!({
        "type": "samples",
        "session_id": rec.id,
        "k0": f[0].k,
        "dt_s": 1e-3,
        "t_s": f.iter().map(|s| s.t_s).collect::<Vec<_>>(),
        "theta_d_deg": col(|s| s.theta_d_deg),
        "theta_deg": col(|s| s.theta_deg),
        "e1_deg": col(|s| s.e1_deg),
        "u_bar": col(|s| s.u_bar),
        "d_hat_deg_s2": col(|s| s.d_hat_deg_s2),
    });
    let _ = robot.frames.send(Utf8Bytes::from(frame.to_string()));
    rec.frame.clear();
}

/// A state or fault message for live subscribers.
pub(super) fn notify(robot: &Robot, v: serde_json::Value) {
    let _ = robot.frames.send(Utf8Bytes::from(v.to_string()));
}

async fn handle(robot: &Arc<Robot>, store: &Store, ev: Event, current: &mut Option<Recording>) {
    match ev {
        Event::Started { id } => {
            let Some(Pending { metrics, reply }) = robot.take_pending(id) else {
                // Its start was withdrawn (Robot::start timed out): nobody records it, so it
                // must not move the robot.
                tracing::error!(session = id, "started without a pending start: stopping it");
                let _ = robot.send(ToControl::Stop);
                return;
            };
            *current = Some(Recording {
                id,
                metrics,
                chunk: Vec::with_capacity(CHUNK),
                seq: 0,
                received: 0,
                lost: 0,
                writer: SessionWriter::spawn(robot.clone(), store.clone(), id),
                frame: Vec::with_capacity(FRAME_SAMPLES),
                start_deg: None,
            });
            let _ = reply.send(Ok(()));
            notify(
                robot,
                json!({"type": "state", "session_id": id, "status": "running", "reason": null}),
            );
        }
        Event::Refused { reason, run } => {
            if let Some(p) = robot.take_pending(run.id) {
                let _ = p.reply.send(Err(reason.to_owned()));
            }
        }
        Event::Done {
            end,
            dropped_samples,
            timing,
            run,
        } => {
            let Some(mut rec) = current.take().filter(|r| r.id == run.id) else {
                tracing::error!(session = run.id, "ended without a recording");
                return;
            };
            send_frame(robot, &mut rec);
            room(robot, &rec).await;
            flush(robot, &mut rec);
            let (status, reason) = outcome(robot, &rec, end);
            if matches!(status, Status::Faulted) || matches!(end, End::EStopped) {
                robot.set_fault(reason.clone());
            }
            let result = assessment_result(&run);
            // Outcomes are a completed exercise's only (issue 13: an aborted session reports
            // null, never a figure of the part it ran).
            let replay = match (status, rec.start_deg) {
                (Status::Completed, Some(at)) => super::outcomes::Replay::of(run, at),
                _ => None,
            };
            rec.writer.end(writer::End {
                status,
                reason,
                dropped_samples: dropped_samples as i64 + rec.lost,
                timing,
                metrics: rec.metrics,
                result,
                replay,
            });
        }
        Event::Tripped(f) => {
            robot.set_fault(Some(f.to_string()));
            notify(robot, json!({"type": "fault", "reason": f.to_string()}));
        }
        Event::Reset => {
            robot.set_fault(None);
            notify(robot, json!({"type": "reset"}));
        }
    }
}

/// An assessment's result, as the API shows it (`GET /assessments/{id}`): the program's
/// result with its per-joint parts keyed by joint name, and `rom_deg` and
/// `suggested_range_deg` per joint at the top for a quick read. `None` for an exercise.
fn assessment_result(run: &Run) -> Option<serde_json::Value> {
    let Motion::Assessment(p) = &run.motion else {
        return None;
    };
    let r = p.result();
    let by_joint = |f: &dyn Fn(&carpal_control::assessment::JointResult) -> serde_json::Value| {
        let mut m = serde_json::Map::new();
        for j in Joint::ALL {
            let v = r.joints[j.index()]
                .as_ref()
                .map_or(serde_json::Value::Null, f);
            m.insert(j.name().to_owned(), v);
        }
        serde_json::Value::Object(m)
    };
    Some(json!({
        "kind": r.kind,
        "complete": r.complete,
        "suggested_range_basis": r.suggested_range_basis,
        "rom_deg": by_joint(&|j| json!(j.rom_deg)),
        "suggested_range_deg": by_joint(&|j| json!(j.suggested_range_deg)),
        "joints": by_joint(&|j| serde_json::to_value(j).unwrap_or_default()),
    }))
}

/// A session's final status and reason. A session that lost samples to storage is faulted
/// "storage failed" even if the thread ended it another way first (unless an e-stop or another
/// fault did, which stays its reason); a stop the server made at shutdown says so.
fn outcome(robot: &Robot, rec: &Recording, end: End) -> (Status, Option<String>) {
    let storage = || (Status::Faulted, Some(Fault::Storage.to_string()));
    match end {
        End::Completed | End::Stopped if rec.storage_failed() => storage(),
        End::Completed => (Status::Completed, None),
        End::Stopped => (Status::Stopped, robot.take_stop_reason(rec.id)),
        End::EStopped => (Status::Stopped, Some(Fault::EStop.to_string())),
        End::Faulted(f) => (Status::Faulted, Some(f.to_string())),
    }
}

/// What the writer computes from a session's stored samples: the `carpal simulate` metrics per
/// joint, and when `outcomes` is given the clinical outcomes, their resistance from the robot's
/// share of D̂ that a [`super::outcomes::Replay`] found (null without it). One joint's signals
/// at a time are read, to keep memory at one joint's trace.
pub async fn session_summary(
    store: &Store,
    id: i64,
    stored: i64,
    config: &MetricsConfig,
    outcomes: Option<Option<&PerJoint<Vec<f64>>>>,
) -> Result<(Option<serde_json::Value>, Option<serde_json::Value>), crate::store::Error> {
    if stored == 0 {
        return Ok((None, None));
    }
    let mut per = Vec::with_capacity(JOINTS);
    let mut per_outcomes = Vec::with_capacity(JOINTS);
    for joint in Joint::ALL {
        let j = joint.index();
        let n = stored as usize;
        let mut cols: [Vec<f64>; 7] = std::array::from_fn(|_| Vec::with_capacity(n));
        let mut seq = 0;
        loop {
            let chunks = store.chunks(id, seq, 32).await?;
            let Some(last) = chunks.last() else { break };
            seq = last.seq + 1;
            for c in &chunks {
                for s in c.samples()? {
                    for (col, x) in cols.iter_mut().zip([
                        s.e1_deg[j],
                        s.e2_deg_s[j],
                        s.theta_deg[j],
                        s.omega_deg_s[j],
                        s.u_bar[j],
                        s.theta_d_deg[j],
                        s.d_hat_deg_s2[j],
                    ]) {
                        col.push(x);
                    }
                }
            }
        }
        let [e1, e2, th, om, u, th_d, d_hat] = &cols;
        per.push(joint_metrics(
            config,
            &JointTrace {
                joint,
                e1_deg: e1,
                e2_deg_s: e2,
                theta_deg: th,
                omega_deg_s: om,
                u_bar: u,
            },
        ));
        if let Some(share) = outcomes {
            let signals = super::outcomes::JointSignals {
                theta_d_deg: th_d,
                theta_deg: th,
                omega_deg_s: om,
                d_hat_deg_s2: d_hat,
            };
            let share = share.map(|s| s[j].as_slice());
            per_outcomes.push(super::outcomes::joint(j, &signals, share));
        }
    }
    let by_joint = ByJoint {
        FE: per[0],
        AA: per[1],
        PS: per[2],
    };
    let mut v = serde_json::to_value(by_joint).unwrap_or_default();
    uncovered_to_null(&mut v, stored as f64 * config.dt_s, config);
    let outcomes = <[serde_json::Value; JOINTS]>::try_from(per_outcomes)
        .ok()
        .map(super::outcomes::by_joint);
    Ok((Some(v), outcomes))
}

/// A metric whose window the record does not cover is null, never 0 (issue 13: an e-stopped
/// 9.5 s session reported RMSE 0.000 and band 0.000, and the trend plotted that as
/// improvement): e_m needs the whole of [0, e_m_window_s), RMSE, band and settling time some of
/// [steady_from_s, end).
fn uncovered_to_null(metrics: &mut serde_json::Value, ran_s: f64, config: &MetricsConfig) {
    let mut nulls = Vec::new();
    if ran_s < config.e_m_window_s {
        nulls.push("e_m_deg");
    }
    if ran_s <= config.steady_from_s {
        nulls.extend(["rmse_deg", "band_deg", "t_s_s"]);
    }
    for j in Joint::ALL {
        if let Some(m) = metrics.get_mut(j.name()).and_then(|m| m.as_object_mut()) {
            for k in &nulls {
                m.insert((*k).to_owned(), serde_json::Value::Null);
            }
        }
    }
}

/// After the start-up repair: the metrics of each `interrupted` session in `ids`, from the
/// chunks it kept (issue 11: interrupted sessions had none).
pub async fn complete_interrupted(store: Store, ids: Vec<i64>) {
    for id in ids {
        let r = async {
            let Some(s) = store.session(id).await? else {
                return Ok(());
            };
            if s.kind != crate::model::Kind::Exercise {
                // An assessment's result lives in its program, which died with the server.
                return Ok(());
            }
            let Ok(trajectory) = super::plan::trajectory(&s.trajectory) else {
                tracing::error!(session = id, "stored trajectory does not parse: no metrics");
                return Ok(());
            };
            let config = super::plan::metrics_config(&s.bounds, s.duration_s, &trajectory);
            if let (Some(m), _) = session_summary(&store, id, s.samples, &config, None).await? {
                store.set_interrupted_metrics(id, &m).await?;
            }
            Ok::<(), crate::store::Error>(())
        }
        .await;
        if let Err(e) = r {
            tracing::error!(
                session = id,
                "cannot compute the interrupted session's metrics: {e}"
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use carpal_control::Bounds;

    fn metrics() -> serde_json::Value {
        let m = json!({"e_m_deg": 0.0, "rmse_deg": 0.0, "band_deg": 0.0, "t_s_s": 0.0,
                       "violations": 0});
        json!({"FE": m, "AA": m, "PS": m})
    }

    #[test]
    fn metrics_whose_window_a_short_record_misses_are_null() {
        let config = MetricsConfig::paper(1e-3, None, Bounds::PAPER);
        // The e-stopped session: 9.5 s, before the 10 s steady window.
        let mut m = metrics();
        uncovered_to_null(&mut m, 9.5, &config);
        for j in ["FE", "AA", "PS"] {
            for k in ["rmse_deg", "band_deg", "t_s_s"] {
                assert!(m[j][k].is_null(), "{j} {k}: {m}");
            }
            assert_eq!(m[j]["e_m_deg"], 0.0, "e_m's 5 s window is covered");
            assert_eq!(m[j]["violations"], 0);
        }
        let mut m = metrics();
        uncovered_to_null(&mut m, 3.0, &config);
        assert!(m["FE"]["e_m_deg"].is_null());
        let mut m = metrics();
        uncovered_to_null(&mut m, 10.5, &config);
        assert_eq!(
            m,
            metrics(),
            "a record past both windows keeps every figure"
        );
    }
}
