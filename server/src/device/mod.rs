//! Devices the control thread drives (DESIGN §4). Synchronous, called from the control thread
//! once per period: `read` the latest measurement, `write` ΔP per joint, or go to the safe
//! state. No method allocates, locks or blocks longer than its own I/O timeout.
//!
//! - [`sim`]: the simulated robot (`carpal_control::plant`), one plant period per `write`.
//!
//! - [`protocol`]: the serial bridge's wire protocol (docs/device-protocol.md).
//! - [`serial`]: the real robot behind a serial port.
//! - [`emulator`]: `carpal devsim`, the simulated robot behind a pty, speaking the protocol.

pub mod emulator;
pub mod protocol;
pub mod serial;
pub mod sim;

use carpal_control::PerJoint;

/// Status bits a device reports with each measurement.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Status {
    /// Every valve is venting (the safe state).
    pub vented: bool,
    /// The device reports a fault of its own.
    pub fault: bool,
}

/// One measurement from the device.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DeviceMeasurement {
    /// Sequence number, +1 per new sensor sample.
    pub seq: u64,
    /// The device's timestamp of the sample (s since it started).
    pub t_s: f64,
    /// Joint angles (deg).
    pub theta_deg: PerJoint<f64>,
    /// Joint rates (deg/s).
    pub omega_deg_s: PerJoint<f64>,
    /// Measured agonist pressures (bar).
    pub pa_bar: PerJoint<f64>,
    /// Measured antagonist pressures (bar).
    pub pb_bar: PerJoint<f64>,
    /// Status bits.
    pub status: Status,
}

impl DeviceMeasurement {
    /// The part a controller sees.
    pub fn controller_input(&self) -> carpal_control::Measurement {
        carpal_control::Measurement {
            theta_deg: self.theta_deg,
            omega_deg_s: self.omega_deg_s,
        }
    }
}

/// Why a device call failed. No allocation: static reasons only.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DeviceError {
    /// The device is gone (port closed, unplugged).
    Disconnected,
    /// No answer within the configured time.
    Timeout,
    /// The device answered with something invalid.
    Protocol(&'static str),
}

impl std::fmt::Display for DeviceError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DeviceError::Disconnected => write!(f, "device disconnected"),
            DeviceError::Timeout => write!(f, "device timed out"),
            DeviceError::Protocol(why) => write!(f, "device protocol error: {why}"),
        }
    }
}

/// What a device's link has seen (zero for the simulated robot).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LinkCounters {
    /// Measurement frames received.
    pub measurements: u64,
    /// Measurement frames lost (sequence gaps).
    pub lost: u64,
    /// Chunks of bytes thrown away (bad CRC, bad framing, unknown frames).
    pub rejected: u64,
    /// Times the link was reopened after it went down.
    pub reconnects: u64,
}

/// What the patient is asked to do while the robot is armed (a simulated patient acts on it;
/// whenever the robot is vented, the simulated patient relaxes).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PatientTask {
    /// An exercise: the patient does what their preset does (a cooperative one follows θd).
    Exercise,
    /// Relax: no voluntary torque (passive range and resistance assessments).
    Relaxed,
    /// Move as far as you can, each way in turn (the active range assessment).
    ReachLimits,
}

/// A robot the control thread can drive.
pub trait Device: Send {
    /// The latest measurement.
    fn read(&mut self) -> Result<DeviceMeasurement, DeviceError>;
    /// Command ΔP per joint (bar) for the coming period.
    fn write(&mut self, dp_bar: &PerJoint<f64>) -> Result<(), DeviceError>;
    /// Vent every muscle and ignore further commands until [`Device::arm`].
    fn safe_state(&mut self) -> Result<(), DeviceError>;
    /// Leave the safe state so that commands reach the valves (at the start of a session).
    fn arm(&mut self) -> Result<(), DeviceError>;
    /// The external disturbance d_L (bar) for the coming session, from its start. Only a
    /// simulated robot can apply one; real robots ignore it.
    fn set_disturbance(&mut self, _d: carpal_control::trajectory::Disturbance) {}
    /// What a simulated patient is asked to do in the coming session or assessment, from its
    /// start; real robots ignore it (the therapist tells the patient).
    fn set_patient_task(&mut self, _task: PatientTask) {}
    /// θd of the coming period, in a session: a simulated patient sees what the robot is
    /// asked to do (a cooperative one follows it). Real robots ignore it.
    fn observe_reference(&mut self, _theta_d_deg: &PerJoint<f64>) {}
    /// The link's counters (no allocation; cheap enough to call once a second).
    fn counters(&self) -> LinkCounters {
        LinkCounters::default()
    }
    /// What kind of device this is (`sim`, `serial`).
    fn kind(&self) -> &'static str;
}
