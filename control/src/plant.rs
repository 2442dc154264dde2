//! The simulated robot: three antagonistic pneumatic-muscle joints (paper eqs 1-11) with the
//! non-idealities the paper lumps into d0: valve transport delay and pressure lag, pressure
//! limits, hysteresis (a Prandtl–Ishlinskii operator on pressure), creep, FE–AA coupling, the
//! patient's passive wrist (and optional spasticity), the external disturbance d_L and an IMU.
//!
//! Units: the public interface speaks deg, deg/s, bar and s; the state is integrated in SI
//! (rad, rad/s, m, N, N·m). Coefficients and their sources: docs/plant.md.
//!
//! Per joint and muscle (a agonist, b antagonist), with contraction x and pressure P:
//! F_total = F(P) − B(P)·ẋ − K(P)·x (eqs 2-4, tension only), x_a,b = x0 ± r·sin θ (hinge) or
//! x0 ± r·θ (pulley) (eq 7), T = (F_a − F_b)·r·cos θ (hinge) or ·r (pulley) (eq 5), and
//! J·θ̈ = T − m·g·l·sin θ + T_patient + T_coupling + T_stop (eq 8). The valves receive
//! P_a = P0 + (u − d_L), P_b = P0 − (u − d_L) (eqs 1, 10: d_L enters in input units).

use crate::joint::{JOINTS, Measurement, PerJoint};
use rand_chacha::ChaCha8Rng;
use rand_core::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

const DEG: f64 = std::f64::consts::PI / 180.0;
/// Longest valve transport delay the fixed delay line holds (steps).
pub const MAX_DELAY_STEPS: usize = 256;
/// Longest IMU latency the fixed sample line holds (steps).
pub const MAX_IMU_LATENCY_STEPS: usize = 64;
/// Number of play operators in the hysteresis model.
pub const PLAYS: usize = 3;

/// Three-element muscle model (eq 3) of one Festo DMSP-5-100N, linear in pressure.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MuscleParams {
    /// F0 (N).
    pub f0_n: f64,
    /// F1 (N/bar).
    pub f1_n_per_bar: f64,
    /// K0 (N/mm).
    pub k0_n_per_mm: f64,
    /// K1 (N/mm per bar).
    pub k1_n_per_mm_bar: f64,
    /// Damping while contracting, as a multiple of K(P): B = ratio·K(P) (s).
    pub b_contract_ratio_s: f64,
    /// Damping while relaxing relative to contracting (< 1: less damping when relaxing).
    pub b_relax_factor: f64,
    /// Pre-contraction x0 at θ = 0 (mm).
    pub x0_mm: f64,
}

/// One joint: geometry, inertia, the patient's wrist and the nominal pressure.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointParams {
    /// Pulley radius or half the hinge length r (m).
    pub r_m: f64,
    /// True for the pulley (PS), false for a hinge (FE, AA).
    pub pulley: bool,
    /// Moment of inertia J (kg·m²).
    pub inertia_kg_m2: f64,
    /// m·g·l (N·m).
    pub mgl_nm: f64,
    /// Nominal pressure P0 (bar).
    pub p0_bar: f64,
    /// Patient's passive wrist stiffness (N·m/rad).
    pub patient_k_nm_per_rad: f64,
    /// Patient's passive wrist damping (N·m·s/rad).
    pub patient_c_nms_per_rad: f64,
    /// Spasticity: extra damping above the velocity threshold (N·m·s/rad), 0 = off.
    pub spasticity_c_nms_per_rad: f64,
    /// Spasticity velocity threshold (deg/s).
    pub spasticity_threshold_deg_s: f64,
    /// Mechanical end stops at ±this angle (deg).
    pub stop_deg: f64,
}

/// Proportional valves and the pneumatic line (both muscles of every joint).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValveParams {
    /// Transport delay (s), whole sampling periods.
    pub delay_s: f64,
    /// First-order pressure time constant (s); 0 = instantaneous.
    pub tau_s: f64,
    /// Working range of the valves (bar).
    pub p_min_bar: f64,
    /// Working range of the valves (bar).
    pub p_max_bar: f64,
}

/// Prandtl–Ishlinskii hysteresis on each muscle's pressure: P_eff = γ0·P + Σ γi·play_ri(P).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HysteresisParams {
    /// Weight of the linear (hysteresis-free) part γ0; γ0 + Σγi = 1.
    pub linear_weight: f64,
    /// Play weights γi.
    pub play_weights: [f64; PLAYS],
    /// Play half-widths ri (bar).
    pub play_half_width_bar: [f64; PLAYS],
    /// Asymmetry a of the loop, in [0, 1): each play lags a rising pressure by ri·(1 + a) and
    /// a falling one by ri·(1 − a), so the ascending and descending branches differ (0 =
    /// symmetric, the Prandtl–Ishlinskii operator).
    #[serde(default)]
    pub asymmetry: f64,
    /// Rate dependence g (s/bar): every half-width is scaled by 1 + g·|dP/dt| with dP/dt in
    /// bar/s, so faster pressure changes open wider loops (0 = rate-independent).
    #[serde(default)]
    pub rate_gain_s_per_bar: f64,
}

/// The compressed-air supply sags while the muscles fill: every bar of pressure rise in any
/// muscle lowers the valves' upper limit by `sag_bar_per_bar` bar, recovering with
/// `recovery_tau_s`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SupplySagParams {
    /// Supply drop per bar of summed pressure rise (bar/bar).
    pub sag_bar_per_bar: f64,
    /// Time constant of the supply's recovery (s).
    pub recovery_tau_s: f64,
    /// Largest drop (bar).
    pub max_sag_bar: f64,
}

/// Slow creep and drift of the contractile force: F(P)·(1 − amp·(1 − e^(−t/τ))).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CreepParams {
    /// Relative force loss reached after long operation.
    pub amplitude: f64,
    /// Time constant (s).
    pub tau_s: f64,
}

/// The inertial measurement unit on the hand.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuParams {
    /// Update period (s); between updates the last sample is held.
    pub period_s: f64,
    /// Latency from motion to the sample being available (s).
    pub latency_s: f64,
    /// Angle resolution (deg); 0 = none.
    pub angle_quantum_deg: f64,
    /// Angle noise standard deviation (deg).
    pub angle_noise_deg: f64,
    /// Rate resolution (deg/s); 0 = none.
    pub rate_quantum_deg_s: f64,
    /// Rate noise standard deviation (deg/s).
    pub rate_noise_deg_s: f64,
}

/// Everything that defines the simulated robot.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantParams {
    /// Muscle coefficients (all six muscles alike).
    pub muscle: MuscleParams,
    /// FE, AA, PS.
    pub joints: PerJoint<JointParams>,
    /// Valves and lines.
    pub valve: ValveParams,
    /// Pressure hysteresis; `None` = none.
    pub hysteresis: Option<HysteresisParams>,
    /// Creep; `None` = none.
    pub creep: Option<CreepParams>,
    /// FE–AA coupling: each of the two receives this fraction of the other's muscle torque.
    pub coupling_fe_aa: f64,
    /// The IMU.
    pub imu: ImuParams,
    /// Sampling period of the loop (s).
    pub dt_s: f64,
    /// Integration sub-steps per sampling period.
    pub substeps: u32,
    /// Supply-pressure sag; `None` = an ideal supply.
    #[serde(default)]
    pub supply_sag: Option<SupplySagParams>,
    /// The calibration error of the controllers' input gain per joint: they are given
    /// M*·(1 + error) instead of the plant's M* (0 = a perfect calibration).
    #[serde(default)]
    pub m_star_calibration_error: PerJoint<f64>,
}

/// Named plant presets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// The muscle model alone: no delay, lag, hysteresis, creep, coupling, patient or sensor
    /// error.
    Ideal,
    /// The plausible Festo DMSP-5 wrist with every non-ideality at its nominal size.
    Nominal,
    /// The wrist as a clinic would meet it: wider, asymmetric and rate-dependent hysteresis,
    /// a 25 ms valve dead time, supply sag, slow force drift and a mis-calibrated M*.
    Clinical,
}

impl Preset {
    /// The preset's name.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Ideal => "ideal",
            Preset::Nominal => "nominal",
            Preset::Clinical => "clinical",
        }
    }

    /// Every preset.
    pub const ALL: [Preset; 3] = [Preset::Ideal, Preset::Nominal, Preset::Clinical];

    /// Parse a preset's name.
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == s)
    }

    /// The preset's parameters.
    pub fn params(self) -> PlantParams {
        match self {
            Preset::Ideal => PlantParams::ideal(),
            Preset::Nominal => PlantParams::nominal(),
            Preset::Clinical => PlantParams::clinical(),
        }
    }
}

impl PlantParams {
    /// The nominal wrist (docs/plant.md gives the source of every number).
    pub fn nominal() -> Self {
        let hinge = |p0_bar| JointParams {
            r_m: 0.02,
            pulley: false,
            inertia_kg_m2: 3.0e-3,
            mgl_nm: 0.3,
            p0_bar,
            patient_k_nm_per_rad: 0.5,
            patient_c_nms_per_rad: 0.02,
            spasticity_c_nms_per_rad: 0.0,
            spasticity_threshold_deg_s: 30.0,
            stop_deg: 45.0,
        };
        let ps = JointParams {
            pulley: true,
            inertia_kg_m2: 1.5e-3,
            mgl_nm: 0.0,
            stop_deg: 60.0,
            ..hinge(3.0)
        };
        PlantParams {
            muscle: MuscleParams {
                f0_n: 0.0,
                f1_n_per_bar: 23.3,
                k0_n_per_mm: 1.0,
                k1_n_per_mm_bar: 1.0,
                b_contract_ratio_s: 0.12,
                b_relax_factor: 0.55,
                x0_mm: 8.0,
            },
            joints: [hinge(2.4), hinge(3.0), ps],
            valve: ValveParams {
                delay_s: 0.010,
                tau_s: 0.040,
                p_min_bar: 0.0,
                p_max_bar: 6.0,
            },
            hysteresis: Some(HysteresisParams {
                linear_weight: 0.4,
                play_weights: [0.2, 0.2, 0.2],
                play_half_width_bar: [0.15, 0.3, 0.45],
                asymmetry: 0.0,
                rate_gain_s_per_bar: 0.0,
            }),
            creep: Some(CreepParams {
                amplitude: 0.03,
                tau_s: 30.0,
            }),
            coupling_fe_aa: 0.07,
            imu: ImuParams {
                period_s: 0.002,
                latency_s: 0.002,
                angle_quantum_deg: 0.1,
                angle_noise_deg: 0.03,
                rate_quantum_deg_s: 0.1,
                rate_noise_deg_s: 0.2,
            },
            dt_s: 0.001,
            substeps: 2,
            supply_sag: None,
            m_star_calibration_error: [0.0; JOINTS],
        }
    }

    /// The nominal wrist with the non-idealities at the size published for small pneumatic
    /// muscles and clinical rigs (docs/plant.md, "The clinical preset").
    pub fn clinical() -> Self {
        let mut p = Self::nominal();
        p.valve.delay_s = 0.025;
        p.hysteresis = Some(HysteresisParams {
            linear_weight: 0.3,
            play_weights: [0.2, 0.25, 0.25],
            play_half_width_bar: [0.2, 0.4, 0.6],
            asymmetry: 0.3,
            rate_gain_s_per_bar: 0.05,
        });
        p.creep = Some(CreepParams {
            amplitude: 0.08,
            tau_s: 600.0,
        });
        p.supply_sag = Some(SupplySagParams {
            sag_bar_per_bar: 0.05,
            recovery_tau_s: 1.0,
            max_sag_bar: 1.0,
        });
        p.m_star_calibration_error = [0.15, -0.1, 0.1];
        p
    }

    /// The muscle model alone, with a perfect sensor sampled every period.
    pub fn ideal() -> Self {
        let mut p = Self::nominal();
        for j in &mut p.joints {
            j.patient_k_nm_per_rad = 0.0;
            j.patient_c_nms_per_rad = 0.0;
        }
        p.valve.delay_s = 0.0;
        p.valve.tau_s = 0.0;
        p.hysteresis = None;
        p.creep = None;
        p.coupling_fe_aa = 0.0;
        p.imu = ImuParams {
            period_s: p.dt_s,
            latency_s: 0.0,
            angle_quantum_deg: 0.0,
            angle_noise_deg: 0.0,
            rate_quantum_deg_s: 0.0,
            rate_noise_deg_s: 0.0,
        };
        p
    }

    /// ρ1 of eq 9 at θ = 0, θ̇ = 0 (N·m/bar): the torque per bar of ΔP.
    pub fn rho1_nm_per_bar(&self, j: usize) -> f64 {
        let m = &self.muscle;
        let r = self.joints[j].r_m;
        2.0 * r * (m.f1_n_per_bar - m.k1_n_per_mm_bar * 1e3 * m.x0_mm * 1e-3)
    }

    /// The nominal input gain M* = ρ1/J per joint (deg/s² per bar), the calibration a
    /// controller uses (paper eq 11).
    pub fn m_star_deg_s2_per_bar(&self) -> PerJoint<f64> {
        std::array::from_fn(|j| self.rho1_nm_per_bar(j) / self.joints[j].inertia_kg_m2 / DEG)
    }

    /// The input gain the controllers are given (deg/s² per bar): M* with the calibration
    /// error of [`PlantParams::m_star_calibration_error`].
    pub fn calibrated_m_star_deg_s2_per_bar(&self) -> PerJoint<f64> {
        let m = self.m_star_deg_s2_per_bar();
        std::array::from_fn(|j| m[j] * (1.0 + self.m_star_calibration_error[j]))
    }

    /// A copy without the built-in patient terms (passive wrist, spasticity), for runs where
    /// a [`crate::patient::Patient`] supplies the patient's torques instead.
    pub fn without_builtin_patient(&self) -> Self {
        let mut p = *self;
        for j in &mut p.joints {
            j.patient_k_nm_per_rad = 0.0;
            j.patient_c_nms_per_rad = 0.0;
            j.spasticity_c_nms_per_rad = 0.0;
        }
        p
    }

    /// Nominal pressures P0 (bar).
    pub fn p0_bar(&self) -> PerJoint<f64> {
        self.joints.map(|j| j.p0_bar)
    }

    /// The net torque of joint `j`'s muscle pair (N·m, positive toward +θ) at θ (deg) and θ̇
    /// (deg/s) with the muscles at pressures `pa_bar`, `pb_bar` (agonist, antagonist): eqs 2-7
    /// as [`Plant::step`] computes them, without hysteresis, creep or coupling. Gravity
    /// (`mgl_nm·sin θ`) is not in it.
    pub fn muscle_torque_nm(
        &self,
        j: usize,
        theta_deg: f64,
        omega_deg_s: f64,
        pa_bar: f64,
        pb_bar: f64,
    ) -> f64 {
        let th = theta_deg * DEG;
        let (m, jp) = (&self.muscle, &self.joints[j]);
        pair_torque(
            m,
            jp,
            th.sin_cos(),
            th,
            omega_deg_s * DEG,
            pa_bar,
            pb_bar,
            1.0,
        )
    }

    /// The largest static torque (N·m) joint `j` can apply at θ (deg) toward +θ (`toward_max`)
    /// or −θ, signed: the muscle torque at the saturated command ΔP = ±dp_max (both muscles in
    /// the valve range) with the hysteresis a held command leaves, less gravity. Negative where even full pressure cannot hold the joint
    /// there unaided; the static equilibrium of a stalled stroke is where it meets the
    /// patient's torque.
    pub fn torque_capacity_nm(&self, j: usize, theta_deg: f64, toward_max: bool) -> f64 {
        let p0 = self.joints[j].p0_bar;
        let lim = crate::joint::InputLimits::from_p0(
            self.p0_bar(),
            self.valve.p_min_bar,
            self.valve.p_max_bar,
        );
        let du = if toward_max { 1.0 } else { -1.0 } * lim.dp_max_bar[j];
        // Held there after the approach, the rising muscle's effective pressure lags by
        // Σγi·ri·(1 + a) and the falling one's by Σγi·ri·(1 − a) (the plays at their edges).
        let (rise, fall) = self.hysteresis.map_or((0.0, 0.0), |h| {
            let sum: f64 = (0..PLAYS)
                .map(|i| h.play_weights[i] * h.play_half_width_bar[i])
                .sum();
            (sum * (1.0 + h.asymmetry), sum * (1.0 - h.asymmetry))
        });
        let (pa, pb) = if toward_max {
            (p0 + du - rise, p0 - du + fall)
        } else {
            (p0 + du + fall, p0 - du - rise)
        };
        let t = self.muscle_torque_nm(j, theta_deg, 0.0, pa, pb)
            - self.joints[j].mgl_nm * (theta_deg * DEG).sin();
        if toward_max { t } else { -t }
    }

    /// Check every field for physical sense; the message is one line and names the field
    /// ("plant: valve.p_min_bar must be finite, got NaN"). A plant that passes cannot make
    /// [`Plant::new`] or [`Plant::step`] panic, hang or allocate, and keeps its state finite
    /// for finite commands: every value is finite, the ranges are
    ///
    /// - `dt_s` in [[`DT_MIN_S`], [`DT_MAX_S`]] s, `substeps` in 1..=[`MAX_SUBSTEPS`];
    /// - muscle: F1 > 0, F0, K0, K1, the damping ratio, the relax factor and x0 ≥ 0, and
    ///   F1 > K1·x0 (else ρ1 and M* ≤ 0: more pressure would turn the joint the wrong way);
    /// - per joint: r, J, stop in (0, 180] deg > 0; m·g·l, the patient's stiffness and damping,
    ///   the spasticity damping and threshold ≥ 0; P0 strictly inside the valve range;
    /// - valve: p_min ≥ 0, p_max > p_min, delay and τ ≥ 0, delay < [`MAX_DELAY_STEPS`] periods;
    /// - hysteresis (when present): every weight in [0, 1], γ0 + Σγi = 1 within
    ///   [`HYSTERESIS_WEIGHT_TOL`], every half-width ≥ 0;
    /// - creep (when present): amplitude in [0, 1], τ > 0;
    /// - coupling in [0, 1);
    /// - IMU: period in [dt_s, 1] s, latency ≥ 0 and < [`MAX_IMU_LATENCY_STEPS`] periods,
    ///   quanta and noise ≥ 0.
    pub fn validate(&self) -> Result<(), String> {
        check(
            "dt_s",
            self.dt_s,
            (DT_MIN_S..=DT_MAX_S).contains(&self.dt_s),
            &format!("in [{DT_MIN_S}, {DT_MAX_S}] s"),
        )?;
        if !(1..=MAX_SUBSTEPS).contains(&self.substeps) {
            return Err(format!(
                "plant: substeps must be in 1..={MAX_SUBSTEPS}, got {}",
                self.substeps
            ));
        }
        self.validate_muscle()?;
        let v = &self.valve;
        nonneg("valve.p_min_bar", v.p_min_bar)?;
        check(
            "valve.p_max_bar",
            v.p_max_bar,
            v.p_max_bar > v.p_min_bar,
            &format!("> valve.p_min_bar ({})", v.p_min_bar),
        )?;
        nonneg("valve.delay_s", v.delay_s)?;
        periods_below("valve.delay_s", v.delay_s, self.dt_s, MAX_DELAY_STEPS)?;
        nonneg("valve.tau_s", v.tau_s)?;
        for (j, jp) in self.joints.iter().enumerate() {
            self.validate_joint(j, jp)?;
        }
        if let Some(h) = &self.hysteresis {
            validate_hysteresis(h)?;
        }
        if let Some(c) = &self.creep {
            unit("creep.amplitude", c.amplitude)?;
            pos("creep.tau_s", c.tau_s)?;
        }
        check(
            "coupling_fe_aa",
            self.coupling_fe_aa,
            (0.0..1.0).contains(&self.coupling_fe_aa),
            "in [0, 1)",
        )?;
        let imu = &self.imu;
        // ideal() sets the period to dt_s exactly; a relative margin keeps a period written
        // as a decimal that rounds a hair below dt_s from being refused.
        check(
            "imu.period_s",
            imu.period_s,
            imu.period_s >= self.dt_s * (1.0 - 1e-9) && imu.period_s <= 1.0,
            &format!("in [dt_s ({}), 1] s", self.dt_s),
        )?;
        nonneg("imu.latency_s", imu.latency_s)?;
        periods_below(
            "imu.latency_s",
            imu.latency_s,
            self.dt_s,
            MAX_IMU_LATENCY_STEPS,
        )?;
        nonneg("imu.angle_quantum_deg", imu.angle_quantum_deg)?;
        nonneg("imu.angle_noise_deg", imu.angle_noise_deg)?;
        nonneg("imu.rate_quantum_deg_s", imu.rate_quantum_deg_s)?;
        nonneg("imu.rate_noise_deg_s", imu.rate_noise_deg_s)?;
        self.validate_clinical_terms()
    }

    /// The muscle part of [`PlantParams::validate`].
    fn validate_muscle(&self) -> Result<(), String> {
        let m = &self.muscle;
        nonneg("muscle.f0_n", m.f0_n)?;
        pos("muscle.f1_n_per_bar", m.f1_n_per_bar)?;
        nonneg("muscle.k0_n_per_mm", m.k0_n_per_mm)?;
        nonneg("muscle.k1_n_per_mm_bar", m.k1_n_per_mm_bar)?;
        nonneg("muscle.b_contract_ratio_s", m.b_contract_ratio_s)?;
        nonneg("muscle.b_relax_factor", m.b_relax_factor)?;
        nonneg("muscle.x0_mm", m.x0_mm)?;
        // ρ1 = 2r(F1 − K1·x0) > 0 (eq 9), in N/bar: F1 (N/bar) against K1 (N/mm/bar)·x0 (mm).
        if m.f1_n_per_bar <= m.k1_n_per_mm_bar * m.x0_mm {
            return Err(format!(
                "plant: muscle.x0_mm must be < muscle.f1_n_per_bar / muscle.k1_n_per_mm_bar = {} mm (else M* <= 0), got {}",
                m.f1_n_per_bar / m.k1_n_per_mm_bar,
                m.x0_mm
            ));
        }
        Ok(())
    }

    /// Joint `j`'s part of [`PlantParams::validate`] (after the valve's).
    fn validate_joint(&self, j: usize, jp: &JointParams) -> Result<(), String> {
        let name = |f: &str| format!("joints[{j}].{f}");
        pos(&name("r_m"), jp.r_m)?;
        pos(&name("inertia_kg_m2"), jp.inertia_kg_m2)?;
        nonneg(&name("mgl_nm"), jp.mgl_nm)?;
        let v = &self.valve;
        check(
            &name("p0_bar"),
            jp.p0_bar,
            jp.p0_bar > v.p_min_bar && jp.p0_bar < v.p_max_bar,
            &format!(
                "inside (valve.p_min_bar, valve.p_max_bar) = ({}, {})",
                v.p_min_bar, v.p_max_bar
            ),
        )?;
        nonneg(&name("patient_k_nm_per_rad"), jp.patient_k_nm_per_rad)?;
        nonneg(&name("patient_c_nms_per_rad"), jp.patient_c_nms_per_rad)?;
        nonneg(
            &name("spasticity_c_nms_per_rad"),
            jp.spasticity_c_nms_per_rad,
        )?;
        nonneg(
            &name("spasticity_threshold_deg_s"),
            jp.spasticity_threshold_deg_s,
        )?;
        check(
            &name("stop_deg"),
            jp.stop_deg,
            jp.stop_deg > 0.0 && jp.stop_deg <= 180.0,
            "in (0, 180] deg",
        )
    }

    /// The fields the `clinical` preset added: hysteresis shape, supply sag, calibration.
    fn validate_clinical_terms(&self) -> Result<(), String> {
        if let Some(h) = &self.hysteresis {
            if !(h.asymmetry.is_finite() && (0.0..1.0).contains(&h.asymmetry)) {
                return Err(format!(
                    "plant: hysteresis.asymmetry must be in [0, 1), got {}",
                    h.asymmetry
                ));
            }
            if !(h.rate_gain_s_per_bar.is_finite() && h.rate_gain_s_per_bar >= 0.0) {
                return Err(format!(
                    "plant: hysteresis.rate_gain_s_per_bar must be finite and >= 0, got {}",
                    h.rate_gain_s_per_bar
                ));
            }
        }
        if let Some(s) = &self.supply_sag {
            for (name, v) in [
                ("supply_sag.sag_bar_per_bar", s.sag_bar_per_bar),
                ("supply_sag.max_sag_bar", s.max_sag_bar),
            ] {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(format!("plant: {name} must be finite and >= 0, got {v}"));
                }
            }
            if !(s.recovery_tau_s.is_finite() && s.recovery_tau_s > 0.0) {
                return Err(format!(
                    "plant: supply_sag.recovery_tau_s must be finite and > 0, got {}",
                    s.recovery_tau_s
                ));
            }
            let span = self.valve.p_max_bar - self.valve.p_min_bar;
            if s.max_sag_bar >= span {
                return Err(format!(
                    "plant: supply_sag.max_sag_bar must be < the valve range ({span} bar), got {}",
                    s.max_sag_bar
                ));
            }
        }
        for (j, e) in self.m_star_calibration_error.iter().enumerate() {
            if !(e.is_finite() && *e > -0.9 && *e < 10.0) {
                return Err(format!(
                    "plant: m_star_calibration_error[{j}] ({}) must be in (-0.9, 10), got {e}",
                    crate::Joint::ALL[j].name()
                ));
            }
        }
        Ok(())
    }
}

/// Shortest sampling period a plant file may ask for (s): 10 kHz.
pub const DT_MIN_S: f64 = 1e-4;
/// Longest sampling period a plant file may ask for (s): 10 Hz.
pub const DT_MAX_S: f64 = 0.1;
/// Most integration sub-steps per period a plant file may ask for.
pub const MAX_SUBSTEPS: u32 = 100;
/// How far γ0 + Σγi may be from 1.
pub const HYSTERESIS_WEIGHT_TOL: f64 = 1e-9;

/// `Ok` if `v` is finite and `ok`; else "plant: {name} must be finite" or "… must be {req}",
/// with the value.
fn check(name: &str, v: f64, ok: bool, req: &str) -> Result<(), String> {
    if !v.is_finite() {
        Err(format!("plant: {name} must be finite, got {v}"))
    } else if !ok {
        Err(format!("plant: {name} must be {req}, got {}", show(v)))
    } else {
        Ok(())
    }
}

/// A value as a message shows it: "1e-9" rather than Display's "0.000000001".
fn show(v: f64) -> String {
    if v != 0.0 && (v.abs() < 1e-3 || v.abs() >= 1e7) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

fn pos(name: &str, v: f64) -> Result<(), String> {
    check(name, v, v > 0.0, "> 0")
}

fn nonneg(name: &str, v: f64) -> Result<(), String> {
    check(name, v, v >= 0.0, ">= 0")
}

fn unit(name: &str, v: f64) -> Result<(), String> {
    check(name, v, (0.0..=1.0).contains(&v), "in [0, 1]")
}

/// A finite, non-negative time `v` must round to fewer than `max` periods of `dt`.
fn periods_below(name: &str, v: f64, dt: f64, max: usize) -> Result<(), String> {
    let n = (v / dt).round();
    if n < max as f64 {
        Ok(())
    } else {
        Err(format!(
            "plant: {name} must be < {max} periods of dt_s ({} s), got {} s ({n} periods)",
            show(dt),
            show(v)
        ))
    }
}

/// The hysteresis part of [`PlantParams::validate`].
fn validate_hysteresis(h: &HysteresisParams) -> Result<(), String> {
    unit("hysteresis.linear_weight", h.linear_weight)?;
    for (i, &w) in h.play_weights.iter().enumerate() {
        unit(&format!("hysteresis.play_weights[{i}]"), w)?;
    }
    let sum = h.linear_weight + h.play_weights.iter().sum::<f64>();
    if (sum - 1.0).abs() > HYSTERESIS_WEIGHT_TOL {
        return Err(format!(
            "plant: hysteresis.linear_weight + hysteresis.play_weights must sum to 1 (within {HYSTERESIS_WEIGHT_TOL}), got {sum}"
        ));
    }
    for (i, &r) in h.play_half_width_bar.iter().enumerate() {
        nonneg(&format!("hysteresis.play_half_width_bar[{i}]"), r)?;
    }
    Ok(())
}

/// The true mechanical state of one joint.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct JointState {
    /// θ (deg).
    pub theta_deg: f64,
    /// θ̇ (deg/s).
    pub omega_deg_s: f64,
    /// Agonist muscle pressure (bar).
    pub pa_bar: f64,
    /// Antagonist muscle pressure (bar).
    pub pb_bar: f64,
}

/// One muscle's Prandtl–Ishlinskii operator state (what [`Plant`] runs on each pressure),
/// public so that a feed-forward can mirror the model and invert it.
#[derive(Clone, Copy, Debug, Default)]
pub struct Hysteresis {
    plays: [f64; PLAYS],
    /// The pressure of the last call (bar), for the rate.
    last_bar: f64,
}

impl Hysteresis {
    /// The operator at rest at pressure `p` (bar).
    pub fn new(p: f64) -> Self {
        Self {
            plays: [p; PLAYS],
            last_bar: p,
        }
    }

    /// The effective pressure for pressure `p` (bar), `dt_s` after the last call.
    pub fn apply(&mut self, hp: &HysteresisParams, p: f64, dt_s: f64) -> f64 {
        let scale = 1.0 + hp.rate_gain_s_per_bar * ((p - self.last_bar) / dt_s).abs();
        self.last_bar = p;
        let (up, down) = (scale * (1.0 + hp.asymmetry), scale * (1.0 - hp.asymmetry));
        let mut out = hp.linear_weight * p;
        for i in 0..PLAYS {
            let r = hp.play_half_width_bar[i];
            let y = &mut self.plays[i];
            *y = y.clamp(p - r * up, p + r * down);
            out += hp.play_weights[i] * *y;
        }
        out
    }
}

/// The simulated robot. Deterministic for a given seed; `step` does not allocate.
#[derive(Clone, Debug)]
pub struct Plant {
    p: PlantParams,
    /// θ (rad), ω (rad/s) per joint.
    theta: PerJoint<f64>,
    omega: PerJoint<f64>,
    /// Actual muscle pressures (bar).
    pa: PerJoint<f64>,
    pb: PerJoint<f64>,
    hyst_a: PerJoint<Hysteresis>,
    hyst_b: PerJoint<Hysteresis>,
    /// Valve delay line of commanded ΔP (bar), a ring.
    delay_line: [PerJoint<f64>; MAX_DELAY_STEPS],
    delay_steps: usize,
    /// True states of the last periods, for IMU latency, a ring.
    imu_line: [(PerJoint<f64>, PerJoint<f64>); MAX_IMU_LATENCY_STEPS],
    imu_latency_steps: usize,
    imu_every: u64,
    /// 1 − e^(−dt/τ) of the pressure lag.
    lag: f64,
    /// The supply's present drop (bar).
    sag_bar: f64,
    measurement: Measurement,
    imu_samples: u64,
    vented: bool,
    step: u64,
    rng: ChaCha8Rng,
}

impl Plant {
    /// A robot at rest at θ = 0 with both muscles at P0.
    pub fn new(p: PlantParams, seed: u64) -> Self {
        Plant::at_posture(p, seed, [0.0; JOINTS])
    }

    /// [`Plant::new`], but at rest at `theta_deg` (deg) instead of 0: a session starts where
    /// the wrist rests, and an empty-handle replay of it must start there too.
    pub fn at_posture(p: PlantParams, seed: u64, theta_deg: PerJoint<f64>) -> Self {
        let theta = theta_deg.map(|t| t * DEG);
        let p0 = p.p0_bar();
        let delay_steps = (p.valve.delay_s / p.dt_s).round() as usize;
        let imu_latency_steps = (p.imu.latency_s / p.dt_s).round() as usize;
        let imu_every = ((p.imu.period_s / p.dt_s).round() as u64).max(1);
        let mut plant = Plant {
            p,
            theta,
            omega: [0.0; JOINTS],
            pa: p0,
            pb: p0,
            hyst_a: p0.map(Hysteresis::new),
            hyst_b: p0.map(Hysteresis::new),
            delay_line: [[0.0; JOINTS]; MAX_DELAY_STEPS],
            delay_steps: delay_steps.min(MAX_DELAY_STEPS - 1),
            imu_line: [(theta, [0.0; JOINTS]); MAX_IMU_LATENCY_STEPS],
            imu_latency_steps: imu_latency_steps.min(MAX_IMU_LATENCY_STEPS - 1),
            imu_every,
            lag: if p.valve.tau_s > 0.0 {
                1.0 - (-p.dt_s / p.valve.tau_s).exp()
            } else {
                1.0
            },
            sag_bar: 0.0,
            measurement: Measurement::default(),
            imu_samples: 0,
            vented: false,
            step: 0,
            rng: ChaCha8Rng::seed_from_u64(seed),
        };
        plant.sample_imu();
        plant
    }

    /// The parameters this plant was built with.
    pub fn params(&self) -> &PlantParams {
        &self.p
    }

    /// Time since start (s).
    pub fn time_s(&self) -> f64 {
        self.step as f64 * self.p.dt_s
    }

    /// The latest IMU output (what a controller sees).
    pub fn measure(&self) -> Measurement {
        self.measurement
    }

    /// How many IMU samples have been taken (the first at construction).
    pub fn imu_samples(&self) -> u64 {
        self.imu_samples
    }

    /// The true state of joint `j`.
    pub fn joint_state(&self, j: usize) -> JointState {
        JointState {
            theta_deg: self.theta[j] / DEG,
            omega_deg_s: self.omega[j] / DEG,
            pa_bar: self.pa[j],
            pb_bar: self.pb[j],
        }
    }

    /// The true joint angles (deg).
    pub fn theta_deg(&self) -> PerJoint<f64> {
        self.theta.map(|t| t / DEG)
    }

    /// The true joint rates (deg/s).
    pub fn omega_deg_s(&self) -> PerJoint<f64> {
        self.omega.map(|w| w / DEG)
    }

    /// Go to the safe state: every valve vents, whatever is commanded later.
    pub fn vent(&mut self) {
        self.vented = true;
    }

    /// Leave the safe state: the valves follow commands again.
    pub fn resume(&mut self) {
        self.vented = false;
    }

    /// True once [`Plant::vent`] was called (and not [`Plant::resume`]d since).
    pub fn is_vented(&self) -> bool {
        self.vented
    }

    /// Advance one sampling period with the command `dp_bar` (ΔP per joint) and the external
    /// disturbance `d_l_bar` (input units, eq 10), then sample the IMU.
    pub fn step(&mut self, dp_bar: &PerJoint<f64>, d_l_bar: &PerJoint<f64>) {
        self.step_with_torque(dp_bar, d_l_bar, &[0.0; JOINTS]);
    }

    /// [`Plant::step`] with an external torque on each joint held over the period (N·m,
    /// positive in the +θ direction): the patient's.
    pub fn step_with_torque(
        &mut self,
        dp_bar: &PerJoint<f64>,
        d_l_bar: &PerJoint<f64>,
        external_nm: &PerJoint<f64>,
    ) {
        let p = &self.p;
        // Valve command through the transport delay.
        let slot = (self.step as usize) % MAX_DELAY_STEPS;
        self.delay_line[slot] = std::array::from_fn(|j| {
            let u = dp_bar[j] - d_l_bar[j];
            if u.is_finite() { u } else { 0.0 }
        });
        let delayed =
            self.delay_line[(slot + MAX_DELAY_STEPS - self.delay_steps) % MAX_DELAY_STEPS];
        let lag = self.lag;
        // The pressures are updated in locals and stored once: reading them back from
        // `self` right after the per-joint stores stalled on store forwarding.
        let (mut pa, mut pb) = (self.pa, self.pb);
        let (lo, hi) = (p.valve.p_min_bar, p.valve.p_max_bar - self.sag_bar);
        for j in 0..JOINTS {
            let (ca, cb) = if self.vented {
                (p.valve.p_min_bar, p.valve.p_min_bar)
            } else {
                let p0 = p.joints[j].p0_bar;
                (p0 + delayed[j], p0 - delayed[j])
            };
            pa[j] += lag * (ca.clamp(lo, hi) - pa[j]);
            pb[j] += lag * (cb.clamp(lo, hi) - pb[j]);
        }
        if let Some(sag) = &p.supply_sag {
            let rise: f64 = (0..JOINTS)
                .map(|j| (pa[j] - self.pa[j]).max(0.0) + (pb[j] - self.pb[j]).max(0.0))
                .sum();
            let recover = (-p.dt_s / sag.recovery_tau_s).exp();
            self.sag_bar =
                (self.sag_bar * recover + sag.sag_bar_per_bar * rise).min(sag.max_sag_bar);
        }
        (self.pa, self.pb) = (pa, pb);
        // Effective pressures through the hysteresis operator, and creep.
        let mut pe_a = pa;
        let mut pe_b = pb;
        if let Some(h) = &p.hysteresis {
            for j in 0..JOINTS {
                pe_a[j] = self.hyst_a[j].apply(h, pa[j], p.dt_s);
                pe_b[j] = self.hyst_b[j].apply(h, pb[j], p.dt_s);
            }
        }
        let t = self.time_s();
        let creep = p
            .creep
            .map_or(1.0, |c| 1.0 - c.amplitude * (1.0 - (-t / c.tau_s).exp()));
        // Mechanics, semi-implicit Euler on sub-steps.
        let h = p.dt_s / p.substeps as f64;
        for _ in 0..p.substeps {
            let sc = self.theta.map(f64::sin_cos);
            let mut tm = [0.0; JOINTS];
            for (j, tmj) in tm.iter_mut().enumerate() {
                *tmj = self.muscle_torque(j, sc[j], pe_a[j], pe_b[j], creep);
            }
            let c = p.coupling_fe_aa;
            let coupled = [tm[0] + c * tm[1], tm[1] + c * tm[0], tm[2]];
            for (j, &tq) in coupled.iter().enumerate() {
                let jp = &p.joints[j];
                let (th, om) = (self.theta[j], self.omega[j]);
                let mut torque = tq + external_nm[j]
                    - jp.mgl_nm * th.sin()
                    - jp.patient_k_nm_per_rad * th
                    - jp.patient_c_nms_per_rad * om;
                let thr = jp.spasticity_threshold_deg_s * DEG;
                if jp.spasticity_c_nms_per_rad > 0.0 && om.abs() > thr {
                    torque -= jp.spasticity_c_nms_per_rad * (om.abs() - thr) * om.signum();
                }
                let stop = jp.stop_deg * DEG;
                if th.abs() > stop {
                    // Stiff, damped end stop.
                    torque -= 50.0 * (th - stop * th.signum()) + 0.5 * om;
                }
                self.omega[j] += h * torque / jp.inertia_kg_m2;
                self.theta[j] += h * self.omega[j];
            }
        }
        self.step += 1;
        self.sample_imu();
    }

    /// Net torque of joint `j`'s muscle pair (N·m) at effective pressures `pa`, `pb` (bar),
    /// given (sin θ, cos θ).
    #[inline]
    fn muscle_torque(&self, j: usize, sc: (f64, f64), pa: f64, pb: f64, creep: f64) -> f64 {
        let (th, om) = (self.theta[j], self.omega[j]);
        pair_torque(&self.p.muscle, &self.p.joints[j], sc, th, om, pa, pb, creep)
    }

    fn sample_imu(&mut self) {
        let slot = (self.step as usize) % MAX_IMU_LATENCY_STEPS;
        self.imu_line[slot] = (self.theta, self.omega);
        if !self.step.is_multiple_of(self.imu_every) {
            return;
        }
        self.imu_samples += 1;
        let (th, om) = self.imu_line
            [(slot + MAX_IMU_LATENCY_STEPS - self.imu_latency_steps) % MAX_IMU_LATENCY_STEPS];
        let imu = self.p.imu;
        for j in 0..JOINTS {
            let n1: f64 = StandardNormal.sample(&mut self.rng);
            let n2: f64 = StandardNormal.sample(&mut self.rng);
            self.measurement.theta_deg[j] = quantise(
                th[j] / DEG + imu.angle_noise_deg * n1,
                imu.angle_quantum_deg,
            );
            self.measurement.omega_deg_s[j] = quantise(
                om[j] / DEG + imu.rate_noise_deg_s * n2,
                imu.rate_quantum_deg_s,
            );
        }
    }
}

/// Net torque (N·m) of one joint's muscle pair (eqs 2-7) at θ (rad, with its sine and cosine),
/// θ̇ (rad/s), effective pressures `pa`, `pb` (bar) and the creep factor on F(P).
#[allow(clippy::too_many_arguments)]
#[inline]
fn pair_torque(
    m: &MuscleParams,
    jp: &JointParams,
    (sin, cos): (f64, f64),
    th: f64,
    om: f64,
    pa: f64,
    pb: f64,
    creep: f64,
) -> f64 {
    // Selects on the pulley flag rather than branches, so that the sine and cosine of a
    // hinge stay one sincos call; r·1 = r exactly, so the values are those of the branches.
    let (x, c) = if jp.pulley { (th, 1.0) } else { (sin, cos) };
    let (s, ds) = (jp.r_m * x, jp.r_m * c * om);
    let x0 = m.x0_mm * 1e-3;
    let force = |p: f64, x: f64, xd: f64| {
        let k = (m.k0_n_per_mm + m.k1_n_per_mm_bar * p) * 1e3; // N/m
        let ratio = if xd > 0.0 {
            m.b_contract_ratio_s
        } else {
            m.b_contract_ratio_s * m.b_relax_factor
        };
        let f = (m.f0_n + m.f1_n_per_bar * p) * creep - ratio * k * xd - k * x;
        f.max(0.0) // a muscle only pulls
    };
    let fa = force(pa, x0 + s, ds);
    let fb = force(pb, x0 - s, -ds);
    let arm = jp.r_m * c;
    (fa - fb) * arm
}

#[inline]
fn quantise(x: f64, q: f64) -> f64 {
    if q > 0.0 { (x / q).round() * q } else { x }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settle(p: &mut Plant, dp: PerJoint<f64>, seconds: f64) {
        let n = (seconds / p.params().dt_s) as usize;
        for _ in 0..n {
            p.step(&dp, &[0.0; JOINTS]);
        }
    }

    #[test]
    fn a_plant_can_start_at_a_posture() {
        let at = [-15.0, 5.0, 20.0];
        let p = Plant::at_posture(PlantParams::nominal(), 3, at);
        assert_eq!(
            p.theta_deg().map(|t| (t * 1e9).round()),
            at.map(|t| (t * 1e9).round())
        );
        let y = p.measure();
        for j in 0..JOINTS {
            assert!((y.theta_deg[j] - at[j]).abs() < 0.5, "{:?}", y.theta_deg);
        }
        // At 0 it is the plant `new` builds, noise and all.
        let (a, b) = (
            Plant::at_posture(PlantParams::nominal(), 3, [0.0; JOINTS]),
            Plant::new(PlantParams::nominal(), 3),
        );
        assert_eq!(a.measure().theta_deg, b.measure().theta_deg);
    }

    #[test]
    fn nominal_coefficients_match_the_dmsp5_data_sheet() {
        let m = PlantParams::nominal().muscle;
        // 140 N theoretical force at 6 bar and no contraction.
        assert!((m.f1_n_per_bar * 6.0 - 140.0).abs() < 1.0);
        // Force falls to zero at 20 % contraction (20 mm of 100 mm) at 6 bar.
        let k6 = m.k0_n_per_mm + m.k1_n_per_mm_bar * 6.0;
        assert!((m.f1_n_per_bar * 6.0 - k6 * 20.0).abs() < 1.0);
    }

    #[test]
    fn m_star_matches_the_small_signal_response_of_the_ideal_plant() {
        // Apply a small ΔP from rest and compare the initial acceleration with M*.
        // A short period so that muscle damping has not yet acted.
        let params = PlantParams {
            dt_s: 1e-4,
            ..PlantParams::ideal()
        };
        let ms = params.m_star_deg_s2_per_bar();
        let mut p = Plant::new(params, 1);
        let dp = [0.01; JOINTS];
        p.step(&dp, &[0.0; JOINTS]);
        for (j, m) in ms.iter().enumerate() {
            // After one period from rest: ω ≈ M*·u·dt (deg/s), to first order.
            let omega = p.joint_state(j).omega_deg_s;
            let expect = m * 0.01 * params.dt_s;
            assert!(
                (omega - expect).abs() < 0.02 * expect,
                "joint {j}: ω = {omega}, M*·u·dt = {expect}"
            );
        }
    }

    #[test]
    fn positive_dp_turns_the_joint_positive_and_settles_at_a_stiffness_equilibrium() {
        let mut p = Plant::new(PlantParams::nominal(), 3);
        settle(&mut p, [1.0, 1.0, 1.0], 3.0);
        for j in 0..JOINTS {
            let s = p.joint_state(j);
            assert!(s.theta_deg > 3.0 && s.theta_deg < 40.0, "{j}: {s:?}");
            assert!(s.omega_deg_s.abs() < 0.5, "settled: {s:?}");
            assert!((s.pa_bar - (p.params().joints[j].p0_bar + 1.0)).abs() < 1e-6);
        }
    }

    #[test]
    fn valve_delay_holds_back_the_command() {
        let params = PlantParams::nominal();
        let delay = (params.valve.delay_s / params.dt_s).round() as usize;
        let mut p = Plant::new(params, 3);
        for _ in 0..delay {
            p.step(&[1.0; JOINTS], &[0.0; JOINTS]);
            assert_eq!(p.joint_state(0).pa_bar, params.joints[0].p0_bar);
        }
        p.step(&[1.0; JOINTS], &[0.0; JOINTS]);
        assert!(p.joint_state(0).pa_bar > params.joints[0].p0_bar);
    }

    #[test]
    fn pressures_stay_in_the_valve_range_and_vent_goes_to_the_minimum() {
        let mut p = Plant::new(PlantParams::nominal(), 3);
        settle(&mut p, [50.0, -50.0, f64::NAN], 0.5);
        for j in 0..JOINTS {
            let s = p.joint_state(j);
            assert!((0.0..=6.0).contains(&s.pa_bar) && (0.0..=6.0).contains(&s.pb_bar));
        }
        p.vent();
        settle(&mut p, [1.0; JOINTS], 1.0);
        for j in 0..JOINTS {
            assert!(p.joint_state(j).pa_bar < 0.01 && p.joint_state(j).pb_bar < 0.01);
        }
    }

    #[test]
    fn hysteresis_makes_the_static_angle_depend_on_the_direction_of_approach() {
        let mut up = Plant::new(PlantParams::nominal(), 1);
        settle(&mut up, [-1.0; JOINTS], 3.0);
        settle(&mut up, [0.0; JOINTS], 3.0);
        let mut down = Plant::new(PlantParams::nominal(), 1);
        settle(&mut down, [1.0; JOINTS], 3.0);
        settle(&mut down, [0.0; JOINTS], 3.0);
        let gap = down.joint_state(0).theta_deg - up.joint_state(0).theta_deg;
        assert!(gap > 0.5, "hysteresis gap {gap} deg");
        let ideal_gap = {
            let mut a = Plant::new(PlantParams::ideal(), 1);
            settle(&mut a, [-1.0; JOINTS], 3.0);
            settle(&mut a, [0.0; JOINTS], 3.0);
            a.joint_state(0).theta_deg.abs()
        };
        assert!(ideal_gap < 1e-3);
    }

    #[test]
    fn imu_quantises_to_a_tenth_of_a_degree() {
        let mut p = Plant::new(PlantParams::nominal(), 9);
        settle(&mut p, [0.7, -0.4, 0.2], 1.0);
        for j in 0..JOINTS {
            let th = p.measure().theta_deg[j];
            assert!(((th * 10.0).round() - th * 10.0).abs() < 1e-9);
            assert!((th - p.joint_state(j).theta_deg).abs() < 0.3);
        }
    }

    #[test]
    fn same_seed_same_run() {
        let run = |seed| {
            let mut p = Plant::new(PlantParams::nominal(), seed);
            let mut out = Vec::new();
            for k in 0..2000 {
                let u = (k as f64 * 0.003).sin();
                p.step(&[u, -u, 0.5 * u], &[0.1; JOINTS]);
                out.push(p.measure().theta_deg);
            }
            out
        };
        assert_eq!(run(5), run(5));
        assert_ne!(run(5), run(6));
    }

    /// Effective pressure on the rising and falling branch at the loop's centre pressure,
    /// for a sine of `freq_hz` around 3 bar through the operator alone.
    fn branches_at_centre(h: &HysteresisParams, freq_hz: f64) -> (f64, f64) {
        let dt = 1e-3;
        let mut op = Hysteresis::new(3.0);
        let (mut rising, mut falling) = (f64::NAN, f64::NAN);
        let period = (1.0 / freq_hz / dt).round() as usize;
        for k in 0..3 * period {
            let ph = 2.0 * std::f64::consts::PI * freq_hz * k as f64 * dt;
            let out = op.apply(h, 3.0 + 1.5 * ph.sin(), dt);
            // Crossing the centre in the last period: rising at phase 0, falling at π.
            if k >= 2 * period {
                let i = k - 2 * period;
                if i == 0 {
                    rising = out;
                } else if i == period / 2 {
                    falling = out;
                }
            }
        }
        (rising, falling)
    }

    #[test]
    fn the_clinical_loop_is_wider_asymmetric_and_opens_with_rate() {
        let clinical = PlantParams::clinical().hysteresis.unwrap();
        let nominal = PlantParams::nominal().hysteresis.unwrap();
        let width = |h: &HysteresisParams, f| {
            let (r, d) = branches_at_centre(h, f);
            d - r
        };
        // Nominal: 2·Σγr = 0.36 bar, the same at 0.05 and 0.5 Hz.
        let (w_slow, w_fast) = (width(&nominal, 0.05), width(&nominal, 0.5));
        assert!((w_slow - 0.36).abs() < 1e-9 && (w_fast - 0.36).abs() < 1e-9);
        // Clinical: 2·Σγr = 0.58 bar when slow (the published 0.5–0.7 bar), wider when fast.
        let (c_slow, c_fast) = (width(&clinical, 0.05), width(&clinical, 0.5));
        assert!((0.5..0.7).contains(&c_slow), "slow loop {c_slow} bar");
        assert!(
            c_fast > c_slow * 1.1,
            "fast loop {c_fast} against {c_slow} bar"
        );
        // Asymmetric: the loop's middle sits below the input by a·Σγr (slow).
        let (r, d) = branches_at_centre(&clinical, 0.05);
        let offset = (r + d) / 2.0 - 3.0;
        let sum: f64 = (0..PLAYS)
            .map(|i| clinical.play_weights[i] * clinical.play_half_width_bar[i])
            .sum();
        assert!(
            (offset + clinical.asymmetry * sum).abs() < 0.01,
            "offset {offset} bar"
        );
        let (rn, dn) = branches_at_centre(&nominal, 0.05);
        assert!(((rn + dn) / 2.0 - 3.0).abs() < 1e-9);
    }

    #[test]
    fn the_supply_sags_while_the_muscles_fill_and_recovers() {
        let mut params = PlantParams::clinical();
        params.valve.delay_s = 0.0;
        let mut p = Plant::new(params, 1);
        // A step of +3 bar on every agonist: the sag caps the pressure below 6 bar at first.
        p.step(&[2.9; JOINTS], &[0.0; JOINTS]);
        assert!(p.sag_bar > 0.0);
        let sag = params.supply_sag.unwrap();
        assert!(p.sag_bar <= sag.max_sag_bar);
        settle(&mut p, [0.0; JOINTS], 10.0 * sag.recovery_tau_s);
        assert!(p.sag_bar < 1e-3, "sag {} bar after recovery", p.sag_bar);
        let mut ideal = Plant::new(PlantParams::nominal(), 1);
        settle(&mut ideal, [2.9; JOINTS], 0.5);
        assert_eq!(ideal.sag_bar, 0.0);
    }

    #[test]
    fn the_controllers_m_star_carries_the_calibration_error() {
        let p = PlantParams::clinical();
        let (truth, given) = (
            p.m_star_deg_s2_per_bar(),
            p.calibrated_m_star_deg_s2_per_bar(),
        );
        for j in 0..JOINTS {
            let want = truth[j] * (1.0 + p.m_star_calibration_error[j]);
            assert!((given[j] - want).abs() < 1e-9 * want);
            assert_ne!(given[j], truth[j]);
        }
        let n = PlantParams::nominal();
        assert_eq!(
            n.m_star_deg_s2_per_bar(),
            n.calibrated_m_star_deg_s2_per_bar()
        );
    }

    #[test]
    fn an_external_torque_turns_the_joint_its_way() {
        let mut p = Plant::new(PlantParams::nominal(), 1);
        for _ in 0..2000 {
            p.step_with_torque(&[0.0; JOINTS], &[0.0; JOINTS], &[0.3, -0.3, 0.0]);
        }
        let th = p.theta_deg();
        assert!(th[0] > 2.0 && th[1] < -2.0, "{th:?}");
        assert!(th[2].abs() < 0.5);
    }

    /// One plant field: its name in messages, where it lives, and values it must refuse
    /// besides NaN and ±inf (which every field refuses).
    type Field = (
        &'static str,
        fn(&mut PlantParams) -> &mut f64,
        &'static [f64],
    );

    /// The per-joint fields, for each joint.
    type JointField = (
        &'static str,
        fn(&mut JointParams) -> &mut f64,
        &'static [f64],
    );

    const NEG: &[f64] = &[-1e-9, -1.0];

    type Getter = Box<dyn Fn(&mut PlantParams) -> &mut f64>;

    /// Boxes a getter, giving the closure the signature to infer its lifetimes from.
    fn getter(f: impl Fn(&mut PlantParams) -> &mut f64 + 'static) -> Getter {
        Box::new(f)
    }

    fn plant_fields() -> Vec<(String, Getter, Vec<f64>)> {
        let scalars: &[Field] = &[
            ("dt_s", |p| &mut p.dt_s, &[0.0, -1e-3, 1e-9, 1e-15, 0.2]),
            ("muscle.f0_n", |p| &mut p.muscle.f0_n, NEG),
            (
                "muscle.f1_n_per_bar",
                |p| &mut p.muscle.f1_n_per_bar,
                &[0.0, -23.3],
            ),
            ("muscle.k0_n_per_mm", |p| &mut p.muscle.k0_n_per_mm, NEG),
            (
                "muscle.k1_n_per_mm_bar",
                |p| &mut p.muscle.k1_n_per_mm_bar,
                NEG,
            ),
            (
                "muscle.b_contract_ratio_s",
                |p| &mut p.muscle.b_contract_ratio_s,
                NEG,
            ),
            (
                "muscle.b_relax_factor",
                |p| &mut p.muscle.b_relax_factor,
                NEG,
            ),
            // F1/K1 = 23.3 mm: at or past it M* <= 0.
            ("muscle.x0_mm", |p| &mut p.muscle.x0_mm, &[-1.0, 23.3, 30.0]),
            (
                "valve.delay_s",
                |p| &mut p.valve.delay_s,
                &[-0.01, 0.256, 10.0],
            ),
            ("valve.tau_s", |p| &mut p.valve.tau_s, NEG),
            ("valve.p_min_bar", |p| &mut p.valve.p_min_bar, &[-1.0]),
            // p_max at or below p_min (0 in the nominal plant).
            ("valve.p_max_bar", |p| &mut p.valve.p_max_bar, &[0.0, -1.0]),
            (
                "coupling_fe_aa",
                |p| &mut p.coupling_fe_aa,
                &[-0.1, 1.0, 2.0],
            ),
            // dt_s = 1 ms.
            (
                "imu.period_s",
                |p| &mut p.imu.period_s,
                &[0.0, -1.0, 5e-4, 2.0],
            ),
            (
                "imu.latency_s",
                |p| &mut p.imu.latency_s,
                &[-1e-3, 0.064, 1e3],
            ),
            (
                "imu.angle_quantum_deg",
                |p| &mut p.imu.angle_quantum_deg,
                NEG,
            ),
            ("imu.angle_noise_deg", |p| &mut p.imu.angle_noise_deg, NEG),
            (
                "imu.rate_quantum_deg_s",
                |p| &mut p.imu.rate_quantum_deg_s,
                NEG,
            ),
            ("imu.rate_noise_deg_s", |p| &mut p.imu.rate_noise_deg_s, NEG),
            (
                "creep.amplitude",
                |p| &mut p.creep.as_mut().unwrap().amplitude,
                &[-0.1, 1.5],
            ),
            (
                "creep.tau_s",
                |p| &mut p.creep.as_mut().unwrap().tau_s,
                &[0.0, -30.0],
            ),
            (
                "hysteresis.linear_weight",
                |p| &mut p.hysteresis.as_mut().unwrap().linear_weight,
                &[-0.4, 1.4],
            ),
        ];
        let joint: &[JointField] = &[
            ("r_m", |j| &mut j.r_m, &[0.0, -0.02]),
            ("inertia_kg_m2", |j| &mut j.inertia_kg_m2, &[0.0, -1.0]),
            ("mgl_nm", |j| &mut j.mgl_nm, NEG),
            // Strictly inside the valve range [0, 6] bar.
            ("p0_bar", |j| &mut j.p0_bar, &[0.0, 6.0, -1.0, 7.0]),
            ("patient_k_nm_per_rad", |j| &mut j.patient_k_nm_per_rad, NEG),
            (
                "patient_c_nms_per_rad",
                |j| &mut j.patient_c_nms_per_rad,
                NEG,
            ),
            (
                "spasticity_c_nms_per_rad",
                |j| &mut j.spasticity_c_nms_per_rad,
                NEG,
            ),
            (
                "spasticity_threshold_deg_s",
                |j| &mut j.spasticity_threshold_deg_s,
                NEG,
            ),
            ("stop_deg", |j| &mut j.stop_deg, &[0.0, -45.0, 181.0]),
        ];
        let mut out: Vec<(String, Getter, Vec<f64>)> = Vec::new();
        for &(name, get, bad) in scalars {
            out.push((name.to_owned(), getter(get), bad.to_vec()));
        }
        for j in 0..JOINTS {
            for &(name, get, bad) in joint {
                out.push((
                    format!("joints[{j}].{name}"),
                    getter(move |p| get(&mut p.joints[j])),
                    bad.to_vec(),
                ));
            }
        }
        for i in 0..PLAYS {
            // A play weight off its place breaks the sum, which the message names too; these
            // values fail the [0, 1] range first.
            out.push((
                format!("hysteresis.play_weights[{i}]"),
                getter(move |p| &mut p.hysteresis.as_mut().unwrap().play_weights[i]),
                vec![-0.2, 1.2],
            ));
            out.push((
                format!("hysteresis.play_half_width_bar[{i}]"),
                getter(move |p| &mut p.hysteresis.as_mut().unwrap().play_half_width_bar[i]),
                vec![-1.0, -1e-9],
            ));
        }
        out
    }

    #[test]
    fn every_field_refuses_nan_inf_and_out_of_range_values_by_name() {
        let fields = plant_fields();
        // Every f64 of PlantParams: 7 muscle + 9 × 3 joint + 4 valve + 7 hysteresis + 2 creep
        // + 6 IMU + coupling + dt_s.
        assert_eq!(fields.len(), 7 + 9 * 3 + 4 + 7 + 2 + 6 + 1 + 1);
        for (name, get, bad) in &fields {
            let mut ok = PlantParams::nominal();
            // The field is where the table says: the preset's value read back validates.
            let v = *get(&mut ok);
            assert!(v.is_finite(), "{name}");
            assert_eq!(ok.validate(), Ok(()), "{name}");
            for x in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY]
                .into_iter()
                .chain(bad.iter().copied())
            {
                let mut p = PlantParams::nominal();
                *get(&mut p) = x;
                let msg = p.validate().expect_err(&format!("{name} = {x} accepted"));
                assert!(
                    msg.starts_with(&format!("plant: {name} must be ")),
                    "{name} = {x}: {msg}"
                );
                assert_eq!(msg.lines().count(), 1, "{msg}");
                if !x.is_finite() {
                    assert!(msg.contains("must be finite, got"), "{msg}");
                }
            }
        }
    }

    #[test]
    fn tiny_and_huge_values_are_shown_with_an_exponent() {
        let p = PlantParams {
            dt_s: 1e-15,
            ..PlantParams::nominal()
        };
        assert_eq!(
            p.validate().unwrap_err(),
            "plant: dt_s must be in [0.0001, 0.1] s, got 1e-15"
        );
        let mut p = PlantParams::nominal();
        p.imu.latency_s = 1e9;
        assert_eq!(
            p.validate().unwrap_err(),
            "plant: imu.latency_s must be < 64 periods of dt_s (0.001 s), got 1e9 s (1000000000000 periods)"
        );
    }

    #[test]
    fn substeps_are_one_to_a_hundred() {
        for n in [0, 101, u32::MAX] {
            let p = PlantParams {
                substeps: n,
                ..PlantParams::nominal()
            };
            let msg = p.validate().unwrap_err();
            assert_eq!(msg, format!("plant: substeps must be in 1..=100, got {n}"));
        }
        for n in [1, 100] {
            let p = PlantParams {
                substeps: n,
                ..PlantParams::nominal()
            };
            assert_eq!(p.validate(), Ok(()));
        }
    }

    #[test]
    fn hysteresis_weights_must_sum_to_one() {
        let mut p = PlantParams::nominal();
        p.hysteresis.as_mut().unwrap().linear_weight = 0.5;
        let msg = p.validate().unwrap_err();
        assert!(
            msg.starts_with(
                "plant: hysteresis.linear_weight + hysteresis.play_weights must sum to 1"
            ),
            "{msg}"
        );
        // Off by less than the tolerance: accepted. Without hysteresis the weights are moot.
        p.hysteresis.as_mut().unwrap().linear_weight = 0.4 + 1e-12;
        assert_eq!(p.validate(), Ok(()));
        let ideal = PlantParams::ideal();
        assert!(ideal.hysteresis.is_none() && ideal.creep.is_none());
        assert_eq!(ideal.validate(), Ok(()));
    }

    #[test]
    fn the_edges_of_the_ranges_are_accepted() {
        let mut p = PlantParams::nominal();
        p.dt_s = DT_MIN_S;
        p.imu.latency_s = 0.0;
        p.valve.delay_s = 0.0;
        assert_eq!(p.validate(), Ok(()));
        let mut p = PlantParams::nominal();
        p.dt_s = DT_MAX_S;
        p.imu.period_s = DT_MAX_S;
        p.valve.delay_s = 0.0;
        p.imu.latency_s = 0.0;
        assert_eq!(p.validate(), Ok(()));
        let mut p = PlantParams::nominal();
        p.muscle.k1_n_per_mm_bar = 0.0; // no x0 limit then
        p.muscle.x0_mm = 1e3;
        p.creep.as_mut().unwrap().amplitude = 1.0;
        p.imu.period_s = 1.0;
        p.hysteresis = Some(HysteresisParams {
            linear_weight: 1.0,
            play_weights: [0.0; PLAYS],
            play_half_width_bar: [0.0; PLAYS],
            asymmetry: 0.0,
            rate_gain_s_per_bar: 0.0,
        });
        assert_eq!(p.validate(), Ok(()));
    }

    #[test]
    fn presets_validate() {
        assert!(PlantParams::nominal().validate().is_ok());
        assert!(PlantParams::ideal().validate().is_ok());
        assert!(PlantParams::clinical().validate().is_ok());
        let mut p = PlantParams::nominal();
        p.joints[1].inertia_kg_m2 = -1.0;
        assert!(p.validate().unwrap_err().contains("inertia"));
        let bad = |f: &dyn Fn(&mut PlantParams), field: &str| {
            let mut p = PlantParams::clinical();
            f(&mut p);
            let e = p.validate().unwrap_err();
            assert!(e.contains(field), "{field}: {e}");
        };
        bad(
            &|p| p.hysteresis.as_mut().unwrap().asymmetry = 1.0,
            "asymmetry",
        );
        bad(
            &|p| p.hysteresis.as_mut().unwrap().asymmetry = f64::NAN,
            "asymmetry",
        );
        bad(
            &|p| p.hysteresis.as_mut().unwrap().rate_gain_s_per_bar = -0.1,
            "rate_gain",
        );
        bad(
            &|p| p.supply_sag.as_mut().unwrap().sag_bar_per_bar = f64::INFINITY,
            "sag_bar_per_bar",
        );
        bad(
            &|p| p.supply_sag.as_mut().unwrap().recovery_tau_s = 0.0,
            "recovery_tau_s",
        );
        bad(
            &|p| p.supply_sag.as_mut().unwrap().max_sag_bar = 6.0,
            "max_sag_bar",
        );
        bad(
            &|p| p.m_star_calibration_error[1] = -0.95,
            "m_star_calibration_error[1] (AA)",
        );
        bad(
            &|p| p.m_star_calibration_error[2] = f64::NAN,
            "m_star_calibration_error[2]",
        );
    }
}
