//! The paper's controller: the DLFNN disturbance estimate (eqs 14-26, 44), the switching NTSMC
//! law (eqs 31-33, derivative erratum fixed) and the exponential constraint terms (eqs 27-30),
//! per joint, with input saturation.
//!
//! u = (1/M*)·[−D̂ + θ̈d − σ′(e1)·e2 − k1·sig^(α−1)(s) − k2·sig^β(s) − k3·tanh(s) − s·(F_p + F_v)]
//! with D̂ = M*·Y4 (the network estimates the disturbance in input units, bar).

use crate::constraint::exp_term;
use crate::dlfnn::{Dlfnn, DlfnnParams, MF, OuterLoop, paper_centres};
use crate::joint::{Command, Controller, JOINTS, LoopSetup, Measurement, PerJoint, Reference};
use crate::ntsmc::{ReachingGains, SurfaceParams};
use serde::{Deserialize, Serialize};

/// All parameters of DLFNN-NTSMC.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DlfnnNtsmcParams {
    /// The sliding surface (shared by the joints).
    pub surface: SurfaceParams,
    /// k1 per joint.
    pub k1: PerJoint<f64>,
    /// k2 per joint.
    pub k2: PerJoint<f64>,
    /// k3 per joint.
    pub k3: PerJoint<f64>,
    /// k_p of the angle constraint term F_p (eq 27).
    pub kp: f64,
    /// k_v of the rate constraint term F_v (eq 28).
    pub kv: f64,
    /// The network.
    pub dlfnn: DlfnnParams,
    /// Angle membership centres per joint (deg).
    pub centres_theta_deg: PerJoint<[f64; MF]>,
    /// Rate membership centres per joint (deg/s).
    pub centres_omega_deg_s: PerJoint<[f64; MF]>,
}

impl DlfnnNtsmcParams {
    /// The paper's Group 1 parameters, in the paper's (unknown) plant units. Where the paper
    /// gives two diagonal values, FE takes the first and AA the second; PS takes AA's.
    pub fn paper() -> Self {
        DlfnnNtsmcParams {
            surface: SurfaceParams::PAPER,
            k1: [2.8e-2, 1e-2, 1e-2],
            k2: [1e-3; JOINTS],
            k3: [1e-2; JOINTS],
            kp: 1e-2,
            kv: 1e-2,
            dlfnn: DlfnnParams::PAPER,
            centres_theta_deg: [paper_centres(20.0); JOINTS],
            centres_omega_deg_s: [
                paper_centres(15.0),
                paper_centres(20.0),
                paper_centres(20.0),
            ],
        }
    }

    /// Check every parameter; the message names the field. Besides ranges (finite, 1 < α < 2,
    /// β > 1, gains > 0), the surface must satisfy eq 35 to [`crate::gains::GAIN_CHECK_TOL`]:
    /// â is not free, and a file with a stale â is refused with the residual rather than
    /// run with a jump in s.
    pub fn validate(&self) -> Result<(), String> {
        let s = &self.surface;
        let pos = |v: f64, name: &str| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!(
                    "dlfnn-ntsmc: {name} must be finite and > 0, got {v}"
                ))
            }
        };
        let nonneg = |v: f64, name: &str| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(format!(
                    "dlfnn-ntsmc: {name} must be finite and >= 0, got {v}"
                ))
            }
        };
        if !(s.alpha > 1.0 && s.alpha < 2.0) {
            return Err(format!(
                "dlfnn-ntsmc: surface.alpha must be in (1, 2), got {}",
                s.alpha
            ));
        }
        if !(s.beta.is_finite() && s.beta > 1.0) {
            return Err(format!(
                "dlfnn-ntsmc: surface.beta must be > 1, got {}",
                s.beta
            ));
        }
        pos(s.a, "surface.a")?;
        pos(s.b, "surface.b")?;
        pos(s.a_hat, "surface.a_hat")?;
        pos(s.b_hat, "surface.b_hat")?;
        pos(s.l_deg, "surface.l_deg")?;
        // Eq 35 (s continuous at |e1| = l): a file whose â does not follow from a, b, b̂, α,
        // β, l puts a jump into s at every crossing of l (4.58 °/s for the default's α moved to
        // 1.0000000001 with its â kept).
        crate::gains::require_continuity(s)?;
        for j in crate::joint::Joint::ALL {
            let i = j.index();
            for (v, name) in [(self.k1[i], "k1"), (self.k2[i], "k2"), (self.k3[i], "k3")] {
                pos(v, &format!("{name} for {}", j.name()))?;
            }
        }
        nonneg(self.kp, "kp")?;
        nonneg(self.kv, "kv")?;
        let d = &self.dlfnn;
        pos(d.width_theta_deg, "dlfnn.width_theta_deg")?;
        pos(d.width_omega_deg_s, "dlfnn.width_omega_deg_s")?;
        nonneg(d.eta_f, "dlfnn.eta_f")?;
        nonneg(d.eta_r1, "dlfnn.eta_r1")?;
        nonneg(d.eta_r2, "dlfnn.eta_r2")?;
        nonneg(d.eta_w, "dlfnn.eta_w")?;
        nonneg(d.leak_per_s, "dlfnn.leak_per_s")?;
        for (v, name) in [
            (d.w_init, "dlfnn.w_init"),
            (d.feedback_init, "dlfnn.feedback_init"),
            (d.y4_init_bar, "dlfnn.y4_init_bar"),
        ] {
            if !v.is_finite() {
                return Err(format!("dlfnn-ntsmc: {name} must be finite, got {v}"));
            }
        }
        let all_finite = self
            .centres_theta_deg
            .iter()
            .chain(&self.centres_omega_deg_s)
            .flatten()
            .all(|c| c.is_finite());
        if !all_finite {
            return Err("dlfnn-ntsmc: centres must be finite".into());
        }
        Ok(())
    }
}

impl DlfnnNtsmcParams {
    /// The hand-reasoned starting point of the tuning procedure (docs/tuning.md). The paper's
    /// structure, centres and α, β, l; a surface slope near 25 1/s and reaching gains of the same
    /// size as the baselines' (our plant is heavily damped: the estimator does the work, as
    /// integral action); wider memberships than the paper's 10 (with 10, ∂D̂/∂θ̇ is steep enough
    /// to close a fast velocity loop through the network and oscillate behind the valve delay).
    pub fn tuning_start() -> Self {
        let paper = Self::paper();
        let mut surface = SurfaceParams {
            a: 8.0,
            b: 8.0,
            a_hat: 0.0,
            b_hat: 4.0,
            ..paper.surface
        };
        surface.a_hat = surface.continuous_a_hat();
        DlfnnNtsmcParams {
            surface,
            k1: [20.0; JOINTS],
            k2: [20.0; JOINTS],
            k3: [20.0; JOINTS],
            kp: 0.01,
            kv: 0.01,
            dlfnn: DlfnnParams {
                outer_loop: OuterLoop::Additive,
                width_theta_deg: 40.0,
                width_omega_deg_s: 40.0,
                eta_f: 1e-4,
                eta_r1: 1e-4,
                eta_r2: 1e-4,
                eta_w: 0.01,
                w_init: 0.0,
                y4_init_bar: 0.0,
                clamp_inputs: true,
                ..paper.dlfnn
            },
            ..paper
        }
    }
}

impl Default for DlfnnNtsmcParams {
    /// The tuned defaults: `carpal tune --controller dlfnn-ntsmc --budget 1000` (search seed 1)
    /// from [`DlfnnNtsmcParams::tuning_start`], docs/tuning.md. â follows eq 35.
    fn default() -> Self {
        let start = Self::tuning_start();
        let mut surface = SurfaceParams {
            a: 11.892163586292595,
            b: 3.8333068398094734,
            b_hat: 1.8613651761345582,
            alpha: 1.3859964372737914,
            beta: 1.1319843301662054,
            l_deg: 0.28330722296813776,
            ..start.surface
        };
        surface.a_hat = surface.continuous_a_hat();
        DlfnnNtsmcParams {
            surface,
            k1: [6.326132823206462; JOINTS],
            k2: [51.89314600896258; JOINTS],
            k3: [18.875806328211812; JOINTS],
            kp: 0.07487894048400312,
            kv: 0.006831433350005005,
            dlfnn: DlfnnParams {
                width_theta_deg: 27.756760519798245,
                width_omega_deg_s: 60.935988402515726,
                eta_f: 3.488221173203228e-05,
                eta_r1: 3.972314526382583e-05,
                eta_r2: 3.972314526382583e-05,
                eta_w: 0.0034537492392215964,
                ..start.dlfnn
            },
            ..start
        }
    }
}

/// The DLFNN-NTSMC controller for the three joints.
#[derive(Clone, Debug)]
pub struct DlfnnNtsmc {
    p: DlfnnNtsmcParams,
    setup: LoopSetup,
    nets: [Dlfnn; JOINTS],
}

impl DlfnnNtsmc {
    /// A controller with fresh networks.
    pub fn new(p: DlfnnNtsmcParams, setup: LoopSetup) -> Self {
        let nets = std::array::from_fn(|j| {
            Dlfnn::new(p.dlfnn, p.centres_theta_deg[j], p.centres_omega_deg_s[j])
        });
        DlfnnNtsmc { p, setup, nets }
    }

    /// The parameters.
    pub fn params(&self) -> &DlfnnNtsmcParams {
        &self.p
    }
}

impl Controller for DlfnnNtsmc {
    fn step(&mut self, y: &Measurement, r: &Reference) -> Command {
        let mut out = Command::default();
        let sp = &self.p.surface;
        let b = &self.setup.bounds;
        for j in 0..JOINTS {
            let ms = self.setup.m_star_deg_s2_per_bar[j];
            let e1 = y.theta_deg[j] - r.theta_deg[j];
            let e2 = y.omega_deg_s[j] - r.omega_deg_s[j];
            let y4 = self.nets[j].forward([y.theta_deg[j], y.omega_deg_s[j]]);
            let (sigma, slope) = sp.sigma_and_slope(e1);
            let s = e2 + sigma;
            let (xp, xv) = b.constrained(j, y, r);
            let fp = exp_term(self.p.kp, xp, b.theta_max_deg[j]);
            let fv = exp_term(self.p.kv, xv, b.theta_v_max_deg_s[j]);
            let reach = ReachingGains {
                k1: self.p.k1[j],
                k2: self.p.k2[j],
                k3: self.p.k3[j],
            }
            .term(s, sp.alpha, sp.beta);
            let rhs = r.accel_deg_s2[j] - slope * e2 - reach - s * (fp.value + fv.value);
            let u = -y4 + rhs / ms;
            let dp_max = self.setup.limits.dp_max_bar[j];
            out.dp_bar[j] = self.setup.limits.clamp(j, u);
            out.d_hat_deg_s2[j] = ms * y4;
            out.s_deg_s[j] = s;
            out.constraint_hit[j] = fp.at_bound || fv.at_bound;
            // Conditional anti-windup (ours, as in the baselines): while u is saturated, do not
            // learn in the direction that pushes u further into saturation. A larger Y4 lowers
            // u, and the law raises Y4 when s > 0.
            let winding = (u > dp_max && s < 0.0) || (u < -dp_max && s > 0.0);
            let s_learn = if s.is_finite() && !winding { s } else { 0.0 };
            self.nets[j].adapt(s_learn, self.setup.dt_s);
        }
        out
    }

    fn reset(&mut self) {
        for n in &mut self.nets {
            n.reset();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::joint::{Bounds, InputLimits};

    fn setup() -> LoopSetup {
        LoopSetup {
            dt_s: 1e-3,
            m_star_deg_s2_per_bar: [11_690.0, 11_690.0, 23_380.0],
            limits: InputLimits::from_p0([2.4, 3.0, 3.0], 0.0, 6.0),
            bounds: Bounds::PAPER,
        }
    }

    #[test]
    fn the_law_is_eq_33_with_the_corrected_derivative() {
        // No learning and zero weights: D̂ = 0, so u is the NTSMC law alone.
        let mut p = DlfnnNtsmcParams::default();
        p.dlfnn.w_init = 0.0;
        p.dlfnn.eta_w = 0.0;
        p.dlfnn.eta_f = 0.0;
        p.dlfnn.eta_r1 = 0.0;
        p.dlfnn.eta_r2 = 0.0;
        let mut c = DlfnnNtsmc::new(p.clone(), setup());
        let y = Measurement {
            theta_deg: [-1.3, 0.1, 0.0],
            omega_deg_s: [2.0, -0.5, 0.0],
        };
        let r = Reference {
            theta_deg: [-0.4, 0.15, 0.0],
            omega_deg_s: [1.0, 0.2, 0.0],
            accel_deg_s2: [30.0, -5.0, 0.0],
        };
        let out = c.step(&y, &r);
        let sp = &p.surface;
        for j in 0..2 {
            let (e1, e2) = (
                y.theta_deg[j] - r.theta_deg[j],
                y.omega_deg_s[j] - r.omega_deg_s[j],
            );
            let s = sp.s(e1, e2);
            let fp = crate::constraint::exp_term(p.kp, e1, 5.0).value;
            let fv = crate::constraint::exp_term(p.kv, e2, 10.0).value;
            let reach = p.k1[j] * crate::ntsmc::sig(s, sp.alpha - 1.0)
                + p.k2[j] * crate::ntsmc::sig(s, sp.beta)
                + p.k3[j] * s.tanh();
            let u = (r.accel_deg_s2[j] - sp.dsigma_de1(e1) * e2 - reach - s * (fp + fv))
                / setup().m_star_deg_s2_per_bar[j];
            assert!(
                (out.dp_bar[j] - u).abs() < 1e-12,
                "joint {j}: {} vs {u}",
                out.dp_bar[j]
            );
            assert!((out.s_deg_s[j] - s).abs() < 1e-12);
            assert_eq!(out.d_hat_deg_s2[j], 0.0);
        }
        // FE is on the outer branch (|e1| = 0.9 > l), AA on the inner one (|e1| = 0.05).
        assert!((y.theta_deg[0] - r.theta_deg[0]).abs() > sp.l_deg);
        assert!((y.theta_deg[1] - r.theta_deg[1]).abs() < sp.l_deg);
    }

    #[test]
    fn validate_holds_the_surface_to_eq_35() {
        assert_eq!(DlfnnNtsmcParams::paper().validate(), Ok(()));
        assert_eq!(DlfnnNtsmcParams::default().validate(), Ok(()));
        assert_eq!(DlfnnNtsmcParams::tuning_start().validate(), Ok(()));
        // α nudged inside (1, 2) with the default's â kept: s jumps by 4.58 °/s at |e1| = l.
        let mut p = DlfnnNtsmcParams::default();
        p.surface.alpha = 1.0000000001;
        let msg = p.validate().unwrap_err();
        assert!(msg.starts_with("dlfnn-ntsmc: surface.a_hat = "), "{msg}");
        assert!(
            msg.contains("breaks eq 35") && msg.contains("residual +4.58"),
            "{msg}"
        );
        // The â the message offers makes the file valid.
        let offered: f64 = msg.rsplit("a_hat = ").next().unwrap().parse().unwrap();
        p.surface.a_hat = offered;
        assert_eq!(p.validate(), Ok(()));
        // Non-finite or negative values are refused by name first.
        for (edit, field) in [
            (
                (|p: &mut DlfnnNtsmcParams| p.surface.b = f64::NAN) as fn(&mut _),
                "surface.b",
            ),
            (|p| p.surface.l_deg = f64::INFINITY, "surface.l_deg"),
            (|p| p.k3[2] = -1.0, "k3 for PS"),
            (|p| p.kp = f64::NAN, "kp"),
            (|p| p.dlfnn.eta_w = -1.0, "dlfnn.eta_w"),
            (|p| p.dlfnn.y4_init_bar = f64::INFINITY, "dlfnn.y4_init_bar"),
            (|p| p.centres_omega_deg_s[1][3] = f64::NAN, "centres"),
        ] {
            let mut p = DlfnnNtsmcParams::default();
            edit(&mut p);
            let msg = p.validate().unwrap_err();
            assert!(msg.starts_with(&format!("dlfnn-ntsmc: {field}")), "{msg}");
        }
    }

    #[test]
    fn saturation_does_not_wind_the_estimate_up() {
        // An unreachable reference holds u at its limit; the estimate must stay where it was
        // (without the anti-windup rule D̂ reaches about −1.4e7 °/s² here).
        let mut c = DlfnnNtsmc::new(DlfnnNtsmcParams::default(), setup());
        let y = Measurement::default();
        let r = Reference {
            theta_deg: [40.0, -40.0, 0.0],
            ..Reference::default()
        };
        let mut last = Command::default();
        for _ in 0..20_000 {
            last = c.step(&y, &r);
        }
        assert_eq!(last.dp_bar[0], 2.4);
        assert_eq!(last.dp_bar[1], -3.0);
        for j in 0..2 {
            assert!(
                last.d_hat_deg_s2[j].abs() < 1e-9,
                "joint {j}: D̂ = {}",
                last.d_hat_deg_s2[j]
            );
        }
    }

    #[test]
    fn a_non_finite_sample_commands_nothing_and_the_controller_recovers() {
        let mut c = DlfnnNtsmc::new(DlfnnNtsmcParams::default(), setup());
        let r = Reference::default();
        let bad = Measurement {
            theta_deg: [f64::NAN, 0.0, 0.0],
            omega_deg_s: [0.0, f64::INFINITY, 0.0],
        };
        let out = c.step(&bad, &r);
        assert_eq!(out.dp_bar[0], 0.0);
        assert_eq!(out.dp_bar[1], 0.0);
        let good = Measurement {
            theta_deg: [0.5, -0.5, 0.0],
            omega_deg_s: [0.0; 3],
        };
        for _ in 0..10 {
            let out = c.step(&good, &r);
            assert!(out.dp_bar.iter().all(|u| u.is_finite()));
            assert!(out.d_hat_deg_s2.iter().all(|d| d.is_finite()));
        }
    }
}
