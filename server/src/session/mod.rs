//! Sessions on the robot (DESIGN §2): the [`Robot`] is the async side's handle on the control
//! thread (commands in; e-stop, start and stop with their acknowledgements), and the
//! [`recorder`] drains the thread's samples and events into the store and the live stream.

pub mod decimate;
pub mod exercise;
pub mod node;
pub mod outcomes;
pub mod parquet_file;
pub mod plan;
pub mod recorder;
pub mod writer;

use crate::model::LoopTiming;
use crate::rt::control::{ControlHandle, LiveStatus, Run, StatusSnapshot, ToControl};
use axum::extract::ws::Utf8Bytes;
use carpal_control::metrics::MetricsConfig;
use rtrb::Producer;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::{broadcast, oneshot};

/// Frames kept for slow live subscribers before they lag.
pub const FRAME_BACKLOG: usize = 1024;

/// What the recorder needs to know about a session the control thread is about to start.
pub struct Pending {
    /// How to compute its metrics (an exercise's; an assessment has none).
    pub metrics: Option<MetricsConfig>,
    /// Told whether the thread started it, or why not.
    pub reply: oneshot::Sender<Result<(), String>>,
}

/// The async side's handle on the control thread.
pub struct Robot {
    commands: Mutex<Producer<ToControl>>,
    status: Arc<LiveStatus>,
    /// The device kind (`sim`, `serial`).
    pub device: &'static str,
    /// `wall` or `virtual`.
    pub clock: &'static str,
    /// Live frames (JSON text) for WebSocket subscribers.
    pub frames: broadcast::Sender<Utf8Bytes>,
    /// Ids of sessions as they finish (after their record is complete).
    pub finished: broadcast::Sender<i64>,
    /// Whether the database takes the sessions' samples and ends.
    pub storage: Arc<writer::StorageHealth>,
    pending: Mutex<HashMap<i64, Pending>>,
    /// Why the server stopped a session (shutdown), for its record.
    stop_reasons: Mutex<HashMap<i64, String>>,
    /// Why the robot is latched in its safe state (a fault while idle, or the last session's),
    /// until a reset.
    fault: Mutex<Option<String>>,
    thread: Mutex<Option<std::thread::JoinHandle<()>>>,
}

/// A command the control thread did not take.
#[derive(Debug)]
pub struct Unavailable;

/// Why a stop did not complete.
#[derive(Debug, PartialEq)]
pub enum StopError {
    /// Another record is on the robot (this one's start is still in flight, and the thread will
    /// refuse it): nothing was sent, so the stop ends nothing else.
    OtherRunning(i64),
    /// The thread did not take the stop, or the record was not complete within 10 s.
    Unavailable,
}

impl Robot {
    /// Wrap a spawned control thread; returns the robot and the ends the recorder drains.
    pub fn new(
        h: ControlHandle,
        device: &'static str,
        clock: &'static str,
    ) -> (Arc<Robot>, recorder::Inputs) {
        let ControlHandle {
            commands,
            samples,
            events,
            thread,
            status,
        } = h;
        let robot = Arc::new(Robot {
            commands: Mutex::new(commands),
            status,
            device,
            clock,
            frames: broadcast::channel(FRAME_BACKLOG).0,
            finished: broadcast::channel(64).0,
            storage: Arc::new(writer::StorageHealth::default()),
            pending: Mutex::new(HashMap::new()),
            stop_reasons: Mutex::new(HashMap::new()),
            fault: Mutex::new(None),
            thread: Mutex::new(Some(thread)),
        });
        (robot, recorder::Inputs { samples, events })
    }

    /// The control thread's state now.
    pub fn status(&self) -> StatusSnapshot {
        self.status.snapshot()
    }

    /// Push a command, retrying for up to 100 ms if the ring is full (the thread drains it
    /// every period).
    fn send(&self, mut cmd: ToControl) -> Result<(), Unavailable> {
        let t0 = Instant::now();
        loop {
            let mut ring = self.commands.lock().unwrap_or_else(|p| p.into_inner());
            match ring.push(cmd) {
                Ok(()) => return Ok(()),
                Err(rtrb::PushError::Full(c)) => cmd = c,
            }
            drop(ring);
            if t0.elapsed() > Duration::from_millis(100) {
                return Err(Unavailable);
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    /// E-stop: returns once the control thread has commanded the safe state (or after 1 s
    /// without an answer: `Unavailable`), with the time taken and when the safe state was
    /// commanded (CLOCK_MONOTONIC, ns).
    ///
    /// The request is one atomic add that the thread polls every period
    /// ([`LiveStatus::request_estop`]): it never waits for the command ring's lock or for room
    /// in a full ring. The wait for the acknowledgement never blocks the runtime: it yields
    /// for the first 2 ms (the thread acts within a period), then polls once a millisecond.
    pub async fn estop(&self) -> Result<(Duration, u64), Unavailable> {
        let t0 = Instant::now();
        let ticket = self.status.request_estop();
        while self.status.estop_acked() < ticket {
            let waited = t0.elapsed();
            if waited > Duration::from_secs(1) {
                return Err(Unavailable);
            }
            if waited < Duration::from_millis(2) {
                tokio::task::yield_now().await;
            } else {
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
        }
        Ok((t0.elapsed(), self.status.last_estop_ns()))
    }

    /// When the control thread last commanded the safe state for an e-stop (CLOCK_MONOTONIC,
    /// ns; 0 before the first).
    pub fn last_estop_ns(&self) -> u64 {
        self.status.last_estop_ns()
    }

    /// Why the robot is latched in its safe state, if it is.
    pub fn fault(&self) -> Option<String> {
        self.fault.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// Note (or clear) why the robot is latched (the recorder, from the thread's events).
    pub fn set_fault(&self, why: Option<String>) {
        *self.fault.lock().unwrap_or_else(|p| p.into_inner()) = why;
    }

    /// Clear a latched e-stop or fault. Never starts motion.
    pub fn reset(&self) -> Result<(), Unavailable> {
        self.send(ToControl::Reset)
    }

    /// After a stop the vented wrist may still swing for a moment: wait up to 5 s for it to
    /// come to rest (the control thread refuses to start a moving wrist, and an assessment
    /// starts from the posture at rest). While a session runs there is nothing to wait for:
    /// the thread refuses at once ("a session is already running"); the wrist is never at rest
    /// then (rest counts only in the safe state), and a 5 s wait let a fast session end first,
    /// on the virtual clock.
    pub async fn wait_for_rest(&self) {
        let t0 = Instant::now();
        loop {
            let st = self.status();
            if st.session_id.is_some() || st.at_rest() || t0.elapsed() >= Duration::from_secs(5) {
                return;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }

    /// Start `run`; resolves once the thread has armed the robot, or with the reason it
    /// refused.
    pub async fn start(&self, run: Box<Run>, metrics: Option<MetricsConfig>) -> Result<(), String> {
        let id = run.id;
        self.wait_for_rest().await;
        let (reply, rx) = oneshot::channel();
        {
            let mut p = self.pending.lock().unwrap_or_else(|p| p.into_inner());
            if p.contains_key(&id) {
                return Err("this session is already starting".to_owned());
            }
            p.insert(id, Pending { metrics, reply });
        }
        if self.send(ToControl::Start(run)).is_err() {
            self.take_pending(id);
            return Err("the control thread did not answer".to_owned());
        }
        match tokio::time::timeout(Duration::from_secs(5), rx).await {
            Ok(Ok(r)) => r,
            _ => {
                // The caller hears that the robot did not start, so it must not: withdraw the
                // start and queue a stop behind it. A thread that takes the start up late then
                // ends it within a period, and the recorder, finding no pending start, stops
                // it too.
                self.take_pending(id);
                let _ = self.send(ToControl::Stop);
                Err("the control thread did not answer".to_owned())
            }
        }
    }

    /// The recorder takes the pending start of `id` when the thread answers.
    pub fn take_pending(&self, id: i64) -> Option<Pending> {
        self.pending
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .remove(&id)
    }

    /// [`Robot::stop`], with the reason the session's record gives (a user's stop has none).
    pub async fn stop_because(&self, id: i64, reason: &str) -> Result<(), StopError> {
        self.stop_reasons
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .insert(id, reason.to_owned());
        self.stop(id).await
    }

    /// The reason given for stopping session `id`, if one was (the recorder, at its end).
    pub fn take_stop_reason(&self, id: i64) -> Option<String> {
        self.stop_reasons
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .remove(&id)
    }

    /// Stop the running session `id` and wait (up to 10 s) until its record is complete.
    pub async fn stop(&self, id: i64) -> Result<(), StopError> {
        // The thread's stop ends whatever runs: it is sent only for this record, or when
        // nothing runs (a record whose run has ended is still being completed).
        if let Some(other) = self.status().session_id
            && other != id
        {
            return Err(StopError::OtherRunning(other));
        }
        let mut done = self.finished.subscribe();
        self.send(ToControl::Stop)
            .map_err(|_| StopError::Unavailable)?;
        let wait = async {
            loop {
                match done.recv().await {
                    Ok(x) if x == id => return,
                    Err(broadcast::error::RecvError::Closed) => return,
                    _ => {}
                }
            }
        };
        tokio::time::timeout(Duration::from_secs(10), wait)
            .await
            .map_err(|_| StopError::Unavailable)
    }

    /// Shut the control thread down (robot to its safe state first) and join it.
    pub fn shutdown(&self) {
        let _ = self.send(ToControl::Shutdown);
        let t = self.thread.lock().unwrap_or_else(|p| p.into_inner()).take();
        if let Some(t) = t {
            let _ = t.join();
        }
    }
}

/// The loop timing of the device since the thread started, for `GET /device`.
pub fn device_timing(s: &StatusSnapshot) -> LoopTiming {
    LoopTiming {
        periods: s.periods,
        wake_p50_us: s.wake_p50_us,
        wake_p99_us: s.wake_p99_us,
        wake_max_us: s.wake_max_us,
        overruns: s.overruns,
        ..LoopTiming::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rt::control::{Motion, ThreadState};
    use crate::rt::supervisor::{SupervisorLimits, TimingLimits};
    use carpal_control::controllers::{ControllerKind, Gains};
    use carpal_control::plant::PlantParams;
    use carpal_control::sim::SimConfig;
    use carpal_control::trajectory::{Disturbance, Trajectory};
    use rtrb::RingBuffer;

    /// A robot whose "control thread" is this test: it holds the other end of the command ring
    /// and never answers.
    fn silent_robot() -> (Arc<Robot>, rtrb::Consumer<ToControl>) {
        let (commands, from_robot) = RingBuffer::new(8);
        let h = ControlHandle {
            commands,
            samples: RingBuffer::new(1).1,
            events: RingBuffer::new(1).1,
            thread: std::thread::spawn(|| {}),
            status: Arc::new(LiveStatus::default()),
        };
        (Robot::new(h, "sim", "virtual").0, from_robot)
    }

    /// A stop names its record: with record 9 on the robot, a stop of record 10 (claimed, its
    /// start still in flight) sends nothing and so cannot end 9; a stop of 9 is sent.
    #[tokio::test(start_paused = true)]
    async fn a_stop_never_ends_another_record_than_its_own() {
        let (robot, mut thread) = silent_robot();
        robot.status.set_state(ThreadState::Running, 9);
        assert_eq!(robot.stop(10).await, Err(StopError::OtherRunning(9)));
        assert!(thread.pop().is_err(), "nothing sent to the thread");
        // The silent thread never completes 9: the wait ends after 10 s (paused time).
        assert_eq!(robot.stop(9).await, Err(StopError::Unavailable));
        assert!(matches!(thread.pop(), Ok(ToControl::Stop)));
    }

    /// Issue 11: the e-stop went through the command ring, behind its lock (held by any other
    /// command being sent, retried for up to 100 ms when the ring is full). Now it is one
    /// atomic the thread polls every period: it acts with the ring's lock held and the ring
    /// full.
    #[test]
    fn an_estop_acts_with_the_command_ring_locked_and_full() {
        use crate::device::sim::SimDevice;
        use crate::rt::control::{Clock, spawn};
        let device = SimDevice::new(PlantParams::nominal(), 1, Disturbance::None);
        let h = spawn(
            Box::new(device),
            Clock::Virtual,
            SupervisorLimits::symmetric([60.0; 3], [200.0; 3]),
            TimingLimits::default(),
        )
        .unwrap();
        let (robot, _inputs) = Robot::new(h, "sim", "virtual");
        let (done_tx, done) = std::sync::mpsc::channel();
        {
            // Another sender holds the ring's lock (and the ring is full of its commands).
            let mut ring = robot.commands.lock().unwrap();
            while ring.push(ToControl::Stop).is_ok() {}
            let r = robot.clone();
            std::thread::spawn(move || {
                let rt = tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                    .unwrap();
                let _ = done_tx.send(rt.block_on(r.estop()).is_ok());
            });
            let acted = done.recv_timeout(Duration::from_secs(20));
            assert_eq!(
                acted,
                Ok(true),
                "the e-stop did not return with the command ring locked"
            );
            assert_eq!(robot.status().state, ThreadState::EStop);
        }
        robot.shutdown();
    }

    #[tokio::test(start_paused = true)]
    async fn a_start_the_thread_does_not_answer_is_withdrawn_and_stopped() {
        let (robot, mut thread) = silent_robot();
        let sim = SimConfig::new(
            PlantParams::nominal(),
            Trajectory::Group1,
            1.0,
            1,
            carpal_control::Bounds::PAPER,
        );
        let run = Box::new(Run {
            id: 7,
            controller: Gains::default_for(ControllerKind::Pid).build(sim.loop_setup()),
            motion: Motion::Trajectory(Trajectory::Group1),
            periods: 1000,
            limits: SupervisorLimits::symmetric([40.0; 3], [100.0; 3]),
            disturbance: Disturbance::None,
            task: crate::device::PatientTask::Exercise,
        });
        // Paused time: the 5 s wait for the answer elapses at once.
        let why = robot
            .start(run, Some(sim.metrics_config()))
            .await
            .unwrap_err();
        assert!(why.contains("did not answer"), "{why}");
        // The start is withdrawn, so a late Started finds nothing to record ...
        assert!(robot.take_pending(7).is_none());
        // ... and a stop is queued right behind it, so a late start ends at once.
        assert!(matches!(thread.pop(), Ok(ToControl::Start(r)) if r.id == 7));
        assert!(matches!(thread.pop(), Ok(ToControl::Stop)));
        assert!(thread.pop().is_err());
    }
}
