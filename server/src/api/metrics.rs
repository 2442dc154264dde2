//! `GET /metrics` (issue 15): the node's counters in the Prometheus text format (version
//! 0.0.4) for the clinic's monitoring: the control loop's timing, the robot's state, records
//! by kind and status (the whole database's), samples written and lost, storage errors, the
//! device link's counters, login failures. Numbers only, no patient data; no token needed, as
//! for `/healthz` (keep it on the clinic's network).

use super::AppState;
use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;
use std::fmt::Write;
use std::sync::atomic::Ordering;

const THREAD_STATES: [&str; 5] = ["idle", "running", "estop", "faulted", "stopped"];

/// One metric family: its help, type and samples (`labels` without braces, value).
fn family(out: &mut String, name: &str, kind: &str, help: &str, samples: &[(String, f64)]) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} {kind}");
    for (labels, v) in samples {
        if labels.is_empty() {
            let _ = writeln!(out, "{name} {v}");
        } else {
            let _ = writeln!(out, "{name}{{{labels}}} {v}");
        }
    }
}

/// A label value, escaped as the text format wants.
fn esc(s: &str) -> String {
    s.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

/// The node's counters in the Prometheus text format (0.0.4), without authentication; also at
/// `/metrics`, where Prometheus looks by default (docs/operations.md lists them).
#[utoipa::path(get, path = "/metrics", tag = "device", security(()),
    responses((status = 200, content_type = "text/plain", body = String)))]
pub async fn metrics(State(state): State<AppState>) -> impl IntoResponse {
    let robot = format!("robot=\"{}\"", esc(&state.node.robot));
    let one = |v: f64| vec![(robot.clone(), v)];
    let st = state.robot.status();
    let health = &state.robot.storage;
    let storage = health.status();
    let mut out = String::new();
    family(
        &mut out,
        "carpal_loop_periods_total",
        "counter",
        "Control periods run since the server started.",
        &one(st.periods as f64),
    );
    family(
        &mut out,
        "carpal_loop_late_periods_total",
        "counter",
        "Control periods woken more than 1 ms late since the server started.",
        &one(st.overruns as f64),
    );
    family(
        &mut out,
        "carpal_loop_wake_latency_microseconds",
        "gauge",
        "Wake-up latency of the control loop since the server started (p50, p99, max; \
         refreshed every second).",
        &[
            ("0.5", st.wake_p50_us),
            ("0.99", st.wake_p99_us),
            ("1", st.wake_max_us),
        ]
        .map(|(q, v)| (format!("{robot},quantile=\"{q}\""), v)),
    );
    family(
        &mut out,
        "carpal_robot_state",
        "gauge",
        "1 for the robot's state now, 0 for the others.",
        &THREAD_STATES.map(|s| {
            (
                format!("{robot},state=\"{s}\""),
                f64::from(u8::from(st.state.as_str() == s)),
            )
        }),
    );
    family(
        &mut out,
        "carpal_samples_written_total",
        "counter",
        "Samples stored since the server started.",
        &one(health.samples_written.load(Ordering::Relaxed) as f64),
    );
    family(
        &mut out,
        "carpal_samples_lost_total",
        "counter",
        "Samples of records ended since the server started that were not stored \
         (their dropped_samples).",
        &one(health.samples_lost.load(Ordering::Relaxed) as f64),
    );
    family(
        &mut out,
        "carpal_storage_write_errors_total",
        "counter",
        "Writes of samples or of a record's end that the database refused (each retried).",
        &one(health.write_errors.load(Ordering::Relaxed) as f64),
    );
    family(
        &mut out,
        "carpal_storage_pending_chunks",
        "gauge",
        "Chunks of samples (1 s each) waiting in memory for the database.",
        &one(storage.pending_chunks as f64),
    );
    family(
        &mut out,
        "carpal_storage_ok",
        "gauge",
        "1 when nothing waits for the database and its last write succeeded.",
        &one(f64::from(u8::from(storage.ok))),
    );
    let link = st.link;
    for (name, help, v) in [
        (
            "carpal_link_measurements_total",
            "Measurement frames received from the device.",
            link.measurements,
        ),
        (
            "carpal_link_lost_total",
            "Measurement frames lost (sequence gaps).",
            link.lost,
        ),
        (
            "carpal_link_rejected_total",
            "Chunks of bytes thrown away (bad CRC or framing).",
            link.rejected,
        ),
        (
            "carpal_link_reconnects_total",
            "Times the device link was reopened.",
            link.reconnects,
        ),
    ] {
        family(&mut out, name, "counter", help, &one(v as f64));
    }
    family(
        &mut out,
        "carpal_logins_failed_total",
        "counter",
        "Logins refused for a wrong user name or password since the server started.",
        &[(
            String::new(),
            state.limiter.failures.load(Ordering::Relaxed) as f64,
        )],
    );
    family(
        &mut out,
        "carpal_logins_limited_total",
        "counter",
        "Logins refused by the per-minute limit since the server started.",
        &[(
            String::new(),
            state.limiter.limited.load(Ordering::Relaxed) as f64,
        )],
    );
    let counts = state.store.record_counts().await;
    family(
        &mut out,
        "carpal_database_up",
        "gauge",
        "1 when the database answered this scrape.",
        &[(String::new(), f64::from(u8::from(counts.is_ok())))],
    );
    if let Ok(counts) = counts {
        family(
            &mut out,
            "carpal_records",
            "gauge",
            "Sessions and assessments in the database, by kind and status (every robot's).",
            &counts
                .iter()
                .map(|(k, s, n)| {
                    (
                        format!("kind=\"{}\",status=\"{}\"", esc(k), esc(s)),
                        *n as f64,
                    )
                })
                .collect::<Vec<_>>(),
        );
    }
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        out,
    )
}
