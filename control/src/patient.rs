//! The simulated patient: the torques a wrist applies to the robot's three joints, per period.
//!
//! Pure and synchronous: no I/O, and [`Patient::step`] never allocates (every delay line is a
//! fixed-size array inside [`Patient`]). Model, numbers and their sources: docs/patient.md,
//! which rests on docs/patient-sources.md.
//!
//! Sign convention (anatomical, the same for every angle, velocity and torque here):
//! **+FE = extension** (−FE flexion), **+AA = ulnar deviation** (−AA radial),
//! **+PS = supination** (−PS pronation). A torque is positive when it pushes the joint in the
//! +θ direction. A range `[min, max]` is in degrees from anatomical neutral, so `min` is the
//! flexion, radial or pronation limit (negative) and `max` the extension, ulnar or supination
//! limit (positive).
//!
//! Four torques per joint (N·m), all returned separately in [`PatientTorque`]:
//! - passive: `−K0·(θ − θrest) − c·θ̇` plus an exponential end-feel within `end_feel_width_deg`
//!   of each passive limit, `∓A·(e^{k·δ} − 1)` with `δ` the depth into that zone, `A` chosen so
//!   that the end-feel alone reaches `end_moment_nm` at the limit; the sum is capped at
//!   ±[`PASSIVE_TORQUE_MAX_NM`] so that an explicit 1 ms step stays stable;
//! - reflex (spasticity): while the stretch velocity of the spastic group exceeds a threshold,
//!   a drive `G·max(s, 0)·(v/v_thr)^p` opposing the stretch (`s` the stretch angle beyond an
//!   angle threshold, `v` the stretch velocity), applied after a delay of whole periods, with an
//!   optional long-latency copy and an optional catch (the torque is held, then released);
//! - tremor: `A(t)·sin(2π·f·t + φ)` with a slow waxing of `A` and a seed-given phase `φ`;
//! - voluntary: `off`, `cooperative` (follows θd with a delay), `resistive` (opposes motion),
//!   `random` (band-limited) or `reach-limits` (pushes to the active range's limits, as an
//!   active-ROM test asks), scaled by a fatigue factor in (0, 1] and smoothed by a rise time.

use crate::joint::{JOINTS, Joint, PerJoint};
use rand_chacha::ChaCha8Rng;
use rand_core::SeedableRng;
use rand_distr::{Distribution, StandardUniform};
use serde::{Deserialize, Serialize};

const DEG: f64 = std::f64::consts::PI / 180.0;
const TAU: f64 = std::f64::consts::TAU;

/// Largest |passive torque| (N·m): the end-feel saturates here. At the end-feel's steepest
/// uncapped slope (≈ k·5 N·m ≈ 100 N·m/rad for k = 20/rad) a 1.5e-3 kg·m² joint has
/// ω ≈ 260 rad/s, ω·dt ≈ 0.26 at 1 ms: well inside what a once-per-period external torque
/// tolerates. It is also ≈ 3× the robot's largest muscle torque (≈ 1.8 N·m), so a patient
/// pushed past a passive limit always wins against the robot, as a real wrist would.
pub const PASSIVE_TORQUE_MAX_NM: f64 = 5.0;
/// Capacity of the reflex delay line (periods). Reflex delays must be shorter.
pub const REFLEX_LINE_LEN: usize = 128;
/// Longest reflex delay [`PatientParams::validate`] accepts (s): fits the line at 1 ms periods.
pub const REFLEX_DELAY_MAX_S: f64 = 0.120;
/// Capacity of the voluntary (reaction) delay line of θd (periods).
pub const VOLUNTARY_LINE_LEN: usize = 512;
/// Longest voluntary reaction delay [`PatientParams::validate`] accepts (s).
pub const VOLUNTARY_DELAY_MAX_S: f64 = 0.500;
/// Largest voluntary strength accepted (N·m): above the strongest healthy wrist MVC
/// (18.7 N·m flexion, K1/V1 of docs/patient-sources.md).
pub const VOLUNTARY_STRENGTH_MAX_NM: f64 = 20.0;
/// Sinusoids per joint in the `random` voluntary mode.
pub const RANDOM_COMPONENTS: usize = 6;
/// Tremor frequencies [`PatientParams::validate`] accepts (Hz): the pathological and
/// physiological bands (3–12 Hz, T1/T2 of docs/patient-sources.md).
pub const TREMOR_FREQUENCY_RANGE_HZ: [f64; 2] = [3.0, 12.0];

/// Which motion stretches a joint's spastic muscle group.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Stretch {
    /// Increasing θ stretches it (e.g. the wrist flexors, stretched by extension, +FE).
    Increasing,
    /// Decreasing θ stretches it (e.g. the extensors, stretched by flexion).
    Decreasing,
}

impl Stretch {
    fn sign(self) -> f64 {
        match self {
            Stretch::Increasing => 1.0,
            Stretch::Decreasing => -1.0,
        }
    }
}

/// A velocity-dependent stretch reflex on one joint (spasticity).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReflexParams {
    /// Which motion stretches the spastic group.
    pub stretched_when: Stretch,
    /// The reflex fires only while the stretch velocity exceeds this (deg/s), > 0.
    pub velocity_threshold_deg_s: f64,
    /// Stretch is measured beyond this angle (deg), inside the passive range.
    pub angle_threshold_deg: f64,
    /// Drive G (N·m per rad of stretch at the threshold velocity), >= 0.
    pub gain_nm_per_rad: f64,
    /// Exponent p of the velocity factor (v/v_thr)^p, in [0, 1].
    pub velocity_exponent: f64,
    /// Delay from stretch to torque (s), whole periods, in (0, REFLEX_DELAY_MAX_S].
    pub delay_s: f64,
    /// A long-latency copy of the drive; `None` = none.
    pub long_latency: Option<LongLatencyParams>,
    /// Catch and release: the torque is held this long (s) from its onset and then released
    /// until the stretch velocity falls below the threshold again; `None` = no catch, the
    /// torque follows the delayed drive.
    pub catch_hold_s: Option<f64>,
}

/// The long-latency component of the stretch reflex.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LongLatencyParams {
    /// Its delay (s), longer than the short-latency delay, <= REFLEX_DELAY_MAX_S.
    pub delay_s: f64,
    /// Its gain as a fraction of the short-latency gain, in [0, 1].
    pub gain_fraction: f64,
}

/// One joint of the patient's wrist.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatientJointParams {
    /// True passive range [min, max] (deg), min < max, containing 0 (neutral): where the
    /// end-feel reaches `end_moment_nm`.
    pub passive_range_deg: [f64; 2],
    /// True active range [min, max] (deg), inside the passive range: how far the patient's
    /// own effort aims in the `reach-limits` mode.
    pub active_range_deg: [f64; 2],
    /// Resting posture (deg), inside the passive range: where the linear spring is relaxed.
    pub rest_deg: f64,
    /// Linear passive stiffness K0 about the resting posture (N·m/rad), >= 0.
    pub stiffness_nm_per_rad: f64,
    /// Passive damping c (N·m·s/rad), >= 0.
    pub damping_nms_per_rad: f64,
    /// Width of the end-feel zone inside each passive limit (deg), > 0.
    pub end_feel_width_deg: f64,
    /// Exponential rate k of the end-feel (1/rad), > 0.
    pub end_feel_rate_per_rad: f64,
    /// End-feel moment at [min, max] limits (N·m), each > 0, on top of the linear spring.
    pub end_moment_nm: [f64; 2],
    /// Spasticity; `None` = none.
    pub reflex: Option<ReflexParams>,
}

/// Rest tremor.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TremorParams {
    /// Frequency f (Hz), in TREMOR_FREQUENCY_RANGE_HZ.
    pub frequency_hz: f64,
    /// Amplitude per joint at the start (N·m), >= 0; the joints are in phase.
    pub amplitude_nm: PerJoint<f64>,
    /// Growth of the amplitude, as a fraction of the start, reached after `waxing_s`, >= 0.
    pub waxing_fraction: f64,
    /// Time to reach the full waxing (s), > 0; the amplitude then holds.
    pub waxing_s: f64,
}

/// What the patient tries to do.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum VoluntaryMode {
    /// No voluntary torque.
    Off,
    /// Push toward the reference θd seen `delay_s` ago, at full strength when
    /// `full_effort_error_deg` behind it.
    Cooperative,
    /// Push against the motion, at full strength from `full_effort_speed_deg_s`.
    Resistive,
    /// Band-limited random torque in `random_band_hz` (no relation to the task).
    Random,
    /// Alternately push to the active range's max and min, `reach_hold_s` each (max first),
    /// carrying the patient's own passive torque inside the active range.
    ReachLimits,
}

/// Fatigue of the voluntary strength: dF/dt = −e·(F − floor)/τ + (1 − e)·(1 − F)/τr, with e
/// the effort as a fraction of the current capacity F·S, in [0, 1].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FatigueParams {
    /// τ: time constant of the decay toward the floor at full effort (s), > 0.
    pub tau_s: f64,
    /// The factor's floor, in (0, 1].
    pub floor_fraction: f64,
    /// τr: time constant of recovery toward 1 at rest (s), > 0.
    pub recovery_tau_s: f64,
}

/// The patient's voluntary torque.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VoluntaryParams {
    /// What the patient does.
    pub mode: VoluntaryMode,
    /// Strength S per joint (N·m): the largest |voluntary torque| when not fatigued, >= 0.
    pub strength_nm: PerJoint<f64>,
    /// Reaction delay of the cooperative mode (s), whole periods, in [0, VOLUNTARY_DELAY_MAX_S].
    pub delay_s: f64,
    /// Time constant of the torque's rise (s), >= 0; 0 = instantaneous.
    pub rise_s: f64,
    /// Cooperative and reach-limits: the error at which the push saturates (deg), > 0.
    pub full_effort_error_deg: f64,
    /// Resistive: the speed at which the push saturates (deg/s), > 0.
    pub full_effort_speed_deg_s: f64,
    /// Random: the band [low, high] (Hz), 0 < low < high <= 5.
    pub random_band_hz: [f64; 2],
    /// Reach-limits: time spent pushing toward each limit (s), > 0.
    pub reach_hold_s: f64,
    /// Fatigue of the strength; `None` = none (the factor stays 1).
    pub fatigue: Option<FatigueParams>,
}

/// Everything that defines a simulated patient.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatientParams {
    /// FE, AA, PS.
    pub joints: PerJoint<PatientJointParams>,
    /// Tremor; `None` = none.
    pub tremor: Option<TremorParams>,
    /// Voluntary torque.
    pub voluntary: VoluntaryParams,
}

/// Named patient presets (docs/patient.md).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PatientPreset {
    /// A relaxed healthy adult wrist, cooperating gently.
    Healthy,
    /// Mild post-stroke: stiffer, a little less range, mild spasticity, weaker, fatigues.
    StrokeMild,
    /// Spastic post-stroke: flexed resting wrist, much less extension, a stretch reflex with a
    /// catch, weak, fatigues faster.
    StrokeSpastic,
    /// Parkinsonian: rigid (stiffer), full range, 5 Hz rest tremor, no voluntary torque.
    Parkinsonian,
}

impl PatientPreset {
    /// Every preset.
    pub const ALL: [Self; 4] = [
        PatientPreset::Healthy,
        PatientPreset::StrokeMild,
        PatientPreset::StrokeSpastic,
        PatientPreset::Parkinsonian,
    ];

    /// The preset's name.
    pub fn name(self) -> &'static str {
        match self {
            PatientPreset::Healthy => "healthy",
            PatientPreset::StrokeMild => "stroke-mild",
            PatientPreset::StrokeSpastic => "stroke-spastic",
            PatientPreset::Parkinsonian => "parkinsonian",
        }
    }

    /// Parse a preset's name.
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == s)
    }

    /// The preset's parameters (docs/patient.md gives the source of every number).
    pub fn params(self) -> PatientParams {
        match self {
            PatientPreset::Healthy => healthy(),
            PatientPreset::StrokeMild => stroke_mild(),
            PatientPreset::StrokeSpastic => stroke_spastic(),
            PatientPreset::Parkinsonian => parkinsonian(),
        }
    }
}

/// A joint with the shared end-feel shape (15° zone, k = 20/rad), at rest at 0, no reflex.
fn joint(
    passive_range_deg: [f64; 2],
    active_range_deg: [f64; 2],
    stiffness_nm_per_rad: f64,
    damping_nms_per_rad: f64,
    end_moment_nm: [f64; 2],
) -> PatientJointParams {
    PatientJointParams {
        passive_range_deg,
        active_range_deg,
        rest_deg: 0.0,
        stiffness_nm_per_rad,
        damping_nms_per_rad,
        end_feel_width_deg: 15.0,
        end_feel_rate_per_rad: 20.0,
        end_moment_nm,
        reflex: None,
    }
}

fn voluntary(
    mode: VoluntaryMode,
    strength_nm: PerJoint<f64>,
    delay_s: f64,
    rise_s: f64,
    fatigue: Option<FatigueParams>,
) -> VoluntaryParams {
    VoluntaryParams {
        mode,
        strength_nm,
        delay_s,
        rise_s,
        full_effort_error_deg: 5.0,
        full_effort_speed_deg_s: 30.0,
        random_band_hz: [0.2, 0.7],
        reach_hold_s: 8.0,
        fatigue,
    }
}

fn healthy() -> PatientParams {
    PatientParams {
        joints: [
            joint([-73.0, 71.0], [-68.0, 66.0], 0.5, 0.02, [0.5, 1.2]),
            joint([-20.0, 35.0], [-15.0, 30.0], 0.8, 0.02, [0.5, 0.9]),
            joint([-71.0, 86.0], [-66.0, 81.0], 0.5, 0.02, [0.5, 0.5]),
        ],
        tremor: None,
        voluntary: voluntary(
            VoluntaryMode::Cooperative,
            [0.3, 0.3, 0.2],
            0.200,
            0.100,
            None,
        ),
    }
}

fn stroke_mild() -> PatientParams {
    let mut fe = joint([-73.0, 61.0], [-55.0, 46.0], 1.0, 0.04, [1.0, 2.4]);
    fe.reflex = Some(ReflexParams {
        stretched_when: Stretch::Increasing,
        velocity_threshold_deg_s: 60.0,
        angle_threshold_deg: 0.0,
        gain_nm_per_rad: 0.5,
        velocity_exponent: 0.17,
        delay_s: 0.040,
        long_latency: None,
        catch_hold_s: None,
    });
    PatientParams {
        joints: [
            fe,
            joint([-20.0, 35.0], [-15.0, 26.0], 1.2, 0.04, [0.75, 1.35]),
            joint([-71.0, 76.0], [-53.0, 57.0], 0.8, 0.04, [0.75, 0.75]),
        ],
        tremor: None,
        voluntary: voluntary(
            VoluntaryMode::Cooperative,
            [0.18, 0.18, 0.12],
            0.300,
            0.200,
            Some(FatigueParams {
                tau_s: 60.0,
                floor_fraction: 0.75,
                recovery_tau_s: 600.0,
            }),
        ),
    }
}

fn stroke_spastic() -> PatientParams {
    let mut fe = joint([-73.0, 46.0], [-44.0, 12.0], 2.0, 0.06, [0.5, 4.8]);
    fe.rest_deg = -15.0;
    fe.reflex = Some(ReflexParams {
        stretched_when: Stretch::Increasing,
        velocity_threshold_deg_s: 30.0,
        angle_threshold_deg: -15.0,
        gain_nm_per_rad: 2.0,
        velocity_exponent: 0.17,
        delay_s: 0.040,
        long_latency: Some(LongLatencyParams {
            delay_s: 0.070,
            gain_fraction: 0.5,
        }),
        catch_hold_s: Some(0.150),
    });
    PatientParams {
        joints: [
            fe,
            joint([-15.0, 30.0], [-9.0, 8.0], 1.6, 0.06, [1.0, 1.8]),
            joint([-71.0, 61.0], [-43.0, 15.0], 1.2, 0.06, [1.0, 1.0]),
        ],
        tremor: None,
        voluntary: voluntary(
            VoluntaryMode::Cooperative,
            [0.09, 0.09, 0.06],
            0.400,
            0.300,
            Some(FatigueParams {
                tau_s: 30.0,
                floor_fraction: 0.75,
                recovery_tau_s: 600.0,
            }),
        ),
    }
}

fn parkinsonian() -> PatientParams {
    PatientParams {
        joints: [
            joint([-73.0, 71.0], [-62.0, 60.0], 1.0, 0.04, [0.75, 1.8]),
            joint([-20.0, 35.0], [-17.0, 30.0], 1.2, 0.04, [0.75, 1.35]),
            joint([-71.0, 86.0], [-60.0, 73.0], 0.8, 0.04, [0.75, 0.75]),
        ],
        tremor: Some(TremorParams {
            frequency_hz: 5.0,
            amplitude_nm: [0.15, 0.0, 0.3],
            waxing_fraction: 0.65,
            waxing_s: 30.0,
        }),
        voluntary: voluntary(VoluntaryMode::Off, [0.24, 0.24, 0.16], 0.300, 0.200, None),
    }
}

/// Checks that name the field: `patient: <path> must be …, got <v>`.
struct Check;

impl Check {
    fn finite(v: f64, path: &str) -> Result<(), String> {
        if v.is_finite() {
            Ok(())
        } else {
            Err(format!("patient: {path} must be finite, got {v}"))
        }
    }

    fn pos(v: f64, path: &str) -> Result<(), String> {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(format!("patient: {path} must be finite and > 0, got {v}"))
        }
    }

    fn nonneg(v: f64, path: &str) -> Result<(), String> {
        if v.is_finite() && v >= 0.0 {
            Ok(())
        } else {
            Err(format!("patient: {path} must be finite and >= 0, got {v}"))
        }
    }

    /// lo <= v <= hi (or lo < v when `open_lo`).
    fn within(v: f64, lo: f64, hi: f64, open_lo: bool, path: &str) -> Result<(), String> {
        let above = if open_lo { v > lo } else { v >= lo };
        if v.is_finite() && above && v <= hi {
            Ok(())
        } else {
            let l = if open_lo { '(' } else { '[' };
            Err(format!(
                "patient: {path} must be in {l}{lo}, {hi}], got {v}"
            ))
        }
    }

    fn range(r: [f64; 2], path: &str) -> Result<(), String> {
        Check::finite(r[0], &format!("{path} min"))?;
        Check::finite(r[1], &format!("{path} max"))?;
        if r[0] < r[1] {
            Ok(())
        } else {
            Err(format!(
                "patient: {path} min must be < max, got [{}, {}]",
                r[0], r[1]
            ))
        }
    }
}

impl PatientParams {
    /// Check every field for finiteness, sign, range and ordering; the message names the field
    /// ("patient: joints.FE.passive_range_deg min must be < max, got [10, -5]").
    pub fn validate(&self) -> Result<(), String> {
        for j in Joint::ALL {
            let p = &self.joints[j.index()];
            let at = |f: &str| format!("joints.{}.{f}", j.name());
            let pr = p.passive_range_deg;
            Check::range(pr, &at("passive_range_deg"))?;
            if !(pr[0] <= 0.0 && pr[1] >= 0.0) {
                return Err(format!(
                    "patient: {} must contain 0 (neutral), got [{}, {}]",
                    at("passive_range_deg"),
                    pr[0],
                    pr[1]
                ));
            }
            let ar = p.active_range_deg;
            Check::range(ar, &at("active_range_deg"))?;
            if !(pr[0] <= ar[0] && ar[1] <= pr[1]) {
                return Err(format!(
                    "patient: {} must lie inside passive_range_deg [{}, {}], got [{}, {}]",
                    at("active_range_deg"),
                    pr[0],
                    pr[1],
                    ar[0],
                    ar[1]
                ));
            }
            Check::finite(p.rest_deg, &at("rest_deg"))?;
            if !(pr[0] < p.rest_deg && p.rest_deg < pr[1]) {
                return Err(format!(
                    "patient: {} must lie inside passive_range_deg, got {}",
                    at("rest_deg"),
                    p.rest_deg
                ));
            }
            Check::nonneg(p.stiffness_nm_per_rad, &at("stiffness_nm_per_rad"))?;
            Check::nonneg(p.damping_nms_per_rad, &at("damping_nms_per_rad"))?;
            Check::pos(p.end_feel_width_deg, &at("end_feel_width_deg"))?;
            if 2.0 * p.end_feel_width_deg >= pr[1] - pr[0] {
                return Err(format!(
                    "patient: {} must be < half the passive range ({}), got {}",
                    at("end_feel_width_deg"),
                    0.5 * (pr[1] - pr[0]),
                    p.end_feel_width_deg
                ));
            }
            Check::pos(p.end_feel_rate_per_rad, &at("end_feel_rate_per_rad"))?;
            // e^{k·w} must stay representable: k·w <= 50.
            if p.end_feel_rate_per_rad * p.end_feel_width_deg * DEG > 50.0 {
                return Err(format!(
                    "patient: {} times end_feel_width_deg must be <= 50 (rad), got {}",
                    at("end_feel_rate_per_rad"),
                    p.end_feel_rate_per_rad
                ));
            }
            Check::within(
                p.end_moment_nm[0],
                0.0,
                PASSIVE_TORQUE_MAX_NM,
                true,
                &at("end_moment_nm min"),
            )?;
            Check::within(
                p.end_moment_nm[1],
                0.0,
                PASSIVE_TORQUE_MAX_NM,
                true,
                &at("end_moment_nm max"),
            )?;
            if let Some(r) = &p.reflex {
                let at = |f: &str| format!("joints.{}.reflex.{f}", j.name());
                Check::pos(r.velocity_threshold_deg_s, &at("velocity_threshold_deg_s"))?;
                Check::finite(r.angle_threshold_deg, &at("angle_threshold_deg"))?;
                if !(pr[0] <= r.angle_threshold_deg && r.angle_threshold_deg <= pr[1]) {
                    return Err(format!(
                        "patient: {} must lie inside passive_range_deg, got {}",
                        at("angle_threshold_deg"),
                        r.angle_threshold_deg
                    ));
                }
                Check::nonneg(r.gain_nm_per_rad, &at("gain_nm_per_rad"))?;
                Check::within(
                    r.velocity_exponent,
                    0.0,
                    1.0,
                    false,
                    &at("velocity_exponent"),
                )?;
                Check::within(r.delay_s, 0.0, REFLEX_DELAY_MAX_S, true, &at("delay_s"))?;
                if let Some(ll) = &r.long_latency {
                    Check::within(
                        ll.delay_s,
                        r.delay_s,
                        REFLEX_DELAY_MAX_S,
                        true,
                        &at("long_latency.delay_s"),
                    )?;
                    Check::within(
                        ll.gain_fraction,
                        0.0,
                        1.0,
                        false,
                        &at("long_latency.gain_fraction"),
                    )?;
                }
                if let Some(h) = r.catch_hold_s {
                    Check::within(h, 0.0, 10.0, true, &at("catch_hold_s"))?;
                }
            }
        }
        if let Some(t) = &self.tremor {
            let [lo, hi] = TREMOR_FREQUENCY_RANGE_HZ;
            Check::within(t.frequency_hz, lo, hi, false, "tremor.frequency_hz")?;
            for j in Joint::ALL {
                Check::within(
                    t.amplitude_nm[j.index()],
                    0.0,
                    PASSIVE_TORQUE_MAX_NM,
                    false,
                    &format!("tremor.amplitude_nm.{}", j.name()),
                )?;
            }
            Check::within(
                t.waxing_fraction,
                0.0,
                10.0,
                false,
                "tremor.waxing_fraction",
            )?;
            Check::pos(t.waxing_s, "tremor.waxing_s")?;
        }
        let v = &self.voluntary;
        for j in Joint::ALL {
            Check::within(
                v.strength_nm[j.index()],
                0.0,
                VOLUNTARY_STRENGTH_MAX_NM,
                false,
                &format!("voluntary.strength_nm.{}", j.name()),
            )?;
        }
        Check::within(
            v.delay_s,
            0.0,
            VOLUNTARY_DELAY_MAX_S,
            false,
            "voluntary.delay_s",
        )?;
        Check::nonneg(v.rise_s, "voluntary.rise_s")?;
        Check::pos(v.full_effort_error_deg, "voluntary.full_effort_error_deg")?;
        Check::pos(
            v.full_effort_speed_deg_s,
            "voluntary.full_effort_speed_deg_s",
        )?;
        let b = v.random_band_hz;
        Check::within(b[0], 0.0, 5.0, true, "voluntary.random_band_hz low")?;
        Check::within(b[1], 0.0, 5.0, true, "voluntary.random_band_hz high")?;
        if b[0] >= b[1] {
            return Err(format!(
                "patient: voluntary.random_band_hz low must be < high, got [{}, {}]",
                b[0], b[1]
            ));
        }
        Check::pos(v.reach_hold_s, "voluntary.reach_hold_s")?;
        if let Some(f) = &v.fatigue {
            Check::pos(f.tau_s, "voluntary.fatigue.tau_s")?;
            Check::within(
                f.floor_fraction,
                0.0,
                1.0,
                true,
                "voluntary.fatigue.floor_fraction",
            )?;
            Check::pos(f.recovery_tau_s, "voluntary.fatigue.recovery_tau_s")?;
        }
        Ok(())
    }

    /// [`PatientParams::validate`], and that the delays fit the fixed delay lines at the
    /// sampling period `dt_s` (s). [`Patient::new`] clamps delays that do not.
    pub fn validate_for_period(&self, dt_s: f64) -> Result<(), String> {
        self.validate()?;
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(format!("patient: dt_s must be finite and > 0, got {dt_s}"));
        }
        for j in Joint::ALL {
            if let Some(r) = &self.joints[j.index()].reflex {
                let longest = r.long_latency.map_or(r.delay_s, |l| l.delay_s);
                if periods(longest, dt_s) >= REFLEX_LINE_LEN {
                    return Err(format!(
                        "patient: joints.{}.reflex delays must be < {REFLEX_LINE_LEN} periods of {dt_s} s, got {longest} s",
                        j.name()
                    ));
                }
            }
        }
        if periods(self.voluntary.delay_s, dt_s) >= VOLUNTARY_LINE_LEN {
            return Err(format!(
                "patient: voluntary.delay_s must be < {VOLUNTARY_LINE_LEN} periods of {dt_s} s, got {}",
                self.voluntary.delay_s
            ));
        }
        Ok(())
    }

    /// The true passive range [min, max] per joint (deg).
    pub fn passive_range_deg(&self) -> PerJoint<[f64; 2]> {
        self.joints.map(|j| j.passive_range_deg)
    }

    /// The true active range [min, max] per joint (deg), inside the passive range.
    pub fn active_range_deg(&self) -> PerJoint<[f64; 2]> {
        self.joints.map(|j| j.active_range_deg)
    }
}

fn periods(s: f64, dt_s: f64) -> usize {
    (s / dt_s).round() as usize
}

impl PatientJointParams {
    /// The elastic passive torque (N·m) at θ (deg): linear spring about the resting posture plus
    /// the end-feel, capped at ±PASSIVE_TORQUE_MAX_NM.
    pub fn elastic_nm(&self, theta_deg: f64) -> f64 {
        let [lo, hi] = self.passive_range_deg;
        let w = self.end_feel_width_deg;
        let k = self.end_feel_rate_per_rad;
        let full = (k * w * DEG).exp() - 1.0;
        // The exponent is bounded so that exp stays finite far beyond the limits; the cap
        // applies well before.
        let zone = |depth_deg: f64| ((k * depth_deg * DEG).min(60.0).exp() - 1.0) / full;
        let mut t = -self.stiffness_nm_per_rad * (theta_deg - self.rest_deg) * DEG;
        let up = theta_deg - (hi - w);
        if up > 0.0 {
            t -= self.end_moment_nm[1] * zone(up);
        }
        let down = (lo + w) - theta_deg;
        if down > 0.0 {
            t += self.end_moment_nm[0] * zone(down);
        }
        t.clamp(-PASSIVE_TORQUE_MAX_NM, PASSIVE_TORQUE_MAX_NM)
    }

    /// The whole passive torque (N·m) at θ (deg), θ̇ (deg/s): elastic plus damping, capped.
    pub fn passive_nm(&self, theta_deg: f64, omega_deg_s: f64) -> f64 {
        (self.elastic_nm(theta_deg) - self.damping_nms_per_rad * omega_deg_s * DEG)
            .clamp(-PASSIVE_TORQUE_MAX_NM, PASSIVE_TORQUE_MAX_NM)
    }

    /// The reflex drive before its delay (N·m, opposing the stretch), 0 below the threshold.
    fn reflex_drive_nm(&self, theta_deg: f64, omega_deg_s: f64) -> f64 {
        let Some(r) = &self.reflex else { return 0.0 };
        let dir = r.stretched_when.sign();
        let v = dir * omega_deg_s;
        if v <= r.velocity_threshold_deg_s {
            return 0.0;
        }
        let s = (dir * (theta_deg - r.angle_threshold_deg)).max(0.0) * DEG;
        let factor = (v / r.velocity_threshold_deg_s).powf(r.velocity_exponent);
        -dir * r.gain_nm_per_rad * s * factor
    }
}

/// The patient's torques on each joint in one period (N·m, positive in the +θ direction).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PatientTorque {
    /// Passive tissue: linear spring, damping and end-feel.
    pub passive_nm: PerJoint<f64>,
    /// Stretch reflex (spasticity).
    pub reflex_nm: PerJoint<f64>,
    /// Tremor.
    pub tremor_nm: PerJoint<f64>,
    /// Voluntary effort.
    pub voluntary_nm: PerJoint<f64>,
}

impl PatientTorque {
    /// The sum of the four torques per joint (N·m).
    pub fn total_nm(&self) -> PerJoint<f64> {
        std::array::from_fn(|j| {
            self.passive_nm[j] + self.reflex_nm[j] + self.tremor_nm[j] + self.voluntary_nm[j]
        })
    }
}

/// Where a joint's catch is.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Catch {
    /// Ready: the next reflex drive starts a catch.
    Armed,
    /// Holding `level_nm` (signed) since period `since`.
    Holding { since: u64, level_nm: f64 },
    /// Released: no torque until the delayed drive has fallen to 0.
    Released,
}

/// A simulated patient. Deterministic for a seed; `step` does not allocate.
#[derive(Clone, Debug)]
pub struct Patient {
    p: PatientParams,
    dt_s: f64,
    /// Periods stepped so far.
    step: u64,
    /// Undelayed reflex drive per period (N·m), a ring.
    reflex_line: [PerJoint<f64>; REFLEX_LINE_LEN],
    /// Short- and long-latency delays per joint (periods).
    reflex_delay: PerJoint<usize>,
    reflex_ll_delay: PerJoint<usize>,
    catch_hold: PerJoint<u64>,
    catch: PerJoint<Catch>,
    /// θd per period (deg), a ring, for the cooperative reaction delay.
    theta_d_line: [PerJoint<f64>; VOLUNTARY_LINE_LEN],
    voluntary_delay: usize,
    /// Current (lagged) voluntary push (N·m).
    voluntary_nm: PerJoint<f64>,
    /// 1 − e^(−dt/rise) of the voluntary lag.
    rise: f64,
    /// Fatigue factor F.
    strength: f64,
    tremor_phase_rad: f64,
    /// Random mode: frequencies (Hz) and phases (rad) of the sinusoids per joint.
    random_hz: PerJoint<[f64; RANDOM_COMPONENTS]>,
    random_phase_rad: PerJoint<[f64; RANDOM_COMPONENTS]>,
}

impl Patient {
    /// A patient at the start of a session (unfatigued, no reflex history), sampled every
    /// `dt_s` seconds. Delays that do not fit the delay lines at this period are clamped to
    /// their capacity; [`PatientParams::validate_for_period`] reports them.
    pub fn new(params: PatientParams, dt_s: f64, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut uniform = || -> f64 { StandardUniform.sample(&mut rng) };
        let tremor_phase_rad = TAU * uniform();
        let [lo, hi] = params.voluntary.random_band_hz;
        let mut random_hz = [[0.0; RANDOM_COMPONENTS]; JOINTS];
        let mut random_phase_rad = [[0.0; RANDOM_COMPONENTS]; JOINTS];
        for j in 0..JOINTS {
            for i in 0..RANDOM_COMPONENTS {
                random_hz[j][i] = lo + (hi - lo) * uniform();
                random_phase_rad[j][i] = TAU * uniform();
            }
        }
        let steps = |s: f64, cap: usize| periods(s, dt_s).min(cap - 1);
        let reflex = params.joints.map(|j| j.reflex);
        let rise_s = params.voluntary.rise_s;
        Patient {
            p: params,
            dt_s,
            step: 0,
            reflex_line: [[0.0; JOINTS]; REFLEX_LINE_LEN],
            reflex_delay: reflex.map(|r| r.map_or(0, |r| steps(r.delay_s, REFLEX_LINE_LEN))),
            reflex_ll_delay: reflex.map(|r| {
                r.and_then(|r| r.long_latency)
                    .map_or(0, |l| steps(l.delay_s, REFLEX_LINE_LEN))
            }),
            catch_hold: reflex.map(|r| {
                r.and_then(|r| r.catch_hold_s)
                    .map_or(0, |h| periods(h, dt_s) as u64)
            }),
            catch: [Catch::Armed; JOINTS],
            theta_d_line: [[0.0; JOINTS]; VOLUNTARY_LINE_LEN],
            voluntary_delay: steps(params.voluntary.delay_s, VOLUNTARY_LINE_LEN),
            voluntary_nm: [0.0; JOINTS],
            rise: if rise_s > 0.0 {
                1.0 - (-dt_s / rise_s).exp()
            } else {
                1.0
            },
            strength: 1.0,
            tremor_phase_rad,
            random_hz,
            random_phase_rad,
        }
    }

    /// The parameters this patient was built with.
    pub fn params(&self) -> &PatientParams {
        &self.p
    }

    /// The current fatigue multiplier F of the voluntary strength, in (0, 1].
    pub fn strength_factor(&self) -> f64 {
        self.strength
    }

    /// What the patient tries to do from now on (a therapist's instruction: relax, move as far
    /// as you can, follow the robot). `Off` also drops the current push at once: the model has
    /// no reaction time for letting go, and a push held on a vented robot (nothing but the
    /// patient's own damping against it) would fling the wrist.
    pub fn set_voluntary_mode(&mut self, mode: VoluntaryMode) {
        self.p.voluntary.mode = mode;
        if mode == VoluntaryMode::Off {
            self.voluntary_nm = [0.0; JOINTS];
        }
    }

    /// One sampling period: the patient's torques on each joint (N·m, positive in the +θ
    /// direction) given the true joint state and the reference the robot is following.
    ///
    /// A non-finite angle or rate gives that joint no torque this period (and no reflex drive).
    pub fn step(
        &mut self,
        t_s: f64,
        theta_deg: &PerJoint<f64>,
        omega_deg_s: &PerJoint<f64>,
        theta_d_deg: &PerJoint<f64>,
    ) -> PatientTorque {
        let k = self.step;
        let mut out = PatientTorque::default();
        let ok: PerJoint<bool> =
            std::array::from_fn(|j| theta_deg[j].is_finite() && omega_deg_s[j].is_finite());

        // Passive tissue and the reflex.
        let slot = (k as usize) % REFLEX_LINE_LEN;
        for j in 0..JOINTS {
            let jp = &self.p.joints[j];
            self.reflex_line[slot][j] = if ok[j] {
                out.passive_nm[j] = jp.passive_nm(theta_deg[j], omega_deg_s[j]);
                jp.reflex_drive_nm(theta_deg[j], omega_deg_s[j])
            } else {
                0.0
            };
            let Some(r) = &jp.reflex else { continue };
            let delayed = |d: usize| {
                if (d as u64) <= k {
                    self.reflex_line[(slot + REFLEX_LINE_LEN - d) % REFLEX_LINE_LEN][j]
                } else {
                    0.0
                }
            };
            let mut drive = delayed(self.reflex_delay[j]);
            if let Some(ll) = &r.long_latency {
                drive += ll.gain_fraction * delayed(self.reflex_ll_delay[j]);
            }
            out.reflex_nm[j] = if r.catch_hold_s.is_some() {
                self.catch_step(j, k, drive)
            } else {
                drive
            };
        }

        // Tremor.
        if let Some(tr) = &self.p.tremor {
            let t = t_s.max(0.0);
            let wax = 1.0 + tr.waxing_fraction * (t / tr.waxing_s).min(1.0);
            let s = (TAU * tr.frequency_hz * t + self.tremor_phase_rad).sin();
            for j in 0..JOINTS {
                if ok[j] {
                    out.tremor_nm[j] = tr.amplitude_nm[j] * wax * s;
                }
            }
        }

        // Voluntary effort.
        let vslot = (k as usize) % VOLUNTARY_LINE_LEN;
        if k == 0 {
            // The patient has been watching a still reference before the start.
            self.theta_d_line = [*theta_d_deg; VOLUNTARY_LINE_LEN];
        }
        self.theta_d_line[vslot] = *theta_d_deg;
        let target_d = self.theta_d_line
            [(vslot + VOLUNTARY_LINE_LEN - self.voluntary_delay) % VOLUNTARY_LINE_LEN];
        let v = self.p.voluntary;
        let f = self.strength;
        let mut effort = 0.0;
        let mut efforts = 0;
        for j in 0..JOINTS {
            let s_nm = v.strength_nm[j];
            let sat = |x: f64| {
                if x.is_finite() {
                    x.clamp(-1.0, 1.0)
                } else {
                    0.0
                }
            };
            // The push goes through the rise lag; the reach-limits mode's carrying of the
            // patient's own passive torque (`own`) does not, so that it cancels that torque.
            let mut own = 0.0;
            let intent = if !ok[j] {
                0.0
            } else {
                match v.mode {
                    VoluntaryMode::Off => 0.0,
                    VoluntaryMode::Cooperative => {
                        f * s_nm * sat((target_d[j] - theta_deg[j]) / v.full_effort_error_deg)
                    }
                    VoluntaryMode::Resistive => {
                        -f * s_nm * sat(omega_deg_s[j] / v.full_effort_speed_deg_s)
                    }
                    VoluntaryMode::Random => {
                        let t = t_s.max(0.0);
                        let mut r = 0.0;
                        for i in 0..RANDOM_COMPONENTS {
                            r += (TAU * self.random_hz[j][i] * t + self.random_phase_rad[j][i])
                                .sin();
                        }
                        // Unit RMS, then half of it: RMS ≈ S/2, peaks clipped at S.
                        let unit = r / (RANDOM_COMPONENTS as f64 / 2.0).sqrt();
                        f * s_nm * sat(0.5 * unit)
                    }
                    VoluntaryMode::ReachLimits => {
                        let jp = &self.p.joints[j];
                        let [amin, amax] = jp.active_range_deg;
                        let phase = (t_s.max(0.0) / v.reach_hold_s).floor() as u64;
                        let target = if phase.is_multiple_of(2) { amax } else { amin };
                        own = -f * jp.elastic_nm(theta_deg[j].clamp(amin, amax));
                        // Aiming at where the wrist will be one rise time ahead, so as not to
                        // overshoot the limit by the lag.
                        let ahead = theta_deg[j] + omega_deg_s[j] * v.rise_s;
                        f * s_nm * sat((target - ahead) / v.full_effort_error_deg)
                    }
                }
            };
            self.voluntary_nm[j] += self.rise * (intent - self.voluntary_nm[j]);
            out.voluntary_nm[j] = self.voluntary_nm[j] + own;
            if s_nm > 0.0 && v.mode != VoluntaryMode::Off {
                effort += (out.voluntary_nm[j].abs() / (f * s_nm)).min(1.0);
                efforts += 1;
            }
        }
        if let Some(fp) = &v.fatigue {
            let e = if efforts > 0 {
                effort / efforts as f64
            } else {
                0.0
            };
            let df = -e * (self.strength - fp.floor_fraction) / fp.tau_s
                + (1.0 - e) * (1.0 - self.strength) / fp.recovery_tau_s;
            self.strength = (self.strength + self.dt_s * df).clamp(fp.floor_fraction, 1.0);
        }

        self.step += 1;
        out
    }

    /// The catch of joint `j` at period `k` given the delayed drive: the torque is held at its
    /// largest magnitude since onset for the hold time, then released until the drive is 0.
    fn catch_step(&mut self, j: usize, k: u64, drive: f64) -> f64 {
        let (state, out) = match self.catch[j] {
            Catch::Armed if drive != 0.0 => (
                Catch::Holding {
                    since: k,
                    level_nm: drive,
                },
                drive,
            ),
            Catch::Armed => (Catch::Armed, 0.0),
            Catch::Holding { since, level_nm } => {
                if k - since >= self.catch_hold[j] {
                    (Catch::Released, 0.0)
                } else {
                    let level = if drive.abs() > level_nm.abs() {
                        drive
                    } else {
                        level_nm
                    };
                    (
                        Catch::Holding {
                            since,
                            level_nm: level,
                        },
                        level,
                    )
                }
            }
            Catch::Released if drive == 0.0 => (Catch::Armed, 0.0),
            Catch::Released => (Catch::Released, 0.0),
        };
        self.catch[j] = state;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.001;

    /// −dT/dθ of the elastic torque (N·m/rad) at θ (deg), by central difference.
    fn stiffness(jp: &PatientJointParams, theta_deg: f64) -> f64 {
        let h = 0.01;
        -(jp.elastic_nm(theta_deg + h) - jp.elastic_nm(theta_deg - h)) / (2.0 * h * DEG)
    }

    #[test]
    fn end_feel_rises_steeply_near_each_limit_and_the_range_is_asymmetric() {
        for preset in PatientPreset::ALL {
            let p = preset.params();
            for j in Joint::ALL {
                let jp = &p.joints[j.index()];
                let [lo, hi] = jp.passive_range_deg;
                let w = jp.end_feel_width_deg;
                let k0 = jp.stiffness_nm_per_rad;
                let mid = 0.5 * ((lo + w) + (hi - w));
                let k_mid = stiffness(jp, mid);
                assert!((k_mid - k0).abs() < 1e-6, "{preset:?} {j:?}: mid {k_mid}");
                for (side, limit, inward) in [(0, lo, 1.0), (1, hi, -1.0)] {
                    // No end-feel at its onset: the linear spring alone.
                    let onset = limit + inward * w;
                    let lin = -k0 * (onset - jp.rest_deg) * DEG;
                    assert!((jp.elastic_nm(onset) - lin).abs() < 1e-12);
                    // At the limit the end-feel adds exactly its stated moment (if uncapped).
                    let at = jp.elastic_nm(limit);
                    let expect =
                        -k0 * (limit - jp.rest_deg) * DEG + inward * jp.end_moment_nm[side];
                    if expect.abs() < PASSIVE_TORQUE_MAX_NM {
                        assert!((at - expect).abs() < 1e-9, "{preset:?} {j:?} {side}: {at}");
                    }
                    // The nearest angle to the limit where the torque is not capped.
                    let mut near = limit;
                    while jp.elastic_nm(near + inward * 0.1).abs() >= 0.95 * PASSIVE_TORQUE_MAX_NM {
                        near += inward * 0.1;
                    }
                    let k_near = stiffness(jp, near);
                    let k_onset = stiffness(jp, onset + inward * 0.5);
                    assert!(
                        k_near >= 4.0 * k_mid.max(0.05) && k_near >= 4.0 * k_onset,
                        "{preset:?} {j:?} side {side}: K {k_near} at {near}°, {k_onset} at onset, {k_mid} mid"
                    );
                    // Steeper and steeper toward the limit.
                    let halfway = limit + inward * 0.5 * w;
                    assert!(stiffness(jp, halfway) < k_near);
                }
            }
        }
        // Per direction, not symmetric: flexion ≠ extension, radial ≠ ulnar, pronation ≠
        // supination, in range and in end-feel moment.
        let h = PatientPreset::Healthy.params();
        for j in Joint::ALL {
            let jp = &h.joints[j.index()];
            let [lo, hi] = jp.passive_range_deg;
            assert!(
                (lo + hi).abs() >= 2.0,
                "{j:?} range [{lo}, {hi}] is symmetric"
            );
        }
        let fe = &h.joints[0];
        assert!(fe.elastic_nm(71.0).abs() > 1.5 * fe.elastic_nm(-71.0).abs());
    }

    #[test]
    fn passive_torque_is_capped_and_finite_far_beyond_the_limits() {
        for preset in PatientPreset::ALL {
            for jp in preset.params().joints {
                for th in [-1e6, -500.0, -90.0, 0.0, 90.0, 500.0, 1e6] {
                    for om in [-1e7, 0.0, 1e7] {
                        let t = jp.passive_nm(th, om);
                        assert!(t.is_finite() && t.abs() <= PASSIVE_TORQUE_MAX_NM);
                    }
                }
                assert_eq!(jp.elastic_nm(1e6), -PASSIVE_TORQUE_MAX_NM);
                assert_eq!(jp.elastic_nm(-1e6), PASSIVE_TORQUE_MAX_NM);
            }
        }
        let mut p = Patient::new(PatientPreset::StrokeSpastic.params(), DT, 1);
        let t = p.step(
            0.0,
            &[f64::NAN, 0.0, 0.0],
            &[0.0, f64::INFINITY, 0.0],
            &[0.0; 3],
        );
        assert_eq!(t.total_nm()[0], 0.0);
        assert_eq!(t.total_nm()[1], 0.0);
        assert!(t.total_nm().iter().all(|x| x.is_finite()));
    }

    /// Stroke-spastic with the reflex's catch and long-latency copy taken off.
    fn plain_reflex() -> PatientParams {
        let mut p = PatientPreset::StrokeSpastic.params();
        let r = p.joints[0].reflex.as_mut().unwrap();
        r.catch_hold_s = None;
        r.long_latency = None;
        p
    }

    /// The FE reflex torque per period for a constant state (θ, θ̇) on FE.
    fn reflex_run(p: PatientParams, theta: f64, omega: f64, n: usize) -> Vec<f64> {
        let mut pat = Patient::new(p, DT, 1);
        (0..n)
            .map(|k| {
                let t = pat.step(
                    k as f64 * DT,
                    &[theta, 0.0, 0.0],
                    &[omega, 0.0, 0.0],
                    &[0.0; 3],
                );
                assert_eq!(t.reflex_nm[1], 0.0);
                assert_eq!(t.reflex_nm[2], 0.0);
                t.reflex_nm[0]
            })
            .collect()
    }

    #[test]
    fn the_reflex_fires_only_above_its_velocity_threshold_and_after_its_delay() {
        let p = plain_reflex();
        let r = p.joints[0].reflex.unwrap();
        let thr = r.velocity_threshold_deg_s;
        let delay = (r.delay_s / DT).round() as usize;
        assert_eq!(delay, 40);
        // Below the threshold: never.
        assert!(
            reflex_run(p, 0.0, 0.99 * thr, 500)
                .iter()
                .all(|&x| x == 0.0)
        );
        // Stretching the other way (flexion shortens the flexors): never.
        assert!(
            reflex_run(p, 0.0, -3.0 * thr, 500)
                .iter()
                .all(|&x| x == 0.0)
        );
        // Before the angle threshold (no stretch yet): never.
        assert!(
            reflex_run(p, -20.0, 3.0 * thr, 500)
                .iter()
                .all(|&x| x == 0.0)
        );
        // Above: nothing for `delay` periods, then a torque that opposes the stretch (flexing).
        let out = reflex_run(p, 0.0, 1.01 * thr, 300);
        assert!(
            out[..delay].iter().all(|&x| x == 0.0),
            "{:?}",
            &out[..delay + 1]
        );
        assert!(out[delay..].iter().all(|&x| x < 0.0));
        // G·s·(v/v_thr)^p at 15° of stretch.
        let expect = -r.gain_nm_per_rad * 15.0 * DEG * 1.01f64.powf(r.velocity_exponent);
        assert!((out[delay] - expect).abs() < 1e-12);
        // Faster stretch, more torque (weakly: p = 0.17).
        let fast = reflex_run(p, 0.0, 3.0 * thr, 100);
        assert!(fast[delay] < out[delay]);
        // The long-latency copy adds its part after its own delay.
        let mut ll = plain_reflex();
        ll.joints[0].reflex.as_mut().unwrap().long_latency = Some(LongLatencyParams {
            delay_s: 0.070,
            gain_fraction: 0.5,
        });
        let both = reflex_run(ll, 0.0, 1.01 * thr, 100);
        assert_eq!(both[69], out[69]);
        assert!((both[70] - 1.5 * out[70]).abs() < 1e-12);
    }

    #[test]
    fn a_catch_is_held_then_released_until_the_stretch_stops() {
        let p = PatientPreset::StrokeSpastic.params();
        let r = p.joints[0].reflex.unwrap();
        let delay = (r.delay_s / DT).round() as usize;
        let hold = (r.catch_hold_s.unwrap() / DT).round() as usize;
        let mut pat = Patient::new(p, DT, 1);
        let mut step = |k: usize, omega: f64| {
            pat.step(k as f64 * DT, &[0.0; 3], &[omega, 0.0, 0.0], &[0.0; 3])
                .reflex_nm[0]
        };
        let mut out = Vec::new();
        for k in 0..600 {
            out.push(step(k, 90.0));
        }
        assert!(out[..delay].iter().all(|&x| x == 0.0));
        // Held for the hold time: never weaker than at onset, stronger once the long-latency
        // part arrives.
        let held = &out[delay..delay + hold];
        assert!(held.iter().all(|&x| x < 0.0 && x <= out[delay]));
        assert!(held.windows(2).all(|w| w[1] <= w[0]));
        assert!(out[delay + hold - 1] < out[delay]);
        // Then released, although the stretch goes on.
        assert!(out[delay + hold..].iter().all(|&x| x == 0.0), "released");
        // The stretch stops; once the delayed drive is 0 the catch re-arms and a new stretch
        // catches again after the delay.
        for k in 600..700 {
            assert_eq!(step(k, 0.0), 0.0);
        }
        let again: Vec<f64> = (700..800).map(|k| step(k, 90.0)).collect();
        assert!(again[..delay].iter().all(|&x| x == 0.0));
        assert!(again[delay] < 0.0);
    }

    /// |DFT| of `x` (sampled at DT) at `n_bins` bins of 1/(len·DT) Hz.
    fn spectrum(x: &[f64], n_bins: usize) -> Vec<f64> {
        let n = x.len() as f64;
        (0..n_bins)
            .map(|b| {
                let (mut re, mut im) = (0.0, 0.0);
                for (i, v) in x.iter().enumerate() {
                    let a = TAU * b as f64 * i as f64 / n;
                    re += v * a.cos();
                    im -= v * a.sin();
                }
                (re * re + im * im).sqrt()
            })
            .collect()
    }

    #[test]
    fn the_tremor_peaks_at_its_frequency() {
        for f_hz in [5.0, 7.3] {
            let mut p = PatientPreset::Parkinsonian.params();
            p.tremor.as_mut().unwrap().frequency_hz = f_hz;
            let mut pat = Patient::new(p, DT, 11);
            let n = 4000; // 4 s: bins of 0.25 Hz
            let mut fe = Vec::with_capacity(n);
            for k in 0..n {
                let t = pat.step(k as f64 * DT, &[0.0; 3], &[0.0; 3], &[0.0; 3]);
                assert_eq!(t.tremor_nm[1], 0.0, "AA has no tremor");
                assert!(
                    (t.tremor_nm[2] - 2.0 * t.tremor_nm[0]).abs() < 1e-12,
                    "PS in phase"
                );
                fe.push(t.tremor_nm[0]);
            }
            let s = spectrum(&fe, 80);
            let peak = (0..s.len()).max_by(|&a, &b| s[a].total_cmp(&s[b])).unwrap();
            let bin_hz = 1.0 / (n as f64 * DT);
            let expect = f_hz / bin_hz;
            assert!(
                (peak as f64 - expect).abs() <= 1.0,
                "peak at {} Hz, expected {f_hz}",
                peak as f64 * bin_hz
            );
            // Its amplitude waxes: the last second is larger than the first.
            let amp = |s: &[f64]| s.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            assert!(amp(&fe[3000..]) > amp(&fe[..1000]));
            assert!(amp(&fe[..1000]) <= 0.15 * 1.65 + 1e-12);
        }
    }

    #[test]
    fn fatigue_lowers_the_strength_factor_monotonically_under_sustained_effort() {
        let p = PatientPreset::StrokeSpastic.params();
        let f = p.voluntary.fatigue.unwrap();
        let mut pat = Patient::new(p, DT, 1);
        assert_eq!(pat.strength_factor(), 1.0);
        // The reference is 30° away and the joint does not move: full effort throughout.
        let mut last = 1.0;
        let mut vol_1s = 0.0;
        for k in 0..60_000 {
            let t = pat.step(k as f64 * DT, &[0.0; 3], &[0.0; 3], &[30.0; 3]);
            let s = pat.strength_factor();
            assert!(
                s <= last && s >= f.floor_fraction,
                "step {k}: {s} after {last}"
            );
            last = s;
            if k == 1000 {
                vol_1s = t.voluntary_nm[0];
            }
            if k == 30_000 {
                // Close to floor + (1 − floor)·e^{−t/τ} at t = τ = 30 s (less the rise time).
                let expect = f.floor_fraction + (1.0 - f.floor_fraction) * (-1.0f64).exp();
                assert!(
                    (s - expect).abs() < 0.01,
                    "F(30 s) = {s}, expected ≈ {expect}"
                );
                // The torque weakens with it.
                assert!(t.voluntary_nm[0] < vol_1s && t.voluntary_nm[0] > 0.0);
                assert!((t.voluntary_nm[0] - s * p.voluntary.strength_nm[0]).abs() < 2e-4);
            }
        }
        assert!(last < 0.79);
        // At rest (nothing to do) it recovers.
        for k in 60_000..70_000 {
            pat.step(k as f64 * DT, &[0.0; 3], &[0.0; 3], &[0.0; 3]);
        }
        assert!(pat.strength_factor() > last);
        // Without fatigue the factor stays 1.
        let mut h = Patient::new(PatientPreset::Healthy.params(), DT, 1);
        for k in 0..5000 {
            h.step(k as f64 * DT, &[0.0; 3], &[0.0; 3], &[30.0; 3]);
        }
        assert_eq!(h.strength_factor(), 1.0);
    }

    #[test]
    fn cooperative_follows_the_reference_after_its_reaction_delay() {
        let p = PatientPreset::Healthy.params();
        let delay = (p.voluntary.delay_s / DT).round() as usize;
        let mut pat = Patient::new(p, DT, 1);
        let mut out = Vec::new();
        for k in 0..600 {
            let td = if k >= 100 { 10.0 } else { 0.0 };
            out.push(
                pat.step(k as f64 * DT, &[0.0; 3], &[0.0; 3], &[td, -td, td])
                    .voluntary_nm,
            );
        }
        assert!(out[..100 + delay].iter().all(|v| *v == [0.0; 3]));
        let v = out[100 + delay];
        assert!(v[0] > 0.0 && v[1] < 0.0 && v[2] > 0.0);
        // Saturates at the strength (10° > full-effort error), after the rise time.
        let last = out[599];
        for j in 0..JOINTS {
            assert!(last[j].abs() <= p.voluntary.strength_nm[j]);
            assert!(last[j].abs() > 0.9 * p.voluntary.strength_nm[j]);
        }
    }

    #[test]
    fn resistive_opposes_motion_and_random_stays_within_strength() {
        let mut p = PatientPreset::Healthy.params();
        p.voluntary.mode = VoluntaryMode::Resistive;
        p.voluntary.rise_s = 0.0;
        let mut pat = Patient::new(p, DT, 1);
        let v = pat
            .step(0.0, &[0.0; 3], &[60.0, -10.0, 0.0], &[0.0; 3])
            .voluntary_nm;
        assert_eq!(v[0], -p.voluntary.strength_nm[0]);
        assert!((v[1] - p.voluntary.strength_nm[1] / 3.0).abs() < 1e-12);
        assert_eq!(v[2], 0.0);

        p.voluntary.mode = VoluntaryMode::Random;
        let mut pat = Patient::new(p, DT, 5);
        let xs: Vec<f64> = (0..20_000)
            .map(|k| {
                pat.step(k as f64 * DT, &[0.0; 3], &[0.0; 3], &[0.0; 3])
                    .voluntary_nm[0]
            })
            .collect();
        let s = p.voluntary.strength_nm[0];
        assert!(xs.iter().all(|x| x.abs() <= s));
        let rms = (xs.iter().map(|x| x * x).sum::<f64>() / xs.len() as f64).sqrt();
        assert!(rms > 0.2 * s && rms < 0.8 * s, "rms {rms}");
        // Band-limited: almost no power above 2 Hz (bins of 0.05 Hz over 20 s).
        let sp = spectrum(&xs, 100);
        let low: f64 = sp[..20].iter().map(|x| x * x).sum();
        let high: f64 = sp[40..].iter().map(|x| x * x).sum();
        assert!(high < 0.05 * low, "high {high} low {low}");
    }

    /// A joint driven by the patient alone, with the robot's muscle damping at rest
    /// (≈ 0.3 N·m·s/rad, docs/plant.md), semi-implicit Euler at 1 ms: it settles at each limit
    /// of the active range, overshooting by less than 0.5° on the way.
    #[test]
    fn reach_limits_reaches_the_active_range_and_not_beyond() {
        for preset in PatientPreset::ALL {
            let mut p = preset.params();
            p.voluntary.mode = VoluntaryMode::ReachLimits;
            p.voluntary.fatigue = None;
            p.tremor = None;
            for jp in &mut p.joints {
                jp.reflex = None;
            }
            let hold = p.voluntary.reach_hold_s;
            let mut pat = Patient::new(p, DT, 1);
            let (mut th, mut om) = ([0.0f64; 3], [0.0f64; 3]);
            let inertia = [3e-3, 3e-3, 1.5e-3];
            let mut seen = [[f64::INFINITY, f64::NEG_INFINITY]; 3];
            let mut at_switch = [[0.0; 3]; 2];
            let n = (2.0 * hold / DT) as usize;
            for k in 0..n {
                let t = pat.step(k as f64 * DT, &th, &om, &[0.0; 3]).total_nm();
                for j in 0..JOINTS {
                    let torque = t[j] - 0.3 * om[j] * DEG;
                    om[j] += DT * torque / inertia[j] / DEG;
                    th[j] += DT * om[j];
                    seen[j] = [seen[j][0].min(th[j]), seen[j][1].max(th[j])];
                }
                if k + 1 == n / 2 {
                    at_switch[1] = th;
                }
                if k + 1 == n {
                    at_switch[0] = th;
                }
            }
            let active = p.active_range_deg();
            for j in 0..JOINTS {
                let [amin, amax] = active[j];
                assert!(
                    seen[j][1] <= amax + 0.5 && seen[j][0] >= amin - 0.5,
                    "{preset:?} {j}: {:?}",
                    seen[j]
                );
                assert!(
                    (at_switch[1][j] - amax).abs() < 0.5,
                    "{preset:?} {j}: {} vs {amax}",
                    at_switch[1][j]
                );
                assert!(
                    (at_switch[0][j] - amin).abs() < 0.5,
                    "{preset:?} {j}: {} vs {amin}",
                    at_switch[0][j]
                );
            }
        }
    }

    #[test]
    fn presets_validate_and_state_ranges_with_active_inside_passive() {
        for preset in PatientPreset::ALL {
            let p = preset.params();
            p.validate().unwrap();
            p.validate_for_period(DT).unwrap();
            assert_eq!(PatientPreset::parse(preset.name()), Some(preset));
            let (pr, ar) = (p.passive_range_deg(), p.active_range_deg());
            for j in 0..JOINTS {
                assert!(pr[j][0] < 0.0 && pr[j][1] > 0.0);
                assert!(pr[j][0] <= ar[j][0] && ar[j][0] < ar[j][1] && ar[j][1] <= pr[j][1]);
                assert!(ar[j][0] < p.joints[j].rest_deg && p.joints[j].rest_deg < ar[j][1]);
            }
        }
        assert_eq!(PatientPreset::parse("nominal"), None);
        // The spastic wrist rests flexed and has lost extension.
        let s = PatientPreset::StrokeSpastic.params();
        let h = PatientPreset::Healthy.params();
        assert!(s.joints[0].rest_deg < 0.0);
        assert!(s.passive_range_deg()[0][1] < h.passive_range_deg()[0][1]);
        // The gentle strengths stay well under the robot's ≈ 1.8 N·m per joint.
        for preset in PatientPreset::ALL {
            assert!(
                preset
                    .params()
                    .voluntary
                    .strength_nm
                    .iter()
                    .all(|&s| s <= 0.5)
            );
        }
    }

    /// Every option on, so that every field can be checked.
    fn full() -> PatientParams {
        let mut p = PatientPreset::StrokeSpastic.params();
        let r = p.joints[0].reflex.unwrap();
        for j in 1..JOINTS {
            p.joints[j].reflex = Some(ReflexParams {
                angle_threshold_deg: 0.0,
                ..r
            });
        }
        p.tremor = PatientPreset::Parkinsonian.params().tremor;
        p
    }

    type Setter = Box<dyn Fn(&mut PatientParams, f64)>;

    fn cases() -> Vec<(String, Setter, Vec<f64>)> {
        let mut c: Vec<(String, Setter, Vec<f64>)> = Vec::new();
        let mut add = |path: String, set: Setter, bad: &[f64]| c.push((path, set, bad.to_vec()));
        macro_rules! joint_field {
            ($j:expr, $name:literal, $($field:tt)+) => {{
                let j = $j;
                (
                    format!("joints.{}.{}", Joint::ALL[j].name(), $name),
                    Box::new(move |p: &mut PatientParams, v: f64| p.joints[j].$($field)+ = v) as Setter,
                )
            }};
        }
        macro_rules! reflex_field {
            ($j:expr, $name:literal, $($field:tt)+) => {{
                let j = $j;
                (
                    format!("joints.{}.reflex.{}", Joint::ALL[j].name(), $name),
                    Box::new(move |p: &mut PatientParams, v: f64| {
                        p.joints[j].reflex.as_mut().unwrap().$($field)+ = v
                    }) as Setter,
                )
            }};
        }
        for j in 0..JOINTS {
            let (n, s) = joint_field!(j, "passive_range_deg", passive_range_deg[0]);
            add(n, s, &[10.0, 200.0]);
            let (n, s) = joint_field!(j, "passive_range_deg", passive_range_deg[1]);
            add(n, s, &[-10.0, -200.0]);
            let (n, s) = joint_field!(j, "active_range_deg", active_range_deg[0]);
            add(n, s, &[-100.0, 100.0]);
            let (n, s) = joint_field!(j, "active_range_deg", active_range_deg[1]);
            add(n, s, &[100.0, -100.0]);
            let (n, s) = joint_field!(j, "rest_deg", rest_deg);
            add(n, s, &[-100.0, 100.0]);
            let (n, s) = joint_field!(j, "stiffness_nm_per_rad", stiffness_nm_per_rad);
            add(n, s, &[-0.1]);
            let (n, s) = joint_field!(j, "damping_nms_per_rad", damping_nms_per_rad);
            add(n, s, &[-0.1]);
            let (n, s) = joint_field!(j, "end_feel_width_deg", end_feel_width_deg);
            add(n, s, &[0.0, -1.0, 100.0]);
            let (n, s) = joint_field!(j, "end_feel_rate_per_rad", end_feel_rate_per_rad);
            add(n, s, &[0.0, -1.0, 1e4]);
            let (n, s) = joint_field!(j, "end_moment_nm min", end_moment_nm[0]);
            add(n, s, &[0.0, -1.0, 6.0]);
            let (n, s) = joint_field!(j, "end_moment_nm max", end_moment_nm[1]);
            add(n, s, &[0.0, -1.0, 6.0]);
            let (n, s) = reflex_field!(j, "velocity_threshold_deg_s", velocity_threshold_deg_s);
            add(n, s, &[0.0, -1.0]);
            let (n, s) = reflex_field!(j, "angle_threshold_deg", angle_threshold_deg);
            add(n, s, &[-100.0, 100.0]);
            let (n, s) = reflex_field!(j, "gain_nm_per_rad", gain_nm_per_rad);
            add(n, s, &[-1.0]);
            let (n, s) = reflex_field!(j, "velocity_exponent", velocity_exponent);
            add(n, s, &[-0.1, 1.1]);
            let (n, s) = reflex_field!(j, "delay_s", delay_s);
            add(n, s, &[0.0, -0.01, 0.2]);
            let (n, s) = reflex_field!(
                j,
                "long_latency.delay_s",
                long_latency.as_mut().unwrap().delay_s
            );
            add(n, s, &[0.03, 0.2, -1.0]);
            let (n, s) = reflex_field!(
                j,
                "long_latency.gain_fraction",
                long_latency.as_mut().unwrap().gain_fraction
            );
            add(n, s, &[-0.1, 1.1]);
            add(
                format!("joints.{}.reflex.catch_hold_s", Joint::ALL[j].name()),
                Box::new(move |p, v| p.joints[j].reflex.as_mut().unwrap().catch_hold_s = Some(v)),
                &[0.0, -1.0, 11.0],
            );
        }
        let tremor = |f: fn(&mut TremorParams, f64)| -> Setter {
            Box::new(move |p: &mut PatientParams, v| f(p.tremor.as_mut().unwrap(), v))
        };
        add(
            "tremor.frequency_hz".into(),
            tremor(|t, v| t.frequency_hz = v),
            &[2.9, 12.1, -5.0],
        );
        for j in 0..JOINTS {
            add(
                format!("tremor.amplitude_nm.{}", Joint::ALL[j].name()),
                Box::new(move |p, v| p.tremor.as_mut().unwrap().amplitude_nm[j] = v),
                &[-0.1, 6.0],
            );
        }
        add(
            "tremor.waxing_fraction".into(),
            tremor(|t, v| t.waxing_fraction = v),
            &[-0.1, 11.0],
        );
        add(
            "tremor.waxing_s".into(),
            tremor(|t, v| t.waxing_s = v),
            &[0.0, -1.0],
        );
        for j in 0..JOINTS {
            add(
                format!("voluntary.strength_nm.{}", Joint::ALL[j].name()),
                Box::new(move |p, v| p.voluntary.strength_nm[j] = v),
                &[-0.1, 21.0],
            );
        }
        let vol = |f: fn(&mut VoluntaryParams, f64)| -> Setter {
            Box::new(move |p: &mut PatientParams, v| f(&mut p.voluntary, v))
        };
        add(
            "voluntary.delay_s".into(),
            vol(|x, v| x.delay_s = v),
            &[-0.1, 0.6],
        );
        add("voluntary.rise_s".into(), vol(|x, v| x.rise_s = v), &[-0.1]);
        add(
            "voluntary.full_effort_error_deg".into(),
            vol(|x, v| x.full_effort_error_deg = v),
            &[0.0, -1.0],
        );
        add(
            "voluntary.full_effort_speed_deg_s".into(),
            vol(|x, v| x.full_effort_speed_deg_s = v),
            &[0.0, -1.0],
        );
        add(
            "voluntary.random_band_hz low".into(),
            vol(|x, v| x.random_band_hz[0] = v),
            &[0.0, -0.1, 0.8],
        );
        add(
            "voluntary.random_band_hz".into(),
            vol(|x, v| x.random_band_hz[1] = v),
            &[0.1, 6.0],
        );
        add(
            "voluntary.reach_hold_s".into(),
            vol(|x, v| x.reach_hold_s = v),
            &[0.0, -1.0],
        );
        let fat = |f: fn(&mut FatigueParams, f64)| -> Setter {
            Box::new(move |p: &mut PatientParams, v| f(p.voluntary.fatigue.as_mut().unwrap(), v))
        };
        add(
            "voluntary.fatigue.tau_s".into(),
            fat(|x, v| x.tau_s = v),
            &[0.0, -1.0],
        );
        add(
            "voluntary.fatigue.floor_fraction".into(),
            fat(|x, v| x.floor_fraction = v),
            &[0.0, 1.1],
        );
        add(
            "voluntary.fatigue.recovery_tau_s".into(),
            fat(|x, v| x.recovery_tau_s = v),
            &[0.0, -1.0],
        );
        c
    }

    #[test]
    fn validation_rejects_nan_inf_negative_and_misordered_values_of_every_field() {
        let base = full();
        base.validate().unwrap();
        let cases = cases();
        // 19 fields per joint, 6 tremor (3 amplitudes), 13 voluntary (3 strengths, 3 fatigue).
        assert_eq!(cases.len(), 19 * JOINTS + 6 + 13);
        for (path, set, bad) in &cases {
            for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY]
                .into_iter()
                .chain(bad.iter().copied())
            {
                let mut p = base;
                set(&mut p, v);
                let err = p
                    .validate()
                    .expect_err(&format!("{path} = {v} must be refused"));
                assert!(err.starts_with("patient: "), "{err}");
                assert!(err.contains(path.as_str()), "{path} = {v}: {err}");
            }
        }
        let mut p = base;
        p.joints[0].passive_range_deg = [10.0, -5.0];
        assert_eq!(
            p.validate().unwrap_err(),
            "patient: joints.FE.passive_range_deg min must be < max, got [10, -5]"
        );
        // The delay lines at a period: 0.12 s is 240 periods of 0.5 ms.
        assert!(base.validate_for_period(0.001).is_ok());
        let e = base.validate_for_period(0.0005).unwrap_err();
        assert!(e.contains("joints.FE.reflex"), "{e}");
        assert!(base.validate_for_period(f64::NAN).is_err());
    }

    fn run(preset: PatientPreset, mode: VoluntaryMode, seed: u64) -> Vec<PatientTorque> {
        let mut p = preset.params();
        p.voluntary.mode = mode;
        let mut pat = Patient::new(p, DT, seed);
        (0..3000)
            .map(|k| {
                let t = k as f64 * DT;
                let th = [
                    20.0 * (2.0 * t).sin(),
                    10.0 * t.sin(),
                    -30.0 * (3.0 * t).sin(),
                ];
                let om = [
                    40.0 * (2.0 * t).cos() / DEG * DEG,
                    10.0 * t.cos(),
                    -90.0 * (3.0 * t).cos(),
                ];
                let td = [
                    25.0 * (2.0 * t).sin(),
                    12.0 * t.sin(),
                    -35.0 * (3.0 * t).sin(),
                ];
                pat.step(t, &th, &om, &td)
            })
            .collect()
    }

    #[test]
    fn same_seed_same_torques() {
        for preset in PatientPreset::ALL {
            for mode in [VoluntaryMode::Cooperative, VoluntaryMode::Random] {
                assert_eq!(run(preset, mode, 3), run(preset, mode, 3));
            }
        }
        let a = run(PatientPreset::Parkinsonian, VoluntaryMode::Random, 3);
        let b = run(PatientPreset::Parkinsonian, VoluntaryMode::Random, 4);
        assert_ne!(
            a.iter().map(|t| t.tremor_nm).collect::<Vec<_>>(),
            b.iter().map(|t| t.tremor_nm).collect::<Vec<_>>()
        );
        assert_ne!(
            a.iter().map(|t| t.voluntary_nm).collect::<Vec<_>>(),
            b.iter().map(|t| t.voluntary_nm).collect::<Vec<_>>()
        );
        // Passive torque does not depend on the seed.
        assert_eq!(
            a.iter().map(|t| t.passive_nm).collect::<Vec<_>>(),
            b.iter().map(|t| t.passive_nm).collect::<Vec<_>>()
        );
        let t = a[1234];
        let total = t.total_nm();
        for j in 0..JOINTS {
            assert_eq!(
                total[j],
                t.passive_nm[j] + t.reflex_nm[j] + t.tremor_nm[j] + t.voluntary_nm[j]
            );
        }
    }

    #[test]
    fn params_are_plain_data() {
        // Copy and serde (the CLI's test round-trips the TOML); no heap in the patient.
        fn is_plain<T: Serialize + for<'de> Deserialize<'de> + Copy + PartialEq>() {}
        is_plain::<PatientParams>();
        assert!(std::mem::size_of::<Patient>() < 32 * 1024);
    }
}

#[cfg(test)]
mod stability {
    use super::*;

    /// A joint of the plant's lightest inertia driven only by the patient's torque, held over
    /// each 1 ms period and integrated as the plant does (semi-implicit Euler, 2 sub-steps),
    /// with `extra_c` N·m·s/rad of robot damping: released beyond a passive limit, it comes
    /// back inside the range and settles instead of ringing up (the last second's peak speed is
    /// under a tenth of the whole run's).
    fn release(preset: PatientPreset, j: usize, extra_c: f64, offset_deg: f64) -> (f64, f64) {
        let mut p = preset.params();
        p.voluntary.mode = VoluntaryMode::Off;
        p.tremor = None;
        let inertia = 1.5e-3;
        let mut pat = Patient::new(p, 1e-3, 1);
        let [lo, hi] = p.joints[j].passive_range_deg;
        let mut th = [0.0f64; 3];
        th[j] = if offset_deg > 0.0 {
            hi + offset_deg
        } else {
            lo + offset_deg
        };
        let mut om = [0.0f64; 3];
        let (mut peak, mut peak_late) = (0.0f64, 0.0f64);
        for k in 0..3000 {
            let t = pat.step(k as f64 * 1e-3, &th, &om, &th).total_nm()[j];
            for _ in 0..2 {
                let torque = t - extra_c * om[j] * DEG;
                om[j] += 0.5e-3 * torque / inertia / DEG;
                th[j] += 0.5e-3 * om[j];
            }
            peak = peak.max(om[j].abs());
            if k >= 2000 {
                peak_late = peak_late.max(om[j].abs());
            }
        }
        (th[j], peak_late / peak)
    }

    #[test]
    fn a_joint_released_beyond_a_limit_settles_inside_the_range() {
        for preset in PatientPreset::ALL {
            for j in 0..JOINTS {
                for (extra_c, offset) in [(0.0, 10.0), (0.0, -10.0), (0.3, 30.0), (0.3, -30.0)] {
                    let (th, late) = release(preset, j, extra_c, offset);
                    let [lo, hi] = preset.params().joints[j].passive_range_deg;
                    assert!(
                        th > lo && th < hi && late < 0.1,
                        "{preset:?} joint {j}, c {extra_c}, {offset}° out: θ {th}, last second's peak |ω| {late} of the first's"
                    );
                }
            }
        }
    }
}
