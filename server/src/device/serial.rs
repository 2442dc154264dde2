//! The real robot: a microcontroller bridge on a serial port, speaking the protocol of
//! `docs/device-protocol.md` ([`super::protocol`]). Called from the control thread once per
//! period, so nothing here blocks or allocates on the hot path.
//!
//! **Reading happens on a thread of its own.** Linux's tty layer hands received bytes to the
//! line discipline from a kernel worker (`flush_to_ldisc`, an ordinary SCHED_OTHER kworker),
//! and both `poll` and `read` on a tty whose line discipline is empty *wait for that worker*
//! (`n_tty_poll` and `n_tty_read` call `tty_buffer_flush_work`), even with a zero timeout or
//! O_NONBLOCK. On a loaded machine the SCHED_FIFO control thread then waited for a worker that
//! could not get a CPU: 2–11 ms per call at times, 29.7 ms and once 2.75 s in a period, and
//! while it waited the pty filled and the emulator's frames were lost (docs/device-protocol.md,
//! "Carpal's implementation"). So a reader thread blocks in `poll`/`read` instead and passes
//! the bytes through a wait-free ring (rtrb); the control thread only decodes what is in the
//! ring. It writes with a plain non-blocking `write(2)`, which does not wait for the worker.
//!
//! If the port fails or disappears, calls fail with [`DeviceError::Disconnected`] (the
//! supervisor vents the robot and faults a running session) and the device tries to reopen the
//! port at most every [`SerialConfig::reconnect_ms`], handshaking again when it comes back.
//!
//! **Reconnecting never waits on the control thread either.** Opening a port allocates and may
//! block (the serialport crate, the reader thread and its ring), and the handshake waits up to
//! 3 × 100 ms for HELLO_ACK; on the control thread that would hold up every period, an e-stop
//! included, for that long. So a connector thread of the device's own (`carpal-connect`,
//! started by [`SerialDevice::open`]) opens the port when asked and hands it back through a
//! one-slot wait-free ring, and the handshake is a state machine ([`Link`]) that each call
//! advances by one step: take the port if it is ready, decode what came in, send HELLO when it
//! is due. Every call returns at once, with `Disconnected` until HELLO_ACK is in. A port the
//! device lets go of goes back to the connector to be dropped, since the drop can free the
//! ring. Only [`SerialDevice::open`], before the control thread runs, opens and handshakes on
//! the caller's thread and waits.

use super::protocol::{
    self, CommandDp, Decoder, Frame, Hello, MAX_WIRE_LEN, Message, PROTOCOL_VERSION, Sender,
    SeqTracker, StatusFlags, TimeUnwrapper,
};
use super::{Device, DeviceError, DeviceMeasurement, LinkCounters, Status};
use crate::rt::clock::now_ns;
use carpal_control::PerJoint;
use std::os::fd::AsRawFd;
use std::os::fd::{FromRawFd, IntoRawFd, OwnedFd, RawFd};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// How long the host waits for HELLO_ACK before it sends HELLO again (ns), and how many HELLOs
/// it sends (docs/device-protocol.md §6.2).
const HELLO_WAIT_NS: u64 = 100_000_000;
const HELLO_TRIES: u8 = 3;

/// How to reach the bridge.
#[derive(Clone, Debug, PartialEq)]
pub struct SerialConfig {
    /// The port (`/dev/ttyUSB0`, or the pty `carpal devsim` prints).
    pub path: String,
    /// Baud rate (docs/device-protocol.md: the rate the protocol needs at 1 kHz).
    pub baud: u32,
    /// The bridge's watchdog: no valid command for this long and it vents by itself (ms).
    pub watchdog_ms: u16,
    /// No valid frame from the bridge for this long is a timeout (ms).
    pub timeout_ms: u64,
    /// Time between reconnection attempts while the link is down (ms).
    pub reconnect_ms: u64,
    /// Nominal pressure P0 per joint (bar), sent in HELLO for COMMAND_DP.
    pub p0_bar: PerJoint<f64>,
    /// Pressure ceiling (bar).
    pub p_max_bar: f64,
}

impl SerialConfig {
    /// Defaults for `path`: 921 600 baud (the rate every bridge supports); a 150 ms watchdog (longer than the host rides through a
    /// stall); a 90 ms timeout (just under the supervisor's 100 ms stall and stale lines, so that
    /// silence reads as a timeout); reconnection every 500 ms.
    pub fn new(path: &str, p0_bar: PerJoint<f64>, p_max_bar: f64) -> Self {
        SerialConfig {
            path: path.to_owned(),
            baud: 921_600,
            watchdog_ms: 150,
            timeout_ms: 90,
            reconnect_ms: 500,
            p0_bar,
            p_max_bar,
        }
    }
}

/// Bytes the reader thread can hold for the control thread: 64 KiB, 1.5 s of MEASUREMENTs.
const RX_RING: usize = 1 << 16;

/// SCHED_FIFO priority of the reader thread (when permitted): above every ordinary thread, so
/// that bytes reach the ring as soon as the kernel has them, and below the control thread (80).
const READER_PRIORITY: u8 = 70;

/// What the reader thread tells the control side, and back.
#[derive(Debug, Default)]
struct ReaderFlags {
    /// Set by the control side when it lets go of the port: the reader ends.
    stop: AtomicBool,
    /// Set by the reader: the port failed (read error, hang-up). Bytes before it are in the ring.
    failed: AtomicBool,
}

/// An open port: the descriptor (non-blocking), and the reader thread's ring.
struct Port {
    fd: Arc<OwnedFd>,
    rx: rtrb::Consumer<u8>,
    flags: Arc<ReaderFlags>,
}

impl Port {
    /// Open and configure the port with the serialport crate (8N1, no flow control, exclusive),
    /// make it non-blocking and start its reader thread.
    fn open(cfg: &SerialConfig) -> Result<Port, String> {
        let tty = serialport::new(&cfg.path, cfg.baud)
            .timeout(Duration::ZERO)
            .open_native()
            .map_err(|e| format!("cannot open: {e}"))?;
        // SAFETY: into_raw_fd hands over the open descriptor, which from here on has one owner.
        let fd = Arc::new(unsafe { OwnedFd::from_raw_fd(tty.into_raw_fd()) });
        let raw = fd.as_raw_fd();
        // SAFETY: fcntl on a descriptor we own.
        let ok = unsafe {
            let fl = libc::fcntl(raw, libc::F_GETFL);
            fl >= 0 && libc::fcntl(raw, libc::F_SETFL, fl | libc::O_NONBLOCK) == 0
        };
        if !ok {
            return Err(format!(
                "cannot make the port non-blocking: {}",
                std::io::Error::last_os_error()
            ));
        }
        let (tx, rx) = rtrb::RingBuffer::new(RX_RING);
        let flags = Arc::new(ReaderFlags::default());
        let (rfd, rflags) = (fd.clone(), flags.clone());
        std::thread::Builder::new()
            .name("carpal-serial-rx".into())
            .spawn(move || reader(rfd, tx, rflags))
            .map_err(|e| format!("cannot start the reader thread: {e}"))?;
        Ok(Port { fd, rx, flags })
    }

    /// Write one encoded frame without waiting. Ok(false): the kernel's buffer toward the bridge
    /// had no room for all of it (the bridge has not read for a long while).
    fn write(&self, bytes: &[u8]) -> std::io::Result<bool> {
        loop {
            // SAFETY: writing from our own buffer to our own descriptor.
            let n = unsafe { libc::write(self.fd.as_raw_fd(), bytes.as_ptr().cast(), bytes.len()) };
            if n >= 0 {
                return Ok(n as usize == bytes.len());
            }
            let e = std::io::Error::last_os_error();
            match e.kind() {
                std::io::ErrorKind::Interrupted => continue,
                std::io::ErrorKind::WouldBlock => return Ok(false),
                _ => return Err(e),
            }
        }
    }
}

impl Drop for Port {
    fn drop(&mut self) {
        // The reader closes the descriptor once it holds the last reference, so that a close
        // (which can wait for a real UART's output to drain) never runs on the control thread.
        self.flags.stop.store(true, Ordering::Release);
    }
}

/// The reader thread: wait for bytes (here the kernel may make us wait for its worker), move
/// them into the ring, and stop when told. While the ring is full it leaves the bytes in the
/// kernel's buffer.
fn reader(fd: Arc<OwnedFd>, mut tx: rtrb::Producer<u8>, flags: Arc<ReaderFlags>) {
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    if let Ok(p) = READER_PRIORITY.try_into() {
        let _ = set_thread_priority_and_policy(
            thread_native_id(),
            ThreadPriority::Crossplatform(p),
            ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
        );
    }
    // Off the control thread's CPU (the last, `rt::control`): there it would wait for the
    // control thread's spin before each deadline, just when the bytes are wanted.
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    if cpus > 1 {
        // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET writes inside it; the call
        // affects only this thread.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            for c in 0..cpus - 1 {
                libc::CPU_SET(c, &mut set);
            }
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
        }
    }
    let raw: RawFd = fd.as_raw_fd();
    let mut buf = [0u8; 4096];
    loop {
        if flags.stop.load(Ordering::Acquire) {
            if Arc::strong_count(&fd) == 1 {
                return; // the last reference: the descriptor closes here
            }
            std::thread::sleep(Duration::from_millis(1));
            continue;
        }
        let room = tx.slots().min(buf.len());
        if flags.failed.load(Ordering::Relaxed) || room == 0 {
            std::thread::sleep(Duration::from_millis(1));
            continue;
        }
        let mut p = libc::pollfd {
            fd: raw,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd; 10 ms so that a stop is noticed.
        let r = unsafe { libc::poll(&mut p, 1, 10) };
        if r == 0 {
            continue;
        }
        if r < 0 {
            if std::io::Error::last_os_error().kind() != std::io::ErrorKind::Interrupted {
                flags.failed.store(true, Ordering::Release);
            }
            continue;
        }
        // SAFETY: reading into our own buffer, at most its length.
        let n = unsafe { libc::read(raw, buf.as_mut_ptr().cast(), room) };
        if n > 0 {
            let n = n as usize;
            if let Ok(chunk) = tx.write_chunk_uninit(n) {
                chunk.fill_from_iter(buf[..n].iter().copied());
            }
        } else if n == 0
            || !matches!(
                std::io::Error::last_os_error().kind(),
                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::Interrupted
            )
        {
            // End of file or an error (EIO once the other end of a pty is gone).
            flags.failed.store(true, Ordering::Release);
        }
    }
}

/// What the device asks of its connector thread.
#[derive(Debug, Default)]
struct ConnectorFlags {
    /// Open the port (set by the device, cleared by the connector when it starts on it).
    open: AtomicBool,
    /// The device is gone: the connector ends.
    stop: AtomicBool,
}

/// The device's side of its connector thread, which does for the control thread what must not
/// happen there: it opens ports (allocates, may block) and drops the ones let go of.
struct Connector {
    thread: std::thread::Thread,
    flags: Arc<ConnectorFlags>,
    /// The answer to an `open` request: the port, or None if it would not open. One request is
    /// out at a time, so one slot suffices.
    opened: rtrb::Consumer<Option<Port>>,
    /// Ports for the connector to drop.
    retired: rtrb::Producer<Port>,
}

impl Connector {
    fn spawn(cfg: &SerialConfig) -> Result<Connector, String> {
        let (opened_tx, opened) = rtrb::RingBuffer::new(1);
        // One port is alive at a time and the connector drops it before it opens the next:
        // one slot would do; the second is slack.
        let (retired, retired_rx) = rtrb::RingBuffer::new(2);
        let flags = Arc::new(ConnectorFlags::default());
        let (cfg, cflags) = (cfg.clone(), flags.clone());
        let thread = std::thread::Builder::new()
            .name("carpal-connect".into())
            .spawn(move || connector(cfg, cflags, opened_tx, retired_rx))
            .map_err(|e| format!("cannot start the connector thread: {e}"))?
            .thread()
            .clone();
        Ok(Connector {
            thread,
            flags,
            opened,
            retired,
        })
    }

    /// Ask for the port to be opened; the answer comes through `opened`. Wait-free: a store,
    /// and `unpark`, which is an atomic swap and at most a futex wake (no lock, no allocation).
    fn request_open(&self) {
        self.flags.open.store(true, Ordering::Release);
        self.thread.unpark();
    }

    /// Hand a port over to be dropped. Should the ring ever be full (it cannot, see `spawn`)
    /// the port is dropped here after all.
    fn retire(&mut self, port: Port) {
        let _ = self.retired.push(port);
        self.thread.unpark();
    }
}

impl Drop for Connector {
    fn drop(&mut self) {
        self.flags.stop.store(true, Ordering::Release);
        self.thread.unpark();
    }
}

/// The connector thread: drop the ports handed back, open one when asked, sleep otherwise. An
/// ordinary thread: nothing here is in a hurry.
fn connector(
    cfg: SerialConfig,
    flags: Arc<ConnectorFlags>,
    mut opened: rtrb::Producer<Option<Port>>,
    mut retired: rtrb::Consumer<Port>,
) {
    loop {
        // Dropping a port stops its reader, which then closes the descriptor.
        while let Ok(port) = retired.pop() {
            drop(port);
        }
        if flags.stop.load(Ordering::Acquire) {
            return;
        }
        if flags.open.swap(false, Ordering::AcqRel) {
            // The slot is free: the device asks again only after it took the last answer.
            let _ = opened.push(Port::open(&cfg).ok());
            continue;
        }
        // Every request, retired port and stop unparks us; a spurious wake-up just loops.
        std::thread::park();
    }
}

/// Where the link is, as seen between two calls.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Link {
    /// Handshaken: frames flow both ways.
    Up,
    /// No port. `opening`: the connector thread is opening one; otherwise the next attempt
    /// waits for [`SerialConfig::reconnect_ms`] to pass.
    Down {
        /// The connector has been asked for a port and has not answered yet.
        opening: bool,
    },
    /// A port, waiting for HELLO_ACK: HELLO sent `sent` times (0 to 3), the last at `at_ns`.
    Hello {
        /// HELLOs sent on this port.
        sent: u8,
        /// When the last one went out (ns, [`now_ns`]).
        at_ns: u64,
    },
}

/// The bridge on a serial port.
pub struct SerialDevice {
    cfg: SerialConfig,
    /// Some exactly when `link` is `Up` or `Hello`.
    port: Option<Port>,
    link: Link,
    connector: Connector,
    decoder: Decoder,
    seq: u16,
    bridge_seq: SeqTracker,
    /// The bridge's `t_us`, extended to 64 bits.
    clock: TimeUnwrapper,
    /// The last measurement, with the IMU sequence extended to 64 bits.
    last: DeviceMeasurement,
    last_imu_seq: Option<u16>,
    /// When the last valid frame arrived (ns).
    last_rx_ns: u64,
    /// The earliest time the connector may be asked for a port again (ns).
    next_reconnect_ns: u64,
    counters: LinkCounters,
    /// DIAG frames received (the answer to GET_DIAG, for round-trip timing).
    diags: u64,
    /// In the safe state: VENT goes out every period until a MEASUREMENT shows VENTED.
    venting: bool,
    /// A frame went out only in part: the next one starts with a delimiter (§4.3).
    resync: bool,
    /// The bridge's serial number from its first HELLO_ACK: a different one after a
    /// reconnection is a different robot.
    device_id: Option<u32>,
    rx: [u8; 512],
}

/// Why a connection attempt failed.
enum ConnectError {
    /// The port would not open.
    Open(String),
    /// No HELLO_ACK.
    NoAnswer,
    /// The bridge answered and was refused, or the link failed during the handshake.
    Device(DeviceError),
}

impl std::fmt::Display for ConnectError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ConnectError::Open(e) => write!(f, "{e}"),
            ConnectError::NoAnswer => write!(f, "no HELLO_ACK to three HELLOs 100 ms apart"),
            ConnectError::Device(e) => write!(f, "handshake: {e}"),
        }
    }
}

impl SerialDevice {
    /// Open the port and handshake (three HELLOs, 100 ms apart), waiting on the caller's thread:
    /// this runs before the control thread does. Fails with a message for the operator.
    pub fn open(cfg: SerialConfig) -> Result<Self, String> {
        let connector =
            Connector::spawn(&cfg).map_err(|e| format!("serial device {}: {e}", cfg.path))?;
        let mut d = SerialDevice {
            cfg,
            port: None,
            link: Link::Down { opening: false },
            connector,
            decoder: Decoder::new(Sender::Bridge),
            seq: 0,
            bridge_seq: SeqTracker::default(),
            clock: TimeUnwrapper::default(),
            last: DeviceMeasurement::default(),
            last_imu_seq: None,
            last_rx_ns: 0,
            next_reconnect_ns: 0,
            counters: LinkCounters::default(),
            diags: 0,
            venting: false,
            resync: false,
            device_id: None,
            rx: [0; 512],
        };
        d.connect()
            .map_err(|e| format!("serial device {}: {e}", d.cfg.path))?;
        Ok(d)
    }

    /// The first connection: open the port here and run the handshake to its end.
    fn connect(&mut self) -> Result<(), ConnectError> {
        let port = Port::open(&self.cfg).map_err(ConnectError::Open)?;
        self.begin_handshake(port);
        while !self.handshake()? {
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(())
    }

    /// Where the link is.
    pub fn link(&self) -> Link {
        self.link
    }

    /// A new port: start the handshake. The link starts its decoder, sequence tracking and
    /// clock afresh.
    fn begin_handshake(&mut self, port: Port) {
        self.port = Some(port);
        self.link = Link::Hello { sent: 0, at_ns: 0 };
        self.decoder.reset();
        self.counters.lost += self.bridge_seq.lost;
        self.bridge_seq = SeqTracker::default();
        self.clock.reset();
        // docs/device-protocol.md §6.2: one 0x00 first (closes whatever the bridge had half
        // received).
        self.resync = true;
    }

    /// One step of the handshake (§6.2), never waiting: decode what came in, and send HELLO
    /// if none went out yet or the last one had no HELLO_ACK within 100 ms, three at most.
    /// Ok(true) once HELLO_ACK is in and accepted. On an error the port is dropped.
    fn handshake(&mut self) -> Result<bool, ConnectError> {
        let Link::Hello { sent, at_ns } = self.link else {
            return Ok(self.link == Link::Up);
        };
        match self.poll() {
            Ok(true) => {
                self.link = Link::Up;
                return Ok(true);
            }
            Ok(false) => {}
            Err(e) => {
                self.drop_port();
                return Err(ConnectError::Device(e));
            }
        }
        let now = now_ns();
        if sent > 0 && now - at_ns < HELLO_WAIT_NS {
            return Ok(false);
        }
        if sent == HELLO_TRIES {
            self.drop_port();
            return Err(ConnectError::NoAnswer);
        }
        if let Err(e) = self.send(self.hello()) {
            self.drop_port();
            return Err(ConnectError::Device(e));
        }
        self.link = Link::Hello {
            sent: sent + 1,
            at_ns: now,
        };
        Ok(false)
    }

    /// The HELLO for this configuration.
    fn hello(&self) -> Message {
        let mut p0 = [0u16; 3];
        for (j, p) in p0.iter_mut().enumerate() {
            *p = protocol::bar_to_mbar_u16(self.cfg.p0_bar[j]).unwrap_or(0);
        }
        Message::Hello(Hello {
            version_min: PROTOCOL_VERSION,
            version_max: PROTOCOL_VERSION,
            watchdog_ms: self.cfg.watchdog_ms,
            p0_mbar: p0,
            p_max_mbar: self.p_max_mbar(),
        })
    }

    /// The pressure ceiling HELLO asks for, which HELLO_ACK must confirm (mbar).
    fn p_max_mbar(&self) -> u16 {
        protocol::bar_to_mbar_u16(self.cfg.p_max_bar).unwrap_or(0)
    }

    /// Let go of the port: the link is down. The connector thread drops it: whichever of the
    /// port and its reader lets go last frees the ring (64 KiB), and that is usually the
    /// reader, but not always.
    fn drop_port(&mut self) {
        if let Some(port) = self.port.take() {
            self.connector.retire(port);
            self.link = Link::Down { opening: false };
        }
    }

    /// Send one frame, without waiting: a full buffer toward the bridge is a timeout.
    fn send(&mut self, message: Message) -> Result<(), DeviceError> {
        let Some(port) = self.port.as_ref() else {
            return Err(DeviceError::Disconnected);
        };
        self.seq = self.seq.wrapping_add(1);
        let mut out = [0u8; MAX_WIRE_LEN + 1];
        let start = usize::from(!self.resync);
        let n = protocol::encode(
            &Frame {
                seq: self.seq,
                message,
            },
            &mut out[1..],
        )
        .map_err(|_| DeviceError::Protocol("frame does not fit"))?;
        match port.write(&out[start..=n]) {
            Ok(true) => {
                self.resync = false;
                Ok(())
            }
            Ok(false) => {
                // The bridge has not read ~1 s of commands; whatever part went out, the next
                // frame closes it off.
                self.resync = true;
                Err(DeviceError::Timeout)
            }
            Err(_) => {
                self.drop_port();
                Err(DeviceError::Disconnected)
            }
        }
    }

    /// Decode what the reader thread has received; true if a HELLO_ACK arrived. Never waits.
    fn poll(&mut self) -> Result<bool, DeviceError> {
        let mut acked = false;
        let failed = loop {
            let Some(port) = self.port.as_mut() else {
                return Err(DeviceError::Disconnected);
            };
            // Read the flag first: every byte received before a failure is in the ring by then.
            let failed = port.flags.failed.load(Ordering::Acquire);
            let n = port.rx.slots().min(self.rx.len());
            if n == 0 {
                break failed;
            }
            let Ok(chunk) = port.rx.read_chunk(n) else {
                break failed;
            };
            let (a, b) = chunk.as_slices();
            self.rx[..a.len()].copy_from_slice(a);
            self.rx[a.len()..n].copy_from_slice(b);
            chunk.commit_all();
            for i in 0..n {
                let Some(frame) = self.decoder.push(self.rx[i]) else {
                    continue;
                };
                acked |= self.on_frame(frame)?;
            }
        };
        if failed {
            self.drop_port();
            return Err(DeviceError::Disconnected);
        }
        Ok(acked)
    }

    /// One good frame from the bridge; true if it was an accepted HELLO_ACK.
    fn on_frame(&mut self, frame: Frame) -> Result<bool, DeviceError> {
        let restarts = self.bridge_seq.restarts;
        self.bridge_seq.observe(frame.seq);
        if self.bridge_seq.restarts != restarts {
            // The bridge restarted its count (it reset): its clock started again too.
            self.clock.reset();
        }
        self.last_rx_ns = now_ns();
        match frame.message {
            Message::Measurement(m) => {
                self.counters.measurements += 1;
                let new = self.last_imu_seq != Some(m.imu_seq);
                if new {
                    let step = self
                        .last_imu_seq
                        .map_or(1, |s| u64::from(m.imu_seq.wrapping_sub(s)));
                    self.last.seq += step;
                    self.last_imu_seq = Some(m.imu_seq);
                }
                self.last.t_s = self.clock.observe(m.t_us) as f64 * 1e-6;
                self.last.theta_deg = m.theta_deg();
                self.last.omega_deg_s = m.omega_deg_s();
                self.last.pa_bar = m.pa_bar();
                self.last.pb_bar = m.pb_bar();
                self.last.status = Status {
                    vented: m.status.contains(StatusFlags::VENTED),
                    fault: m.status.contains(StatusFlags::FAULT)
                        || m.status.contains(StatusFlags::WATCHDOG_TRIPPED),
                };
                Ok(false)
            }
            Message::HelloAck(a) => {
                if let Err(why) = a.check(self.cfg.watchdog_ms, self.p_max_mbar()) {
                    self.drop_port();
                    return Err(DeviceError::Protocol(why));
                }
                if *self.device_id.get_or_insert(a.device_id) != a.device_id {
                    self.drop_port();
                    return Err(DeviceError::Protocol(
                        "a different bridge answered after the reconnection",
                    ));
                }
                Ok(true)
            }
            Message::Diag(_) => {
                self.diags += 1;
                Ok(false)
            }
            _ => Ok(false),
        }
    }

    /// One GET_DIAG → DIAG round trip over the link (for `carpal bench serial`).
    pub fn round_trip(&mut self) -> Result<Duration, DeviceError> {
        let before = self.diags;
        let t0 = now_ns();
        self.send(Message::GetDiag)?;
        while self.diags == before {
            self.poll()?;
            if now_ns() - t0 > 100_000_000 {
                return Err(DeviceError::Timeout);
            }
            std::thread::yield_now();
        }
        Ok(Duration::from_nanos(now_ns() - t0))
    }

    /// While the link is not up: one step toward it per call, never waiting. Ask the connector
    /// for a port at most every `reconnect_ms`, take the port once it is open, then one step of
    /// the handshake. `Disconnected` until HELLO_ACK is in; a bridge that answers and is
    /// refused (protocol error, a different robot) fails with that reason.
    fn reconnect(&mut self) -> Result<(), DeviceError> {
        if let Link::Down { opening } = self.link {
            if !opening {
                let now = now_ns();
                if now >= self.next_reconnect_ns {
                    self.next_reconnect_ns = now + self.cfg.reconnect_ms * 1_000_000;
                    self.connector.request_open();
                    self.link = Link::Down { opening: true };
                }
                return Err(DeviceError::Disconnected);
            }
            match self.connector.opened.pop() {
                Ok(Some(port)) => self.begin_handshake(port),
                Ok(None) => {
                    // It would not open: the next attempt once `reconnect_ms` has passed.
                    self.link = Link::Down { opening: false };
                    return Err(DeviceError::Disconnected);
                }
                Err(_) => return Err(DeviceError::Disconnected), // still opening
            }
        }
        match self.handshake() {
            Ok(true) => {
                self.counters.reconnects += 1;
                Ok(())
            }
            Ok(false) => Err(DeviceError::Disconnected),
            Err(ConnectError::Device(e @ DeviceError::Protocol(_))) => Err(e),
            Err(_) => Err(DeviceError::Disconnected),
        }
    }

    /// Send a command frame, only on a link that is up: during the handshake a VENT or an ARM
    /// would reach a bridge that the HELLO is about to configure (and a HELLO vents, §6.1).
    fn command(&mut self, message: Message) -> Result<(), DeviceError> {
        if self.link != Link::Up {
            return Err(DeviceError::Disconnected);
        }
        self.send(message)
    }
}

impl Device for SerialDevice {
    fn read(&mut self) -> Result<DeviceMeasurement, DeviceError> {
        if self.link != Link::Up {
            self.reconnect()?;
        }
        self.poll()?;
        if now_ns() - self.last_rx_ns > self.cfg.timeout_ms * 1_000_000 {
            return Err(DeviceError::Timeout);
        }
        Ok(self.last)
    }

    fn write(&mut self, dp_bar: &PerJoint<f64>) -> Result<(), DeviceError> {
        if self.venting {
            // docs/device-protocol.md §6.2: VENT again every period until the bridge shows it.
            if self.last.status.vented {
                return Ok(());
            }
            return self.command(Message::Vent);
        }
        let c = CommandDp::from_bar(dp_bar).ok_or(DeviceError::Protocol("non-finite command"))?;
        self.command(Message::CommandDp(c))
    }

    fn safe_state(&mut self) -> Result<(), DeviceError> {
        self.venting = true;
        self.command(Message::Vent)
    }

    fn arm(&mut self) -> Result<(), DeviceError> {
        self.venting = false;
        self.command(Message::Arm)
    }

    fn counters(&self) -> LinkCounters {
        let mut c = self.counters;
        c.rejected = self.decoder.counters().rejected();
        c.lost += self.bridge_seq.lost;
        c
    }

    fn kind(&self) -> &'static str {
        "serial"
    }
}

/// `carpal bench serial`: the link's round-trip latency and how fresh its data is at 1 kHz.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SerialBench {
    /// GET_DIAG → DIAG round trips timed.
    pub round_trips: usize,
    /// Round trip, median (µs).
    pub round_trip_p50_us: f64,
    /// Round trip, 99th percentile (µs).
    pub round_trip_p99_us: f64,
    /// Round trip, maximum (µs).
    pub round_trip_max_us: f64,
    /// Control periods run.
    pub periods: u64,
    /// Share of periods in which a new MEASUREMENT frame had arrived.
    pub fresh_frame_share: f64,
    /// Share of periods in which a new IMU sample had arrived (the IMU's own rate bounds it).
    pub fresh_imu_share: f64,
    /// Wake-up latency of the 1 kHz loop, p99 (µs).
    pub wake_p99_us: f64,
    /// Time in the device's `read` per period (what the control thread spends on the port):
    /// p99 and maximum (µs).
    pub read_p99_us: f64,
    /// See `read_p99_us`.
    pub read_max_us: f64,
    /// Time in the device's `write` per period: p99 and maximum (µs).
    pub write_p99_us: f64,
    /// See `write_p99_us`.
    pub write_max_us: f64,
    /// Periods whose read and write together took over 1 ms, and how many of them the thread
    /// slept in (a voluntary context switch: it waited for something). The others were
    /// preempted or the VM was not running: the machine, not the I/O.
    pub slow_io_periods: u64,
    /// See `slow_io_periods`.
    pub slow_io_periods_that_slept: u64,
    /// Frames lost and chunks rejected during the run.
    pub counters: (u64, u64),
}

/// Time `n` round trips, then run the 1 kHz loop for `seconds` reading the device and sending
/// one frame per period as a session does (VENT, so that a real bridge stays vented).
pub fn bench(cfg: SerialConfig, n: usize, seconds: u64) -> Result<SerialBench, String> {
    use crate::rt::clock::{make_realtime, wait_until};
    use crate::rt::histogram::Histogram;
    let mut d = SerialDevice::open(cfg)?;
    let _ = d.safe_state();
    let mut rt = Histogram::new();
    for _ in 0..n {
        let t = d.round_trip().map_err(|e| format!("round trip: {e}"))?;
        rt.record(t.as_nanos() as u64);
        std::thread::sleep(Duration::from_micros(500));
    }
    make_realtime(None);
    let mut wake = Histogram::new();
    let (mut read_h, mut write_h) = (Histogram::new(), Histogram::new());
    let periods = seconds * 1000;
    let (mut slow, mut slept) = (0u64, 0u64);
    let nvcsw = || {
        // SAFETY: getrusage fills the struct we pass.
        let mut u: libc::rusage = unsafe { std::mem::zeroed() };
        unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut u) };
        u.ru_nvcsw
    };
    let (mut fresh_frames, mut fresh_imu) = (0u64, 0u64);
    let (mut frames, mut imu) = (d.counters.measurements, d.last.seq);
    let mut deadline = now_ns() + 1_000_000;
    for _ in 0..periods {
        let late = wait_until(deadline, crate::rt::control::SPIN_NS) - deadline;
        deadline += 1_000_000;
        wake.record(late);
        let switches = nvcsw();
        let t0 = now_ns();
        let m = d.read().map_err(|e| format!("read: {e}"))?;
        let t1 = now_ns();
        // One frame out per period, as in a session, without arming the bridge: VENT.
        let _ = d.send(Message::Vent);
        let t2 = now_ns();
        read_h.record(t1 - t0);
        write_h.record(t2 - t1);
        if t2 - t0 > 1_000_000 {
            slow += 1;
            if nvcsw() != switches {
                slept += 1;
            }
        }
        if d.counters.measurements != frames {
            fresh_frames += 1;
            frames = d.counters.measurements;
        }
        if m.seq != imu {
            fresh_imu += 1;
            imu = m.seq;
        }
    }
    let c = d.counters();
    Ok(SerialBench {
        round_trips: n,
        round_trip_p50_us: rt.quantile_us(0.5),
        round_trip_p99_us: rt.quantile_us(0.99),
        round_trip_max_us: rt.max_us(),
        periods,
        fresh_frame_share: fresh_frames as f64 / periods as f64,
        fresh_imu_share: fresh_imu as f64 / periods as f64,
        wake_p99_us: wake.quantile_us(0.99),
        read_p99_us: read_h.quantile_us(0.99),
        read_max_us: read_h.max_us(),
        write_p99_us: write_h.quantile_us(0.99),
        write_max_us: write_h.max_us(),
        slow_io_periods: slow,
        slow_io_periods_that_slept: slept,
        counters: (c.lost, c.rejected),
    })
}
