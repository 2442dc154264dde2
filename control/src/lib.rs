//! `carpal-control`: the mathematics of Carpal. Pure, synchronous, no I/O; no `step()` in this
//! crate allocates.
//!
//! Layout (one concept per file):
//! - [`joint`]: joints (FE, AA, PS), per-joint arrays, the controller interface
//!   ([`joint::Measurement`], [`joint::Reference`], [`joint::Command`], [`joint::Controller`]),
//!   input saturation and constraint bounds.
//! - [`plant`]: the simulated antagonistic PM wrist (paper eqs 1-11 plus valve delay and lag,
//!   hysteresis, creep, FE-AA coupling, the patient's passive wrist, an IMU).
//! - [`patient`]: the simulated patient: passive wrist with a per-direction range and end-feel,
//!   spasticity (delayed stretch reflex with a catch), tremor, voluntary torque with fatigue.
//! - [`dlfnn`]: the double-loop fuzzy neural network disturbance estimator (eqs 14-26, 44).
//! - [`lanes`]: `exp` over an array, branch-free so that it vectorises (the DLFNN's memberships).
//! - [`ntsmc`]: the switching non-singular terminal sliding surface and control law (eqs 31-33).
//! - [`constraint`]: the exponential constraint terms (eqs 27-30).
//! - [`dlfnn_ntsmc`]: the paper's controller: DLFNN estimate + switching NTSMC + constraint
//!   terms + saturation.
//! - [`baseline`]: RBFNN-SMC, DO-ISMC and PID.
//! - [`controllers`]: every controller by name, its parameters (TOML/JSON) and presets.
//! - [`trajectory`]: desired trajectories with analytic derivatives, disturbance profiles d_L.
//! - [`metrics`]: e_m, t_s, RMSE (eq 58), band error, violations, max |u|, recovery time.
//! - [`gains`]: parameter checks (eqs 35, 38) and fixed-time bounds T1, T2 (eqs 39-40).
//! - [`sim`]: the closed-loop runner: plant + controller + trajectory -> trace + metrics.
//! - [`population`]: the population robustness study (sampled plants and patients, every
//!   controller on each, medians, percentiles, bootstrap intervals, paired win rates).
//! - [`torque_sensor`]: the disturbance estimators read as a patient-torque sensor, scored
//!   against the simulated patient's true torque.
//! - [`tune`]: the fair tuning procedure: one search, one budget, for every controller.
//! - [`assessment`]: robot-run patient assessments (passive and active range of motion,
//!   resistance to passive movement) as allocation-free programs for the control thread.
//! - [`outcomes`]: clinical outcomes of a session from its recorded traces: ROM reached,
//!   repetitions, resistance, smoothness (SPARC), active time.
//!
//! Units: every public quantity names its unit (`theta_deg`, `dp_bar`, `t_s`). The plant works
//! in SI internally and converts at its boundary.

// Per-joint numerics index several parallel arrays by joint; indexed loops say that best.
#![allow(clippy::needless_range_loop)]

pub mod assessment;
pub mod baseline;
pub mod constraint;
pub mod controllers;
pub mod dlfnn;
pub mod dlfnn_ntsmc;
pub mod gains;
pub mod joint;
pub mod lanes;
pub mod metrics;
pub mod ntsmc;
pub mod outcomes;
pub mod patient;
pub mod plant;
pub mod population;
pub mod sim;
pub mod torque_sensor;
pub mod trajectory;
pub mod tune;

pub use joint::{
    BoundTarget, Bounds, Command, Controller, InputLimits, JOINTS, Joint, Measurement, PerJoint,
    Reference,
};
