//! `carpal serve`: the session server. Opens (and migrates) the database, marks sessions a
//! crash cut off as `interrupted`, creates the first admin, starts the control thread on the
//! device, the recorder, and the HTTP server; on SIGTERM or Ctrl-C stops a running session
//! (robot to its safe state, samples flushed, session `stopped`) before it exits.

use crate::api::{self, AppState, auth};
use crate::device::Device;
use crate::device::serial::{SerialConfig, SerialDevice};
use crate::device::sim::SimDevice;
use crate::model::{HARDWARE_THETA_MAX_DEG, HARDWARE_THETA_V_MAX_DEG_S, Role};
use crate::rt::control::{self, Clock};
use crate::rt::supervisor::{DEFAULT_LATE_MAX_PER_WINDOW, SupervisorLimits, TimingLimits};
use crate::session::node::{self, Node};
use crate::session::{Robot, recorder};
use crate::store::Store;
use crate::store::audit_queue::{self, AuditQueue};
use carpal_control::patient::PatientPreset;
use carpal_control::plant::PlantParams;
use carpal_control::trajectory::Disturbance;
use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// The reason a session stopped by the server's shutdown gives.
pub const SHUTDOWN_REASON: &str = "server shutdown";

/// Seed of the simulated robot's sensor noise (the default of `--sim-seed`).
pub const SIM_SEED: u64 = 2026;

/// How `serve` runs.
#[derive(clap::Args, Debug, Clone)]
pub struct ServeArgs {
    /// The database: a SQLite file (created and migrated if needed), or a PostgreSQL URL
    /// (`postgres://USER:PASSWORD@HOST/DB`, `?host=/socket/dir`) that several nodes share.
    #[arg(long, env = "CARPAL_DB", default_value = "carpal.db")]
    pub db: PathBuf,
    /// The robot this node drives, by name (1-64 of A-Z a-z 0-9 - _ .): sessions are
    /// scheduled for a robot, and only its node starts them.
    #[arg(long, env = "CARPAL_ROBOT", default_value = "robot-1")]
    pub robot: String,
    /// Where this node's API answers for other nodes and browsers (default: the address it
    /// listens on, `http://ADDR`).
    #[arg(long, env = "CARPAL_ADVERTISE")]
    pub advertise: Option<String>,
    /// Another robot's node counts as gone, and its running record `interrupted`, once its
    /// heartbeat is this old (s; PostgreSQL).
    #[arg(long, env = "CARPAL_HEARTBEAT_LAPSE_S", default_value_t = 15,
          value_parser = clap::value_parser!(u64).range(3..=600))]
    pub heartbeat_lapse_s: u64,
    /// Remove the raw samples of records that started more than this many days ago, keeping
    /// their metrics, outcomes, notes and decimated series (checked at start and hourly; by
    /// default raw samples are kept).
    #[arg(long, env = "CARPAL_KEEP_RAW_SAMPLES_DAYS",
          value_parser = clap::value_parser!(u32).range(1..=36_500))]
    pub keep_raw_samples_days: Option<u32>,
    /// Address to listen on (port 0 picks a free port).
    #[arg(long, env = "CARPAL_BIND", default_value = "127.0.0.1:8080")]
    pub bind: String,
    /// The robot: `sim` (the simulated robot) or `serial:PATH`.
    #[arg(long, env = "CARPAL_DEVICE", default_value = "sim")]
    pub device: String,
    /// The patient in the simulated robot's handle: a preset of `carpal patient` (`healthy`,
    /// `stroke-mild`, `stroke-spastic`, `parkinsonian`) or `none` (the robot's built-in
    /// passive wrist only). Only `--device sim` has one.
    #[arg(long, env = "CARPAL_SIM_PATIENT", default_value = "healthy",
          value_parser = sim_patient_names())]
    pub sim_patient: String,
    /// The simulated robot's (and patient's) noise seed.
    #[arg(long, env = "CARPAL_SIM_SEED", default_value_t = SIM_SEED)]
    pub sim_seed: u64,
    /// `wall` (1 kHz on the wall clock) or `virtual` (the simulated robot without sleeping).
    #[arg(long, env = "CARPAL_CLOCK", default_value = "wall", value_parser = ["wall", "virtual"])]
    pub clock: String,
    /// Refuse to start a session unless the database's file system keeps this much free beyond
    /// what the session needs (MiB).
    #[arg(long, env = "CARPAL_MIN_FREE_MIB", default_value_t = crate::store::space::DEFAULT_MIN_FREE_MIB)]
    pub min_free_mib: u64,
    /// Serial device: baud rate.
    #[arg(long, env = "CARPAL_SERIAL_BAUD", default_value_t = 921_600)]
    pub serial_baud: u32,
    /// Serial device: no valid frame from the bridge for this long is a timeout (ms).
    #[arg(long, env = "CARPAL_SERIAL_TIMEOUT_MS", default_value_t = 90)]
    pub serial_timeout_ms: u64,
    /// Serial device: the bridge vents by itself after this long without a command (ms).
    #[arg(long, env = "CARPAL_SERIAL_WATCHDOG_MS", default_value_t = 150)]
    pub serial_watchdog_ms: u16,
    /// Logins admitted per user name and per address in any minute, successful or not.
    #[arg(long, env = "CARPAL_LOGINS_PER_MINUTE",
          default_value_t = api::throttle::DEFAULT_LOGINS_PER_MINUTE,
          value_parser = clap::value_parser!(u32).range(1..))]
    pub logins_per_minute: u32,
    /// The supervisor trips when more than this many periods within any 1000 wake more than
    /// 1 ms late: the machine is not keeping 1 kHz (`carpal bench rt` shows its figure as
    /// `late_max_per_window`; docs/realtime.md, "The supervisor").
    #[arg(long, env = "CARPAL_LATE_PERIODS_MAX",
          default_value_t = DEFAULT_LATE_MAX_PER_WINDOW,
          value_parser = clap::value_parser!(u32).range(1..=500))]
    pub late_periods_max: u32,
    /// The dashboard signs a user out after this many minutes without input (warning a minute
    /// before), never while a session runs on the robot; 0: never (docs/dashboard.md).
    #[arg(long, env = "CARPAL_IDLE_LOGOUT_MIN", default_value_t = DEFAULT_IDLE_LOGOUT_MIN,
          value_parser = clap::value_parser!(u32).range(0..=1440))]
    pub idle_logout_min: u32,
    /// The same in seconds, in place of `--idle-logout-min`: for tests.
    #[arg(long, env = "CARPAL_IDLE_LOGOUT_S", hide = true,
          value_parser = clap::value_parser!(u32).range(0..=86_400))]
    pub idle_logout_s: Option<u32>,
}

/// The default of `--idle-logout-min`.
pub const DEFAULT_IDLE_LOGOUT_MIN: u32 = 15;

impl ServeArgs {
    /// The dashboard's idle logout in seconds (0: never).
    pub fn idle_logout_s(&self) -> u32 {
        self.idle_logout_s.unwrap_or(self.idle_logout_min * 60)
    }
}

/// What `--sim-patient` takes.
fn sim_patient_names() -> clap::builder::PossibleValuesParser {
    let mut names = vec!["none"];
    names.extend(PatientPreset::ALL.iter().map(|p| p.name()));
    clap::builder::PossibleValuesParser::new(names)
}

fn open_device(args: &ServeArgs) -> Result<Box<dyn Device>, String> {
    match args.device.as_str() {
        "sim" => Ok(Box::new(SimDevice::with_patient(
            PlantParams::nominal(),
            args.sim_seed,
            Disturbance::None,
            PatientPreset::parse(&args.sim_patient).map(PatientPreset::params),
        ))),
        s if s.starts_with("serial:") => {
            if args.clock == "virtual" {
                return Err("--clock virtual runs only the simulated robot (--device sim)".into());
            }
            let plant = PlantParams::nominal();
            let mut cfg =
                SerialConfig::new(&s["serial:".len()..], plant.p0_bar(), plant.valve.p_max_bar);
            cfg.baud = args.serial_baud;
            cfg.timeout_ms = args.serial_timeout_ms;
            cfg.watchdog_ms = args.serial_watchdog_ms;
            Ok(Box::new(SerialDevice::open(cfg)?))
        }
        s => Err(format!("--device must be sim or serial:PATH, got {s:?}")),
    }
}

/// Create the first admin on an empty database.
async fn bootstrap_admin(store: &Store) -> Result<(), String> {
    if store.user_count().await.map_err(|e| e.to_string())? > 0 {
        return Ok(());
    }
    let (password, print) = match std::env::var("CARPAL_ADMIN_PASSWORD") {
        Ok(p) if !p.is_empty() => (p, false),
        _ => (auth::random_secret()?[..24].to_owned(), true),
    };
    let hash = auth::hash_password(&password)?;
    match store.create_user("admin", &hash, Role::Admin).await {
        Ok(_) => {}
        // Another node on the same new database made it first (nodes started together).
        Err(e) if crate::store::is_unique_violation(&e) => return Ok(()),
        Err(e) => return Err(format!("cannot create the admin: {e}")),
    }
    if print {
        println!("initial admin password: {password}");
    }
    Ok(())
}

/// Resolves on SIGTERM or Ctrl-C.
async fn signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term =
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(s) => s,
                Err(_) => return std::future::pending().await,
            };
        tokio::select! {
            _ = ctrl_c => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    let _ = ctrl_c.await;
}

/// Run the server until a signal.
pub async fn serve(args: ServeArgs) -> Result<(), String> {
    // Before the server allocates much (issue 11, defect 6: memory given back).
    crate::rt::clock::give_large_allocations_back();
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .try_init();
    let clock = if args.clock == "virtual" {
        Clock::Virtual
    } else {
        Clock::Wall
    };
    // The database first: its lock says whether another server runs on it, before this one
    // touches the device or the data.
    if !crate::session::node::valid_robot_name(&args.robot) {
        return Err(format!(
            "--robot {:?}: a robot's name is 1-64 of A-Z a-z 0-9 - _ .",
            args.robot
        ));
    }
    let store = Store::open(&args.db)
        .await?
        .with_min_free_mib(args.min_free_mib);
    // One node per robot: before this node touches the robot's records or the device.
    let _robot_lock = store.hold_robot(&args.robot).await?;
    let device = open_device(&args)?;
    let kind = device.kind();
    let cut = store
        .interrupt_running(&args.robot)
        .await
        .map_err(|e| format!("cannot read the database: {e}"))?;
    if !cut.is_empty() {
        tracing::warn!("sessions cut off by the last shutdown, now interrupted: {cut:?}");
        // Their metrics from the chunks they kept, off the start-up path.
        tokio::spawn(recorder::complete_interrupted(store.clone(), cut));
    }
    bootstrap_admin(&store).await?;
    let idle = SupervisorLimits::symmetric(HARDWARE_THETA_MAX_DEG, [HARDWARE_THETA_V_MAX_DEG_S; 3]);
    let timing = TimingLimits {
        late_max_per_window: args.late_periods_max,
        ..TimingLimits::default()
    };
    if timing.late_max_per_window != DEFAULT_LATE_MAX_PER_WINDOW {
        tracing::warn!(
            "the supervisor trips above {} late periods in 1000, not the default \
             {DEFAULT_LATE_MAX_PER_WINDOW}",
            timing.late_max_per_window
        );
    }
    let handle = control::spawn(device, clock, idle, timing)
        .map_err(|e| format!("cannot start the control thread: {e}"))?;
    let clock_name = if clock == Clock::Wall {
        "wall"
    } else {
        "virtual"
    };
    let (robot, inputs) = Robot::new(handle, kind, clock_name);
    let recorder = tokio::spawn(recorder::run(robot.clone(), store.clone(), inputs));
    let (shutdown_tx, shutdown) = tokio::sync::watch::channel(false);
    let audits = AuditQueue::start(store.clone());
    let listener = tokio::net::TcpListener::bind(&args.bind)
        .await
        .map_err(|e| format!("cannot listen on {}: {e}", args.bind))?;
    let addr = listener
        .local_addr()
        .map_err(|e| format!("cannot read the bound address: {e}"))?;
    let url = args
        .advertise
        .clone()
        .unwrap_or_else(|| format!("http://{addr}"));
    let node = Arc::new(Node::new(&args.robot, &url, args.heartbeat_lapse_s)?);
    store
        .register_robot(&node.robot, &node.id, &node.url)
        .await
        .map_err(|e| format!("cannot register robot {}: {e}", node.robot))?;
    tokio::spawn(node::heartbeat(node.clone(), store.clone(), robot.clone()));
    let state = AppState {
        node,
        store: store.clone(),
        robot: robot.clone(),
        limiter: Arc::new(auth::LoginLimiter::new(args.logins_per_minute)),
        hasher: Arc::new(api::throttle::HashGate::default()),
        tokens: Arc::new(auth::TokenCache::default()),
        shutdown,
        lab: Arc::new(tokio::sync::Semaphore::new(1)),
        audits: audits.clone(),
        idle_logout_s: args.idle_logout_s(),
    };
    tokio::task::spawn_blocking(auth::prepare_dummy_hash);
    tokio::spawn(auth::purge_tokens_periodically(
        store.clone(),
        state.tokens.clone(),
    ));
    if let Some(days) = args.keep_raw_samples_days {
        tokio::spawn(remove_old_raw_samples(store.clone(), days));
    }
    println!("listening on http://{addr}");
    let _ = std::io::stdout().flush();

    let stopping = {
        let robot = robot.clone();
        let store = store.clone();
        async move {
            signal().await;
            tracing::info!("shutting down");
            if let Some(id) = robot.status().session_id {
                if robot.stop_because(id, SHUTDOWN_REASON).await.is_err() {
                    tracing::error!(session = id, "the session did not stop in time");
                }
                let _ = store
                    .audit(None, "shutdown-stop", Some(&format!("session:{id}")), None)
                    .await;
            }
            let _ = shutdown_tx.send(true);
        }
    };
    // The front thread accepts and parses every request and serves the e-stop itself; the
    // rest runs on this runtime (server/src/front.rs).
    let listener = listener
        .into_std()
        .map_err(|e| format!("cannot hand the listener over: {e}"))?;
    let front = crate::front::start(listener, api::app(state), tokio::runtime::Handle::current())
        .map_err(|e| format!("cannot start the front thread: {e}"))?;
    stopping.await;
    let _ = tokio::task::spawn_blocking(move || front.shutdown()).await;
    let r = robot.clone();
    let _ = tokio::task::spawn_blocking(move || r.shutdown()).await;
    let _ = recorder.await;
    // Give the session writers a last chance to store what they hold; a session whose end
    // does not reach the database is marked `interrupted` at the next start.
    if !robot.storage.drained(Duration::from_secs(10)).await {
        tracing::error!(
            "storage: {:?} not stored at shutdown",
            robot.storage.status()
        );
    }
    audits.drain(audit_queue::DRAIN_TIME).await;
    store.close().await;
    Ok(())
}

/// Retention (`--keep-raw-samples-days`): at start and every hour, give each ended record
/// without a stored decimated series one, then remove the raw samples of those that started
/// more than `days` days ago.
async fn remove_old_raw_samples(store: crate::store::Store, days: u32) {
    let mut every = tokio::time::interval(Duration::from_secs(3600));
    every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        every.tick().await;
        let before = crate::store::format_time(
            time::OffsetDateTime::now_utc() - time::Duration::days(i64::from(days)),
        );
        let made = async {
            for id in store.sessions_without_envelope().await? {
                store.make_envelope(id).await?;
            }
            store
                .remove_raw_samples(&before, &crate::store::now())
                .await
        };
        match made.await {
            Ok((0, _)) => {}
            Ok((records, samples)) => tracing::info!(
                records,
                samples,
                "removed the raw samples of records started before {before} (--keep-raw-samples-days {days})"
            ),
            Err(e) => tracing::error!("cannot remove old raw samples: {e}"),
        }
    }
}
