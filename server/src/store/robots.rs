//! Robots (issue 15): each `carpal serve` node drives one robot and keeps its row in the
//! `robots` table, a heartbeat every second. Who drives a robot is decided by a lock, not by
//! the heartbeat: on SQLite the database's file lock (one node), on PostgreSQL a session-level
//! advisory lock per robot name held by a connection of the node's own ([`Store::hold_robot`]),
//! which PostgreSQL drops when that connection ends, however the node ends. The heartbeat
//! says whether the node still answers: when it lapses, any other node marks the robot's
//! running record `interrupted` ([`Store::interrupt_lapsed`]).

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
    r.heartbeat_at FROM robots r LEFT JOIN sessions s ON s.id = r.session_id";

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
        sqlx::query(
            "INSERT INTO robots (name, node, url, state, session_id, started_at, heartbeat_at) \
             VALUES ($1, $2, $3, 'idle', NULL, $4, $4) \
             ON CONFLICT (name) DO UPDATE SET node = excluded.node, url = excluded.url, \
             state = 'idle', session_id = NULL, started_at = excluded.started_at, \
             heartbeat_at = excluded.heartbeat_at",
        )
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
        let n = sqlx::query(
            "UPDATE robots SET heartbeat_at = $1, state = $2, session_id = $3 \
             WHERE name = $4 AND node = $5",
        )
        .bind(now())
        .bind(state)
        .bind(session_id)
        .bind(name)
        .bind(node)
        .execute(self.pool())
        .await?
        .rows_affected();
        Ok(n == 1)
    }

    /// Every robot, by name.
    pub async fn robots(&self) -> Result<Vec<RobotRow>, Error> {
        sqlx::query_as(&format!("SELECT {COLUMNS} ORDER BY r.name"))
            .fetch_all(self.pool())
            .await
    }

    /// Robot `name`.
    pub async fn robot(&self, name: &str) -> Result<Option<RobotRow>, Error> {
        sqlx::query_as(&format!("SELECT {COLUMNS} WHERE r.name = $1"))
            .bind(name)
            .fetch_optional(self.pool())
            .await
    }

    /// Mark `interrupted` every record running on a robot other than `mine` whose heartbeat is
    /// older than `cutoff` (RFC 3339 as stored): its node stopped answering. Returns the ids.
    pub async fn interrupt_lapsed(&self, mine: &str, cutoff: &str) -> Result<Vec<i64>, Error> {
        self.interrupt_where(
            "robot <> $2 AND robot IN (SELECT name FROM robots WHERE heartbeat_at < $3)",
            "the node driving its robot stopped answering (its heartbeat lapsed)",
            mine,
            cutoff,
        )
        .await
    }
}
