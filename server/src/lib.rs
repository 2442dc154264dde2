//! `carpal-server`: the `carpal` binary's library.
//!
//! Layout:
//! - [`cli`]: the command line (clap) and the offline subcommands `simulate`, `compare`,
//!   `tune`, `gains`, `bench`, `plant`, `patient` and `devsim`.
//! - [`serve`]: `carpal serve`, the session server: opens the database, starts the control
//!   thread, the recorder and the HTTP server, and stops them in order.
//! - [`rt`]: the control thread (absolute 1 ms deadlines, SCHED_FIFO when permitted, the safety
//!   supervisor, latency histograms) and `carpal bench rt`.
//! - [`device`]: the `Device` trait the control thread drives; the simulated robot; the serial
//!   device, its wire protocol and the emulator behind `carpal devsim`.
//! - [`session`]: the async side's handle on the control thread (`Robot`), the recorder that
//!   stores and streams samples, and the planning of a session from its record.
//! - [`api`]: the REST API under `/api/v1`, the live WebSocket, authentication and roles, the
//!   dashboard's static files.
//! - [`store`]: every SQL statement (sqlx, SQLite).
//! - [`model`]: the domain types the API accepts and the store keeps.
//! - [`experiment`]: building an experiment (plant, trajectory, bounds, gains) from arguments,
//!   and its JSON report.
//! - [`report`]: what a run writes: the full-rate CSV trace, the SVG figures and the
//!   paper-shaped table.

pub mod api;
pub mod cli;
pub mod device;
pub mod experiment;
pub mod front;
pub mod model;
pub mod report;
pub mod robustness;
pub mod rt;
pub mod serve;
pub mod session;
pub mod store;
