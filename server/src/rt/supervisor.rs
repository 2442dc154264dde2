//! The safety supervisor (DESIGN §5): checked by the control thread on every period,
//! independent of the controller. A trip is latched: the robot goes to its safe state and stays
//! there until an explicit reset, and a reset never restarts motion by itself.
//!
//! Stalls: this VM stalls for 1–80 ms now and then (`carpal bench rt`, idle, 60 s: 0.06 % of
//! periods more than 1 ms late, the longest 66 ms). During a stall the valves hold the last
//! command, and the PM joint settles toward that command's equilibrium, which is safe for the
//! slow rehabilitation motions. So the supervisor rides through an isolated stall and trips on:
//! - a single stall longer than [`TimingLimits::stall_trip_ms`] (default 100 ms: above every
//!   stall measured here, and still a small motion at the paper's speeds), or
//! - a sustained run of late periods: more than [`TimingLimits::late_max_per_window`] periods
//!   late by more than 1 ms within the last [`WINDOW`] periods (default 50 in 1 s: 5 %, against
//!   0.06 % measured then; `serve --late-periods-max`).
//!
//! The timing limits are the machine's, set once for the server; the motion limits are the
//! patient's, set for each session.

use super::histogram::Histogram;
use crate::device::{DeviceError, DeviceMeasurement};
use carpal_control::{Command, JOINTS, Joint, PerJoint};

/// Periods in the sliding window of late periods.
pub const WINDOW: usize = 1000;

/// What the supervisor enforces.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SupervisorLimits {
    /// Hard range of motion `[min, max]` (deg), per joint.
    pub range_deg: PerJoint<[f64; 2]>,
    /// Hard speed limit |θ̇| (deg/s), per joint.
    pub omega_max_deg_s: PerJoint<f64>,
    /// Measured muscle pressures must stay within [0, this] (bar) (plus a small margin).
    pub p_max_bar: f64,
    /// A sensor sample older than this many periods is stale. The default (100, i.e. 100 ms)
    /// is the stall line: this VM stalls whole processes for up to 80 ms, the robot's bridge
    /// or emulator among them, and the supervisor rides through that as it does its own
    /// stalls.
    pub stale_periods: u32,
}

/// What the supervisor enforces of the loop's timing: the machine's, the same in every session.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimingLimits {
    /// A single stall longer than this trips (ms).
    pub stall_trip_ms: f64,
    /// More periods than this late by more than 1 ms within [`WINDOW`] periods trips.
    pub late_max_per_window: u32,
}

/// The default of [`TimingLimits::late_max_per_window`]: 5 % of the window.
pub const DEFAULT_LATE_MAX_PER_WINDOW: u32 = 50;

impl Default for TimingLimits {
    fn default() -> Self {
        TimingLimits {
            stall_trip_ms: 100.0,
            late_max_per_window: DEFAULT_LATE_MAX_PER_WINDOW,
        }
    }
}

/// The late periods among the last [`WINDOW`] periods seen. Allocation-free after
/// construction.
#[derive(Clone, Debug)]
pub struct LateWindow {
    late: Box<[bool; WINDOW]>,
    count: u32,
    slot: usize,
}

impl Default for LateWindow {
    fn default() -> Self {
        LateWindow {
            late: Box::new([false; WINDOW]),
            count: 0,
            slot: 0,
        }
    }
}

impl LateWindow {
    /// Add one period; returns how many of the last [`WINDOW`] periods were late.
    #[inline]
    pub fn push(&mut self, is_late: bool) -> u32 {
        self.count = self.count + u32::from(is_late) - u32::from(self.late[self.slot]);
        self.late[self.slot] = is_late;
        self.slot = (self.slot + 1) % WINDOW;
        self.count
    }

    /// Forget every period.
    pub fn clear(&mut self) {
        self.late.fill(false);
        self.count = 0;
    }
}

impl SupervisorLimits {
    /// Limits for the range of motion `[min, max]` and speed, with the defaults for the rest.
    pub fn new(range_deg: PerJoint<[f64; 2]>, omega_max_deg_s: PerJoint<f64>) -> Self {
        SupervisorLimits {
            range_deg,
            omega_max_deg_s,
            p_max_bar: 6.2,
            stale_periods: 100,
        }
    }

    /// Limits for the symmetric range of motion `[−θ̄, θ̄]` and speed.
    pub fn symmetric(theta_max_deg: PerJoint<f64>, omega_max_deg_s: PerJoint<f64>) -> Self {
        SupervisorLimits::new(theta_max_deg.map(|t| [-t, t]), omega_max_deg_s)
    }

    /// Whether `theta_deg` lies inside the range of motion on every joint.
    pub fn contains(&self, theta_deg: &PerJoint<f64>) -> bool {
        (0..JOINTS).all(|j| {
            let [lo, hi] = self.range_deg[j];
            (lo..=hi).contains(&theta_deg[j])
        })
    }
}

/// Why the robot was put in its safe state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Fault {
    /// The therapist (or a client) pressed e-stop.
    EStop,
    /// A joint left its range of motion.
    RangeOfMotion {
        /// Which joint.
        joint: Joint,
        /// Its angle (deg).
        theta_deg: f64,
        /// The range it left, `[min, max]` (deg).
        range_deg: [f64; 2],
    },
    /// A joint moved faster than allowed.
    Speed {
        /// Which joint.
        joint: Joint,
        /// Its rate (deg/s).
        omega_deg_s: f64,
    },
    /// A measured pressure was outside the valves' range.
    Pressure {
        /// Which joint.
        joint: Joint,
        /// The pressure (bar).
        p_bar: f64,
    },
    /// The sensor sent a non-finite value.
    NonFiniteSensor {
        /// Which joint.
        joint: Joint,
    },
    /// No new sensor sample for this many periods.
    StaleSensor {
        /// Periods since the last new sample.
        periods: u32,
    },
    /// The controller produced a non-finite command.
    NonFiniteCommand {
        /// Which joint.
        joint: Joint,
    },
    /// One stall was too long.
    Stall {
        /// How late the loop woke (ms).
        late_ms: f64,
    },
    /// Too many late periods in the window.
    SustainedOverruns {
        /// Late periods in the last window.
        late_periods: u32,
    },
    /// The device failed.
    Device(DeviceError),
    /// The recorder could not store the session's samples: its buffer of unwritten chunks
    /// is full (sent by the recorder, [`crate::rt::control::ToControl::Fault`]).
    Storage,
}

impl std::fmt::Display for Fault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Fault::EStop => write!(f, "e-stop"),
            Fault::RangeOfMotion {
                joint,
                theta_deg,
                range_deg: [lo, hi],
            } => write!(
                f,
                "{} left its range of motion [{lo:.1}, {hi:.1}] deg at {theta_deg:.1} deg",
                joint.name()
            ),
            Fault::Speed { joint, omega_deg_s } => {
                write!(f, "{} moved at {omega_deg_s:.1} deg/s", joint.name())
            }
            Fault::Pressure { joint, p_bar } => {
                write!(f, "{} pressure {p_bar:.2} bar out of range", joint.name())
            }
            Fault::NonFiniteSensor { joint } => {
                write!(f, "non-finite sensor value on {}", joint.name())
            }
            Fault::StaleSensor { periods } => {
                write!(f, "no new sensor sample for {periods} periods")
            }
            Fault::NonFiniteCommand { joint } => {
                write!(f, "non-finite command on {}", joint.name())
            }
            Fault::Stall { late_ms } => write!(f, "control loop stalled for {late_ms:.1} ms"),
            Fault::SustainedOverruns { late_periods } => write!(
                f,
                "{late_periods} periods more than 1 ms late within {WINDOW} periods"
            ),
            Fault::Device(e) => write!(f, "{e}"),
            Fault::Storage => write!(f, "storage failed"),
        }
    }
}

/// The supervisor's state. Allocation-free after construction.
#[derive(Clone, Debug)]
pub struct Supervisor {
    limits: SupervisorLimits,
    timing: TimingLimits,
    period_ns: u64,
    tripped: Option<Fault>,
    last_seq: Option<u64>,
    periods_since_sample: u32,
    late: LateWindow,
    /// Wake-up latency of every period it saw.
    pub wake: Histogram,
}

impl Supervisor {
    /// A supervisor for a loop with period `period_ns`.
    pub fn new(limits: SupervisorLimits, timing: TimingLimits, period_ns: u64) -> Self {
        Supervisor {
            limits,
            timing,
            period_ns,
            tripped: None,
            last_seq: None,
            periods_since_sample: 0,
            late: LateWindow::default(),
            wake: Histogram::new(),
        }
    }

    /// Change the motion limits (at the start and end of a session); latched state and the
    /// timing limits are kept.
    pub fn set_limits(&mut self, limits: SupervisorLimits) {
        self.limits = limits;
    }

    /// The latched fault, if any.
    pub fn tripped(&self) -> Option<Fault> {
        self.tripped
    }

    /// Latch `fault` (the first one is kept) and report it.
    pub fn trip(&mut self, fault: Fault) -> Fault {
        *self.tripped.get_or_insert(fault)
    }

    /// E-stop: always accepted, in every state.
    pub fn estop(&mut self) -> Fault {
        self.trip(Fault::EStop)
    }

    /// Clear a latched fault. The robot stays in its safe state; motion needs a new start.
    pub fn reset(&mut self) {
        self.tripped = None;
        self.last_seq = None;
        self.periods_since_sample = 0;
        self.late.clear();
    }

    /// The checks before the controller runs: timing of this period and the measurement.
    pub fn check_period(&mut self, late_ns: u64, m: &DeviceMeasurement) -> Result<(), Fault> {
        if let Some(f) = self.tripped {
            return Err(f);
        }
        self.wake.record(late_ns);
        let late_ms = late_ns as f64 / 1e6;
        if late_ms > self.timing.stall_trip_ms {
            return Err(self.trip(Fault::Stall { late_ms }));
        }
        let late_periods = self.late.push(late_ns > self.period_ns);
        if late_periods > self.timing.late_max_per_window {
            return Err(self.trip(Fault::SustainedOverruns { late_periods }));
        }
        if self.last_seq == Some(m.seq) {
            self.periods_since_sample += 1;
            if self.periods_since_sample > self.limits.stale_periods {
                let periods = self.periods_since_sample;
                return Err(self.trip(Fault::StaleSensor { periods }));
            }
        } else {
            self.last_seq = Some(m.seq);
            self.periods_since_sample = 0;
        }
        for joint in Joint::ALL {
            let j = joint.index();
            let (th, om) = (m.theta_deg[j], m.omega_deg_s[j]);
            if !(th.is_finite() && om.is_finite()) {
                return Err(self.trip(Fault::NonFiniteSensor { joint }));
            }
            let [lo, hi] = self.limits.range_deg[j];
            if !(lo..=hi).contains(&th) {
                return Err(self.trip(Fault::RangeOfMotion {
                    joint,
                    theta_deg: th,
                    range_deg: [lo, hi],
                }));
            }
            if om.abs() > self.limits.omega_max_deg_s[j] {
                return Err(self.trip(Fault::Speed {
                    joint,
                    omega_deg_s: om,
                }));
            }
            for p_bar in [m.pa_bar[j], m.pb_bar[j]] {
                if !(p_bar.is_finite() && (-0.2..=self.limits.p_max_bar).contains(&p_bar)) {
                    return Err(self.trip(Fault::Pressure { joint, p_bar }));
                }
            }
        }
        Ok(())
    }

    /// The check of the controller's command before it reaches the valves.
    pub fn check_command(&mut self, c: &Command) -> Result<(), Fault> {
        if let Some(f) = self.tripped {
            return Err(f);
        }
        for j in 0..JOINTS {
            if !c.dp_bar[j].is_finite() {
                return Err(self.trip(Fault::NonFiniteCommand {
                    joint: Joint::ALL[j],
                }));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 1_000_000;

    fn sup() -> Supervisor {
        Supervisor::new(
            SupervisorLimits::new([[-30.0, 25.0], [-30.0, 30.0], [-30.0, 30.0]], [60.0; 3]),
            TimingLimits::default(),
            P,
        )
    }

    fn meas(seq: u64) -> DeviceMeasurement {
        DeviceMeasurement {
            seq,
            pa_bar: [2.4; 3],
            pb_bar: [2.4; 3],
            ..DeviceMeasurement::default()
        }
    }

    #[test]
    fn a_good_period_passes() {
        let mut s = sup();
        assert_eq!(s.check_period(20_000, &meas(1)), Ok(()));
        assert_eq!(s.check_command(&Command::default()), Ok(()));
        assert_eq!(s.tripped(), None);
    }

    #[test]
    fn limits_trip_and_latch_with_the_first_reason() {
        let mut m = meas(1);
        m.theta_deg[1] = -31.0;
        let mut s = sup();
        let f = s.check_period(0, &m).unwrap_err();
        assert!(matches!(
            f,
            Fault::RangeOfMotion {
                joint: Joint::AA,
                ..
            }
        ));
        assert_eq!(
            f.to_string(),
            "AA left its range of motion [-30.0, 30.0] deg at -31.0 deg"
        );
        // Latched: a good period afterwards still reports the first fault.
        assert_eq!(s.check_period(0, &meas(2)), Err(f));
        assert_eq!(s.estop(), f, "the first reason is kept");
        s.reset();
        assert_eq!(s.check_period(0, &meas(3)), Ok(()));

        let mut m = meas(1);
        m.omega_deg_s[2] = 61.0;
        assert!(matches!(
            sup().check_period(0, &m),
            Err(Fault::Speed {
                joint: Joint::PS,
                ..
            })
        ));
        let mut m = meas(1);
        m.theta_deg[0] = f64::NAN;
        assert!(matches!(
            sup().check_period(0, &m),
            Err(Fault::NonFiniteSensor { .. })
        ));
        let mut m = meas(1);
        m.pb_bar[0] = 7.0;
        assert!(matches!(
            sup().check_period(0, &m),
            Err(Fault::Pressure { .. })
        ));
        let c = Command {
            dp_bar: [0.0, f64::INFINITY, 0.0],
            ..Command::default()
        };
        assert!(matches!(
            sup().check_command(&c),
            Err(Fault::NonFiniteCommand { joint: Joint::AA })
        ));
    }

    /// Issue 13: the range is asymmetric. FE's is [-30, 25] here: 26° trips, −29° does not.
    #[test]
    fn the_range_of_motion_is_checked_against_each_end() {
        let mut m = meas(1);
        m.theta_deg[0] = -29.0;
        assert_eq!(sup().check_period(0, &m), Ok(()));
        m.theta_deg[0] = 26.0;
        let f = sup().check_period(0, &m).unwrap_err();
        assert_eq!(
            f,
            Fault::RangeOfMotion {
                joint: Joint::FE,
                theta_deg: 26.0,
                range_deg: [-30.0, 25.0]
            }
        );
        assert!(sup().limits.contains(&[-29.0, 0.0, 0.0]));
        assert!(!sup().limits.contains(&[25.5, 0.0, 0.0]));
    }

    #[test]
    fn estop_works_in_every_state() {
        let mut s = sup();
        assert_eq!(s.estop(), Fault::EStop);
        assert_eq!(s.check_period(0, &meas(1)), Err(Fault::EStop));
        assert_eq!(s.check_command(&Command::default()), Err(Fault::EStop));
        s.reset();
        assert_eq!(s.estop(), Fault::EStop);
    }

    #[test]
    fn an_isolated_stall_rides_through_a_long_or_sustained_one_trips() {
        let mut s = sup();
        // A 66 ms stall (the longest measured here) and a few late periods: ride through.
        assert_eq!(s.check_period(66_000_000, &meas(1)), Ok(()));
        for k in 0..40 {
            assert_eq!(s.check_period(1_500_000, &meas(2 + k)), Ok(()));
        }
        // 101 ms: trips at once.
        assert!(matches!(
            sup().check_period(101_000_000, &meas(1)),
            Err(Fault::Stall { .. })
        ));
        // Late periods age out of the window...
        for k in 0..WINDOW as u64 {
            assert_eq!(s.check_period(10_000, &meas(100 + k)), Ok(()));
        }
        // ...and 51 late periods within one window trip.
        let mut t = sup();
        let mut result = Ok(());
        for k in 0..51 {
            result = t.check_period(2_000_000, &meas(1 + k));
        }
        assert!(matches!(
            result,
            Err(Fault::SustainedOverruns { late_periods: 51 })
        ));
    }

    #[test]
    fn the_late_limit_is_the_servers_and_outlasts_a_sessions_limits() {
        let timing = TimingLimits {
            late_max_per_window: 200,
            ..TimingLimits::default()
        };
        let mut s = Supervisor::new(SupervisorLimits::symmetric([30.0; 3], [60.0; 3]), timing, P);
        // A session's motion limits replace the idle ones; the timing limit stays.
        s.set_limits(SupervisorLimits::symmetric([20.0; 3], [30.0; 3]));
        for k in 0..200 {
            assert_eq!(s.check_period(2_000_000, &meas(1 + k)), Ok(()));
        }
        assert_eq!(
            s.check_period(2_000_000, &meas(500)),
            Err(Fault::SustainedOverruns { late_periods: 201 })
        );
    }

    #[test]
    fn the_late_window_counts_the_last_thousand_periods() {
        let mut w = LateWindow::default();
        for _ in 0..WINDOW {
            w.push(true);
        }
        assert_eq!(w.push(true), WINDOW as u32);
        assert_eq!(w.push(false), WINDOW as u32 - 1);
        w.clear();
        assert_eq!(w.push(false), 0);
    }

    #[test]
    fn a_stale_sensor_trips_after_the_limit() {
        let mut s = sup();
        let limit = s.limits.stale_periods;
        for _ in 0..=limit {
            assert_eq!(s.check_period(0, &meas(7)), Ok(()));
        }
        assert_eq!(
            s.check_period(0, &meas(7)),
            Err(Fault::StaleSensor { periods: limit + 1 })
        );
    }
}
