//! Joints, per-joint arrays and the interface every controller implements.
//!
//! Three joints, always in the order FE (flexion/extension), AA (abduction/adduction),
//! PS (pronation/supination). Angles in degrees, rates in deg/s, accelerations in deg/s²,
//! pressures in bar.

use serde::{Deserialize, Serialize};

/// Number of joints of the wrist.
pub const JOINTS: usize = 3;

/// Per-joint values in FE, AA, PS order.
pub type PerJoint<T> = [T; JOINTS];

/// A joint of the wrist robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Joint {
    /// Flexion/extension (hinge).
    FE,
    /// Abduction/adduction, radial-ulnar deviation (hinge).
    AA,
    /// Pronation/supination (pulley).
    PS,
}

impl Joint {
    /// All joints in their canonical order.
    pub const ALL: [Joint; JOINTS] = [Joint::FE, Joint::AA, Joint::PS];

    /// Index into a [`PerJoint`] array.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The joint's short name, as used in JSON keys and tables.
    pub const fn name(self) -> &'static str {
        match self {
            Joint::FE => "FE",
            Joint::AA => "AA",
            Joint::PS => "PS",
        }
    }
}

/// What the controller sees in one sampling period (from the IMU).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Measurement {
    /// Joint angles θ (deg).
    pub theta_deg: PerJoint<f64>,
    /// Joint angular velocities θ̇ (deg/s).
    pub omega_deg_s: PerJoint<f64>,
}

/// The desired trajectory at one instant: θd, θ̇d, θ̈d.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Reference {
    /// Desired angles θd (deg).
    pub theta_deg: PerJoint<f64>,
    /// Desired angular velocities θ̇d (deg/s).
    pub omega_deg_s: PerJoint<f64>,
    /// Desired angular accelerations θ̈d (deg/s²).
    pub accel_deg_s2: PerJoint<f64>,
}

/// What a controller outputs in one sampling period.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Command {
    /// Control input u = ΔP per joint (bar), already saturated.
    pub dp_bar: PerJoint<f64>,
    /// The controller's estimate of the lumped disturbance D̂ (deg/s²); 0 if it has none.
    pub d_hat_deg_s2: PerJoint<f64>,
    /// The sliding variable s (deg/s); 0 for controllers without one.
    pub s_deg_s: PerJoint<f64>,
    /// True where a constraint term reached its bound this period (term capped).
    pub constraint_hit: PerJoint<bool>,
}

/// A feedback controller for the three joints, stepped once per sampling period.
///
/// `step` is the hot path: it must not allocate, lock, log or block.
pub trait Controller {
    /// One sampling period: measurement and reference in, saturated command out.
    fn step(&mut self, y: &Measurement, r: &Reference) -> Command;
    /// Forget all internal state (weights, integrators, observers) as at construction.
    fn reset(&mut self);
}

/// Symmetric input saturation so that both muscles of a pair stay in the valve range:
/// P_a = P0 + ΔP and P_b = P0 − ΔP in [p_min, p_max] ⇔ |ΔP| ≤ min(P0 − p_min, p_max − P0).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct InputLimits {
    /// Largest |ΔP| per joint (bar).
    pub dp_max_bar: PerJoint<f64>,
}

impl InputLimits {
    /// Limits from the nominal pressures P0 and the valve range [p_min, p_max] (bar).
    pub fn from_p0(p0_bar: PerJoint<f64>, p_min_bar: f64, p_max_bar: f64) -> Self {
        Self {
            dp_max_bar: p0_bar.map(|p0| (p0 - p_min_bar).min(p_max_bar - p0).max(0.0)),
        }
    }

    /// Clamp u for joint `j` into its range. A non-finite u maps to 0 (no command), so a
    /// numerical failure never reaches the valves as full pressure.
    #[inline]
    pub fn clamp(&self, j: usize, u_bar: f64) -> f64 {
        if u_bar.is_finite() {
            u_bar.clamp(-self.dp_max_bar[j], self.dp_max_bar[j])
        } else {
            0.0
        }
    }
}

/// What the constraint bounds θ̄ and θ̄v apply to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BoundTarget {
    /// The joint state (θ, θ̇), as in the paper's eq 13: range-of-motion and speed limits.
    State,
    /// The tracking errors (e1, e2), as in the paper's experiments.
    Error,
}

/// Constraint bounds θ̄ (deg) and θ̄v (deg/s) per joint, and what they bound.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bounds {
    /// What the bounds apply to.
    pub target: BoundTarget,
    /// θ̄ per joint (deg), > 0.
    pub theta_max_deg: PerJoint<f64>,
    /// θ̄v per joint (deg/s), > 0.
    pub theta_v_max_deg_s: PerJoint<f64>,
}

impl Bounds {
    /// The paper's experimental bounds: θ̄ = 5°, θ̄v = 10°/s on the tracking errors.
    pub const PAPER: Bounds = Bounds {
        target: BoundTarget::Error,
        theta_max_deg: [5.0; JOINTS],
        theta_v_max_deg_s: [10.0; JOINTS],
    };

    /// Check that every bound is finite and positive.
    pub fn validate(&self) -> Result<(), String> {
        for j in Joint::ALL {
            let (p, v) = (
                self.theta_max_deg[j.index()],
                self.theta_v_max_deg_s[j.index()],
            );
            if !(p.is_finite() && p > 0.0) {
                return Err(format!(
                    "theta_max_deg for {} must be finite and > 0, got {p}",
                    j.name()
                ));
            }
            if !(v.is_finite() && v > 0.0) {
                return Err(format!(
                    "theta_v_max_deg_s for {} must be finite and > 0, got {v}",
                    j.name()
                ));
            }
        }
        Ok(())
    }

    /// The position-like and velocity-like quantities these bounds apply to, for joint `j`.
    #[inline]
    pub fn constrained(&self, j: usize, y: &Measurement, r: &Reference) -> (f64, f64) {
        match self.target {
            BoundTarget::State => (y.theta_deg[j], y.omega_deg_s[j]),
            BoundTarget::Error => (
                y.theta_deg[j] - r.theta_deg[j],
                y.omega_deg_s[j] - r.omega_deg_s[j],
            ),
        }
    }
}

/// What every controller needs to know about the loop it runs in.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LoopSetup {
    /// Sampling period (s).
    pub dt_s: f64,
    /// Nominal input gain M* per joint (deg/s² per bar): θ̈ ≈ M*·u + D (paper eq 11).
    pub m_star_deg_s2_per_bar: PerJoint<f64>,
    /// Input saturation.
    pub limits: InputLimits,
    /// Constraint bounds (used by controllers that have constraint terms).
    pub bounds: Bounds,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_keep_both_muscles_in_range() {
        let l = InputLimits::from_p0([2.4, 3.0, 5.5], 0.0, 6.0);
        assert_eq!(l.dp_max_bar, [2.4, 3.0, 0.5]);
        assert_eq!(l.clamp(0, 10.0), 2.4);
        assert_eq!(l.clamp(1, -10.0), -3.0);
        assert_eq!(l.clamp(2, 0.25), 0.25);
        assert_eq!(l.clamp(0, f64::NAN), 0.0);
        assert_eq!(l.clamp(0, f64::INFINITY), 0.0);
    }

    #[test]
    fn bounds_reject_non_finite_and_non_positive() {
        assert!(Bounds::PAPER.validate().is_ok());
        let mut b = Bounds::PAPER;
        b.theta_max_deg[1] = f64::NAN;
        assert!(b.validate().unwrap_err().contains("AA"));
        let mut b = Bounds::PAPER;
        b.theta_v_max_deg_s[2] = 0.0;
        assert!(b.validate().unwrap_err().contains("PS"));
    }

    #[test]
    fn constrained_quantity_follows_target() {
        let y = Measurement {
            theta_deg: [3.0, 0.0, 0.0],
            omega_deg_s: [1.0, 0.0, 0.0],
        };
        let r = Reference {
            theta_deg: [2.0, 0.0, 0.0],
            omega_deg_s: [4.0, 0.0, 0.0],
            accel_deg_s2: [0.0; 3],
        };
        assert_eq!(Bounds::PAPER.constrained(0, &y, &r), (1.0, -3.0));
        let s = Bounds {
            target: BoundTarget::State,
            ..Bounds::PAPER
        };
        assert_eq!(s.constrained(0, &y, &r), (3.0, 1.0));
    }
}
