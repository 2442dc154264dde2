//! The session writer (DESIGN §7: a storage failure is a fault like any other, never a silent
//! gap). The recorder hands each full chunk of samples to its session's writer task and goes
//! back to draining the control thread's rings at once, so a slow or failing database never
//! backs samples up into the real-time ring. The writer stores chunks in order and retries a
//! chunk the database refuses, with backoff, until it takes it. Chunks not yet stored are the
//! session's buffer: at most [`MAX_PENDING_CHUNKS`] (10 s of samples). When the recorder finds
//! the buffer full it faults the session ("storage failed", the robot to its safe state) and
//! counts every sample it cannot keep, so `samples + dropped_samples` is exactly the number of
//! periods the session ran. The session's end (status, reason, counts, metrics) is retried in
//! the same way until the database takes it; if the server stops first, the next start marks
//! the session `interrupted` from its stored chunks.
//!
//! [`StorageHealth`] is the state of all writers, for `GET /device` and for refusing a start
//! while storage fails.

use super::Robot;
use crate::model::{LoopTiming, Status};
use crate::rt::control::Sample;
use crate::store::samples::Packed;
use crate::store::sessions::Finish;
use crate::store::{self, Store};
use carpal_control::metrics::MetricsConfig;
use serde_json::json;
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::mpsc;

/// Chunks of a session (1 s each) kept for the database while it refuses them: 10 s.
pub const MAX_PENDING_CHUNKS: usize = 10;
/// The first retry of a refused write waits this long; each further retry twice as long, up
/// to [`MAX_BACKOFF`].
pub const FIRST_BACKOFF: Duration = Duration::from_millis(50);
/// The longest wait between retries.
pub const MAX_BACKOFF: Duration = Duration::from_secs(2);

/// Whether the database takes what the recorder writes, across all sessions.
#[derive(Debug, Default)]
pub struct StorageHealth {
    pending_chunks: AtomicUsize,
    /// Since the server started (for `GET /metrics`): samples stored, samples of ended
    /// records that were not (`dropped_samples`), and writes the database refused.
    pub samples_written: AtomicU64,
    pub samples_lost: AtomicU64,
    pub write_errors: AtomicU64,
    /// Sessions ended whose end the database has not yet taken: how they ended.
    ends: Mutex<HashMap<i64, (Status, Option<String>)>>,
    error: Mutex<Option<String>>,
}

/// [`StorageHealth`] at one moment.
#[derive(Clone, Debug, PartialEq, serde::Serialize, utoipa::ToSchema)]
pub struct StorageStatus {
    /// Nothing waits for the database and its last write succeeded.
    pub ok: bool,
    /// Chunks of samples (1 s each) kept in memory because the database refused them.
    pub pending_chunks: usize,
    /// Session ends (status, counts, metrics) not yet recorded.
    pub pending_ends: usize,
    /// The database's last error, until everything pending is written.
    pub error: Option<String>,
}

impl StorageHealth {
    /// The state now.
    pub fn status(&self) -> StorageStatus {
        let pending_chunks = self.pending_chunks.load(Ordering::Acquire);
        let pending_ends = self.ends().len();
        let error = self.error.lock().unwrap_or_else(|p| p.into_inner()).clone();
        StorageStatus {
            ok: pending_chunks == 0 && pending_ends == 0 && error.is_none(),
            pending_chunks,
            pending_ends,
            error,
        }
    }

    /// How session `id` ended, while the database refuses writes and has not yet taken its
    /// end. (Not while storage is healthy: then the end is recorded within moments, and a client
    /// that sees the status change may take the record as final.)
    pub fn unrecorded_end(&self, id: i64) -> Option<(Status, Option<String>)> {
        let failing = self.error.lock().unwrap_or_else(|p| p.into_inner());
        failing.as_ref()?;
        self.ends().get(&id).cloned()
    }

    fn ends(&self) -> std::sync::MutexGuard<'_, HashMap<i64, (Status, Option<String>)>> {
        self.ends.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn failed(&self, e: &store::Error) {
        *self.error.lock().unwrap_or_else(|p| p.into_inner()) = Some(e.to_string());
    }

    /// After a successful write: the error clears once nothing else waits.
    fn succeeded(&self) {
        let mut err = self.error.lock().unwrap_or_else(|p| p.into_inner());
        if self.pending_chunks.load(Ordering::Acquire) == 0 && self.ends().is_empty() {
            *err = None;
        }
    }

    /// Wait until nothing waits for the database, for at most `limit`; whether it emptied.
    pub async fn drained(&self, limit: Duration) -> bool {
        let t0 = tokio::time::Instant::now();
        loop {
            let s = self.status();
            if s.pending_chunks == 0 && s.pending_ends == 0 {
                return true;
            }
            if t0.elapsed() >= limit {
                return false;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
}

/// How a session ended, as the recorder hands it to the writer.
pub struct End {
    /// Final status.
    pub status: Status,
    /// Why.
    pub reason: Option<String>,
    /// Samples lost for the record: the control thread's ring overflows plus the samples the
    /// recorder could not keep once the buffer was full.
    pub dropped_samples: i64,
    /// The loop's timing during the session.
    pub timing: LoopTiming,
    /// How to compute its metrics (an exercise's; an assessment has none).
    pub metrics: Option<MetricsConfig>,
    /// An assessment's result.
    pub result: Option<serde_json::Value>,
    /// A completed exercise's replay on the model, for its outcomes.
    pub replay: Option<super::outcomes::Replay>,
}

enum Job {
    Chunk { seq: i64, samples: Vec<Sample> },
    End(Box<End>),
}

/// The recorder's end of a session's writer.
pub struct SessionWriter {
    id: i64,
    tx: mpsc::UnboundedSender<Job>,
    /// This session's chunks not yet stored.
    pending: Arc<AtomicUsize>,
    health: Arc<StorageHealth>,
}

impl SessionWriter {
    /// Spawn the writer task of session `id`.
    pub fn spawn(robot: Arc<Robot>, store: Store, id: i64) -> SessionWriter {
        let (tx, rx) = mpsc::unbounded_channel();
        let pending = Arc::new(AtomicUsize::new(0));
        let health = robot.storage.clone();
        tokio::spawn(run(robot, store, id, rx, pending.clone()));
        SessionWriter {
            id,
            tx,
            pending,
            health,
        }
    }

    /// Whether another chunk fits the buffer.
    pub fn has_room(&self) -> bool {
        self.pending.load(Ordering::Acquire) < MAX_PENDING_CHUNKS
    }

    /// Queue chunk `seq` (the caller has checked [`SessionWriter::has_room`]).
    pub fn chunk(&self, seq: i64, samples: Vec<Sample>) {
        self.pending.fetch_add(1, Ordering::AcqRel);
        self.health.pending_chunks.fetch_add(1, Ordering::AcqRel);
        if self.tx.send(Job::Chunk { seq, samples }).is_err() {
            // The task is gone (the runtime is shutting down): nothing waits any more.
            self.pending.fetch_sub(1, Ordering::AcqRel);
            self.health.pending_chunks.fetch_sub(1, Ordering::AcqRel);
            tracing::error!(session = self.id, "the session writer has gone");
        }
    }

    /// Queue the session's end, behind its chunks.
    pub fn end(self, end: End) {
        let how = (end.status, end.reason.clone());
        self.health.ends().insert(self.id, how);
        if self.tx.send(Job::End(Box::new(end))).is_err() {
            self.health.ends().remove(&self.id);
            tracing::error!(session = self.id, "the session writer has gone");
        }
    }
}

/// Retry `op` with backoff until it succeeds; every failure shows in `health`.
async fn retry<T, F, Fut>(health: &StorageHealth, id: i64, what: &str, mut op: F) -> T
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Result<T, store::Error>>,
{
    let mut wait = FIRST_BACKOFF;
    let mut failures = 0u32;
    loop {
        match op().await {
            Ok(v) => {
                if failures > 0 {
                    tracing::warn!(session = id, "stored {what} after {failures} failed tries");
                }
                return v;
            }
            Err(e) => {
                health.failed(&e);
                health.write_errors.fetch_add(1, Ordering::Relaxed);
                if failures == 0 {
                    tracing::error!(session = id, "cannot store {what} (retrying): {e}");
                }
                failures += 1;
                tokio::time::sleep(wait).await;
                wait = (wait * 2).min(MAX_BACKOFF);
            }
        }
    }
}

async fn run(
    robot: Arc<Robot>,
    store: Store,
    id: i64,
    mut rx: mpsc::UnboundedReceiver<Job>,
    pending: Arc<AtomicUsize>,
) {
    let health = robot.storage.clone();
    let mut stored: i64 = 0;
    while let Some(job) = rx.recv().await {
        match job {
            Job::Chunk { seq, samples } => {
                // Encoded once, however many tries the database needs, and not on the async
                // threads (a few ms of zstd).
                let packed = tokio::task::spawn_blocking(move || Packed::new(&samples))
                    .await
                    .expect("encoding a chunk does not panic");
                retry(&health, id, "samples", || async {
                    match store.insert_chunk(id, seq, &packed).await {
                        // Stored by an earlier try whose answer was lost.
                        Err(e) if store::is_unique_violation(&e) => Ok(()),
                        r => r,
                    }
                })
                .await;
                stored += packed.samples();
                health
                    .samples_written
                    .fetch_add(packed.samples() as u64, Ordering::Relaxed);
                pending.fetch_sub(1, Ordering::AcqRel);
                health.pending_chunks.fetch_sub(1, Ordering::AcqRel);
                health.succeeded();
            }
            Job::End(end) => {
                health
                    .samples_lost
                    .fetch_add(end.dropped_samples.max(0) as u64, Ordering::Relaxed);
                finish(&robot, &store, &health, id, stored, *end).await;
                health.ends().remove(&id);
                health.succeeded();
                let _ = robot.finished.send(id);
                // The decimated series the report plots and retention keeps, once the end is
                // recorded and counted (reading the samples again takes up to a second); made
                // again when first asked for if it cannot be stored now.
                if stored > 0
                    && let Err(e) = store.make_envelope(id).await
                {
                    tracing::warn!(session = id, "cannot store the decimated series: {e}");
                }
                return;
            }
        }
    }
}

/// Record the session's end once its chunks are stored: metrics from the stored samples, the
/// status only if it is still `running` (a start-up repair may have marked it `interrupted`).
async fn finish(
    robot: &Robot,
    store: &Store,
    health: &StorageHealth,
    id: i64,
    stored: i64,
    end: End,
) {
    let (metrics, outcomes) = match &end.metrics {
        None => (None, None),
        Some(config) => {
            let outcomes = end.replay.is_some();
            // The robot's share of D̂, by a replay of the session on the model: only for a
            // record with no gap, which the replay's periods line up with. CPU-bound (about
            // 1.3 ms per second of session in release, docs/assessments.md): off the runtime.
            let share = match end.replay {
                Some(replay) if end.dropped_samples == 0 => {
                    let periods = stored as usize;
                    tokio::task::spawn_blocking(move || replay.robot_share(periods))
                        .await
                        .inspect_err(|e| tracing::error!(session = id, "the replay failed: {e}"))
                        .ok()
                }
                _ => None,
            };
            let summary = super::recorder::session_summary(
                store,
                id,
                stored,
                config,
                outcomes.then_some(share.as_ref()),
            );
            match summary.await {
                Ok(m) => m,
                Err(e) => {
                    tracing::error!(session = id, "cannot compute metrics: {e}");
                    (None, None)
                }
            }
        }
    };
    let f = Finish {
        status: end.status,
        reason: end.reason.as_deref(),
        metrics,
        outcomes,
        timing: Some(end.timing),
        samples: stored,
        dropped_samples: end.dropped_samples,
        result: end.result.clone(),
    };
    let recorded = retry(health, id, "the end of the session", || {
        store.finish_session(id, &f)
    })
    .await;
    if !recorded {
        let now = store.session(id).await.ok().flatten().map(|s| s.status);
        tracing::error!(
            session = id,
            "the session was no longer running in the database ({now:?}): its end ({}) was not \
             recorded",
            end.status.as_str()
        );
    }
    super::recorder::notify(
        robot,
        json!({"type": "state", "session_id": id, "status": end.status.as_str(),
               "reason": end.reason}),
    );
}
