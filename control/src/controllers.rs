//! Every controller by name, its parameters and presets, and one enum that runs any of them
//! without boxing (so the control thread can own it without a heap allocation per step).
//!
//! A gains file (TOML, as `carpal tune` saves it) is the serde form of [`Gains`]:
//! `controller = "dlfnn-ntsmc"` and a `[params]` table.

use crate::baseline::{DoIsmc, DoIsmcParams, Pid, PidParams, RbfnnSmc, RbfnnSmcParams};
use crate::dlfnn_ntsmc::{DlfnnNtsmc, DlfnnNtsmcParams};
use crate::joint::{Command, Controller, LoopSetup, Measurement, Reference};
use serde::{Deserialize, Serialize};

/// The controllers Carpal knows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerKind {
    /// The paper's DLFNN + switching NTSMC + constraint terms.
    DlfnnNtsmc,
    /// RBF-network sliding-mode control (the paper's [42]).
    RbfnnSmc,
    /// Disturbance-observer integral sliding-mode control (the paper's [50]).
    DoIsmc,
    /// PID with acceleration feed-forward.
    Pid,
}

impl ControllerKind {
    /// All controllers, the paper's first.
    pub const ALL: [ControllerKind; 4] = [
        ControllerKind::DlfnnNtsmc,
        ControllerKind::RbfnnSmc,
        ControllerKind::DoIsmc,
        ControllerKind::Pid,
    ];

    /// The name used on the command line, in JSON and in gains files.
    pub const fn name(self) -> &'static str {
        match self {
            ControllerKind::DlfnnNtsmc => "dlfnn-ntsmc",
            ControllerKind::RbfnnSmc => "rbfnn-smc",
            ControllerKind::DoIsmc => "do-ismc",
            ControllerKind::Pid => "pid",
        }
    }

    /// Parse a name.
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The display name used in tables.
    pub const fn title(self) -> &'static str {
        match self {
            ControllerKind::DlfnnNtsmc => "DLFNN-NTSMC",
            ControllerKind::RbfnnSmc => "RBFNN-SMC",
            ControllerKind::DoIsmc => "DO-ISMC",
            ControllerKind::Pid => "PID",
        }
    }
}

/// The parameters of one controller.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "controller", content = "params", rename_all = "kebab-case")]
#[allow(clippy::large_enum_variant)] // a configuration value, copied rarely
pub enum Gains {
    /// DLFNN-NTSMC.
    DlfnnNtsmc(DlfnnNtsmcParams),
    /// RBFNN-SMC.
    RbfnnSmc(RbfnnSmcParams),
    /// DO-ISMC.
    DoIsmc(DoIsmcParams),
    /// PID.
    Pid(PidParams),
}

/// Named parameter sets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GainPreset {
    /// The paper's Group 1 values, in the paper's units (not a working set on our plant).
    Paper,
    /// The tuned defaults (docs/tuning.md).
    Default,
}

impl Gains {
    /// The tuned default parameters of `kind`.
    pub fn default_for(kind: ControllerKind) -> Gains {
        match kind {
            ControllerKind::DlfnnNtsmc => Gains::DlfnnNtsmc(DlfnnNtsmcParams::default()),
            ControllerKind::RbfnnSmc => Gains::RbfnnSmc(RbfnnSmcParams::default()),
            ControllerKind::DoIsmc => Gains::DoIsmc(DoIsmcParams::default()),
            ControllerKind::Pid => Gains::Pid(PidParams::default()),
        }
    }

    /// The hand-reasoned starting point of the tuning procedure for `kind`.
    pub fn tuning_start(kind: ControllerKind) -> Gains {
        match kind {
            ControllerKind::DlfnnNtsmc => Gains::DlfnnNtsmc(DlfnnNtsmcParams::tuning_start()),
            ControllerKind::RbfnnSmc => Gains::RbfnnSmc(RbfnnSmcParams::tuning_start()),
            ControllerKind::DoIsmc => Gains::DoIsmc(DoIsmcParams::tuning_start()),
            ControllerKind::Pid => Gains::Pid(PidParams::tuning_start()),
        }
    }

    /// The paper's parameters of `kind`; the PID, which the paper does not have, gets its
    /// default.
    pub fn paper_for(kind: ControllerKind) -> Gains {
        match kind {
            ControllerKind::DlfnnNtsmc => Gains::DlfnnNtsmc(DlfnnNtsmcParams::paper()),
            ControllerKind::RbfnnSmc => Gains::RbfnnSmc(RbfnnSmcParams::paper()),
            ControllerKind::DoIsmc => Gains::DoIsmc(DoIsmcParams::paper()),
            ControllerKind::Pid => Gains::Pid(PidParams::default()),
        }
    }

    /// The preset of `kind`.
    pub fn preset(kind: ControllerKind, preset: GainPreset) -> Gains {
        match preset {
            GainPreset::Paper => Self::paper_for(kind),
            GainPreset::Default => Self::default_for(kind),
        }
    }

    /// Which controller these parameters are for.
    pub fn kind(&self) -> ControllerKind {
        match self {
            Gains::DlfnnNtsmc(_) => ControllerKind::DlfnnNtsmc,
            Gains::RbfnnSmc(_) => ControllerKind::RbfnnSmc,
            Gains::DoIsmc(_) => ControllerKind::DoIsmc,
            Gains::Pid(_) => ControllerKind::Pid,
        }
    }

    /// Check the parameters; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        match self {
            Gains::DlfnnNtsmc(p) => p.validate(),
            Gains::RbfnnSmc(p) => p.validate(),
            Gains::DoIsmc(p) => p.validate(),
            Gains::Pid(p) => p.validate(),
        }
    }

    /// Check the parameters against the loop they will run in (e.g. observer gain × period).
    pub fn validate_for(&self, setup: &LoopSetup) -> Result<(), String> {
        match self {
            Gains::DlfnnNtsmc(p) => p
                .validate()
                .and_then(|()| crate::baseline::check_setup(setup)),
            Gains::RbfnnSmc(p) => p.validate_for(setup),
            Gains::DoIsmc(p) => p.validate_for(setup),
            Gains::Pid(p) => p.validate_for(setup),
        }
    }

    /// A controller with these parameters for `setup`.
    pub fn build(&self, setup: LoopSetup) -> AnyController {
        match self {
            Gains::DlfnnNtsmc(p) => AnyController::DlfnnNtsmc(DlfnnNtsmc::new(p.clone(), setup)),
            Gains::RbfnnSmc(p) => AnyController::RbfnnSmc(RbfnnSmc::new(p.clone(), setup)),
            Gains::DoIsmc(p) => AnyController::DoIsmc(DoIsmc::new(p.clone(), setup)),
            Gains::Pid(p) => AnyController::Pid(Pid::new(p.clone(), setup)),
        }
    }
}

/// Any controller, dispatched by `match` (no allocation, no vtable).
#[derive(Clone, Debug)]
#[allow(clippy::large_enum_variant)] // inline on purpose: the control thread owns it by value
pub enum AnyController {
    /// DLFNN-NTSMC.
    DlfnnNtsmc(DlfnnNtsmc),
    /// RBFNN-SMC.
    RbfnnSmc(RbfnnSmc),
    /// DO-ISMC.
    DoIsmc(DoIsmc),
    /// PID.
    Pid(Pid),
}

impl Controller for AnyController {
    #[inline]
    fn step(&mut self, y: &Measurement, r: &Reference) -> Command {
        match self {
            AnyController::DlfnnNtsmc(c) => c.step(y, r),
            AnyController::RbfnnSmc(c) => c.step(y, r),
            AnyController::DoIsmc(c) => c.step(y, r),
            AnyController::Pid(c) => c.step(y, r),
        }
    }

    fn reset(&mut self) {
        match self {
            AnyController::DlfnnNtsmc(c) => c.reset(),
            AnyController::RbfnnSmc(c) => c.reset(),
            AnyController::DoIsmc(c) => c.reset(),
            AnyController::Pid(c) => c.reset(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for k in ControllerKind::ALL {
            assert_eq!(ControllerKind::parse(k.name()), Some(k));
            assert_eq!(Gains::default_for(k).kind(), k);
            assert_eq!(Gains::paper_for(k).kind(), k);
        }
        assert_eq!(ControllerKind::parse("lqr"), None);
    }

    #[test]
    fn presets_validate() {
        for k in ControllerKind::ALL {
            for p in [GainPreset::Paper, GainPreset::Default] {
                let g = Gains::preset(k, p);
                assert!(g.validate().is_ok(), "{k:?} {p:?}: {:?}", g.validate());
            }
        }
    }
}
