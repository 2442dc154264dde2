//! The control thread (DESIGN §2): a plain OS thread that owns the [`Device`], runs at most one
//! session at a time, and talks to the async side only through wait-free SPSC rings (rtrb):
//! commands in, samples and events out. Inside the loop it never allocates, frees, locks,
//! logs or blocks: a session arrives boxed from the async side and goes back the same way
//! ([`Event::Done`]) to be dropped there.
//!
//! Every period: commands → read the device → the supervisor's checks → (in a session) one
//! controller step on the reference (glided onto the trajectory from the measured posture at
//! first, see [`super::approach`]), the command check, write ΔP, one [`Sample`] → (idle) keep the robot in its
//! safe state. A trip or e-stop vents the robot at once and ends the session with its reason.

use super::approach::Approach;
use super::clock::{make_realtime, now_ns, wait_until};
use super::histogram::Histogram;
use super::supervisor::{Fault, Supervisor, SupervisorLimits, TimingLimits};
use crate::device::{Device, PatientTask};
use crate::model::LoopTiming;
use carpal_control::Joint;
use carpal_control::assessment::{Phase, Program, ProgramStep, Stage};
use carpal_control::controllers::AnyController;
use carpal_control::trajectory::{Disturbance, Trajectory};
use carpal_control::{Command, Controller, JOINTS, PerJoint, Reference};
use rtrb::{Consumer, Producer, RingBuffer};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU8, AtomicU32, AtomicU64, Ordering};

/// The control period (ns).
pub const PERIOD_NS: u64 = 1_000_000;
/// How long before each deadline the thread stops sleeping and spins (ns).
pub const SPIN_NS: u64 = 150_000;

/// How the loop keeps time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Clock {
    /// Absolute 1 ms deadlines on CLOCK_MONOTONIC (real robots, `serve`).
    Wall,
    /// No sleeping in a session: the simulated robot runs as fast as the CPU allows (tests,
    /// demos). Idle, the loop naps 1 ms between checks.
    Virtual,
}

/// What a run makes the robot do.
pub enum Motion {
    /// An exercise: follow a trajectory.
    Trajectory(Trajectory),
    /// An assessment: the program gives each period's reference (or open-loop command) from
    /// the measurement and the estimator, and says when it is done.
    Assessment(Box<Program>),
}

/// A session ready to run: everything the control thread needs, built on the async side.
pub struct Run {
    /// The session's id, echoed in every event.
    pub id: i64,
    /// The controller, built for this device's loop set-up.
    pub controller: AnyController,
    /// The desired motion.
    pub motion: Motion,
    /// Length in periods.
    pub periods: u64,
    /// The supervisor's limits for this session.
    pub limits: SupervisorLimits,
    /// The external disturbance a simulated robot applies (real robots ignore it).
    pub disturbance: Disturbance,
    /// What the patient is asked to do (a simulated patient does it).
    pub task: PatientTask,
}

/// Commands to the control thread.
pub enum ToControl {
    /// Start a session (refused while one runs or a fault is latched).
    Start(Box<Run>),
    /// End the running session normally, robot to its safe state.
    Stop,
    /// Emergency stop: safe state at once, latched until [`ToControl::Reset`].
    EStop,
    /// Clear a latched fault or e-stop. Never starts motion.
    Reset,
    /// A fault found off the control thread (storage): safe state, the running session ends
    /// faulted, latched until [`ToControl::Reset`].
    Fault(Fault),
    /// Safe state, then end the thread.
    Shutdown,
}

/// One period of a running session (what the Recorder stores and streams).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Sample {
    /// Period index within the session.
    pub k: u64,
    /// Session time (s).
    pub t_s: f64,
    /// θd (deg).
    pub theta_d_deg: PerJoint<f64>,
    /// Measured θ (deg).
    pub theta_deg: PerJoint<f64>,
    /// Measured θ̇ (deg/s).
    pub omega_deg_s: PerJoint<f64>,
    /// e1 = θ − θd (deg).
    pub e1_deg: PerJoint<f64>,
    /// e2 = θ̇ − θ̇d (deg/s).
    pub e2_deg_s: PerJoint<f64>,
    /// ΔP commanded (bar).
    pub u_bar: PerJoint<f64>,
    /// D̂ (deg/s²).
    pub d_hat_deg_s2: PerJoint<f64>,
}

impl Sample {
    /// Names of the per-joint columns, in the order of [`Sample::columns`].
    pub const COLUMNS: [&'static str; 7] = [
        "theta_d_deg",
        "theta_deg",
        "omega_deg_s",
        "e1_deg",
        "e2_deg_s",
        "u_bar",
        "d_hat_deg_s2",
    ];

    /// The sample of period `k` whose channel `c` is `channel(c)`: channel 0 is t, channel
    /// 1 + 3·i + j is joint j of column i of [`Sample::COLUMNS`] (the stored order).
    pub fn from_channels(k: u64, channel: impl Fn(usize) -> f64) -> Sample {
        let col = |i: usize| std::array::from_fn(|j| channel(1 + 3 * i + j));
        Sample {
            k,
            t_s: channel(0),
            theta_d_deg: col(0),
            theta_deg: col(1),
            omega_deg_s: col(2),
            e1_deg: col(3),
            e2_deg_s: col(4),
            u_bar: col(5),
            d_hat_deg_s2: col(6),
        }
    }

    /// Channel `c` in the order of [`Sample::from_channels`].
    pub fn channel(&self, c: usize) -> f64 {
        if c == 0 {
            self.t_s
        } else {
            self.columns()[(c - 1) / 3][(c - 1) % 3]
        }
    }

    /// The per-joint columns in their stored and exported order (see [`Sample::COLUMNS`]).
    pub fn columns(&self) -> [&PerJoint<f64>; 7] {
        [
            &self.theta_d_deg,
            &self.theta_deg,
            &self.omega_deg_s,
            &self.e1_deg,
            &self.e2_deg_s,
            &self.u_bar,
            &self.d_hat_deg_s2,
        ]
    }
}

/// How a session ended.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum End {
    /// Ran its full length.
    Completed,
    /// Stopped by a stop command or shutdown.
    Stopped,
    /// E-stopped.
    EStopped,
    /// Ended by a fault.
    Faulted(Fault),
}

/// Events from the control thread.
pub enum Event {
    /// The session started (device armed).
    Started {
        /// Session id.
        id: i64,
    },
    /// A start was refused; the run comes back unused.
    Refused {
        /// Why.
        reason: &'static str,
        /// The run, to be dropped off the control thread.
        run: Box<Run>,
    },
    /// The session ended; the run comes back to be dropped off the control thread.
    Done {
        /// How it ended.
        end: End,
        /// Samples that did not fit the ring (lost for the record).
        dropped_samples: u64,
        /// The loop's timing during the session.
        timing: LoopTiming,
        /// The run.
        run: Box<Run>,
    },
    /// A fault or e-stop while idle.
    Tripped(Fault),
    /// The latched fault was cleared.
    Reset,
}

/// What the control thread is doing, published through atomics (no locks) for `GET /device`.
#[derive(Debug, Default)]
pub struct LiveStatus {
    state: AtomicU8,
    session_id: AtomicI64,
    periods: AtomicU64,
    overruns: AtomicU64,
    wake_p50_ns: AtomicU64,
    wake_p99_ns: AtomicU64,
    wake_max_ns: AtomicU64,
    estops: AtomicU64,
    last_estop_ns: AtomicU64,
    /// E-stop requests made (the async side adds one per request): the control thread polls
    /// this every period, besides the command ring, so an e-stop never waits on the ring's
    /// lock or a full ring.
    estop_requests: AtomicU64,
    /// The highest request count the thread has acted on (safe state commanded, state
    /// published).
    estop_acked: AtomicU64,
    vented: AtomicBool,
    /// Periods in a row with every |θ̇| below [`REST_SPEED_DEG_S`] (saturating).
    rest_periods: AtomicU32,
    /// The last measured θ (deg) and θ̇ (deg/s) per joint, as f64 bits.
    theta_bits: [AtomicU64; JOINTS],
    omega_bits: [AtomicU64; JOINTS],
    /// The device link's counters: measurements, lost, rejected, reconnects.
    link: [AtomicU64; 4],
    /// The running assessment's phase, packed ([`pack_phase`]); 0 when none runs.
    phase: AtomicU64,
}

/// An assessment's [`Phase`] in one word, so the control thread publishes it with one store:
/// byte 0 the stage + 1 (0: no assessment), byte 1 the joint, byte 2 the direction (0xff for
/// none), byte 3 the repeat (saturating), the high half the speed as f32 bits (NaN for none).
fn pack_phase(p: &Phase) -> u64 {
    let stage = match p.stage {
        Stage::Returning => 1u64,
        Stage::Holding => 2,
        Stage::Measuring => 3,
        Stage::Free => 4,
        Stage::Done => 5,
    };
    let joint = p.joint.map_or(0xff, |j| j.index() as u64);
    let dir = p.direction.map_or(0xff, |d| d.min(0xfe) as u64);
    let repeat = p.repeat.min(0xff) as u64;
    let speed = p.speed_deg_s.map_or(f32::NAN, |v| v as f32).to_bits() as u64;
    stage | joint << 8 | dir << 16 | repeat << 24 | speed << 32
}

/// The inverse of [`pack_phase`]; None for 0.
fn unpack_phase(w: u64) -> Option<Phase> {
    let stage = match w & 0xff {
        1 => Stage::Returning,
        2 => Stage::Holding,
        3 => Stage::Measuring,
        4 => Stage::Free,
        5 => Stage::Done,
        _ => return None,
    };
    let byte = |n: u32| ((w >> n) & 0xff) as usize;
    let speed = f32::from_bits((w >> 32) as u32);
    Some(Phase {
        stage,
        joint: Joint::ALL.get(byte(8)).copied(),
        direction: (byte(16) != 0xff).then(|| byte(16)),
        repeat: byte(24),
        speed_deg_s: speed.is_finite().then_some(speed as f64),
    })
}

/// A session starts only with the wrist at rest: every |θ̇| below this (deg/s) ...
pub const REST_SPEED_DEG_S: f64 = 5.0;
/// ... for this many periods in a row in the safe state (300 ms). One slow reading is not rest:
/// a wrist vented in motion swings about its resting posture (the simulated one with a period
/// of about 0.4 s) and passes below any speed at each turning point, and a wrist vented at a
/// turning point of its trajectory is slow for a moment while the muscles let go. A session
/// started there (after an e-stop at −18.7°, the first reading below 5°/s) was carried off at
/// 62°/s within 44 ms: the muscles, pressurised again away from their neutral posture, pull
/// it back faster than any controller can catch through the valves' dead time and lag. 300 ms
/// outlasts the muscles' venting (τ = 40 ms) and half that swing.
pub const REST_PERIODS: u32 = 300;

/// The control thread's state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ThreadState {
    /// No session; the robot in its safe state.
    Idle,
    /// A session runs.
    Running,
    /// E-stop latched; reset to clear.
    EStop,
    /// A fault latched; reset to clear.
    Faulted,
    /// The thread has ended.
    Stopped,
}

impl ThreadState {
    /// As shown by the API.
    pub fn as_str(self) -> &'static str {
        match self {
            ThreadState::Idle => "idle",
            ThreadState::Running => "running",
            ThreadState::EStop => "estop",
            ThreadState::Faulted => "faulted",
            ThreadState::Stopped => "stopped",
        }
    }
}

/// A snapshot of [`LiveStatus`].
#[derive(Clone, Copy, Debug)]
pub struct StatusSnapshot {
    /// State.
    pub state: ThreadState,
    /// The running session, if any.
    pub session_id: Option<i64>,
    /// Periods run since the thread started.
    pub periods: u64,
    /// Periods woken more than 1 ms late since the thread started.
    pub overruns: u64,
    /// Wake-up latency since the thread started: median, p99, max (µs), refreshed every second.
    pub wake_p50_us: f64,
    /// See `wake_p50_us`.
    pub wake_p99_us: f64,
    /// See `wake_p50_us`.
    pub wake_max_us: f64,
    /// The device's last measurement reported every valve venting (the safe state).
    pub vented: bool,
    /// The last measured posture θ (deg).
    pub theta_deg: PerJoint<f64>,
    /// The last measured rates θ̇ (deg/s).
    pub omega_deg_s: PerJoint<f64>,
    /// Periods in a row with every |θ̇| below [`REST_SPEED_DEG_S`] (saturating).
    pub rest_periods: u32,
    /// The device link's counters, refreshed every second.
    pub link: crate::device::LinkCounters,
    /// The running assessment's phase (its speed to f32 precision).
    pub assessment_phase: Option<Phase>,
}

impl StatusSnapshot {
    /// Whether the wrist is at rest: every |θ̇| below [`REST_SPEED_DEG_S`] for the last
    /// [`REST_PERIODS`] periods.
    pub fn at_rest(&self) -> bool {
        self.rest_periods >= REST_PERIODS
    }
}

impl LiveStatus {
    /// Read it.
    pub fn snapshot(&self) -> StatusSnapshot {
        let state = match self.state.load(Ordering::Acquire) {
            1 => ThreadState::Running,
            2 => ThreadState::EStop,
            3 => ThreadState::Faulted,
            4 => ThreadState::Stopped,
            _ => ThreadState::Idle,
        };
        let id = self.session_id.load(Ordering::Acquire);
        let us = |a: &AtomicU64| a.load(Ordering::Relaxed) as f64 / 1e3;
        StatusSnapshot {
            state,
            session_id: (state == ThreadState::Running && id >= 0).then_some(id),
            periods: self.periods.load(Ordering::Relaxed),
            overruns: self.overruns.load(Ordering::Relaxed),
            wake_p50_us: us(&self.wake_p50_ns),
            wake_p99_us: us(&self.wake_p99_ns),
            wake_max_us: us(&self.wake_max_ns),
            vented: self.vented.load(Ordering::Acquire),
            theta_deg: std::array::from_fn(|j| {
                f64::from_bits(self.theta_bits[j].load(Ordering::Relaxed))
            }),
            link: crate::device::LinkCounters {
                measurements: self.link[0].load(Ordering::Relaxed),
                lost: self.link[1].load(Ordering::Relaxed),
                rejected: self.link[2].load(Ordering::Relaxed),
                reconnects: self.link[3].load(Ordering::Relaxed),
            },
            omega_deg_s: std::array::from_fn(|j| {
                f64::from_bits(self.omega_bits[j].load(Ordering::Relaxed))
            }),
            rest_periods: self.rest_periods.load(Ordering::Relaxed),
            assessment_phase: unpack_phase(self.phase.load(Ordering::Relaxed))
                .filter(|_| state == ThreadState::Running),
        }
    }

    /// E-stops handled so far (incremented once the safe state is commanded and the state
    /// published).
    pub fn estops(&self) -> u64 {
        self.estops.load(Ordering::Acquire)
    }

    /// When the last e-stop's safe state was commanded (CLOCK_MONOTONIC, ns).
    pub fn last_estop_ns(&self) -> u64 {
        self.last_estop_ns.load(Ordering::Acquire)
    }

    /// Ask the control thread for an e-stop without the command ring: one atomic add, no
    /// lock, no allocation. Returns the ticket that [`LiveStatus::estop_acked`] reaches once
    /// the thread has commanded the safe state for it.
    pub fn request_estop(&self) -> u64 {
        self.estop_requests.fetch_add(1, Ordering::AcqRel) + 1
    }

    /// The highest e-stop ticket the control thread has acted on.
    pub fn estop_acked(&self) -> u64 {
        self.estop_acked.load(Ordering::Acquire)
    }

    pub(crate) fn set_state(&self, s: ThreadState, session_id: i64) {
        self.session_id.store(session_id, Ordering::Release);
        let code = match s {
            ThreadState::Idle => 0,
            ThreadState::Running => 1,
            ThreadState::EStop => 2,
            ThreadState::Faulted => 3,
            ThreadState::Stopped => 4,
        };
        self.state.store(code, Ordering::Release);
    }
}

/// The async side's ends of the rings, and the thread.
pub struct ControlHandle {
    /// Commands in.
    pub commands: Producer<ToControl>,
    /// Samples out.
    pub samples: Consumer<Sample>,
    /// Events out.
    pub events: Consumer<Event>,
    /// The thread; joins after [`ToControl::Shutdown`].
    pub thread: std::thread::JoinHandle<()>,
    /// What the thread is doing.
    pub status: Arc<LiveStatus>,
}

/// Run `run` on `device` to its end on the virtual clock, off the server (benchmarks, tools
/// and tests): wait until the wrist is at rest, start, and keep every sample. Returns the
/// samples and how the run ended, or why it did not start.
pub fn record(
    device: Box<dyn Device>,
    run: Box<Run>,
    idle_limits: SupervisorLimits,
) -> Result<(Vec<Sample>, End), String> {
    let mut h = spawn(device, Clock::Virtual, idle_limits, TimingLimits::default())
        .map_err(|e| format!("cannot start the control thread: {e}"))?;
    let t0 = std::time::Instant::now();
    let waited = |what: &str| {
        if t0.elapsed() > std::time::Duration::from_secs(600) {
            Err(format!("{what} within 600 s"))
        } else {
            std::thread::yield_now();
            Ok(())
        }
    };
    while !h.status.snapshot().at_rest() {
        waited("the wrist did not come to rest")?;
    }
    if h.commands.push(ToControl::Start(run)).is_err() {
        return Err("the command ring is full".into());
    }
    let mut samples = Vec::new();
    let result = loop {
        while let Ok(s) = h.samples.pop() {
            samples.push(s);
        }
        match h.events.pop() {
            Ok(Event::Refused { reason, .. }) => break Err(format!("refused: {reason}")),
            Ok(Event::Done { end, .. }) => {
                while let Ok(s) = h.samples.pop() {
                    samples.push(s);
                }
                break Ok((samples, end));
            }
            Ok(_) => {}
            Err(_) => waited("the run did not end")?,
        }
    };
    let _ = h.commands.push(ToControl::Shutdown);
    let _ = h.thread.join();
    result
}

/// [`record`] of a simulated robot (the nominal plant, sensor noise from `seed`) following
/// `trajectory` for `seconds` under `controller`'s tuned defaults and the paper's bounds.
pub fn record_simulated(
    controller: carpal_control::controllers::ControllerKind,
    trajectory: Trajectory,
    seconds: f64,
    seed: u64,
) -> Result<Vec<Sample>, String> {
    use carpal_control::plant::PlantParams;
    use carpal_control::sim::SimConfig;
    let plant = PlantParams::nominal();
    let sim = SimConfig::new(
        plant,
        trajectory.clone(),
        seconds,
        seed,
        carpal_control::Bounds::PAPER,
    );
    let disturbance = trajectory.default_disturbance();
    let run = Box::new(Run {
        id: 1,
        controller: carpal_control::controllers::Gains::default_for(controller)
            .build(sim.loop_setup()),
        motion: Motion::Trajectory(trajectory),
        periods: (seconds * 1000.0).round() as u64,
        limits: SupervisorLimits::symmetric([80.0; 3], [400.0; 3]),
        disturbance,
        task: PatientTask::Exercise,
    });
    let device = crate::device::sim::SimDevice::new(plant, seed, disturbance);
    let (samples, end) = record(
        Box::new(device),
        run,
        SupervisorLimits::symmetric([80.0; 3], [400.0; 3]),
    )?;
    match end {
        End::Completed => Ok(samples),
        e => Err(format!("the run ended {e:?}")),
    }
}

/// Capacity of the sample ring: 2 s at 1 kHz.
pub const SAMPLE_RING: usize = 2048;

/// Start the control thread on `device`. `idle_limits` guard the robot between sessions;
/// `timing` holds in every state.
pub fn spawn(
    device: Box<dyn Device>,
    clock: Clock,
    idle_limits: SupervisorLimits,
    timing: TimingLimits,
) -> std::io::Result<ControlHandle> {
    let (commands, cmd_rx) = RingBuffer::new(64);
    let (sample_tx, samples) = RingBuffer::new(SAMPLE_RING);
    let (event_tx, events) = RingBuffer::new(64);
    let status = Arc::new(LiveStatus::default());
    let live = status.clone();
    let thread = std::thread::Builder::new()
        .name("carpal-control".into())
        .spawn(move || {
            if clock == Clock::Wall {
                let cpu = std::thread::available_parallelism()
                    .map(|p| p.get().saturating_sub(1))
                    .ok();
                make_realtime(cpu);
            }
            let mut t = ControlThread {
                device,
                clock,
                supervisor: Supervisor::new(idle_limits, timing, PERIOD_NS),
                idle_limits,
                run: None,
                k: 0,
                dropped: 0,
                cmd_rx,
                sample_tx,
                event_tx,
                live,
                wake: Histogram::new(),
                compute: Histogram::new(),
                periods: 0,
                overruns: 0,
                last_theta_deg: [0.0; JOINTS],
                rest_periods: 0,
                approach: Approach::default(),
                last_command: Command::default(),
                announced: false,
            };
            t.main_loop();
            t.live.set_state(ThreadState::Stopped, -1);
        })?;
    Ok(ControlHandle {
        commands,
        samples,
        events,
        thread,
        status,
    })
}

struct ControlThread {
    device: Box<dyn Device>,
    clock: Clock,
    supervisor: Supervisor,
    idle_limits: SupervisorLimits,
    run: Option<Box<Run>>,
    k: u64,
    dropped: u64,
    cmd_rx: Consumer<ToControl>,
    sample_tx: Producer<Sample>,
    event_tx: Producer<Event>,
    live: Arc<LiveStatus>,
    /// This session's wake-up latencies and compute times (ns), cleared at each start.
    wake: Histogram,
    compute: Histogram,
    /// Periods and late periods since the thread started.
    periods: u64,
    overruns: u64,
    /// The last measured posture (deg), where a session's approach starts.
    last_theta_deg: PerJoint<f64>,
    /// Periods in a row at rest ([`REST_SPEED_DEG_S`]): a session starts only after
    /// [`REST_PERIODS`].
    rest_periods: u32,
    /// The running session's approach.
    approach: Approach,
    /// The controller's command of the previous period (an assessment's torque sensor).
    last_command: Command,
    /// The latched fault or e-stop has been made known (a session's end, or the idle state and
    /// a `Tripped` event); cleared by a reset.
    announced: bool,
}

impl ControlThread {
    fn main_loop(&mut self) {
        // The robot starts in its safe state and leaves it only for a session.
        let _ = self.device.safe_state();
        let mut deadline = now_ns() + PERIOD_NS;
        loop {
            let late_ns = match self.clock {
                Clock::Wall => {
                    let late = wait_until(deadline, SPIN_NS) - deadline;
                    // Missed deadlines are skipped, not run in a burst.
                    deadline += PERIOD_NS * (1 + late / PERIOD_NS);
                    late
                }
                Clock::Virtual => {
                    if self.run.is_none() {
                        std::thread::sleep(std::time::Duration::from_millis(1));
                    }
                    0
                }
            };
            let woke = now_ns();
            if !self.commands() {
                let _ = self.device.safe_state();
                self.end(End::Stopped);
                return;
            }
            let running = self.run.is_some();
            if running {
                // Before the period, which may end the session and report its timing.
                self.wake.record(late_ns);
            }
            self.period(late_ns);
            self.account(late_ns, now_ns() - woke, running);
        }
    }

    /// Per-period timing: the session's compute histogram, the thread's counters, and once a second
    /// the published figures.
    fn account(&mut self, late_ns: u64, compute_ns: u64, running: bool) {
        self.periods += 1;
        if late_ns > PERIOD_NS {
            self.overruns += 1;
        }
        if running {
            self.compute.record(compute_ns);
        }
        if self.periods.is_multiple_of(1000) {
            let w = &self.supervisor.wake;
            let ns = |us: f64| (us * 1e3) as u64;
            self.live.periods.store(self.periods, Ordering::Relaxed);
            self.live.overruns.store(self.overruns, Ordering::Relaxed);
            self.live
                .wake_p50_ns
                .store(ns(w.quantile_us(0.5)), Ordering::Relaxed);
            self.live
                .wake_p99_ns
                .store(ns(w.quantile_us(0.99)), Ordering::Relaxed);
            self.live
                .wake_max_ns
                .store(ns(w.max_us()), Ordering::Relaxed);
            let c = self.device.counters();
            let values = [c.measurements, c.lost, c.rejected, c.reconnects];
            for (a, v) in self.live.link.iter().zip(values) {
                a.store(v, Ordering::Relaxed);
            }
        }
    }

    /// The session's loop timing so far.
    fn timing(&self) -> LoopTiming {
        LoopTiming {
            periods: self.wake.count(),
            wake_p50_us: self.wake.quantile_us(0.5),
            wake_p99_us: self.wake.quantile_us(0.99),
            wake_p999_us: self.wake.quantile_us(0.999),
            wake_max_us: self.wake.max_us(),
            overruns: self.wake.count_above_us(1000),
            compute_p99_us: self.compute.quantile_us(0.99),
            compute_max_us: self.compute.max_us(),
        }
    }

    /// Publish the idle state after a session or a reset: latched or not.
    fn publish_idle(&self) {
        let s = match self.supervisor.tripped() {
            Some(Fault::EStop) => ThreadState::EStop,
            Some(_) => ThreadState::Faulted,
            None => ThreadState::Idle,
        };
        self.live.set_state(s, -1);
    }

    /// Act on e-stop requests made through [`LiveStatus::request_estop`] since the last look.
    fn estop_requests(&mut self) {
        let asked = self.live.estop_requests.load(Ordering::Acquire);
        if asked != self.live.estop_acked.load(Ordering::Relaxed) {
            self.estop();
            // Last: whoever waits for this ticket then sees the `estop` state too.
            self.live.estop_acked.store(asked, Ordering::Release);
        }
    }

    /// E-stop: safe state at once, latched; the session (if any) ends e-stopped.
    fn estop(&mut self) {
        // E-stop first, bookkeeping after.
        let _ = self.device.safe_state();
        self.live.last_estop_ns.store(now_ns(), Ordering::Release);
        let f = self.supervisor.estop();
        if self.run.is_some() {
            self.end(End::EStopped);
        } else {
            self.publish_idle();
            self.emit(Event::Tripped(f));
        }
        self.announced = true;
        // Last: whoever waits for this count then sees the `estop` state too.
        self.live.estops.fetch_add(1, Ordering::AcqRel);
    }

    /// Handle pending commands (e-stop requests first); false on shutdown.
    fn commands(&mut self) -> bool {
        self.estop_requests();
        while let Ok(cmd) = self.cmd_rx.pop() {
            match cmd {
                ToControl::Start(run) => self.start(run),
                ToControl::Stop => {
                    let _ = self.device.safe_state();
                    self.end(End::Stopped);
                }
                ToControl::EStop => self.estop(),
                ToControl::Reset => {
                    if self.run.is_none() {
                        self.supervisor.reset();
                        self.announced = false;
                        self.publish_idle();
                        self.emit(Event::Reset);
                    }
                }
                ToControl::Fault(f) => self.fault(f),
                ToControl::Shutdown => return false,
            }
        }
        true
    }

    fn start(&mut self, run: Box<Run>) {
        // Before the arm, which sets the patient to it.
        self.device.set_patient_task(run.task);
        let reason = if self.run.is_some() {
            Some("a session is already running")
        } else if self.supervisor.tripped().is_some() {
            Some("a fault or e-stop is latched; reset first")
        } else if self.rest_periods < REST_PERIODS {
            Some("the wrist is still moving; a session starts with it at rest")
        } else if !run.limits.contains(&self.last_theta_deg) {
            // The glide would start outside the range, and the supervisor trip at once.
            Some("the wrist rests outside the patient's safe range; move it inside first")
        } else if self.device.arm().is_err() {
            Some("the device cannot be armed")
        } else {
            None
        };
        if let Some(reason) = reason {
            self.emit(Event::Refused { reason, run });
            return;
        }
        self.supervisor.set_limits(run.limits);
        self.device.set_disturbance(run.disturbance);
        // An exercise glides onto its trajectory; an assessment's program starts from the
        // posture it was built at, which it returns to itself.
        self.approach = match &run.motion {
            Motion::Trajectory(t) => Approach::new(
                self.last_theta_deg,
                &t.reference(0.0),
                run.limits.omega_max_deg_s,
            ),
            Motion::Assessment(_) => Approach::default(),
        };
        self.last_command = Command::default();
        let id = run.id;
        self.run = Some(run);
        self.k = 0;
        self.dropped = 0;
        self.wake.clear();
        self.compute.clear();
        self.live.set_state(ThreadState::Running, id);
        self.emit(Event::Started { id });
    }

    fn period(&mut self, late_ns: u64) {
        let m = match self.device.read() {
            Ok(m) => m,
            Err(e) => return self.fault(Fault::Device(e)),
        };
        self.live.vented.store(m.status.vented, Ordering::Release);
        for j in 0..JOINTS {
            self.live.theta_bits[j].store(m.theta_deg[j].to_bits(), Ordering::Relaxed);
            self.live.omega_bits[j].store(m.omega_deg_s[j].to_bits(), Ordering::Relaxed);
        }
        self.last_theta_deg = m.theta_deg;
        // Rest is counted in the safe state only: from the vent on, so that the window takes in
        // the muscles letting go and the swing that follows.
        let still = m.omega_deg_s.iter().all(|w| w.abs() < REST_SPEED_DEG_S);
        self.rest_periods = if still && self.run.is_none() {
            self.rest_periods.saturating_add(1)
        } else {
            0
        };
        self.live
            .rest_periods
            .store(self.rest_periods, Ordering::Relaxed);
        if let Err(f) = self.supervisor.check_period(late_ns, &m) {
            self.fault(f);
            // Latched: hold the safe state and keep the device's clock going, as idle does
            // (a simulated wrist advances only when written to; a real one goes on moving).
            let _ = self.device.write(&[0.0; JOINTS]);
            return;
        }
        let Some(run) = self.run.as_mut() else {
            // Idle: the robot stays in its safe state; keep the device's clock going.
            let _ = self.device.write(&[0.0; JOINTS]);
            return;
        };
        let t_s = self.k as f64 * PERIOD_NS as f64 * 1e-9;
        let y = m.controller_input();
        let (r, c) = match &mut run.motion {
            Motion::Trajectory(t) => {
                let r = self.approach.apply(t_s, t.reference(t_s));
                (r, run.controller.step(&y, &r))
            }
            Motion::Assessment(p) => {
                let step = p.step(t_s, &y, &self.last_command);
                self.live
                    .phase
                    .store(pack_phase(&p.phase()), Ordering::Relaxed);
                match step {
                    ProgramStep::Track(r) => (r, run.controller.step(&y, &r)),
                    // Transparent (active ROM): the program's command as it is; the record's
                    // θd is where the wrist is, as nothing is asked of it.
                    ProgramStep::Command(dp_bar) => (
                        Reference {
                            theta_deg: y.theta_deg,
                            omega_deg_s: y.omega_deg_s,
                            accel_deg_s2: [0.0; JOINTS],
                        },
                        Command {
                            dp_bar,
                            ..Command::default()
                        },
                    ),
                    ProgramStep::Done => {
                        let _ = self.device.safe_state();
                        return self.end(End::Completed);
                    }
                }
            }
        };
        self.last_command = c;
        if let Err(f) = self.supervisor.check_command(&c) {
            return self.fault(f);
        }
        self.device.observe_reference(&r.theta_deg);
        if let Err(e) = self.device.write(&c.dp_bar) {
            return self.fault(Fault::Device(e));
        }
        let sample = Sample {
            k: self.k,
            t_s,
            theta_d_deg: r.theta_deg,
            theta_deg: y.theta_deg,
            omega_deg_s: y.omega_deg_s,
            e1_deg: std::array::from_fn(|j| y.theta_deg[j] - r.theta_deg[j]),
            e2_deg_s: std::array::from_fn(|j| y.omega_deg_s[j] - r.omega_deg_s[j]),
            u_bar: c.dp_bar,
            d_hat_deg_s2: c.d_hat_deg_s2,
        };
        if self.clock == Clock::Virtual {
            // Off the wall clock nothing is real-time: wait for the Recorder rather than drop.
            // An e-stop request ends the wait (and the session, below).
            while self.sample_tx.is_full()
                && !self.sample_tx.is_abandoned()
                && self.live.estop_requests.load(Ordering::Acquire)
                    == self.live.estop_acked.load(Ordering::Relaxed)
            {
                std::thread::sleep(std::time::Duration::from_micros(50));
            }
        }
        if self.sample_tx.push(sample).is_err() {
            self.dropped += 1;
        }
        self.k += 1;
        if self.k >= run.periods {
            let _ = self.device.safe_state();
            self.end(End::Completed);
        }
    }

    /// Put the robot in its safe state for `f` and latch it; the first time, say so: the
    /// running session ends faulted, or (idle) the state and a `Tripped` event show it. The
    /// supervisor's own checks latch before they report, so whether this fault is news is
    /// [`ControlThread::announced`], not whether the supervisor was tripped.
    fn fault(&mut self, f: Fault) {
        let _ = self.device.safe_state();
        let f = self.supervisor.trip(f);
        if self.run.is_some() {
            self.end(End::Faulted(f));
        } else if !self.announced {
            self.publish_idle();
            self.emit(Event::Tripped(f));
        }
        self.announced = true;
    }

    /// End the running session (if any) and hand its run back.
    fn end(&mut self, end: End) {
        self.live.phase.store(0, Ordering::Relaxed);
        if let Some(run) = self.run.take() {
            self.supervisor.set_limits(self.idle_limits);
            let dropped_samples = self.dropped;
            let timing = self.timing();
            self.publish_idle();
            self.emit(Event::Done {
                end,
                dropped_samples,
                timing,
                run,
            });
        }
    }

    fn emit(&mut self, e: Event) {
        // The event ring is drained by the async side; if it is full the event is lost, and
        // the run inside it is then freed here — the only way this thread ever frees.
        let _ = self.event_tx.push(e);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::sim::SimDevice;
    use carpal_control::controllers::{ControllerKind, Gains};
    use carpal_control::plant::PlantParams;
    use carpal_control::sim::SimConfig;
    use carpal_control::trajectory::Disturbance;
    use std::time::{Duration, Instant};

    use crate::device::{DeviceError, DeviceMeasurement};
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};

    fn limits() -> SupervisorLimits {
        SupervisorLimits::symmetric([40.0; 3], [120.0; 3])
    }

    /// The server's idle limits: the hardware's. A wrist vented in motion may swing faster
    /// than a session's limits allow.
    fn idle_limits() -> SupervisorLimits {
        SupervisorLimits::symmetric([60.0, 40.0, 80.0], [200.0; 3])
    }

    /// The simulated robot, reporting whether its valves are in the safe state.
    struct Watched {
        inner: SimDevice,
        safe: Arc<AtomicBool>,
    }

    impl Device for Watched {
        fn read(&mut self) -> Result<DeviceMeasurement, DeviceError> {
            self.inner.read()
        }
        fn write(&mut self, dp_bar: &PerJoint<f64>) -> Result<(), DeviceError> {
            self.inner.write(dp_bar)
        }
        fn safe_state(&mut self) -> Result<(), DeviceError> {
            self.safe.store(true, Ordering::SeqCst);
            self.inner.safe_state()
        }
        fn arm(&mut self) -> Result<(), DeviceError> {
            self.safe.store(false, Ordering::SeqCst);
            self.inner.arm()
        }
        fn kind(&self) -> &'static str {
            "watched-sim"
        }
    }

    fn watched() -> (ControlHandle, Arc<AtomicBool>) {
        let safe = Arc::new(AtomicBool::new(true));
        let device = Watched {
            inner: SimDevice::new(PlantParams::nominal(), 1, Disturbance::None),
            safe: safe.clone(),
        };
        (
            spawn(
                Box::new(device),
                Clock::Virtual,
                idle_limits(),
                TimingLimits::default(),
            )
            .unwrap(),
            safe,
        )
    }

    fn handle() -> ControlHandle {
        watched().0
    }

    fn run(id: i64, seconds: f64, limits: SupervisorLimits) -> Box<Run> {
        let sim = SimConfig {
            plant: PlantParams::nominal(),
            trajectory: Trajectory::Group1,
            disturbance: Disturbance::None,
            duration_s: seconds,
            seed: 1,
            bounds: carpal_control::Bounds::PAPER,
            patient: None,
        };
        Box::new(Run {
            id,
            controller: Gains::default_for(ControllerKind::Pid).build(sim.loop_setup()),
            motion: Motion::Trajectory(Trajectory::Group1),
            periods: (seconds * 1000.0) as u64,
            limits,
            disturbance: Disturbance::None,
            task: PatientTask::Exercise,
        })
    }

    /// Drain samples until an event arrives (10 s at most); returns it and the samples seen.
    fn next_event(h: &mut ControlHandle, samples: &mut Vec<Sample>) -> Event {
        let t0 = Instant::now();
        loop {
            while let Ok(s) = h.samples.pop() {
                samples.push(s);
            }
            if let Ok(e) = h.events.pop() {
                while let Ok(s) = h.samples.pop() {
                    samples.push(s);
                }
                return e;
            }
            assert!(t0.elapsed() < Duration::from_secs(10), "no event");
            std::thread::yield_now();
        }
    }

    fn send(h: &mut ControlHandle, cmd: ToControl) {
        assert!(h.commands.push(cmd).is_ok(), "command ring full");
    }

    /// Wait (10 s at most) until the thread reports the wrist at rest, as `Robot::start` does.
    fn wait_at_rest(h: &ControlHandle) {
        let t0 = Instant::now();
        while !h.status.snapshot().at_rest() {
            let st = h.status.snapshot();
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "never at rest: {:?} {:?} {:?}",
                st.theta_deg,
                st.omega_deg_s,
                st.state
            );
            std::thread::yield_now();
        }
    }

    /// Once the wrist is at rest, start `run` and wait for `Started`; returns the samples seen
    /// so far.
    fn start(h: &mut ControlHandle, run: Box<Run>) -> Vec<Sample> {
        let id = run.id;
        wait_at_rest(h);
        send(h, ToControl::Start(run));
        let mut samples = Vec::new();
        match next_event(h, &mut samples) {
            Event::Started { id: got } => assert_eq!(got, id),
            _ => panic!("expected Started"),
        }
        samples
    }

    fn shutdown(mut h: ControlHandle) {
        send(&mut h, ToControl::Shutdown);
        h.thread.join().unwrap();
    }

    #[test]
    fn an_assessment_phase_survives_its_packing() {
        use carpal_control::assessment::{Phase, Stage};
        for stage in [
            Stage::Returning,
            Stage::Holding,
            Stage::Measuring,
            Stage::Free,
            Stage::Done,
        ] {
            for (joint, direction, speed) in [
                (Some(Joint::AA), Some(1), Some(30.0)),
                (None, None, None),
                (Some(Joint::PS), Some(0), Some(7.5)),
            ] {
                let p = Phase {
                    stage,
                    joint,
                    direction,
                    repeat: 2,
                    speed_deg_s: speed,
                };
                assert_ne!(pack_phase(&p), 0);
                assert_eq!(unpack_phase(pack_phase(&p)), Some(p));
            }
        }
        assert_eq!(unpack_phase(0), None);
    }

    #[test]
    fn a_session_runs_to_completion_and_keeps_every_sample() {
        let mut h = handle();
        let mut samples = start(&mut h, run(7, 5.0, limits()));
        match next_event(&mut h, &mut samples) {
            Event::Done {
                end,
                dropped_samples,
                timing,
                run,
            } => {
                assert_eq!(end, End::Completed);
                assert_eq!(timing.periods, 5000);
                assert!(timing.compute_max_us > 0.0);
                assert_eq!(dropped_samples, 0);
                assert_eq!(run.id, 7);
            }
            _ => panic!("expected Done"),
        }
        assert_eq!(samples.len(), 5000);
        assert!(samples.iter().enumerate().all(|(i, s)| s.k == i as u64));
        // It tracked: the last second's FE error is small.
        let tail = samples[4000..]
            .iter()
            .map(|s| s.e1_deg[0].abs())
            .fold(0.0, f64::max);
        assert!(tail < 1.0, "tail error {tail}");
        shutdown(h);
    }

    #[test]
    fn estop_ends_the_session_latches_and_needs_a_reset() {
        let mut h = handle();
        let mut samples = start(&mut h, run(1, 60.0, limits()));
        let t0 = Instant::now();
        while samples.len() < 500 {
            while let Ok(s) = h.samples.pop() {
                samples.push(s);
            }
            assert!(t0.elapsed() < Duration::from_secs(10), "no samples");
        }
        send(&mut h, ToControl::EStop);
        match next_event(&mut h, &mut samples) {
            Event::Done { end, .. } => assert_eq!(end, End::EStopped),
            _ => panic!("expected Done"),
        }
        assert!(samples.len() < 60_000);
        // Latched: a new start is refused until a reset.
        send(&mut h, ToControl::Start(run(2, 1.0, limits())));
        match next_event(&mut h, &mut samples) {
            Event::Refused { reason, run } => {
                assert!(reason.contains("reset"));
                assert_eq!(run.id, 2);
            }
            _ => panic!("expected Refused"),
        }
        send(&mut h, ToControl::Reset);
        assert!(matches!(next_event(&mut h, &mut samples), Event::Reset));
        // The vented wrist swings for a moment after an e-stop mid-motion; `start` waits until
        // it is at rest.
        start(&mut h, run(3, 1.0, limits()));
        shutdown(h);
    }

    #[test]
    fn every_way_a_session_ends_leaves_the_robot_in_its_safe_state() {
        for how in ["complete", "stop", "estop"] {
            let (mut h, safe) = watched();
            let seconds = if how == "complete" { 1.0 } else { 60.0 };
            let mut samples = start(&mut h, run(1, seconds, limits()));
            if how != "complete" {
                // A 60 s session cannot finish before we look: it waits for us to drain samples
                // once its 2048-sample ring is full.
                assert!(!safe.load(Ordering::SeqCst), "armed for the session");
            }
            match how {
                "stop" => send(&mut h, ToControl::Stop),
                "estop" => send(&mut h, ToControl::EStop),
                _ => {}
            }
            let end = match next_event(&mut h, &mut samples) {
                Event::Done { end, .. } => end,
                _ => panic!("expected Done"),
            };
            let want = match how {
                "complete" => End::Completed,
                "stop" => End::Stopped,
                _ => End::EStopped,
            };
            assert_eq!(end, want);
            assert!(
                safe.load(Ordering::SeqCst),
                "{how}: robot not in its safe state"
            );
            shutdown(h);
        }
    }

    /// A robot whose wrist is swinging at 20 deg/s.
    struct Swinging(SimDevice);

    impl Device for Swinging {
        fn read(&mut self) -> Result<DeviceMeasurement, DeviceError> {
            let mut m = self.0.read()?;
            m.omega_deg_s[1] = 20.0;
            Ok(m)
        }
        fn write(&mut self, dp_bar: &PerJoint<f64>) -> Result<(), DeviceError> {
            self.0.write(dp_bar)
        }
        fn safe_state(&mut self) -> Result<(), DeviceError> {
            self.0.safe_state()
        }
        fn arm(&mut self) -> Result<(), DeviceError> {
            self.0.arm()
        }
        fn kind(&self) -> &'static str {
            "swinging-sim"
        }
    }

    #[test]
    fn a_session_does_not_start_while_the_wrist_moves() {
        let device = Swinging(SimDevice::new(PlantParams::nominal(), 1, Disturbance::None));
        let mut h = spawn(
            Box::new(device),
            Clock::Virtual,
            limits(),
            TimingLimits::default(),
        )
        .unwrap();
        // Wait until the thread has read the device: the speed it publishes is the one it
        // checks a start against, stored in the same period, before it next takes a command.
        let t0 = Instant::now();
        while h.status.snapshot().at_rest() {
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "never read the device"
            );
            std::thread::yield_now();
        }
        send(&mut h, ToControl::Start(run(9, 1.0, limits())));
        match next_event(&mut h, &mut Vec::new()) {
            Event::Refused { reason, run } => {
                assert!(reason.contains("moving"), "{reason}");
                assert_eq!(run.id, 9);
            }
            _ => panic!("expected Refused"),
        }
        shutdown(h);
    }

    #[test]
    fn a_limit_violation_faults_the_session_with_its_reason() {
        let mut h = handle();
        // Group 1 moves FE to −17.6°: a 5° range of motion is left within seconds.
        let tight = SupervisorLimits::symmetric([5.0; 3], [120.0; 3]);
        let mut samples = start(&mut h, run(4, 60.0, tight));
        match next_event(&mut h, &mut samples) {
            Event::Done {
                end:
                    End::Faulted(Fault::RangeOfMotion {
                        joint, theta_deg, ..
                    }),
                ..
            } => {
                assert_eq!(joint, carpal_control::Joint::FE);
                assert!(theta_deg.abs() > 5.0);
            }
            _ => panic!("expected a range-of-motion fault"),
        }
        // Every sample before the fault is kept, and all are inside the limit.
        assert!(!samples.is_empty() && samples.iter().all(|s| s.theta_deg[0].abs() <= 5.0));
        shutdown(h);
    }

    /// Issue 11: a session once faulted with "FE moved at 61.3 deg/s" 26 ms after it started,
    /// right after an e-stop and a reset. "At rest" was one reading below 5°/s, which a wrist
    /// vented in motion gives while its muscles let go and at each turning point of the swing
    /// that follows; pressurised again there, away from their neutral posture, the muscles
    /// pulled it back faster than the patient's speed limit.
    #[test]
    fn after_an_estop_in_motion_a_session_starts_only_once_the_swing_has_died_down() {
        // A patient with a low speed limit.
        let patient = SupervisorLimits::symmetric([30.0, 20.0, 40.0], [20.0; 3]);
        let mut h = handle();
        let mut samples = start(&mut h, run(1, 60.0, patient));
        let t0 = Instant::now();
        while samples.last().is_none_or(|s| s.theta_deg[0] > -12.0) {
            while let Ok(s) = h.samples.pop() {
                samples.push(s);
            }
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "FE never reached -12 deg"
            );
        }
        send(&mut h, ToControl::EStop);
        match next_event(&mut h, &mut samples) {
            Event::Done { end, .. } => assert_eq!(end, End::EStopped),
            _ => panic!("expected Done"),
        }
        send(&mut h, ToControl::Reset);
        assert!(matches!(next_event(&mut h, &mut samples), Event::Reset));
        // `start` starts as soon as the thread calls the wrist at rest: the supervisor holds the
        // patient's 20°/s from the first period on.
        let mut after = start(&mut h, run(2, 2.0, patient));
        match next_event(&mut h, &mut after) {
            Event::Done { end, .. } => assert_eq!(end, End::Completed),
            _ => panic!("expected Done"),
        }
        shutdown(h);
    }

    /// Issue 13: the range is asymmetric and need not hold the neutral posture's
    /// neighbourhood: a range whose FE starts at 10° refuses a start from the resting 0°,
    /// which the supervisor would trip on in the first period.
    #[test]
    fn a_session_does_not_start_with_the_wrist_outside_the_range() {
        let mut h = handle();
        wait_at_rest(&h);
        let away = SupervisorLimits::new([[10.0, 40.0], [-40.0, 40.0], [-40.0, 40.0]], [120.0; 3]);
        send(&mut h, ToControl::Start(run(5, 1.0, away)));
        match next_event(&mut h, &mut Vec::new()) {
            Event::Refused { reason, run } => {
                assert!(
                    reason.contains("outside the patient's safe range"),
                    "{reason}"
                );
                assert_eq!(run.id, 5);
            }
            _ => panic!("expected Refused"),
        }
        // An asymmetric range that holds the posture starts.
        let mut samples = start(
            &mut h,
            run(
                6,
                1.0,
                SupervisorLimits::new([[-25.0, 2.0], [-40.0, 40.0], [-40.0, 40.0]], [120.0; 3]),
            ),
        );
        // Group 1 takes FE negative: it completes inside [-25, 2].
        match next_event(&mut h, &mut samples) {
            Event::Done { end, .. } => assert_eq!(end, End::Completed),
            _ => panic!("expected Done"),
        }
        shutdown(h);
    }

    /// A fault while idle is news too: the supervisor's checks latch before they report, and a
    /// fault found that way was latched without a `Tripped` event or the `faulted` state, so
    /// `GET /device` said idle while every start was refused.
    #[test]
    fn a_fault_while_idle_shows_in_the_state_and_an_event() {
        let device = Swinging(SimDevice::new(PlantParams::nominal(), 1, Disturbance::None));
        // Idle limits the swinging wrist (20°/s) exceeds.
        let mut h = spawn(
            Box::new(device),
            Clock::Virtual,
            SupervisorLimits::symmetric([40.0; 3], [10.0; 3]),
            TimingLimits::default(),
        )
        .unwrap();
        match next_event(&mut h, &mut Vec::new()) {
            Event::Tripped(Fault::Speed { joint, .. }) => {
                assert_eq!(joint, carpal_control::Joint::AA)
            }
            _ => panic!("expected Tripped"),
        }
        assert_eq!(h.status.snapshot().state, ThreadState::Faulted);
        shutdown(h);
    }
}
