//! End-to-end tests: each starts the real `carpal serve` (port 0, a temporary SQLite file, the
//! simulated robot on the virtual clock) and drives it over HTTP and WebSocket like a client.

mod app;
mod assessments;
mod auth;
mod backup;
mod contract;
mod durability;
mod estop;
mod exercises;
mod lab;
mod login_flood;
mod metrics;
mod notes;
mod outcomes;
mod range;
mod report;
mod retention;
mod robots;
mod same_origin;
mod sessions;
mod storage;
mod users;
mod validation;
