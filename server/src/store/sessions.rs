//! Sessions: scheduled, run, finished. Status changes are conditional updates
//! (`WHERE status = …`), so two requests can never both move a session out of one state.

use super::patients::json;
use super::{Error, Store, now};
use crate::model::{Kind, LoopTiming, SessionBounds, Status};

/// A session record.
#[derive(Clone, Debug, PartialEq, serde::Serialize, utoipa::ToSchema)]
pub struct Session {
    /// Session id.
    pub id: i64,
    /// Whose session.
    pub patient_id: i64,
    /// The robot it is for (`GET /robots`); `null` for a record made before robots were named,
    /// which belongs to the database's one robot.
    pub robot: Option<String>,
    /// The trajectory: a catalogue name or a trajectory object; null for an assessment (its
    /// program is in `assessment`).
    #[schema(value_type = Option<Object>)]
    pub trajectory: serde_json::Value,
    /// The exercises it was scheduled from, as planned for the patient's range (the
    /// trajectory is generated from them); null for a session given a trajectory.
    #[schema(value_type = Option<Vec<crate::session::exercise::PlannedExercise>>)]
    pub exercises: Option<serde_json::Value>,
    /// Controller name.
    pub controller: String,
    /// The controller's parameters.
    #[schema(value_type = Object)]
    pub params: serde_json::Value,
    /// Length (s).
    pub duration_s: f64,
    /// Constraint bounds.
    pub bounds: SessionBounds,
    /// When it is planned (RFC 3339).
    pub scheduled_for: String,
    /// Where it is in its life.
    pub status: Status,
    /// Why it ended so (faults, e-stop), if it did.
    pub reason: Option<String>,
    /// Who scheduled it.
    pub created_by: Option<i64>,
    /// Scheduled at (RFC 3339).
    pub created_at: String,
    /// Started (RFC 3339).
    pub started_at: Option<String>,
    /// Ended (RFC 3339).
    pub ended_at: Option<String>,
    /// Per-joint metrics (keyed FE, AA, PS) once it ended with samples.
    #[schema(value_type = Option<Object>)]
    pub metrics: Option<serde_json::Value>,
    /// Clinical outcomes per joint (keyed FE, AA, PS) once an exercise completed; null when it
    /// did not (docs/assessments.md, "Session outcomes").
    #[schema(value_type = Option<Object>)]
    pub outcomes: Option<serde_json::Value>,
    /// The control loop's timing while it ran.
    pub timing: Option<LoopTiming>,
    /// Samples stored.
    pub samples: i64,
    /// Samples the recorder never received (the ring overflowed).
    pub dropped_samples: i64,
    /// An exercise, or an assessment (`GET /assessments/{id}` shows it as one).
    pub kind: Kind,
    /// An assessment's configuration.
    #[schema(value_type = Option<Object>)]
    pub assessment: Option<serde_json::Value>,
    /// An assessment's result, once it ended.
    #[schema(value_type = Option<Object>)]
    pub result: Option<serde_json::Value>,
    /// When an assessment's suggested range was accepted as the patient's safe range.
    pub accepted_at: Option<String>,
    /// Who accepted it.
    pub accepted_by: Option<i64>,
    /// The therapist's clinical notes, once written.
    pub notes: Option<SessionNotes>,
    /// Who started it and who last wrote its notes, from the audit log (in the answers about one
    /// session; null in lists).
    pub signed: Option<Signed>,
    /// When retention (`--keep-raw-samples-days`) removed its raw samples (RFC 3339 UTC): its
    /// CSV and Parquet exports are then 410, its metrics, outcomes, notes and decimated series
    /// stay. In the answers about one session; null in lists and while the samples are kept.
    pub raw_samples_removed_at: Option<String>,
    /// What the record still lacks: `notes.stop_reason` when it ended early (an e-stop, a stop,
    /// a fault, an interruption) and nobody has said why.
    pub missing: Vec<String>,
}

/// Who did what to a session, from the audit log.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, utoipa::ToSchema)]
pub struct Signed {
    /// Who started it (user name; null if not recorded, or the user was removed).
    pub started_by: Option<String>,
    /// Who last wrote its notes.
    pub notes_by: Option<String>,
    /// When (RFC 3339).
    pub notes_at: Option<String>,
}

/// A therapist's notes on a session.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SessionNotes {
    /// Pain before the session, NRS 0-10.
    #[schema(minimum = 0, maximum = 10)]
    pub pain_before: Option<u8>,
    /// Pain after, NRS 0-10.
    #[schema(minimum = 0, maximum = 10)]
    pub pain_after: Option<u8>,
    /// Fatigue after, 0-10.
    #[schema(minimum = 0, maximum = 10)]
    pub fatigue: Option<u8>,
    /// Why it ended early (asked for when it did).
    #[schema(max_length = 1000)]
    pub stop_reason: Option<String>,
    /// Free text (at most 4000 bytes).
    #[schema(max_length = 4000)]
    #[serde(default)]
    pub text: String,
}

/// A session to schedule.
pub struct NewSession {
    /// Whose.
    pub patient_id: i64,
    /// For which robot.
    pub robot: String,
    /// Trajectory spec.
    pub trajectory: serde_json::Value,
    /// The exercises it is made from, as planned.
    pub exercises: Option<serde_json::Value>,
    /// Controller name.
    pub controller: String,
    /// Its parameters.
    pub params: serde_json::Value,
    /// Length (s).
    pub duration_s: f64,
    /// Bounds.
    pub bounds: SessionBounds,
    /// Planned time (stored form).
    pub scheduled_for: String,
    /// Who.
    pub created_by: i64,
}

/// How a session ended.
pub struct Finish<'a> {
    /// Final status.
    pub status: Status,
    /// Why, if not completed.
    pub reason: Option<&'a str>,
    /// Metrics JSON, if computed.
    pub metrics: Option<serde_json::Value>,
    /// Outcomes JSON, if computed.
    pub outcomes: Option<serde_json::Value>,
    /// Loop timing.
    pub timing: Option<LoopTiming>,
    /// Samples stored.
    pub samples: i64,
    /// Samples lost before the recorder.
    pub dropped_samples: i64,
    /// An assessment's result.
    pub result: Option<serde_json::Value>,
}

/// Which sessions to list.
#[derive(Default)]
pub struct Filter {
    /// Only this patient's.
    pub patient_id: Option<i64>,
    /// Only in this state.
    pub status: Option<Status>,
    /// Scheduled at or after (stored form).
    pub from: Option<String>,
    /// Scheduled before (stored form).
    pub to: Option<String>,
    /// Page size.
    pub limit: i64,
    /// Page start.
    pub offset: i64,
    /// `Some(false)`: exercise sessions only; `Some(true)`: assessments only; `None`: both.
    pub assessments: Option<bool>,
}

#[derive(sqlx::FromRow)]
struct Row {
    id: i64,
    patient_id: i64,
    robot: Option<String>,
    trajectory: String,
    exercises: Option<String>,
    controller: String,
    params: String,
    duration_s: f64,
    bounds: String,
    scheduled_for: String,
    status: String,
    reason: Option<String>,
    created_by: Option<i64>,
    created_at: String,
    started_at: Option<String>,
    ended_at: Option<String>,
    metrics: Option<String>,
    outcomes: Option<String>,
    timing: Option<String>,
    samples: i64,
    dropped_samples: i64,
    kind: String,
    assessment: Option<String>,
    result: Option<String>,
    accepted_at: Option<String>,
    accepted_by: Option<i64>,
    notes: Option<String>,
}

fn decode<T: serde::de::DeserializeOwned>(s: &str) -> Result<T, Error> {
    serde_json::from_str(s).map_err(|e| Error::Decode(Box::new(e)))
}

impl TryFrom<Row> for Session {
    type Error = Error;
    fn try_from(r: Row) -> Result<Session, Error> {
        Ok(Session {
            id: r.id,
            patient_id: r.patient_id,
            robot: r.robot,
            trajectory: decode(&r.trajectory)?,
            exercises: r.exercises.as_deref().map(decode).transpose()?,
            controller: r.controller,
            params: decode(&r.params)?,
            duration_s: r.duration_s,
            bounds: decode(&r.bounds)?,
            scheduled_for: r.scheduled_for,
            status: Status::parse(&r.status)
                .ok_or_else(|| Error::Decode(format!("bad status {}", r.status).into()))?,
            reason: r.reason,
            created_by: r.created_by,
            created_at: r.created_at,
            started_at: r.started_at,
            ended_at: r.ended_at,
            metrics: r.metrics.as_deref().map(decode).transpose()?,
            outcomes: r.outcomes.as_deref().map(decode).transpose()?,
            timing: r.timing.as_deref().map(decode).transpose()?,
            samples: r.samples,
            dropped_samples: r.dropped_samples,
            kind: Kind::parse(&r.kind)
                .ok_or_else(|| Error::Decode(format!("bad kind {}", r.kind).into()))?,
            assessment: r.assessment.as_deref().map(decode).transpose()?,
            result: r.result.as_deref().map(decode).transpose()?,
            accepted_at: r.accepted_at,
            accepted_by: r.accepted_by,
            missing: Vec::new(),
            notes: r.notes.as_deref().map(decode).transpose()?,
            signed: None,
            raw_samples_removed_at: None,
        }
        .with_missing())
    }
}

impl Session {
    /// Fill in `missing`: an early end without a reason in the notes.
    fn with_missing(mut self) -> Self {
        let early = matches!(
            self.status,
            Status::Stopped | Status::Faulted | Status::Interrupted
        );
        let said = self
            .notes
            .as_ref()
            .and_then(|n| n.stop_reason.as_deref())
            .is_some_and(|r| !r.trim().is_empty());
        if early && !said {
            self.missing = vec!["notes.stop_reason".to_owned()];
        }
        self
    }
}

const COLUMNS: &str = "id, patient_id, robot, trajectory, exercises, controller, params, duration_s, bounds, \
    scheduled_for, status, reason, created_by, created_at, started_at, ended_at, metrics, \
    outcomes, timing, samples, dropped_samples, kind, assessment, result, accepted_at, accepted_by, \
    notes";

impl Store {
    /// Schedule a session.
    pub async fn create_session(&self, s: &NewSession) -> Result<Session, Error> {
        let row: Row = sqlx::query_as(&format!(
            "INSERT INTO sessions (patient_id, trajectory, exercises, controller, params, \
             duration_s, bounds, scheduled_for, status, created_by, created_at, robot) \
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8, 'scheduled', $9, $10, $11) \
             RETURNING {COLUMNS}"
        ))
        .bind(s.patient_id)
        .bind(json(&s.trajectory))
        .bind(s.exercises.as_ref().map(json))
        .bind(&s.controller)
        .bind(json(&s.params))
        .bind(s.duration_s)
        .bind(json(&s.bounds))
        .bind(&s.scheduled_for)
        .bind(s.created_by)
        .bind(now())
        .bind(&s.robot)
        .fetch_one(self.pool())
        .await?;
        row.try_into()
    }

    /// Record an assessment about to start: `scheduled` now, to be claimed at once by its
    /// start (the same conditional transition as a session's).
    pub async fn create_assessment(
        &self,
        a: &NewSession,
        kind: Kind,
        config: &serde_json::Value,
    ) -> Result<Session, Error> {
        let row: Row = sqlx::query_as(&format!(
            "INSERT INTO sessions (patient_id, trajectory, controller, params, duration_s, bounds, \
             scheduled_for, status, created_by, created_at, kind, assessment, robot) \
             VALUES ($1, $2, $3, $4, $5, $6, $7, 'scheduled', $8, $9, $10, $11, $12) \
             RETURNING {COLUMNS}"
        ))
        .bind(a.patient_id)
        .bind(json(&a.trajectory))
        .bind(&a.controller)
        .bind(json(&a.params))
        .bind(a.duration_s)
        .bind(json(&a.bounds))
        .bind(&a.scheduled_for)
        .bind(a.created_by)
        .bind(now())
        .bind(kind.as_str())
        .bind(json(config))
        .bind(&a.robot)
        .fetch_one(self.pool())
        .await?;
        row.try_into()
    }

    /// A session by id.
    pub async fn session(&self, id: i64) -> Result<Option<Session>, Error> {
        let row: Option<Row> =
            sqlx::query_as(&format!("SELECT {COLUMNS} FROM sessions WHERE id = $1"))
                .bind(id)
                .fetch_optional(self.pool())
                .await?;
        row.map(Session::try_from).transpose()
    }

    /// Sessions matching `f`, newest scheduled first, with the total before paging.
    pub async fn sessions(&self, f: &Filter) -> Result<(Vec<Session>, i64), Error> {
        let filter = "WHERE ($1 IS NULL OR patient_id = $1) AND ($2 IS NULL OR status = $2) \
                      AND ($3 IS NULL OR scheduled_for >= $3) AND ($4 IS NULL OR scheduled_for < $4) \
                      AND ($7 IS NULL OR (kind <> 'exercise') = $7)";
        let status = f.status.map(Status::as_str);
        let total: i64 = sqlx::query_scalar(&format!("SELECT COUNT(*) FROM sessions {filter}"))
            .bind(f.patient_id)
            .bind(status)
            .bind(&f.from)
            .bind(&f.to)
            .bind(0)
            .bind(0)
            .bind(f.assessments)
            .fetch_one(self.pool())
            .await?;
        let rows: Vec<Row> = sqlx::query_as(&format!(
            "SELECT {COLUMNS} FROM sessions {filter} \
             ORDER BY scheduled_for DESC, id DESC LIMIT $5 OFFSET $6"
        ))
        .bind(f.patient_id)
        .bind(status)
        .bind(&f.from)
        .bind(&f.to)
        .bind(f.limit)
        .bind(f.offset)
        .bind(f.assessments)
        .fetch_all(self.pool())
        .await?;
        let items = rows
            .into_iter()
            .map(Session::try_from)
            .collect::<Result<_, _>>()?;
        Ok((items, total))
    }

    /// Every record of patient `patient_id` that ran and ended (exercises and assessments),
    /// oldest first: the series `GET /patients/{id}/progress` gives.
    pub async fn ended_records(&self, patient_id: i64) -> Result<Vec<Session>, Error> {
        let rows: Vec<Row> = sqlx::query_as(&format!(
            "SELECT {COLUMNS} FROM sessions WHERE patient_id = $1 AND started_at IS NOT NULL \
             AND status IN ('completed', 'stopped', 'faulted', 'interrupted') \
             ORDER BY started_at, id"
        ))
        .bind(patient_id)
        .fetch_all(self.pool())
        .await?;
        rows.into_iter().map(Session::try_from).collect()
    }

    /// Replace a session's notes and audit the change (old and new), in one transaction;
    /// false if there is no such session.
    pub async fn set_notes(
        &self,
        id: i64,
        notes: &SessionNotes,
        user_id: i64,
    ) -> Result<bool, Error> {
        let mut tx = self.write().await?;
        let old: Option<Option<String>> =
            sqlx::query_scalar("SELECT notes FROM sessions WHERE id = $1")
                .bind(id)
                .fetch_optional(&mut *tx)
                .await?;
        let Some(old) = old else { return Ok(false) };
        let new = json(notes);
        sqlx::query("UPDATE sessions SET notes = $1 WHERE id = $2")
            .bind(&new)
            .bind(id)
            .execute(&mut *tx)
            .await?;
        sqlx::query(
            "INSERT INTO audit (at, user_id, action, target, detail) VALUES ($1, $2, 'notes', $3, $4)",
        )
        .bind(now())
        .bind(user_id)
        .bind(format!("session:{id}"))
        .bind(format!("{} -> {new}", old.as_deref().unwrap_or("null")))
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(true)
    }

    /// Move a scheduled session to a new time; false unless it was `scheduled`.
    pub async fn reschedule(&self, id: i64, scheduled_for: &str) -> Result<bool, Error> {
        let n = sqlx::query(
            "UPDATE sessions SET scheduled_for = $1 WHERE id = $2 AND status = 'scheduled'",
        )
        .bind(scheduled_for)
        .bind(id)
        .execute(self.pool())
        .await?
        .rows_affected();
        Ok(n == 1)
    }

    /// Move a session from `from` to `to`; false unless it was in `from`. Stamps the start time
    /// when it starts running and clears it when it goes back to `scheduled`.
    pub async fn transition(&self, id: i64, from: Status, to: Status) -> Result<bool, Error> {
        let started = (to == Status::Running).then(now);
        let n = sqlx::query(
            "UPDATE sessions SET status = $1, \
             started_at = CASE WHEN $1 = 'scheduled' THEN NULL ELSE COALESCE($2, started_at) END \
             WHERE id = $3 AND status = $4",
        )
        .bind(to.as_str())
        .bind(started)
        .bind(id)
        .bind(from.as_str())
        .execute(self.pool())
        .await?
        .rows_affected();
        Ok(n == 1)
    }

    /// How many records there are of each kind and status, every robot's.
    pub async fn record_counts(&self) -> Result<Vec<(String, String, i64)>, Error> {
        sqlx::query_as(
            "SELECT kind, status, COUNT(*) FROM sessions GROUP BY kind, status ORDER BY kind, status",
        )
        .fetch_all(self.pool())
        .await
    }

    /// Claim `scheduled` record `id` for robot `robot` (`running`, started now): only if it is
    /// for that robot (or for no robot named, a record from before robots were), so that no
    /// other robot's node can start it and no second request either. `false`: not claimed.
    pub async fn claim(&self, id: i64, robot: &str) -> Result<bool, Error> {
        let n = sqlx::query(
            "UPDATE sessions SET status = 'running', started_at = $1, robot = $2 \
             WHERE id = $3 AND status = 'scheduled' AND (robot IS NULL OR robot = $2)",
        )
        .bind(now())
        .bind(robot)
        .bind(id)
        .execute(self.pool())
        .await?
        .rows_affected();
        Ok(n == 1)
    }

    /// Record how a running session ended; false (nothing changed) unless it was still
    /// `running`: an end never overwrites a state another path has set (an `interrupted` from
    /// a start-up repair must not flip back to `completed`).
    pub async fn finish_session(&self, id: i64, f: &Finish<'_>) -> Result<bool, Error> {
        let n = sqlx::query(
            "UPDATE sessions SET status = $1, reason = $2, metrics = $3, outcomes = $4, timing = $5, \
             samples = $6, dropped_samples = $7, ended_at = $8, result = $9 \
             WHERE id = $10 AND status = 'running'",
        )
        .bind(f.status.as_str())
        .bind(f.reason)
        .bind(f.metrics.as_ref().map(json))
        .bind(f.outcomes.as_ref().map(json))
        .bind(f.timing.as_ref().map(json))
        .bind(f.samples)
        .bind(f.dropped_samples)
        .bind(now())
        .bind(f.result.as_ref().map(json))
        .bind(id)
        .execute(self.pool())
        .await?
        .rows_affected();
        Ok(n == 1)
    }

    /// The metrics of an `interrupted` session, computed after the start-up repair from its
    /// stored chunks; false unless it is `interrupted`.
    pub async fn set_interrupted_metrics(
        &self,
        id: i64,
        metrics: &serde_json::Value,
    ) -> Result<bool, Error> {
        let n = sqlx::query(
            "UPDATE sessions SET metrics = $1 WHERE id = $2 AND status = 'interrupted'",
        )
        .bind(json(metrics))
        .bind(id)
        .execute(self.pool())
        .await?
        .rows_affected();
        Ok(n == 1)
    }

    /// Mark `interrupted` every record still `running` on robot `robot` (or on no robot
    /// named): its node is starting, so whatever ran there before was cut off. Returns the ids.
    pub async fn interrupt_running(&self, robot: &str) -> Result<Vec<i64>, Error> {
        self.interrupt_where(
            "(robot IS NULL OR robot = $2)",
            "the server stopped while the session ran",
            robot,
            "",
        )
        .await
    }

    /// Mark `interrupted`, for `reason`, every `running` record that `filter` (over `$2` =
    /// `robot`, `$3` = `extra`) picks, with the samples its chunks hold and the periods
    /// missing between them. Returns the ids. (`$3 = $3` keeps `$3` in the text when `filter`
    /// does not use it: SQLite counts a statement's parameters from its text.)
    pub(super) async fn interrupt_where(
        &self,
        filter: &str,
        reason: &str,
        robot: &str,
        extra: &str,
    ) -> Result<Vec<i64>, Error> {
        sqlx::query_scalar(&format!(
            "UPDATE sessions SET status = 'interrupted', reason = $4, ended_at = $1, \
             samples = (SELECT CAST(COALESCE(SUM(n), 0) AS BIGINT) FROM sample_chunks c \
                        WHERE c.session_id = sessions.id), \
             dropped_samples = (SELECT CAST(COALESCE(MAX(k0 + n) - SUM(n), 0) AS BIGINT) \
                                FROM sample_chunks c WHERE c.session_id = sessions.id) \
             WHERE status = 'running' AND {filter} AND $3 = $3 RETURNING id"
        ))
        .bind(now())
        .bind(robot)
        .bind(extra)
        .bind(reason)
        .fetch_all(self.pool())
        .await
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    async fn running_session(s: &Store) -> i64 {
        sqlx::query(
            "INSERT INTO patients (id, code, notes, limits, created_at, updated_at) \
             VALUES (1, 'P-1', '', '{}', 'x', 'x')",
        )
        .execute(s.pool())
        .await
        .unwrap();
        sqlx::query(
            "INSERT INTO sessions (id, patient_id, trajectory, controller, params, duration_s, \
             bounds, scheduled_for, status, created_at) \
             VALUES (7, 1, '\"group1\"', 'pid', '{}', 60, '{}', 'x', 'scheduled', 'x')",
        )
        .execute(s.pool())
        .await
        .unwrap();
        assert!(
            s.transition(7, Status::Scheduled, Status::Running)
                .await
                .unwrap()
        );
        7
    }

    #[tokio::test]
    async fn an_interrupted_session_never_flips_back_to_completed() {
        let (s, _dir) = Store::temporary().await;
        let id = running_session(&s).await;
        assert_eq!(s.interrupt_running("robot-1").await.unwrap(), vec![id]);
        let late_end = Finish {
            status: Status::Completed,
            reason: None,
            metrics: None,
            outcomes: None,
            timing: None,
            samples: 5,
            dropped_samples: 0,
            result: None,
        };
        assert!(
            !s.finish_session(id, &late_end).await.unwrap(),
            "an end that finds the session no longer running is reported"
        );
        let (status, samples): (String, i64) =
            sqlx::query_as("SELECT status, samples FROM sessions WHERE id = $1")
                .bind(id)
                .fetch_one(s.pool())
                .await
                .unwrap();
        assert_eq!((status.as_str(), samples), ("interrupted", 0));
    }
}
