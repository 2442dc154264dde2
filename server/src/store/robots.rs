//! Robots (issue 15): each `carpal serve` node drives one robot and keeps its row in the
//! `robots` table, a heartbeat every second. Who drives a robot is decided by a lock, not by
//! the heartbeat: on SQLite the database's file lock (one node), on PostgreSQL a session-level
//! advisory lock per robot name held by a connection of the node's own ([`Store::hold_robot`]),
//! which PostgreSQL drops when that connection ends, however the node ends. The heartbeat
//! says whether the node still answers: when it lapses, any other node marks the robot's
//! running record `interrupted` ([`Store::interrupt_lapsed`]).
//!
//! Heartbeats and their ages are read on the database's clock, not the nodes': a node whose
//! clock is off by more than the lapse would otherwise count a live node gone.

use super::{Backend, Error, Store, now};
use sqlx::{AnyConnection, Connection};

/// A robot as its row says.
#[derive(Clone, Debug, sqlx::FromRow)]
pub struct RobotRow {
    pub name: String,
    /// The node process that holds it (a random id per process).
    pub node: String,
    /// Where that node's API answers.
    pub url: String,
    /// The robot's state at the last heartbeat (`idle`, `running`, `estop`, `faulted`).
    pub state: String,
    /// Its running record at the last heartbeat.
    pub session_id: Option<i64>,
    /// That record's patient.
    pub patient_id: Option<i64>,
    /// When the node started.
    pub started_at: String,
    /// The last heartbeat.
    pub heartbeat_at: String,
}

/// The advisory lock key of robot `name` on PostgreSQL: the first 8 bytes of
/// SHA-256("carpal robot " + name).
pub fn robot_key(name: &str) -> i64 {
    use sha2::Digest;
    let d = sha2::Sha256::digest(format!("carpal robot {name}").as_bytes());
    i64::from_be_bytes(d[..8].try_into().unwrap_or([0; 8]))
}

/// Held while a node drives its robot: on PostgreSQL the connection holding the robot's
/// advisory lock; nothing on SQLite (the database's file lock does it).
pub struct RobotLock {
    _conn: Option<std::sync::Mutex<AnyConnection>>,
}

const COLUMNS: &str = "r.name, r.node, r.url, r.state, r.session_id, s.patient_id, r.started_at, \
    r.heartbeat_at";
const FROM: &str = "FROM robots r LEFT JOIN sessions s ON s.id = r.session_id";

impl Store {
    /// The database's clock now, in SQL, as times are stored (RFC 3339 UTC, milliseconds), less
    /// `minus_s` seconds (an SQL expression).
    fn db_time(&self, minus_s: &str) -> String {
        match self.backend {
            Backend::Sqlite => {
                format!("strftime('%Y-%m-%dT%H:%M:%fZ', 'now', '-' || ({minus_s}) || ' seconds')")
            }
            Backend::Postgres => format!(
                "to_char((clock_timestamp() - ({minus_s}) * interval '1 second') \
                 AT TIME ZONE 'UTC', 'YYYY-MM-DD\"T\"HH24:MI:SS.MS\"Z\"')"
            ),
        }
    }
}

impl Store {
    /// Take robot `name` for this node, or say who has it.
    pub async fn hold_robot(&self, name: &str) -> Result<RobotLock, String> {
        if self.backend != Backend::Postgres {
            return Ok(RobotLock { _conn: None });
        }
        let opts = self.pool.connect_options();
        let mut conn = AnyConnection::connect_with(&opts)
            .await
            .map_err(|e| format!("cannot open the database: {e}"))?;
        // The boolean read as a number: the `Any` driver reads no PostgreSQL boolean as one.
        let held: i64 =
            sqlx::query_scalar("SELECT CASE WHEN pg_try_advisory_lock($1) THEN 1 ELSE 0 END")
                .bind(robot_key(name))
                .fetch_one(&mut conn)
                .await
                .map_err(|e| format!("cannot lock robot {name}: {e}"))?;
        if held == 0 {
            let holder = self.robot(name).await.ok().flatten();
            return Err(format!(
                "robot {name} is driven by another carpal node{}; one node per robot",
                holder
                    .map(|r| format!(" (at {}, last heartbeat {})", r.url, r.heartbeat_at))
                    .unwrap_or_default()
            ));
        }
        Ok(RobotLock {
            _conn: Some(std::sync::Mutex::new(conn)),
        })
    }

    /// Record that `node`, answering at `url`, now drives robot `name` (its lock held).
    pub async fn register_robot(&self, name: &str, node: &str, url: &str) -> Result<(), Error> {
        let t = now();
        sqlx::query(&format!(
            "INSERT INTO robots (name, node, url, state, session_id, started_at, heartbeat_at) \
             VALUES ($1, $2, $3, 'idle', NULL, $4, {}) \
             ON CONFLICT (name) DO UPDATE SET node = excluded.node, url = excluded.url, \
             state = 'idle', session_id = NULL, started_at = excluded.started_at, \
             heartbeat_at = excluded.heartbeat_at",
            self.db_time("0")
        ))
        .bind(name)
        .bind(node)
        .bind(url)
        .bind(t)
        .execute(self.pool())
        .await?;
        Ok(())
    }

    /// The heartbeat of robot `name` from `node`: its state and running record now. `false`:
    /// the row names another node (this node has lost the robot).
    pub async fn heartbeat(
        &self,
        name: &str,
        node: &str,
        state: &str,
        session_id: Option<i64>,
    ) -> Result<bool, Error> {
        let n = sqlx::query(&format!(
            "UPDATE robots SET heartbeat_at = {}, state = $1, session_id = $2 \
             WHERE name = $3 AND node = $4",
            self.db_time("0")
        ))
        .bind(state)
        .bind(session_id)
        .bind(name)
        .bind(node)
        .execute(self.pool())
        .await?
        .rows_affected();
        Ok(n == 1)
    }

    /// Every robot, by name, with the age of its heartbeat on the database's clock (s).
    pub async fn robots(&self) -> Result<Vec<(RobotRow, f64)>, Error> {
        let now: String = sqlx::query_scalar(&format!("SELECT {}", self.db_time("0")))
            .fetch_one(self.pool())
            .await?;
        let rows: Vec<RobotRow> =
            sqlx::query_as(&format!("SELECT {COLUMNS} {FROM} ORDER BY r.name"))
                .fetch_all(self.pool())
                .await?;
        Ok(rows
            .into_iter()
            .map(|r| {
                let age = seconds_between(&r.heartbeat_at, &now);
                (r, age)
            })
            .collect())
    }

    /// Robot `name`.
    pub async fn robot(&self, name: &str) -> Result<Option<RobotRow>, Error> {
        sqlx::query_as(&format!("SELECT {COLUMNS} {FROM} WHERE r.name = $1"))
            .bind(name)
            .fetch_optional(self.pool())
            .await
    }

    /// Mark `interrupted` every record running on a robot other than `mine` whose heartbeat is
    /// more than `lapse_s` old on the database's clock: its node stopped answering. Returns
    /// the ids.
    pub async fn interrupt_lapsed(&self, mine: &str, lapse_s: u64) -> Result<Vec<i64>, Error> {
        let filter = format!(
            "robot <> $2 AND robot IN (SELECT name FROM robots WHERE heartbeat_at < {})",
            self.db_time("CAST($3 AS BIGINT)")
        );
        self.interrupt_where(
            &filter,
            "the node driving its robot stopped answering (its heartbeat lapsed)",
            mine,
            &lapse_s.to_string(),
        )
        .await
    }
}

/// `to - from` in seconds, both RFC 3339 (infinite when either does not parse).
fn seconds_between(from: &str, to: &str) -> f64 {
    let parse =
        |s: &str| time::OffsetDateTime::parse(s, &time::format_description::well_known::Rfc3339);
    match (parse(from), parse(to)) {
        (Ok(a), Ok(b)) => (b - a).as_seconds_f64().max(0.0),
        _ => f64::INFINITY,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Status;

    #[tokio::test]
    async fn a_record_is_interrupted_only_when_its_robots_heartbeat_is_older_than_the_lapse() {
        let (s, _dir) = Store::temporary().await;
        sqlx::query(
            "INSERT INTO patients (id, code, notes, limits, created_at, updated_at) \
             VALUES (1, 'P-1', '', '{}', 'x', 'x')",
        )
        .execute(s.pool())
        .await
        .unwrap();
        for (id, robot) in [(7, "old"), (8, "fresh"), (9, "mine")] {
            sqlx::query(
                "INSERT INTO sessions (id, patient_id, trajectory, controller, params, \
                 duration_s, bounds, scheduled_for, status, created_at, robot) \
                 VALUES ($1, 1, '\"group1\"', 'pid', '{}', 60, '{}', 'x', 'scheduled', 'x', $2)",
            )
            .bind(id)
            .bind(robot)
            .execute(s.pool())
            .await
            .unwrap();
            s.register_robot(robot, &format!("node-{robot}"), "http://x")
                .await
                .unwrap();
            assert!(s.claim(id, robot).await.unwrap());
        }
        // Another robot's record cannot be claimed by this node.
        assert!(!s.claim(7, "fresh").await.unwrap());
        // `old`'s node wrote its last heartbeat 20 s ago; `mine` is this node's, as old.
        for robot in ["old", "mine"] {
            sqlx::query(&format!(
                "UPDATE robots SET heartbeat_at = {} WHERE name = $1",
                s.db_time("20")
            ))
            .bind(robot)
            .execute(s.pool())
            .await
            .unwrap();
        }
        let ages: Vec<(String, f64)> = s
            .robots()
            .await
            .unwrap()
            .into_iter()
            .map(|(r, age)| (r.name, age))
            .collect();
        for (name, age) in &ages {
            let want = if name == "fresh" { 0.0 } else { 20.0 };
            assert!((age - want).abs() < 2.0, "{ages:?}");
        }
        assert!(s.interrupt_lapsed("mine", 30).await.unwrap().is_empty());
        assert_eq!(s.interrupt_lapsed("mine", 15).await.unwrap(), vec![7]);
        let status = |id: i64| {
            let s = s.clone();
            async move {
                let st: String = sqlx::query_scalar("SELECT status FROM sessions WHERE id = $1")
                    .bind(id)
                    .fetch_one(s.pool())
                    .await
                    .unwrap();
                Status::parse(&st).unwrap()
            }
        };
        assert_eq!(status(7).await, Status::Interrupted);
        assert_eq!(status(8).await, Status::Running);
        assert_eq!(
            status(9).await,
            Status::Running,
            "never this node's own record"
        );
        // A heartbeat from a node that no longer holds the row is refused.
        assert!(
            !s.heartbeat("fresh", "node-other", "idle", None)
                .await
                .unwrap()
        );
        assert!(
            s.heartbeat("fresh", "node-fresh", "running", Some(8))
                .await
                .unwrap()
        );
    }
}
