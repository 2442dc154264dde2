//! The wire protocol between Carpal and the microcontroller bridge (`docs/device-protocol.md`,
//! version [`PROTOCOL_VERSION`]): frame types, their byte layouts, the encoder and a streaming
//! decoder.
//!
//! A frame on the wire is `COBS(type u8 | seq u16 | payload | CRC-32C u32) 0x00`, every integer
//! little-endian, every payload of a fixed length per type. Nothing here allocates: [`encode`]
//! writes into the caller's buffer and [`Decoder`] keeps one fixed buffer of
//! [`MAX_ENCODED_LEN`] bytes, counting what it throws away in [`Counters`].
//!
//! Values travel as fixed-point integers with the unit in the field name: `cdeg` is 0.01°,
//! `ddeg_s` is 0.1 °/s, `mbar` is 0.001 bar, `us` is µs. The `*_deg`/`*_bar` accessors and the
//! `from_*` constructors convert to and from the f64 units the controller uses.
//!
//! This file depends on nothing in the crate (only `crc` and `cobs`), so that the fuzz target
//! in `server/fuzz` can compile it on its own.

/// The protocol version this code speaks.
pub const PROTOCOL_VERSION: u16 = 1;

/// Type byte, sequence number: the bytes before the payload.
pub const HEADER_LEN: usize = 3;
/// The CRC-32C after the payload.
pub const CRC_LEN: usize = 4;
/// The shortest frame (a payload-less one such as VENT), before COBS.
pub const MIN_FRAME_LEN: usize = HEADER_LEN + CRC_LEN;
/// The longest frame of any protocol version, before COBS (header, payload, CRC).
pub const MAX_FRAME_LEN: usize = 64;
/// The longest COBS-encoded frame, without its 0x00 delimiter.
pub const MAX_ENCODED_LEN: usize = cobs::max_encoding_length(MAX_FRAME_LEN);
/// The most bytes one frame takes on the wire: [`MAX_ENCODED_LEN`] and the delimiter.
pub const MAX_WIRE_LEN: usize = MAX_ENCODED_LEN + 1;

/// CRC-32C (Castagnoli; catalogue name CRC-32/ISCSI): poly 0x1EDC6F41, init 0xFFFFFFFF,
/// reflected in and out, xorout 0xFFFFFFFF; check("123456789") = 0xE3069283.
pub const CRC32C: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI);

/// Per-joint values in FE, AA, PS order (the same as `carpal_control::PerJoint`).
pub type PerJoint<T> = [T; 3];

/// Frame type bytes. Host → bridge types are below 0x80, bridge → host types from 0x80 up.
pub mod frame_type {
    /// Host → bridge: handshake.
    pub const HELLO: u8 = 0x01;
    /// Host → bridge: ΔP per joint.
    pub const COMMAND_DP: u8 = 0x02;
    /// Host → bridge: both pressures per joint.
    pub const COMMAND_PRESSURES: u8 = 0x03;
    /// Host → bridge: vent every muscle (the safe state), latched until ARM.
    pub const VENT: u8 = 0x04;
    /// Host → bridge: leave the vented state.
    pub const ARM: u8 = 0x05;
    /// Host → bridge: ask for a DIAG frame.
    pub const GET_DIAG: u8 = 0x06;
    /// Bridge → host: the answer to HELLO.
    pub const HELLO_ACK: u8 = 0x81;
    /// Bridge → host: one sensor frame per sample period.
    pub const MEASUREMENT: u8 = 0x82;
    /// Bridge → host: the bridge's own counters, the answer to GET_DIAG.
    pub const DIAG: u8 = 0x83;
}

/// Payload lengths (bytes) in this version.
pub mod payload_len {
    /// HELLO (later versions may append fields: receivers read these and ignore the rest).
    pub const HELLO: usize = 14;
    /// COMMAND_DP.
    pub const COMMAND_DP: usize = 6;
    /// COMMAND_PRESSURES.
    pub const COMMAND_PRESSURES: usize = 12;
    /// HELLO_ACK (later versions may append fields, as for HELLO).
    pub const HELLO_ACK: usize = 20;
    /// MEASUREMENT.
    pub const MEASUREMENT: usize = 34;
    /// DIAG.
    pub const DIAG: usize = 36;
}

/// Who sends a frame type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sender {
    /// Carpal.
    Host,
    /// The microcontroller bridge.
    Bridge,
}

/// HELLO: the host opens (or reopens) the link and configures the bridge.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Hello {
    /// The oldest protocol version the host speaks.
    pub version_min: u16,
    /// The newest protocol version the host speaks.
    pub version_max: u16,
    /// The watchdog time the host asks for (ms).
    pub watchdog_ms: u16,
    /// Nominal pressure P0 per joint for COMMAND_DP (0.001 bar).
    pub p0_mbar: PerJoint<u16>,
    /// The host's pressure ceiling (0.001 bar); the bridge uses the lower of this and its own.
    pub p_max_mbar: u16,
}

/// The longest MEASUREMENT period a v1 host accepts (µs): its control loop runs at 1 kHz
/// (docs/device-protocol.md §6.2).
pub const MAX_SAMPLE_PERIOD_US: u16 = 1000;

/// The longest IMU period the host accepts (µs): slower than this and the supervisor's
/// stale-sensor line (100 periods of 1 ms) would trip between two samples.
pub const MAX_IMU_PERIOD_US: u16 = 50_000;

/// Capability bits in HELLO_ACK.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Capabilities(pub u32);

impl Capabilities {
    /// The bridge answers GET_DIAG with DIAG.
    pub const DIAG: u32 = 1 << 0;
    /// The measured pressures come from pressure sensors (else they are the valve set-points).
    pub const PRESSURE_SENSORS: u32 = 1 << 1;
    /// θ̇ comes from a gyroscope (else the bridge differentiates θ).
    pub const GYRO: u32 = 1 << 2;

    /// Whether every bit of `bits` is set.
    pub fn contains(self, bits: u32) -> bool {
        self.0 & bits == bits
    }
}

/// HELLO_ACK: the bridge's answer to HELLO.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct HelloAck {
    /// The version the bridge chose from the host's range; 0: none in common.
    pub version: u16,
    /// The bridge's serial number.
    pub device_id: u32,
    /// The bridge's firmware version (major << 8 | minor).
    pub firmware_version: u16,
    /// What the bridge can do.
    pub capabilities: Capabilities,
    /// The watchdog time in force (ms).
    pub watchdog_ms: u16,
    /// The MEASUREMENT period (µs).
    pub sample_period_us: u16,
    /// The IMU's own sample period (µs).
    pub imu_period_us: u16,
    /// The pressure ceiling in force (0.001 bar).
    pub p_max_mbar: u16,
}

impl HelloAck {
    /// Whether a v1 host can work with this bridge (docs/device-protocol.md §6.2, 3.): the
    /// version it chose, the periods it announces, and the watchdog time in force against the
    /// `watchdog_ms` the host asked for, and the pressure ceiling in force against the host's
    /// `p_max_mbar`. The reason, if not.
    pub fn check(&self, watchdog_ms: u16, p_max_mbar: u16) -> Result<(), &'static str> {
        if self.version != PROTOCOL_VERSION {
            return Err("no protocol version in common");
        }
        if self.sample_period_us == 0 || self.sample_period_us > MAX_SAMPLE_PERIOD_US {
            return Err("the bridge does not send a measurement every millisecond");
        }
        if self.imu_period_us < self.sample_period_us {
            return Err("the bridge announces an IMU period shorter than its sample period");
        }
        if self.imu_period_us > MAX_IMU_PERIOD_US {
            return Err("the bridge's IMU period is longer than the stale-sensor line");
        }
        if self.watchdog_ms != watchdog_ms {
            // The bridge clamped the request: shorter vents the wrist during a stall the host
            // rides through, longer leaves it pressurised after the host is gone.
            return Err("the bridge's watchdog time is not the one the host asked for");
        }
        if self.p_max_mbar < p_max_mbar {
            // The bridge's own ceiling is lower: it would clamp commands the controller
            // believes it applies. The host's ceiling must be set to the bridge's.
            return Err("the bridge's pressure ceiling is below the host's");
        }
        if self.p_max_mbar > p_max_mbar {
            return Err("the bridge's pressure ceiling is above the one the host asked for");
        }
        Ok(())
    }
}

/// Extends the bridge's 32-bit `t_us` (it wraps every 71.6 min) to 64 bits by adding the
/// wrapping difference from the previous frame (docs/device-protocol.md §6.2, 5.).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TimeUnwrapper {
    last: Option<u32>,
    t_us: u64,
}

impl TimeUnwrapper {
    /// The next frame's `t_us`; returns it extended to 64 bits. The first one is taken as it is.
    pub fn observe(&mut self, t_us: u32) -> u64 {
        self.t_us = match self.last {
            None => u64::from(t_us),
            Some(last) => self.t_us + u64::from(t_us.wrapping_sub(last)),
        };
        self.last = Some(t_us);
        self.t_us
    }

    /// Start again (a new link, or the bridge restarted its count).
    pub fn reset(&mut self) {
        *self = TimeUnwrapper::default();
    }
}

/// Status bits in MEASUREMENT. Bits 8-15 are reserved: a v1 bridge sends them as 0.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StatusFlags(pub u16);

impl StatusFlags {
    /// Every valve is venting (the safe state).
    pub const VENTED: u16 = 1 << 0;
    /// The watchdog vented the valves (latched until ARM or HELLO).
    pub const WATCHDOG_TRIPPED: u16 = 1 << 1;
    /// A fault of the bridge's own vented the valves (latched until ARM clears it).
    pub const FAULT: u16 = 1 << 2;
    /// The IMU did not deliver a valid sample in time (θ, θ̇ are the last good ones).
    pub const IMU_ERROR: u16 = 1 << 3;
    /// A measured pressure exceeded the ceiling by more than 0.2 bar (sets FAULT too).
    pub const OVERPRESSURE: u16 = 1 << 4;
    /// The last applied command was clamped to [0, p_max].
    pub const CLAMPED: u16 = 1 << 5;
    /// The bridge threw away a bad frame since the last MEASUREMENT.
    pub const RX_ERROR: u16 = 1 << 6;
    /// No handshake yet: commands are ignored.
    pub const NOT_CONFIGURED: u16 = 1 << 7;

    /// Whether every bit of `bits` is set.
    pub fn contains(self, bits: u16) -> bool {
        self.0 & bits == bits
    }
}

/// MEASUREMENT: what the bridge sends once per sample period.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Measurement {
    /// When the IMU sample was taken (µs since the bridge started, wraps at 2³²).
    pub t_us: u32,
    /// +1 per new IMU sample (wraps): unchanged means θ and θ̇ are not new.
    pub imu_seq: u16,
    /// The `seq` of the last valid frame the bridge received from the host.
    pub cmd_seq: u16,
    /// Status bits.
    pub status: StatusFlags,
    /// Joint angles (0.01°).
    pub theta_cdeg: PerJoint<i16>,
    /// Joint rates (0.1 °/s).
    pub omega_ddeg_s: PerJoint<i16>,
    /// Measured agonist pressures (0.001 bar, gauge).
    pub pa_mbar: PerJoint<i16>,
    /// Measured antagonist pressures (0.001 bar, gauge).
    pub pb_mbar: PerJoint<i16>,
}

/// COMMAND_DP: ΔP per joint; the bridge applies P_a = P0 + ΔP and P_b = P0 − ΔP.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CommandDp {
    /// ΔP per joint (0.001 bar).
    pub dp_mbar: PerJoint<i16>,
}

/// COMMAND_PRESSURES: both pressures of every joint.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CommandPressures {
    /// Agonist set-points (0.001 bar).
    pub pa_mbar: PerJoint<u16>,
    /// Antagonist set-points (0.001 bar).
    pub pb_mbar: PerJoint<u16>,
}

/// DIAG: the bridge's counters since it started (each wraps at 2³²).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Diag {
    /// Time since the bridge started (ms).
    pub uptime_ms: u32,
    /// Valid frames received.
    pub rx_frames: u32,
    /// Frames with a bad CRC (including those too short to hold one).
    pub rx_bad_crc: u32,
    /// Chunks that were not valid COBS.
    pub rx_cobs_errors: u32,
    /// Chunks longer than the longest frame.
    pub rx_oversize: u32,
    /// Valid frames of an unknown type.
    pub rx_unknown_type: u32,
    /// Valid frames of a known type with the wrong length.
    pub rx_bad_length: u32,
    /// Frames lost according to the host's sequence numbers.
    pub rx_lost: u32,
    /// Times the watchdog vented the valves.
    pub watchdog_trips: u32,
}

/// What a frame says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Message {
    /// Host → bridge.
    Hello(Hello),
    /// Host → bridge.
    CommandDp(CommandDp),
    /// Host → bridge.
    CommandPressures(CommandPressures),
    /// Host → bridge.
    Vent,
    /// Host → bridge.
    Arm,
    /// Host → bridge.
    GetDiag,
    /// Bridge → host.
    HelloAck(HelloAck),
    /// Bridge → host.
    Measurement(Measurement),
    /// Bridge → host.
    Diag(Diag),
}

impl Message {
    /// Its type byte.
    pub fn frame_type(&self) -> u8 {
        use frame_type as t;
        match self {
            Message::Hello(_) => t::HELLO,
            Message::CommandDp(_) => t::COMMAND_DP,
            Message::CommandPressures(_) => t::COMMAND_PRESSURES,
            Message::Vent => t::VENT,
            Message::Arm => t::ARM,
            Message::GetDiag => t::GET_DIAG,
            Message::HelloAck(_) => t::HELLO_ACK,
            Message::Measurement(_) => t::MEASUREMENT,
            Message::Diag(_) => t::DIAG,
        }
    }

    /// Who sends it.
    pub fn sender(&self) -> Sender {
        if self.frame_type() < 0x80 {
            Sender::Host
        } else {
            Sender::Bridge
        }
    }
}

/// One frame: a message and its sender's sequence number.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Frame {
    /// +1 per frame from the same sender (wraps).
    pub seq: u16,
    /// What it says.
    pub message: Message,
}

// ---- Units ----

fn quantize_i16(x: f64, per_unit: f64) -> Option<i16> {
    // `as` saturates at the type's bounds; non-finite values have no meaning on the wire.
    x.is_finite().then(|| (x * per_unit).round() as i16)
}

fn quantize_u16(x: f64, per_unit: f64) -> Option<u16> {
    x.is_finite().then(|| (x * per_unit).round() as u16)
}

fn quantize_joints<T>(x: &PerJoint<f64>, f: impl Fn(f64) -> Option<T>) -> Option<PerJoint<T>> {
    Some([f(x[0])?, f(x[1])?, f(x[2])?])
}

/// Degrees to 0.01° (saturating); `None` if not finite.
pub fn deg_to_cdeg(deg: f64) -> Option<i16> {
    quantize_i16(deg, 100.0)
}

/// °/s to 0.1 °/s (saturating); `None` if not finite.
pub fn deg_s_to_ddeg_s(deg_s: f64) -> Option<i16> {
    quantize_i16(deg_s, 10.0)
}

/// bar to 0.001 bar, signed (saturating); `None` if not finite.
pub fn bar_to_mbar(bar: f64) -> Option<i16> {
    quantize_i16(bar, 1000.0)
}

/// bar to 0.001 bar, unsigned (saturating: negative is 0); `None` if not finite.
pub fn bar_to_mbar_u16(bar: f64) -> Option<u16> {
    quantize_u16(bar, 1000.0)
}

impl Measurement {
    /// Joint angles (deg).
    pub fn theta_deg(&self) -> PerJoint<f64> {
        self.theta_cdeg.map(|x| f64::from(x) / 100.0)
    }
    /// Joint rates (deg/s).
    pub fn omega_deg_s(&self) -> PerJoint<f64> {
        self.omega_ddeg_s.map(|x| f64::from(x) / 10.0)
    }
    /// Agonist pressures (bar).
    pub fn pa_bar(&self) -> PerJoint<f64> {
        self.pa_mbar.map(|x| f64::from(x) / 1000.0)
    }
    /// Antagonist pressures (bar).
    pub fn pb_bar(&self) -> PerJoint<f64> {
        self.pb_mbar.map(|x| f64::from(x) / 1000.0)
    }
    /// Set θ, θ̇ and both pressures from f64 values in deg, deg/s and bar; `None` (and nothing
    /// changed) if any value is not finite.
    pub fn with_values(
        mut self,
        theta_deg: &PerJoint<f64>,
        omega_deg_s: &PerJoint<f64>,
        pa_bar: &PerJoint<f64>,
        pb_bar: &PerJoint<f64>,
    ) -> Option<Self> {
        self.theta_cdeg = quantize_joints(theta_deg, deg_to_cdeg)?;
        self.omega_ddeg_s = quantize_joints(omega_deg_s, deg_s_to_ddeg_s)?;
        self.pa_mbar = quantize_joints(pa_bar, bar_to_mbar)?;
        self.pb_mbar = quantize_joints(pb_bar, bar_to_mbar)?;
        Some(self)
    }
}

impl CommandDp {
    /// From ΔP per joint in bar (saturating); `None` if any value is not finite.
    pub fn from_bar(dp_bar: &PerJoint<f64>) -> Option<Self> {
        Some(CommandDp {
            dp_mbar: quantize_joints(dp_bar, bar_to_mbar)?,
        })
    }
    /// ΔP per joint (bar).
    pub fn dp_bar(&self) -> PerJoint<f64> {
        self.dp_mbar.map(|x| f64::from(x) / 1000.0)
    }
}

impl CommandPressures {
    /// From both pressures per joint in bar (saturating, negative is 0); `None` if any value is
    /// not finite.
    pub fn from_bar(pa_bar: &PerJoint<f64>, pb_bar: &PerJoint<f64>) -> Option<Self> {
        Some(CommandPressures {
            pa_mbar: quantize_joints(pa_bar, bar_to_mbar_u16)?,
            pb_mbar: quantize_joints(pb_bar, bar_to_mbar_u16)?,
        })
    }
}

// ---- Encoding ----

/// The output buffer cannot hold the encoded frame ([`MAX_WIRE_LEN`] always can).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BufferTooSmall;

impl std::fmt::Display for BufferTooSmall {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "buffer too small for a protocol frame")
    }
}

/// Little-endian writes into a fixed buffer. Payload lengths are constants no larger than
/// [`MAX_FRAME_LEN`], so the writes stay in bounds.
struct Writer<'a> {
    buf: &'a mut [u8],
    len: usize,
}

impl Writer<'_> {
    fn bytes(&mut self, b: &[u8]) {
        self.buf[self.len..self.len + b.len()].copy_from_slice(b);
        self.len += b.len();
    }
    fn u8(&mut self, x: u8) {
        self.bytes(&[x]);
    }
    fn u16(&mut self, x: u16) {
        self.bytes(&x.to_le_bytes());
    }
    fn i16(&mut self, x: i16) {
        self.bytes(&x.to_le_bytes());
    }
    fn u32(&mut self, x: u32) {
        self.bytes(&x.to_le_bytes());
    }
    fn u16s(&mut self, xs: &[u16]) {
        xs.iter().for_each(|&x| self.u16(x));
    }
    fn i16s(&mut self, xs: &[i16]) {
        xs.iter().for_each(|&x| self.i16(x));
    }
}

/// The frame before COBS: header, payload, CRC. Returns its length.
fn frame_bytes(frame: &Frame, buf: &mut [u8; MAX_FRAME_LEN]) -> usize {
    let mut w = Writer {
        buf: &mut buf[..],
        len: 0,
    };
    w.u8(frame.message.frame_type());
    w.u16(frame.seq);
    match &frame.message {
        Message::Hello(h) => {
            w.u16(h.version_min);
            w.u16(h.version_max);
            w.u16(h.watchdog_ms);
            w.u16s(&h.p0_mbar);
            w.u16(h.p_max_mbar);
        }
        Message::CommandDp(c) => w.i16s(&c.dp_mbar),
        Message::CommandPressures(c) => {
            w.u16s(&c.pa_mbar);
            w.u16s(&c.pb_mbar);
        }
        Message::Vent | Message::Arm | Message::GetDiag => {}
        Message::HelloAck(a) => {
            w.u16(a.version);
            w.u32(a.device_id);
            w.u16(a.firmware_version);
            w.u32(a.capabilities.0);
            w.u16(a.watchdog_ms);
            w.u16(a.sample_period_us);
            w.u16(a.imu_period_us);
            w.u16(a.p_max_mbar);
        }
        Message::Measurement(m) => {
            w.u32(m.t_us);
            w.u16(m.imu_seq);
            w.u16(m.cmd_seq);
            w.u16(m.status.0);
            w.i16s(&m.theta_cdeg);
            w.i16s(&m.omega_ddeg_s);
            w.i16s(&m.pa_mbar);
            w.i16s(&m.pb_mbar);
        }
        Message::Diag(d) => {
            for x in [
                d.uptime_ms,
                d.rx_frames,
                d.rx_bad_crc,
                d.rx_cobs_errors,
                d.rx_oversize,
                d.rx_unknown_type,
                d.rx_bad_length,
                d.rx_lost,
                d.watchdog_trips,
            ] {
                w.u32(x);
            }
        }
    }
    let crc = CRC32C.checksum(&w.buf[..w.len]);
    w.u32(crc);
    w.len
}

/// Encode `frame` into `out` as it goes on the wire: COBS, then the 0x00 delimiter. Returns the
/// number of bytes written. A buffer of [`MAX_WIRE_LEN`] bytes always suffices.
pub fn encode(frame: &Frame, out: &mut [u8]) -> Result<usize, BufferTooSmall> {
    let mut raw = [0u8; MAX_FRAME_LEN];
    let len = frame_bytes(frame, &mut raw);
    let n = cobs::try_encode(&raw[..len], out).map_err(|_| BufferTooSmall)?;
    *out.get_mut(n).ok_or(BufferTooSmall)? = 0;
    Ok(n + 1)
}

// ---- Decoding ----

/// Why a chunk between two delimiters is not a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DecodeError {
    /// More than [`MAX_ENCODED_LEN`] bytes before a delimiter.
    Oversize,
    /// Not valid COBS.
    Cobs,
    /// Shorter than a header and a CRC.
    TooShort,
    /// The CRC does not match.
    BadCrc,
    /// A valid frame of a type this receiver does not know (or that the other side does not
    /// send).
    UnknownType(u8),
    /// A valid frame of a known type with the wrong payload length.
    BadLength {
        /// The type byte.
        frame_type: u8,
        /// The payload length received.
        len: usize,
    },
}

/// Little-endian reads at fixed offsets of a slice whose length was checked first.
struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut b = [0u8; N];
        b.copy_from_slice(&self.buf[self.pos..self.pos + N]);
        self.pos += N;
        b
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }
    fn i16(&mut self) -> i16 {
        i16::from_le_bytes(self.take())
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u16s(&mut self) -> PerJoint<u16> {
        [self.u16(), self.u16(), self.u16()]
    }
    fn i16s(&mut self) -> PerJoint<i16> {
        [self.i16(), self.i16(), self.i16()]
    }
}

/// Parse one frame after COBS decoding (header, payload, CRC), accepting only the frame types
/// that `from` sends.
pub fn decode_frame(raw: &[u8], from: Sender) -> Result<Frame, DecodeError> {
    use frame_type as t;
    if raw.len() < MIN_FRAME_LEN {
        return Err(DecodeError::TooShort);
    }
    let (body, crc) = raw.split_at(raw.len() - CRC_LEN);
    let crc = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
    if CRC32C.checksum(body) != crc {
        return Err(DecodeError::BadCrc);
    }
    let ty = body[0];
    let seq = u16::from_le_bytes([body[1], body[2]]);
    let payload = &body[HEADER_LEN..];
    let (expected, extensible) = match (from, ty) {
        (Sender::Host, t::HELLO) => (payload_len::HELLO, true),
        (Sender::Host, t::COMMAND_DP) => (payload_len::COMMAND_DP, false),
        (Sender::Host, t::COMMAND_PRESSURES) => (payload_len::COMMAND_PRESSURES, false),
        (Sender::Host, t::VENT | t::ARM | t::GET_DIAG) => (0, false),
        (Sender::Bridge, t::HELLO_ACK) => (payload_len::HELLO_ACK, true),
        (Sender::Bridge, t::MEASUREMENT) => (payload_len::MEASUREMENT, false),
        (Sender::Bridge, t::DIAG) => (payload_len::DIAG, false),
        _ => return Err(DecodeError::UnknownType(ty)),
    };
    let length_ok = if extensible {
        payload.len() >= expected
    } else {
        payload.len() == expected
    };
    if !length_ok {
        return Err(DecodeError::BadLength {
            frame_type: ty,
            len: payload.len(),
        });
    }
    let mut r = Reader {
        buf: payload,
        pos: 0,
    };
    let message = match ty {
        t::HELLO => Message::Hello(Hello {
            version_min: r.u16(),
            version_max: r.u16(),
            watchdog_ms: r.u16(),
            p0_mbar: r.u16s(),
            p_max_mbar: r.u16(),
        }),
        t::COMMAND_DP => Message::CommandDp(CommandDp { dp_mbar: r.i16s() }),
        t::COMMAND_PRESSURES => Message::CommandPressures(CommandPressures {
            pa_mbar: r.u16s(),
            pb_mbar: r.u16s(),
        }),
        t::VENT => Message::Vent,
        t::ARM => Message::Arm,
        t::GET_DIAG => Message::GetDiag,
        t::HELLO_ACK => Message::HelloAck(HelloAck {
            version: r.u16(),
            device_id: r.u32(),
            firmware_version: r.u16(),
            capabilities: Capabilities(r.u32()),
            watchdog_ms: r.u16(),
            sample_period_us: r.u16(),
            imu_period_us: r.u16(),
            p_max_mbar: r.u16(),
        }),
        t::MEASUREMENT => Message::Measurement(Measurement {
            t_us: r.u32(),
            imu_seq: r.u16(),
            cmd_seq: r.u16(),
            status: StatusFlags(r.u16()),
            theta_cdeg: r.i16s(),
            omega_ddeg_s: r.i16s(),
            pa_mbar: r.i16s(),
            pb_mbar: r.i16s(),
        }),
        t::DIAG => Message::Diag(Diag {
            uptime_ms: r.u32(),
            rx_frames: r.u32(),
            rx_bad_crc: r.u32(),
            rx_cobs_errors: r.u32(),
            rx_oversize: r.u32(),
            rx_unknown_type: r.u32(),
            rx_bad_length: r.u32(),
            rx_lost: r.u32(),
            watchdog_trips: r.u32(),
        }),
        _ => unreachable!("every type accepted above is parsed"),
    };
    Ok(Frame { seq, message })
}

/// What a [`Decoder`] has seen. A chunk is what lies between two 0x00 delimiters; empty chunks
/// (0x00 0x00) are ignored and not counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counters {
    /// Good frames yielded.
    pub frames: u64,
    /// Bytes of chunks that were thrown away, whatever the reason (delimiters not included).
    pub garbage_bytes: u64,
    /// Chunks longer than [`MAX_ENCODED_LEN`].
    pub oversize: u64,
    /// Chunks that are not valid COBS.
    pub cobs_errors: u64,
    /// Frames shorter than a header and a CRC.
    pub too_short: u64,
    /// Frames whose CRC does not match.
    pub bad_crc: u64,
    /// Valid frames of an unknown type (or one the other side does not send).
    pub unknown_type: u64,
    /// Valid frames of a known type with the wrong length.
    pub bad_length: u64,
}

impl Counters {
    /// Chunks thrown away, for every reason.
    pub fn rejected(&self) -> u64 {
        self.oversize
            + self.cobs_errors
            + self.too_short
            + self.bad_crc
            + self.unknown_type
            + self.bad_length
    }
}

/// A streaming decoder: feed it bytes as they arrive, in pieces of any size; it yields each
/// good frame once its delimiter arrives and counts everything else. After garbage it is back
/// in step at the next delimiter.
#[derive(Clone, Debug)]
pub struct Decoder {
    from: Sender,
    buf: [u8; MAX_ENCODED_LEN],
    len: usize,
    /// Bytes of the current chunk beyond the buffer (the chunk is oversize).
    overflow: usize,
    counters: Counters,
}

impl Decoder {
    /// A decoder for frames that `from` sends: `Sender::Bridge` on the host.
    pub fn new(from: Sender) -> Self {
        Decoder {
            from,
            buf: [0; MAX_ENCODED_LEN],
            len: 0,
            overflow: 0,
            counters: Counters::default(),
        }
    }

    /// What it has seen so far.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// Bytes of an unfinished chunk waiting for their delimiter.
    pub fn pending(&self) -> usize {
        self.len + self.overflow
    }

    /// Throw away an unfinished chunk (after reopening the port), counted as garbage.
    pub fn reset(&mut self) {
        self.counters.garbage_bytes += self.pending() as u64;
        self.len = 0;
        self.overflow = 0;
    }

    /// Feed one byte; a frame if it completed one.
    pub fn push(&mut self, byte: u8) -> Option<Frame> {
        if byte != 0 {
            if self.len < self.buf.len() {
                self.buf[self.len] = byte;
                self.len += 1;
            } else {
                self.overflow += 1;
            }
            return None;
        }
        let chunk_len = self.pending();
        if chunk_len == 0 {
            return None;
        }
        let result = if self.overflow > 0 {
            Err(DecodeError::Oversize)
        } else {
            match cobs::decode_in_place(&mut self.buf[..self.len]) {
                Ok(n) => decode_frame(&self.buf[..n], self.from),
                Err(_) => Err(DecodeError::Cobs),
            }
        };
        self.len = 0;
        self.overflow = 0;
        let c = &mut self.counters;
        match result {
            Ok(frame) => {
                c.frames += 1;
                return Some(frame);
            }
            Err(DecodeError::Oversize) => c.oversize += 1,
            Err(DecodeError::Cobs) => c.cobs_errors += 1,
            Err(DecodeError::TooShort) => c.too_short += 1,
            Err(DecodeError::BadCrc) => c.bad_crc += 1,
            Err(DecodeError::UnknownType(_)) => c.unknown_type += 1,
            Err(DecodeError::BadLength { .. }) => c.bad_length += 1,
        }
        c.garbage_bytes += chunk_len as u64;
        None
    }

    /// Feed a run of bytes; iterate over the frames they complete. Bytes the iterator was not
    /// driven through are not consumed.
    pub fn feed<'a>(&'a mut self, bytes: &'a [u8]) -> Frames<'a> {
        Frames {
            decoder: self,
            bytes: bytes.iter(),
        }
    }
}

/// The frames completed by a run of bytes ([`Decoder::feed`]).
pub struct Frames<'a> {
    decoder: &'a mut Decoder,
    bytes: std::slice::Iter<'a, u8>,
}

impl Iterator for Frames<'_> {
    type Item = Frame;

    fn next(&mut self) -> Option<Frame> {
        self.bytes.by_ref().find_map(|&b| self.decoder.push(b))
    }
}

/// Follows one sender's sequence numbers and counts the frames lost between them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SeqTracker {
    last: Option<u16>,
    /// Frames missing between the ones seen.
    pub lost: u64,
    /// Times the sequence went backwards or repeated (the sender restarted its count).
    pub restarts: u64,
}

impl SeqTracker {
    /// Note the next frame's `seq`; returns how many frames were lost just before it. A step
    /// back (or a repeat) is a restart, not a loss of ~65 000 frames.
    pub fn observe(&mut self, seq: u16) -> u16 {
        let gap = match self.last {
            None => 0,
            Some(last) => seq.wrapping_sub(last).wrapping_sub(1),
        };
        self.last = Some(seq);
        if gap >= 0x8000 {
            self.restarts += 1;
            0
        } else {
            self.lost += u64::from(gap);
            gap
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn t_us_is_unwrapped_across_the_wrap() {
        let mut u = TimeUnwrapper::default();
        assert_eq!(u.observe(u32::MAX - 1500), u64::from(u32::MAX - 1500));
        assert_eq!(u.observe(u32::MAX - 500), u64::from(u32::MAX) - 500);
        // 1000 µs later, past the wrap: 499 on the wire.
        assert_eq!(u.observe(499), u64::from(u32::MAX) + 500);
        assert_eq!(u.observe(1499), u64::from(u32::MAX) + 1500);
        // A repeated stamp (IMU_ERROR keeps the last good one) does not move time.
        assert_eq!(u.observe(1499), u64::from(u32::MAX) + 1500);
        // Twice round.
        let mut t = 1499u32;
        for _ in 0..(2 * (1u64 << 32) / 1_000_000_000 + 1) {
            t = t.wrapping_add(1_000_000_000);
            u.observe(t);
        }
        assert!(u.observe(t) > 2 * u64::from(u32::MAX));
        u.reset();
        assert_eq!(u.observe(7), 7);
    }

    fn good_ack() -> HelloAck {
        HelloAck {
            version: PROTOCOL_VERSION,
            device_id: 1,
            firmware_version: 0x0100,
            capabilities: Capabilities(Capabilities::DIAG),
            watchdog_ms: 150,
            sample_period_us: 1000,
            imu_period_us: 2000,
            p_max_mbar: 6000,
        }
    }

    #[test]
    fn hello_ack_is_checked_against_what_the_host_needs() {
        assert_eq!(good_ack().check(150, 6000), Ok(()));
        // A faster bridge is fine; a slower one or none is not.
        let faster = HelloAck {
            sample_period_us: 500,
            imu_period_us: 500,
            ..good_ack()
        };
        assert_eq!(faster.check(150, 6000), Ok(()));
        for (ack, why) in [
            (
                HelloAck {
                    version: 0,
                    ..good_ack()
                },
                "no protocol version",
            ),
            (
                HelloAck {
                    version: 2,
                    ..good_ack()
                },
                "no protocol version",
            ),
            (
                HelloAck {
                    sample_period_us: 1001,
                    ..good_ack()
                },
                "every millisecond",
            ),
            (
                HelloAck {
                    sample_period_us: 0,
                    ..good_ack()
                },
                "every millisecond",
            ),
            (
                HelloAck {
                    imu_period_us: 999,
                    ..good_ack()
                },
                "shorter than its sample",
            ),
            (
                HelloAck {
                    imu_period_us: 50_001,
                    ..good_ack()
                },
                "stale-sensor line",
            ),
            (
                HelloAck {
                    watchdog_ms: 100,
                    ..good_ack()
                },
                "watchdog",
            ),
            (
                HelloAck {
                    watchdog_ms: 1000,
                    ..good_ack()
                },
                "watchdog",
            ),
            (
                HelloAck {
                    p_max_mbar: 5500,
                    ..good_ack()
                },
                "ceiling is below",
            ),
            (
                HelloAck {
                    p_max_mbar: 6500,
                    ..good_ack()
                },
                "ceiling is above",
            ),
        ] {
            let e = ack.check(150, 6000).unwrap_err();
            assert!(e.contains(why), "{ack:?}: {e}");
        }
    }

    // ---- Helpers (tests may allocate) ----

    fn wire(frame: &Frame) -> Vec<u8> {
        let mut out = [0u8; MAX_WIRE_LEN];
        let n = encode(frame, &mut out).unwrap();
        out[..n].to_vec()
    }

    /// A frame on the wire made from raw header and payload bytes, with a correct CRC.
    fn wire_raw(body: &[u8]) -> Vec<u8> {
        let mut raw = body.to_vec();
        raw.extend_from_slice(&CRC32C.checksum(body).to_le_bytes());
        let mut out = vec![0u8; cobs::max_encoding_length(raw.len()) + 1];
        let n = cobs::try_encode(&raw, &mut out).unwrap();
        out.truncate(n);
        out.push(0);
        out
    }

    fn decode_all(decoder: &mut Decoder, bytes: &[u8]) -> Vec<Frame> {
        decoder.feed(bytes).collect()
    }

    /// The non-empty chunks that a 0x00 ends, as the decoder sees them.
    fn terminated_chunks(bytes: &[u8]) -> Vec<&[u8]> {
        let mut chunks: Vec<&[u8]> = bytes.split(|&b| b == 0).collect();
        chunks.pop(); // what follows the last delimiter is not terminated
        chunks.into_iter().filter(|c| !c.is_empty()).collect()
    }

    /// Every terminated chunk is either a good frame or counted as rejected, and every byte of
    /// a rejected chunk is counted as garbage.
    fn assert_accounted(decoder: &Decoder, bytes: &[u8], good: &[Frame]) {
        let c = decoder.counters();
        let chunks = terminated_chunks(bytes);
        assert_eq!(c.frames, good.len() as u64);
        assert_eq!(c.frames + c.rejected(), chunks.len() as u64, "{c:?}");
        let good_bytes: usize = good.iter().map(|f| wire(f).len() - 1).sum();
        let chunk_bytes: usize = chunks.iter().map(|c| c.len()).sum();
        assert_eq!(c.garbage_bytes as usize + good_bytes, chunk_bytes, "{c:?}");
    }

    // ---- Strategies ----

    fn host_message() -> impl Strategy<Value = Message> {
        prop_oneof![
            (any::<[u16; 3]>(), any::<[u16; 3]>()).prop_map(|(a, b)| Message::Hello(Hello {
                version_min: a[0],
                version_max: a[1],
                watchdog_ms: a[2],
                p0_mbar: b,
                p_max_mbar: a[0] ^ b[0],
            })),
            any::<[i16; 3]>().prop_map(|dp_mbar| Message::CommandDp(CommandDp { dp_mbar })),
            (any::<[u16; 3]>(), any::<[u16; 3]>()).prop_map(|(pa_mbar, pb_mbar)| {
                Message::CommandPressures(CommandPressures { pa_mbar, pb_mbar })
            }),
            Just(Message::Vent),
            Just(Message::Arm),
            Just(Message::GetDiag),
        ]
    }

    fn bridge_message() -> impl Strategy<Value = Message> {
        prop_oneof![
            (any::<[u16; 6]>(), any::<[u32; 2]>()).prop_map(|(a, b)| Message::HelloAck(HelloAck {
                version: a[0],
                device_id: b[0],
                firmware_version: a[1],
                capabilities: Capabilities(b[1]),
                watchdog_ms: a[2],
                sample_period_us: a[3],
                imu_period_us: a[4],
                p_max_mbar: a[5],
            })),
            (
                any::<u32>(),
                any::<[u16; 3]>(),
                any::<[i16; 3]>(),
                any::<[i16; 3]>(),
                any::<[i16; 3]>(),
                any::<[i16; 3]>(),
            )
                .prop_map(|(t_us, s, theta_cdeg, omega_ddeg_s, pa_mbar, pb_mbar)| {
                    Message::Measurement(Measurement {
                        t_us,
                        imu_seq: s[0],
                        cmd_seq: s[1],
                        status: StatusFlags(s[2]),
                        theta_cdeg,
                        omega_ddeg_s,
                        pa_mbar,
                        pb_mbar,
                    })
                }),
            any::<[u32; 9]>().prop_map(|d| Message::Diag(Diag {
                uptime_ms: d[0],
                rx_frames: d[1],
                rx_bad_crc: d[2],
                rx_cobs_errors: d[3],
                rx_oversize: d[4],
                rx_unknown_type: d[5],
                rx_bad_length: d[6],
                rx_lost: d[7],
                watchdog_trips: d[8],
            })),
        ]
    }

    fn host_frame() -> impl Strategy<Value = Frame> {
        (any::<u16>(), host_message()).prop_map(|(seq, message)| Frame { seq, message })
    }

    fn bridge_frame() -> impl Strategy<Value = Frame> {
        (any::<u16>(), bridge_message()).prop_map(|(seq, message)| Frame { seq, message })
    }

    fn any_frame() -> impl Strategy<Value = Frame> {
        prop_oneof![host_frame(), bridge_frame()]
    }

    // ---- Properties ----

    proptest! {
        #[test]
        fn every_frame_decodes_to_what_was_encoded(frame in any_frame()) {
            let bytes = wire(&frame);
            prop_assert!(bytes.len() <= MAX_WIRE_LEN);
            // COBS leaves exactly one 0x00: the delimiter at the end.
            prop_assert_eq!(bytes.iter().position(|&b| b == 0), Some(bytes.len() - 1));
            let mut d = Decoder::new(frame.message.sender());
            prop_assert_eq!(decode_all(&mut d, &bytes), vec![frame]);
            prop_assert_eq!(
                *d.counters(),
                Counters { frames: 1, ..Counters::default() }
            );
            prop_assert_eq!(d.pending(), 0);
        }

        #[test]
        fn a_stream_fed_in_any_pieces_decodes_in_order(
            frames in prop::collection::vec(any_frame(), 0..40),
            cuts in prop::collection::vec(0usize..2000, 0..20),
        ) {
            let bytes: Vec<u8> = frames.iter().flat_map(wire).collect();
            let mut cuts: Vec<usize> = cuts.into_iter().map(|c| c % (bytes.len() + 1)).collect();
            cuts.push(0);
            cuts.push(bytes.len());
            cuts.sort_unstable();
            let mut d = Decoder::new(Sender::Bridge);
            let mut got = Vec::new();
            for w in cuts.windows(2) {
                got.extend(d.feed(&bytes[w[0]..w[1]]));
            }
            // The host's frames are not for a host-side decoder: counted, never yielded.
            let (expected, others): (Vec<Frame>, Vec<Frame>) =
                frames.iter().partition(|f| f.message.sender() == Sender::Bridge);
            prop_assert_eq!(&got, &expected);
            prop_assert_eq!(d.counters().unknown_type, others.len() as u64);
            assert_accounted(&d, &bytes, &expected);
        }

        #[test]
        fn garbage_is_counted_and_the_decoder_resynchronises(
            garbage in prop::collection::vec(any::<u8>(), 0..400),
            f1 in bridge_frame(),
            f2 in bridge_frame(),
        ) {
            let mut bytes = garbage.clone();
            bytes.extend(wire(&f1));
            bytes.extend(wire(&f2));
            let mut d = Decoder::new(Sender::Bridge);
            let got = decode_all(&mut d, &bytes);
            // Garbage that did not end in a delimiter runs into the next frame and takes it
            // down with it; the frame after is always whole.
            let expected = if garbage.last().is_none_or(|&b| b == 0) {
                vec![f1, f2]
            } else {
                vec![f2]
            };
            prop_assert_eq!(&got, &expected);
            assert_accounted(&d, &bytes, &expected);
        }

        #[test]
        fn truncated_frames_are_counted_and_the_decoder_resynchronises(
            f1 in bridge_frame(),
            f2 in bridge_frame(),
            f3 in bridge_frame(),
            cut in 1usize..64,
        ) {
            // The end of f1 (at least its delimiter) is lost; what arrived runs into f2.
            let w1 = wire(&f1);
            let mut bytes = w1[..cut % (w1.len() - 1) + 1].to_vec();
            bytes.extend(wire(&f2));
            bytes.extend(wire(&f3));
            let mut d = Decoder::new(Sender::Bridge);
            prop_assert_eq!(decode_all(&mut d, &bytes), vec![f3]);
            prop_assert_eq!(d.counters().rejected(), 1);
            assert_accounted(&d, &bytes, &[f3]);

            // Truncated, then a delimiter (the sender restarted mid-frame): only f1 is lost.
            let mut bytes = w1[..cut % (w1.len() - 2) + 1].to_vec();
            bytes.push(0);
            bytes.extend(wire(&f2));
            let mut d = Decoder::new(Sender::Bridge);
            prop_assert_eq!(decode_all(&mut d, &bytes), vec![f2]);
            assert_accounted(&d, &bytes, &[f2]);
        }

        #[test]
        fn corrupted_frames_are_counted_and_the_decoder_resynchronises(
            f1 in bridge_frame(),
            f2 in bridge_frame(),
            at in 0usize..64,
            flip in 1u8..=255,
        ) {
            let mut bytes = wire(&f1);
            let at = at % (bytes.len() - 1); // any byte but the delimiter
            bytes[at] ^= flip;
            bytes.extend(wire(&f2));
            let mut d = Decoder::new(Sender::Bridge);
            prop_assert_eq!(decode_all(&mut d, &bytes), vec![f2]);
            // A flip to 0x00 cuts f1 in two: two rejected chunks.
            prop_assert!(d.counters().rejected() >= 1);
            assert_accounted(&d, &bytes, &[f2]);
        }

        #[test]
        fn any_bytes_never_panic_and_are_all_accounted_for(
            bytes in prop::collection::vec(any::<u8>(), 0..2000),
            host in any::<bool>(),
        ) {
            let mut d = Decoder::new(if host { Sender::Host } else { Sender::Bridge });
            let got = decode_all(&mut d, &bytes);
            assert_accounted(&d, &bytes, &got);
            let unterminated = bytes.iter().rev().take_while(|&&b| b != 0).count();
            prop_assert_eq!(d.pending(), unterminated);
        }

        #[test]
        fn measurements_keep_values_to_half_a_step(
            theta in prop::array::uniform3(-300.0f64..300.0),
            omega in prop::array::uniform3(-3000.0f64..3000.0),
            pa in prop::array::uniform3(-0.5f64..7.0),
            pb in prop::array::uniform3(-0.5f64..7.0),
        ) {
            let m = Measurement::default().with_values(&theta, &omega, &pa, &pb).unwrap();
            for j in 0..3 {
                prop_assert!((m.theta_deg()[j] - theta[j]).abs() <= 0.005 + 1e-9);
                prop_assert!((m.omega_deg_s()[j] - omega[j]).abs() <= 0.05 + 1e-9);
                prop_assert!((m.pa_bar()[j] - pa[j]).abs() <= 0.0005 + 1e-9);
                prop_assert!((m.pb_bar()[j] - pb[j]).abs() <= 0.0005 + 1e-9);
            }
        }
    }

    // ---- The documented values ----

    #[test]
    fn the_crc_is_crc32c_with_its_catalogue_check_value() {
        assert_eq!(CRC32C.checksum(b"123456789"), 0xE306_9283);
        // The residue the doc offers as the other way to check: the CRC over a whole frame.
        let mut raw = [0u8; MAX_FRAME_LEN];
        for message in [Message::Vent, Message::Measurement(example_measurement())] {
            let frame = Frame {
                seq: 0x1234,
                message,
            };
            let n = frame_bytes(&frame, &mut raw);
            assert_eq!(CRC32C.checksum(&raw[..n]), 0x4867_4BC7);
        }
    }

    fn example_measurement() -> Measurement {
        Measurement {
            t_us: 1_000_000,
            imu_seq: 500,
            cmd_seq: 0x00FF,
            status: StatusFlags(StatusFlags::VENTED),
            theta_cdeg: [1234, -567, 0],
            omega_ddeg_s: [-25, 100, 3],
            pa_mbar: [2400, 2400, 2400],
            pb_mbar: [2400, 2400, -12],
        }
    }

    fn bytes_of(hex: &str) -> Vec<u8> {
        hex.split_whitespace()
            .map(|h| u8::from_str_radix(h, 16).unwrap())
            .collect()
    }

    /// The examples in docs/device-protocol.md, byte for byte.
    #[test]
    fn the_documented_examples_are_byte_exact() {
        let examples = [
            (
                Frame {
                    seq: 0x0102,
                    message: Message::Vent,
                },
                "04 02 01 8D B4 94 2B",
                "08 04 02 01 8D B4 94 2B 00",
            ),
            (
                Frame {
                    seq: 7,
                    message: Message::CommandDp(CommandDp {
                        dp_mbar: [1000, -1000, 500],
                    }),
                },
                "02 07 00 E8 03 18 FC F4 01 3C 10 90 8F",
                "03 02 07 0B E8 03 18 FC F4 01 3C 10 90 8F 00",
            ),
            (
                Frame {
                    seq: 0x0100,
                    message: Message::Measurement(example_measurement()),
                },
                "82 00 01 40 42 0F 00 F4 01 FF 00 01 00 D2 04 C9 FD 00 00 E7 FF 64 00 03 00 \
                 60 09 60 09 60 09 60 09 60 09 F4 FF 36 0C BE 01",
                "02 82 05 01 40 42 0F 04 F4 01 FF 02 01 05 D2 04 C9 FD 01 04 E7 FF 64 02 03 \
                 11 60 09 60 09 60 09 60 09 60 09 F4 FF 36 0C BE 01 00",
            ),
        ];
        for (frame, raw, on_wire) in examples {
            let mut buf = [0u8; MAX_FRAME_LEN];
            let n = frame_bytes(&frame, &mut buf);
            assert_eq!(buf[..n], bytes_of(raw)[..], "{frame:?}");
            assert_eq!(wire(&frame), bytes_of(on_wire), "{frame:?}");
            let mut d = Decoder::new(frame.message.sender());
            assert_eq!(decode_all(&mut d, &bytes_of(on_wire)), vec![frame]);
        }
    }

    /// The sizes in the doc's table: header 3 + payload + CRC 4, one COBS byte, one delimiter.
    #[test]
    fn frame_sizes_match_the_documented_table() {
        let sizes = [
            (Message::Hello(Hello::default()), 21),
            (Message::CommandDp(CommandDp::default()), 13),
            (Message::CommandPressures(CommandPressures::default()), 19),
            (Message::Vent, 7),
            (Message::Arm, 7),
            (Message::GetDiag, 7),
            (Message::HelloAck(HelloAck::default()), 27),
            (Message::Measurement(Measurement::default()), 41),
            (Message::Diag(Diag::default()), 43),
        ];
        for (message, raw_len) in sizes {
            let frame = Frame { seq: 0, message };
            let mut buf = [0u8; MAX_FRAME_LEN];
            assert_eq!(frame_bytes(&frame, &mut buf), raw_len, "{message:?}");
            assert_eq!(wire(&frame).len(), raw_len + 2, "{message:?}");
        }
    }

    #[test]
    fn encoding_into_a_short_buffer_fails_cleanly() {
        let frame = Frame {
            seq: 1,
            message: Message::Measurement(example_measurement()),
        };
        let n = wire(&frame).len();
        let mut out = [0u8; MAX_WIRE_LEN];
        assert_eq!(encode(&frame, &mut out[..n - 1]), Err(BufferTooSmall));
        assert_eq!(encode(&frame, &mut out[..n - 2]), Err(BufferTooSmall));
        assert_eq!(encode(&frame, &mut out[..n]), Ok(n));
    }

    // ---- Each way a chunk is rejected ----

    #[test]
    fn each_kind_of_bad_chunk_has_its_counter() {
        use frame_type as t;
        let mut d = Decoder::new(Sender::Bridge);
        let mut feed = |bytes: &[u8]| decode_all(&mut d, bytes);

        // Not COBS: the code byte 0x05 promises 4 bytes, 1 follows.
        assert!(feed(&[0x05, 0x01, 0x00]).is_empty());
        // Valid COBS, but 6 bytes: no room for a header and a CRC (7 bytes on the wire).
        assert!(feed(&[0x07, 1, 2, 3, 4, 5, 6, 0x00]).is_empty());
        // A bad CRC.
        let mut bad = wire(&Frame {
            seq: 3,
            message: Message::Measurement(example_measurement()),
        });
        bad[10] ^= 0x40;
        assert!(feed(&bad).is_empty());
        // Valid frames of a type nobody sends, and of a type only the host sends.
        let unknown = wire_raw(&[0x7F, 0, 0, 1, 2]);
        assert!(feed(&unknown).is_empty());
        let vent = wire(&Frame {
            seq: 4,
            message: Message::Vent,
        });
        assert!(feed(&vent).is_empty());
        // A MEASUREMENT one byte short, and one byte long.
        let mut body = vec![t::MEASUREMENT, 5, 0];
        body.extend([0x11; payload_len::MEASUREMENT - 1]);
        let short = wire_raw(&body);
        assert!(feed(&short).is_empty());
        body.extend([0x11; 2]);
        let long = wire_raw(&body);
        assert!(feed(&long).is_empty());
        // More than the longest encoded frame before a delimiter.
        assert!(feed(&[0x55; MAX_ENCODED_LEN + 1]).is_empty());
        assert!(feed(&[0x00]).is_empty());
        // Empty chunks are not counted.
        assert!(feed(&[0x00, 0x00, 0x00]).is_empty());

        assert_eq!(
            *d.counters(),
            Counters {
                frames: 0,
                // Every byte of every chunk but the delimiters.
                garbage_bytes: (2 + 7 + MAX_ENCODED_LEN as u64 + 1)
                    + [bad, unknown, vent, short, long]
                        .iter()
                        .map(|w| w.len() as u64 - 1)
                        .sum::<u64>(),
                oversize: 1,
                cobs_errors: 1,
                too_short: 1,
                bad_crc: 1,
                unknown_type: 2,
                bad_length: 2,
            }
        );
        // And the next good frame decodes.
        let good = Frame {
            seq: 9,
            message: Message::Measurement(example_measurement()),
        };
        assert_eq!(decode_all(&mut d, &wire(&good)), vec![good]);
    }

    #[test]
    fn the_longest_chunk_is_decoded_and_one_byte_more_is_oversize() {
        // A chunk of exactly MAX_ENCODED_LEN bytes is looked at (here: its CRC is wrong).
        let mut d = Decoder::new(Sender::Bridge);
        let mut chunk = vec![0xFFu8; MAX_ENCODED_LEN];
        chunk[0] = MAX_ENCODED_LEN as u8; // one COBS block spanning the chunk
        chunk.push(0);
        assert!(decode_all(&mut d, &chunk).is_empty());
        assert_eq!((d.counters().bad_crc, d.counters().oversize), (1, 0));
        let mut longer = vec![0x01u8; MAX_ENCODED_LEN + 1];
        longer.push(0);
        assert!(decode_all(&mut d, &longer).is_empty());
        assert_eq!(d.counters().oversize, 1);
        assert_eq!(d.counters().garbage_bytes, 2 * MAX_ENCODED_LEN as u64 + 1);
    }

    #[test]
    fn hello_frames_may_grow_in_later_versions() {
        use frame_type as t;
        // A HELLO_ACK with two bytes appended by a newer bridge: the v1 fields are read.
        let ack = HelloAck {
            version: 1,
            device_id: 0xC0FF_EE01,
            firmware_version: 0x0203,
            capabilities: Capabilities(Capabilities::DIAG | Capabilities::GYRO),
            watchdog_ms: 150,
            sample_period_us: 1000,
            imu_period_us: 1000,
            p_max_mbar: 6000,
        };
        let mut raw = [0u8; MAX_FRAME_LEN];
        let n = frame_bytes(
            &Frame {
                seq: 2,
                message: Message::HelloAck(ack),
            },
            &mut raw,
        );
        let mut longer = raw[..n - CRC_LEN].to_vec();
        longer.extend([0xAB, 0xCD]);
        let mut d = Decoder::new(Sender::Bridge);
        assert_eq!(
            decode_all(&mut d, &wire_raw(&longer)),
            vec![Frame {
                seq: 2,
                message: Message::HelloAck(ack)
            }]
        );
        // A HELLO shorter than v1's is not one.
        let mut short = vec![t::HELLO, 0, 0];
        short.extend([1; payload_len::HELLO - 1]);
        let mut d = Decoder::new(Sender::Host);
        assert!(decode_all(&mut d, &wire_raw(&short)).is_empty());
        assert_eq!(d.counters().bad_length, 1);
    }

    #[test]
    fn reset_drops_a_partial_frame_as_garbage() {
        let f = Frame {
            seq: 5,
            message: Message::Arm,
        };
        let w = wire(&f);
        let mut d = Decoder::new(Sender::Host);
        assert!(decode_all(&mut d, &w[..4]).is_empty());
        assert_eq!(d.pending(), 4);
        d.reset();
        assert_eq!(d.pending(), 0);
        assert_eq!(decode_all(&mut d, &w), vec![f]);
        assert_eq!(d.counters().garbage_bytes, 4);
    }

    // ---- Sequence numbers and units ----

    #[test]
    fn seq_tracker_counts_lost_frames_across_the_wrap() {
        let mut s = SeqTracker::default();
        assert_eq!(s.observe(65_533), 0);
        assert_eq!(s.observe(65_534), 0);
        assert_eq!(s.observe(1), 2); // 65535 and 0 lost
        assert_eq!(s.observe(2), 0);
        assert_eq!(s.observe(10), 7);
        assert_eq!((s.lost, s.restarts), (9, 0));
        // The sender started counting again: a restart, not 65 000 lost frames.
        assert_eq!(s.observe(0), 0);
        assert_eq!(s.observe(0), 0);
        assert_eq!((s.lost, s.restarts), (9, 2));
    }

    #[test]
    fn units_round_to_the_nearest_step_saturate_and_refuse_non_finite() {
        assert_eq!(deg_to_cdeg(12.346), Some(1235));
        assert_eq!(deg_to_cdeg(-0.004), Some(0));
        assert_eq!(deg_to_cdeg(400.0), Some(i16::MAX));
        assert_eq!(deg_s_to_ddeg_s(-1e9), Some(i16::MIN));
        assert_eq!(bar_to_mbar(2.4), Some(2400));
        assert_eq!(bar_to_mbar_u16(-0.1), Some(0));
        assert_eq!(deg_to_cdeg(f64::NAN), None);
        assert_eq!(bar_to_mbar(f64::INFINITY), None);

        assert_eq!(
            CommandDp::from_bar(&[1.0, -0.25, 0.0004]).map(|c| c.dp_mbar),
            Some([1000, -250, 0])
        );
        assert_eq!(CommandDp::from_bar(&[0.0, f64::NAN, 0.0]), None);
        assert_eq!(
            CommandDp {
                dp_mbar: [1500, -20, 0]
            }
            .dp_bar(),
            [1.5, -0.02, 0.0]
        );
        let p = CommandPressures::from_bar(&[3.4, 0.0, 6.0], &[1.4, -1.0, 0.0]).unwrap();
        assert_eq!((p.pa_mbar, p.pb_mbar), ([3400, 0, 6000], [1400, 0, 0]));
        assert_eq!(
            CommandPressures::from_bar(&[0.0; 3], &[0.0, 0.0, f64::NEG_INFINITY]),
            None
        );
        let m = Measurement::default();
        assert_eq!(
            m.with_values(&[0.0; 3], &[f64::NAN; 3], &[0.0; 3], &[0.0; 3]),
            None
        );
    }

    #[test]
    fn flags_and_capabilities_test_bits() {
        let s = StatusFlags(StatusFlags::VENTED | StatusFlags::WATCHDOG_TRIPPED);
        assert!(s.contains(StatusFlags::VENTED));
        assert!(s.contains(StatusFlags::VENTED | StatusFlags::WATCHDOG_TRIPPED));
        assert!(!s.contains(StatusFlags::VENTED | StatusFlags::FAULT));
        assert!(Capabilities(Capabilities::DIAG).contains(Capabilities::DIAG));
        assert!(!Capabilities(Capabilities::DIAG).contains(Capabilities::GYRO));
    }
}
