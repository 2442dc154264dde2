//! This node and its robot (issue 15): the robot's name, the node's id and where its API
//! answers, registered in the shared database at start; a heartbeat every second with the
//! robot's state and running record; and, on PostgreSQL, the watch over the other robots'
//! heartbeats that marks a dead node's running record `interrupted`.

use super::{Robot, recorder};
use crate::store::{Backend, Store};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How often the heartbeat is written.
pub const HEARTBEAT: Duration = Duration::from_secs(1);

/// How often the robot's state is looked at: a change (a start, an end, an e-stop) is written
/// at once, so other nodes' dashboards, reading `GET /robots` twice a second, show it within
/// a second.
pub const LOOK: Duration = Duration::from_millis(200);

/// This node.
#[derive(Clone, Debug)]
pub struct Node {
    /// The robot it drives (`--robot`).
    pub robot: String,
    /// A random id of this process, so a row written by an earlier process of the same robot
    /// is told apart.
    pub id: String,
    /// Where its API answers (`--advertise`, default the address it listens on).
    pub url: String,
    /// How old another robot's heartbeat may be before its node counts as gone (s).
    pub lapse_s: u64,
}

impl Node {
    /// A node for `robot` at `url` with a fresh random id.
    pub fn new(robot: &str, url: &str, lapse_s: u64) -> Result<Node, String> {
        let mut b = [0u8; 8];
        getrandom::fill(&mut b).map_err(|e| format!("no randomness: {e}"))?;
        Ok(Node {
            robot: robot.to_owned(),
            id: hex::encode(b),
            url: url.trim_end_matches('/').to_owned(),
            lapse_s,
        })
    }
}

/// Whether a robot name is one: 1-64 of `A-Z a-z 0-9 - _ .`.
pub fn valid_robot_name(name: &str) -> bool {
    (1..=64).contains(&name.len())
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"-_.".contains(&b))
}

/// Write the heartbeat every second until the process ends. When the row names another node
/// (this node lost its robot: its lock connection died and another node took it), the
/// database has taken no heartbeat for [`LOST_AFTER`] (other nodes may count it gone), or the
/// running record was marked interrupted by another node, the robot is e-stopped. On PostgreSQL each beat also marks
/// `interrupted` the running records of robots whose heartbeat lapsed.
pub async fn heartbeat(node: Arc<Node>, store: Store, robot: Arc<Robot>) {
    let mut tick = tokio::time::interval(LOOK);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut last_ok = Instant::now();
    let mut last_beat: Option<Instant> = None;
    let mut written = None;
    let mut stopped_for_loss = false;
    // Beats in a row not written: logged at the first and then every 30th (a database outage
    // is one line every half minute, not one a second), and when they are written again.
    let mut failures = 0u32;
    loop {
        tick.tick().await;
        let st = robot.status();
        let now = (st.state, st.session_id);
        if written == Some(now) && last_beat.is_some_and(|t| t.elapsed() < HEARTBEAT) {
            continue;
        }
        last_beat = Some(Instant::now());
        match store
            .heartbeat(&node.robot, &node.id, st.state.as_str(), st.session_id)
            .await
        {
            Ok(true) => {
                if failures > 0 {
                    tracing::info!("heartbeat written again, after {failures} not written");
                    failures = 0;
                }
                last_ok = Instant::now();
                written = Some(now);
                stopped_for_loss = false;
                // Counted gone by another node (a heartbeat held up past the lapse): the record
                // says interrupted while the robot moves. Stop it, so the two agree.
                if let Some(id) = st.session_id
                    && let Ok(Some(s)) = store.session(id).await
                    && s.status == crate::model::Status::Interrupted
                {
                    tracing::error!(
                        session = id,
                        "another node marked this robot's running record interrupted: e-stop"
                    );
                    let _ = robot.estop().await;
                }
            }
            Ok(false) => {
                if !stopped_for_loss {
                    tracing::error!(
                        robot = node.robot,
                        "another node has taken this robot over: e-stop"
                    );
                    let _ = robot.estop().await;
                    stopped_for_loss = true;
                }
            }
            Err(e) => {
                if failures.is_multiple_of(30) {
                    tracing::warn!("heartbeat not written ({} in a row): {e}", failures + 1);
                }
                failures = failures.saturating_add(1);
                if last_ok.elapsed() >= LOST_AFTER && st.session_id.is_some() {
                    tracing::error!(
                        "no heartbeat written for {:?}: e-stop, other nodes may count this \
                         robot gone",
                        last_ok.elapsed()
                    );
                    let _ = robot.estop().await;
                }
            }
        }
        if store.backend() == Backend::Postgres {
            sweep(&node, &store).await;
        }
    }
}

/// After this long without a heartbeat written, the node e-stops its robot's running record
/// (less than the default lapse, 15 s, so it stops before another node marks it gone).
pub const LOST_AFTER: Duration = Duration::from_secs(10);

/// Mark `interrupted` the running records of other robots whose heartbeat is older than the
/// lapse, and compute their metrics from the chunks they kept.
async fn sweep(node: &Node, store: &Store) {
    match store.interrupt_lapsed(&node.robot, node.lapse_s).await {
        Ok(ids) if !ids.is_empty() => {
            tracing::warn!(
                "records of robots whose node stopped answering, now interrupted: {ids:?}"
            );
            tokio::spawn(recorder::complete_interrupted(store.clone(), ids));
        }
        Ok(_) => {}
        Err(e) => tracing::warn!("cannot check the other robots' heartbeats: {e}"),
    }
}
