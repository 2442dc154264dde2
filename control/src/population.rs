//! A population robustness study: N plants (and patients) sampled around their presets, every
//! chosen controller run on each, and the statistics a reader needs to judge a controller on a
//! population rather than on one plant: median and 90th percentile, a bootstrap interval on
//! each median, and the paired win rate of the paper's controller against each baseline (same
//! plant, same patient, same noise).
//!
//! Determinism: member i's plant, patient and noise seed come from (seed, i) alone, every
//! (member, controller) run is independent, and results are kept by index, so a study gives
//! the same bits whatever the number of threads, and a study run in shards and merged gives the
//! same bits as one run (tests hold both).
//!
//! Sampling: every numeric field of the plant (and patient) file is multiplied by an
//! independent factor uniform in [1 − spread, 1 + spread], except the fields that are a
//! setting rather than a property ([`FIXED_FIELDS`]); a field that is 0 stays 0 (a term that
//! is off stays off). The M* calibration error is spread as a factor on (1 + error), so a
//! perfect calibration also varies. A sample that fails validation is drawn again (at most
//! [`MAX_DRAWS`] times).

use crate::controllers::{ControllerKind, Gains};
use crate::joint::{Bounds, JOINTS, PerJoint};
use crate::metrics::JointMetrics;
use crate::patient::PatientParams;
use crate::plant::PlantParams;
use crate::sim::{SimConfig, run_summary};
use crate::trajectory::Trajectory;
use rand_chacha::ChaCha8Rng;
use rand_core::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Fields that are settings of the experiment or the hardware, not properties that vary
/// between robots or patients: they are never spread.
pub const FIXED_FIELDS: &[&str] = &[
    "dt_s",
    "substeps",
    "p_min_bar",
    "p_max_bar",
    "p0_bar",
    "stop_deg",
    "period_s",
    "angle_quantum_deg",
    "rate_quantum_deg_s",
    "linear_weight",
    "play_weights",
    "m_star_calibration_error",
    "pulley",
];

/// Draws of one member before a study gives up on a preset whose spread cannot validate.
pub const MAX_DRAWS: usize = 100;

/// Bootstrap resamples per interval.
pub const BOOTSTRAP_RESAMPLES: usize = 2000;

/// What a study is: everything that decides its result. Two shards merge only when their
/// specs are equal.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StudySpec {
    /// What the study is, in words, for reports ("clinical plant, patient healthy, group 2").
    pub label: String,
    /// The plant every member is sampled around.
    pub plant: PlantParams,
    /// The patient every member is sampled around; `None` = the plant's built-in wrist.
    pub patient: Option<PatientParams>,
    /// The trajectory.
    pub trajectory: Trajectory,
    /// Length of each run (s).
    pub duration_s: f64,
    /// Constraint bounds.
    pub bounds: Bounds,
    /// Members in the whole study.
    pub members: usize,
    /// Seed of the sampling, the noise and the bootstrap.
    pub seed: u64,
    /// Relative spread of each parameter (0.3 = ±30 %).
    pub spread: f64,
    /// The controllers, in report order.
    pub gains: Vec<Gains>,
}

/// The figures a study keeps of one run.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunFigures {
    /// Metrics per joint (measured angle).
    pub metrics: PerJoint<JointMetrics>,
    /// Time at the input limit per joint (s).
    pub saturation_s: PerJoint<f64>,
    /// The run reached an end stop or produced a non-finite signal.
    pub fault: bool,
}

/// One member's results: the runs of every controller, in the spec's order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MemberResult {
    /// The member's index in the study.
    pub index: usize,
    /// Per controller.
    pub runs: Vec<RunFigures>,
}

/// A slice of a study: what `--shard K/N` writes and `merge` reads.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Partial {
    /// The study.
    pub spec: StudySpec,
    /// Which shard (1-based) of how many.
    pub shard: [usize; 2],
    /// The members of this shard, by index.
    pub members: Vec<MemberResult>,
}

impl StudySpec {
    /// Check the spec (members ≥ 1, spread in [0, 1), at least one controller, valid plant,
    /// patient and bounds).
    pub fn validate(&self) -> Result<(), String> {
        if self.members == 0 {
            return Err("a study needs at least one member".into());
        }
        if !(self.spread.is_finite() && (0.0..1.0).contains(&self.spread)) {
            return Err(format!("spread must be in [0, 1), got {}", self.spread));
        }
        if self.gains.is_empty() {
            return Err("a study needs at least one controller".into());
        }
        self.plant.validate()?;
        if let Some(p) = &self.patient {
            p.validate()?;
        }
        self.bounds.validate()
    }

    /// The members of shard `k` of `n` (1-based): every n-th member from k − 1.
    pub fn shard_members(&self, k: usize, n: usize) -> Vec<usize> {
        (k.saturating_sub(1)..self.members)
            .step_by(n.max(1))
            .collect()
    }

    /// Member `i`'s experiment: its sampled plant and patient and its noise seed.
    pub fn member(&self, i: usize) -> Result<SimConfig, String> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(i as u64 + 1);
        let mut plant = draw(&self.plant, self.spread, &mut rng, |p: &PlantParams| {
            p.validate()
        })
        .map_err(|e| format!("member {i}: the plant's spread does not validate: {e}"))?;
        let mut calibration = self.plant.m_star_calibration_error;
        for c in &mut calibration {
            *c = (1.0 + *c) * factor(self.spread, &mut rng) - 1.0;
        }
        plant.m_star_calibration_error = calibration;
        let patient = match &self.patient {
            Some(p) => Some(
                draw(p, self.spread, &mut rng, |q: &PatientParams| q.validate()).map_err(|e| {
                    format!("member {i}: the patient's spread does not validate: {e}")
                })?,
            ),
            None => None,
        };
        let noise_seed = rng.next_u64();
        let mut sim = SimConfig::new(
            plant,
            self.trajectory.clone(),
            self.duration_s,
            noise_seed,
            self.bounds,
        );
        if let Some(p) = patient {
            sim = sim.with_patient(p);
        }
        Ok(sim)
    }

    /// Run member `i` with every controller.
    pub fn run_member(&self, i: usize) -> Result<MemberResult, String> {
        let sim = self.member(i)?;
        let setup = sim.loop_setup();
        let stops = sim.plant.joints.map(|j| j.stop_deg);
        let runs = self
            .gains
            .iter()
            .map(|g| {
                g.validate_for(&setup)?;
                let s = run_summary(&sim, &mut g.build(setup));
                let fault = (0..JOINTS).any(|j| {
                    let m = &s.metrics[j];
                    !(s.max_abs_theta_deg[j] < stops[j]
                        && m.rmse_deg.is_finite()
                        && m.e_m_deg.is_finite())
                });
                Ok(RunFigures {
                    metrics: s.metrics,
                    saturation_s: s.saturation_s,
                    fault,
                })
            })
            .collect::<Result<_, String>>()?;
        Ok(MemberResult { index: i, runs })
    }

    /// Run `members` on `threads` threads; `progress(done, total)` after each run of a member.
    /// The result is in the order of `members` whatever the thread count.
    pub fn run(
        &self,
        members: &[usize],
        threads: usize,
        progress: &(dyn Fn(usize, usize) + Sync),
    ) -> Result<Vec<MemberResult>, String> {
        let next = AtomicUsize::new(0);
        let done = AtomicUsize::new(0);
        let threads = threads.clamp(1, members.len().max(1));
        let mut out: Vec<(usize, Result<MemberResult, String>)> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..threads)
                .map(|_| {
                    s.spawn(|| {
                        let mut mine = Vec::new();
                        loop {
                            let k = next.fetch_add(1, Ordering::Relaxed);
                            let Some(&i) = members.get(k) else { break };
                            mine.push((k, self.run_member(i)));
                            progress(done.fetch_add(1, Ordering::Relaxed) + 1, members.len());
                        }
                        mine
                    })
                })
                .collect();
            handles
                .into_iter()
                .flat_map(|h| h.join().expect("a study thread panicked"))
                .collect()
        });
        out.sort_by_key(|(k, _)| *k);
        out.into_iter().map(|(_, r)| r).collect()
    }
}

/// A factor uniform in [1 − spread, 1 + spread].
fn factor(spread: f64, rng: &mut ChaCha8Rng) -> f64 {
    // 53 random bits → [0, 1).
    let u = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
    1.0 + spread * (2.0 * u - 1.0)
}

/// `preset` with every spreadable number scaled by its own factor; drawn again until `valid`.
fn draw<T: Serialize + serde::de::DeserializeOwned>(
    preset: &T,
    spread: f64,
    rng: &mut ChaCha8Rng,
    valid: impl Fn(&T) -> Result<(), String>,
) -> Result<T, String> {
    let base = serde_json::to_value(preset).map_err(|e| e.to_string())?;
    let mut last = String::new();
    for _ in 0..MAX_DRAWS {
        let mut v = base.clone();
        scale_numbers(&mut v, spread, rng, false);
        let t: T = serde_json::from_value(v).map_err(|e| e.to_string())?;
        match valid(&t) {
            Ok(()) => return Ok(t),
            Err(e) => last = e,
        }
    }
    Err(last)
}

fn scale_numbers(v: &mut Value, spread: f64, rng: &mut ChaCha8Rng, fixed: bool) {
    match v {
        Value::Number(n) => {
            // Integers (counts, steps) and fixed fields stay; a zero stays zero.
            if let (false, Some(x), false) = (fixed, n.as_f64(), n.is_u64() || n.is_i64()) {
                let f = factor(spread, rng);
                if x != 0.0
                    && let Some(m) = serde_json::Number::from_f64(x * f)
                {
                    *n = m;
                }
            }
        }
        Value::Array(a) => a
            .iter_mut()
            .for_each(|x| scale_numbers(x, spread, rng, fixed)),
        Value::Object(o) => {
            for (k, x) in o.iter_mut() {
                let f = fixed || FIXED_FIELDS.contains(&k.as_str());
                scale_numbers(x, spread, rng, f);
            }
        }
        _ => {}
    }
}

/// A median, a 90th percentile and the bootstrap 95 % interval on the median.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    /// The median.
    pub median: f64,
    /// The 90th percentile.
    pub p90: f64,
    /// 2.5th percentile of the bootstrap medians.
    pub median_lo: f64,
    /// 97.5th percentile of the bootstrap medians.
    pub median_hi: f64,
}

/// One controller's figures for one joint over the population.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointStudy {
    /// RMSE (deg).
    pub rmse_deg: Spread,
    /// e_m (deg).
    pub e_m_deg: Spread,
    /// Constraint violations (entries).
    pub violations: Spread,
    /// Time at the input limit (s).
    pub saturation_s: Spread,
}

/// One controller over the population.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControllerStudy {
    /// The controller's name.
    pub controller: String,
    /// Per joint, FE, AA, PS.
    pub joints: PerJoint<JointStudy>,
    /// Runs that faulted (reached an end stop, or a non-finite signal).
    pub faults: usize,
    /// Against the paper's controller (absent for itself and when it is not in the study): the
    /// share of members on which DLFNN-NTSMC's RMSE is lower than this controller's, per joint
    /// (ties count a half).
    pub dlfnn_ntsmc_win_rate: Option<PerJoint<f64>>,
}

/// The result of a study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Study {
    /// The study.
    pub spec: StudySpec,
    /// Per controller, in the spec's order.
    pub controllers: Vec<ControllerStudy>,
}

/// The statistics of a whole study from its members' results (all of them, any order).
pub fn statistics(spec: &StudySpec, members: &[MemberResult]) -> Result<Study, String> {
    let mut sorted: Vec<&MemberResult> = members.iter().collect();
    sorted.sort_by_key(|m| m.index);
    let complete =
        sorted.len() == spec.members && sorted.iter().enumerate().all(|(i, m)| m.index == i);
    if !complete {
        return Err(format!(
            "the results hold {} members, not exactly members 0..{}: a shard is missing or \
             given twice",
            sorted.len(),
            spec.members
        ));
    }
    if let Some(m) = sorted.iter().find(|m| m.runs.len() != spec.gains.len()) {
        return Err(format!(
            "member {} has {} runs for {} controllers",
            m.index,
            m.runs.len(),
            spec.gains.len()
        ));
    }
    let paper = spec
        .gains
        .iter()
        .position(|g| g.kind() == ControllerKind::DlfnnNtsmc);
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
    rng.set_stream(u64::MAX);
    let controllers = spec
        .gains
        .iter()
        .enumerate()
        .map(|(c, g)| {
            let col = |f: &dyn Fn(&RunFigures) -> f64| -> Vec<f64> {
                sorted.iter().map(|m| f(&m.runs[c])).collect()
            };
            let joints = std::array::from_fn(|j| JointStudy {
                rmse_deg: spread(&col(&|r| r.metrics[j].rmse_deg), &mut rng),
                e_m_deg: spread(&col(&|r| r.metrics[j].e_m_deg), &mut rng),
                violations: spread(&col(&|r| f64::from(r.metrics[j].violations)), &mut rng),
                saturation_s: spread(&col(&|r| r.saturation_s[j]), &mut rng),
            });
            let dlfnn_ntsmc_win_rate = paper.filter(|&p| p != c).map(|p| {
                std::array::from_fn(|j| {
                    let wins: f64 = sorted
                        .iter()
                        .map(|m| {
                            let (a, b) =
                                (m.runs[p].metrics[j].rmse_deg, m.runs[c].metrics[j].rmse_deg);
                            match a.total_cmp(&b) {
                                std::cmp::Ordering::Less => 1.0,
                                std::cmp::Ordering::Equal => 0.5,
                                std::cmp::Ordering::Greater => 0.0,
                            }
                        })
                        .sum();
                    wins / sorted.len() as f64
                })
            });
            ControllerStudy {
                controller: g.kind().name().to_owned(),
                joints,
                faults: sorted.iter().filter(|m| m.runs[c].fault).count(),
                dlfnn_ntsmc_win_rate,
            }
        })
        .collect();
    Ok(Study {
        spec: spec.clone(),
        controllers,
    })
}

/// Merge shards: their specs must be equal and their members together exactly the study's.
/// Returns the study and the members' results (for plots).
pub fn merge(parts: Vec<Partial>) -> Result<(Study, Vec<MemberResult>), String> {
    let first = parts.first().ok_or("nothing to merge")?;
    if let Some((i, _)) = parts.iter().enumerate().find(|(_, p)| p.spec != first.spec) {
        return Err(format!(
            "part {} is from a different study than part 1 (plant, patient, seed, members, \
             spread, trajectory or controllers differ)",
            i + 1
        ));
    }
    let spec = first.spec.clone();
    let members: Vec<MemberResult> = parts.into_iter().flat_map(|p| p.members).collect();
    Ok((statistics(&spec, &members)?, members))
}

/// The q-quantile of sorted finite-or-infinite values, linear between order statistics.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    match sorted.len() {
        0 => f64::NAN,
        1 => sorted[0],
        n => {
            let h = q * (n - 1) as f64;
            let (i, frac) = (h.floor() as usize, h - h.floor());
            if i + 1 >= n {
                sorted[n - 1]
            } else if frac == 0.0 || sorted[i] == sorted[i + 1] {
                sorted[i]
            } else {
                sorted[i] + frac * (sorted[i + 1] - sorted[i])
            }
        }
    }
}

fn spread(values: &[f64], rng: &mut ChaCha8Rng) -> Spread {
    let mut s = values.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    let mut medians: Vec<f64> = (0..BOOTSTRAP_RESAMPLES)
        .map(|_| {
            let mut r: Vec<f64> = (0..n)
                .map(|_| values[(rng.next_u64() % n as u64) as usize])
                .collect();
            r.sort_by(f64::total_cmp);
            quantile(&r, 0.5)
        })
        .collect();
    medians.sort_by(f64::total_cmp);
    Spread {
        median: quantile(&s, 0.5),
        p90: quantile(&s, 0.9),
        median_lo: quantile(&medians, 0.025),
        median_hi: quantile(&medians, 0.975),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::Preset;

    fn spec(members: usize, seconds: f64) -> StudySpec {
        StudySpec {
            label: "test".into(),
            plant: Preset::Clinical.params(),
            patient: None,
            trajectory: Trajectory::Group2,
            duration_s: seconds,
            bounds: Bounds::PAPER,
            members,
            seed: 11,
            spread: 0.3,
            gains: ControllerKind::ALL
                .iter()
                .map(|&k| Gains::default_for(k))
                .collect(),
        }
    }

    #[test]
    fn members_differ_from_each_other_and_from_the_preset_within_the_spread() {
        let s = spec(3, 1.0);
        let (a, b) = (s.member(0).unwrap(), s.member(1).unwrap());
        assert_ne!(a.plant, b.plant);
        assert_ne!(a.seed, b.seed);
        assert_eq!(
            s.member(1).unwrap().plant,
            b.plant,
            "a member is a function of (seed, i)"
        );
        let (p, q) = (s.plant, a.plant);
        let ratio = q.muscle.f1_n_per_bar / p.muscle.f1_n_per_bar;
        assert!((0.7..=1.3).contains(&ratio) && ratio != 1.0, "{ratio}");
        // Settings stay; a term that is off stays off.
        assert_eq!(
            (q.dt_s, q.substeps, q.valve.p_max_bar),
            (p.dt_s, p.substeps, p.valve.p_max_bar)
        );
        assert_eq!(q.muscle.f0_n, 0.0);
        assert_eq!(
            q.hysteresis.unwrap().play_weights,
            p.hysteresis.unwrap().play_weights
        );
        // The calibration error moves as a factor on (1 + error).
        for j in 0..JOINTS {
            let f = (1.0 + q.m_star_calibration_error[j]) / (1.0 + p.m_star_calibration_error[j]);
            assert!((0.7..=1.3).contains(&f));
        }
    }

    #[test]
    fn a_study_is_the_same_on_one_thread_or_two_and_in_shards() {
        let s = spec(4, 12.0);
        let all: Vec<usize> = (0..s.members).collect();
        let one = s.run(&all, 1, &|_, _| {}).unwrap();
        let two = s.run(&all, 2, &|_, _| {}).unwrap();
        assert_eq!(one, two);
        let whole = statistics(&s, &one).unwrap();
        // Shards through their JSON files, merged in the wrong order.
        let parts: Vec<Partial> = [2usize, 1]
            .iter()
            .map(|&k| {
                let members = s.run(&s.shard_members(k, 2), 2, &|_, _| {}).unwrap();
                let p = Partial {
                    spec: s.clone(),
                    shard: [k, 2],
                    members,
                };
                serde_json::from_str(&serde_json::to_string(&p).unwrap()).unwrap()
            })
            .collect();
        let (merged, _) = merge(parts.clone()).unwrap();
        assert_eq!(
            serde_json::to_string(&merged).unwrap(),
            serde_json::to_string(&whole).unwrap()
        );
        // A missing shard or a shard of another study is refused.
        assert!(merge(parts[..1].to_vec()).unwrap_err().contains("missing"));
        let mut other = parts[1].clone();
        other.spec.seed += 1;
        assert!(
            merge(vec![parts[0].clone(), other])
                .unwrap_err()
                .contains("different study")
        );
        assert!(merge(vec![parts[0].clone(), parts[0].clone(), parts[1].clone()]).is_err());
    }

    #[test]
    fn quantiles_intervals_and_win_rates() {
        let v: Vec<f64> = (1..=11).map(f64::from).collect();
        assert_eq!(quantile(&v, 0.5), 6.0);
        assert!((quantile(&v, 0.9) - 10.0).abs() < 1e-12);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let s = spread(&v, &mut rng);
        assert!(s.median_lo <= s.median && s.median <= s.median_hi);
        assert!(s.median_lo >= 1.0 && s.median_hi <= 11.0 && s.median_hi > s.median_lo);
        // Win rate: the paper's controller lower on 2 of 3 members, a tie on the third.
        let sp = StudySpec {
            members: 3,
            gains: vec![
                Gains::default_for(ControllerKind::DlfnnNtsmc),
                Gains::default_for(ControllerKind::Pid),
            ],
            ..spec(3, 1.0)
        };
        let m = |rmse: f64| {
            let jm = JointMetrics {
                rmse_deg: rmse,
                ..JointMetrics::default()
            };
            RunFigures {
                metrics: [jm; JOINTS],
                saturation_s: [0.0; JOINTS],
                fault: false,
            }
        };
        let members: Vec<MemberResult> = [(1.0, 2.0), (1.0, 3.0), (2.0, 2.0)]
            .iter()
            .enumerate()
            .map(|(i, &(a, b))| MemberResult {
                index: i,
                runs: vec![m(a), m(b)],
            })
            .collect();
        let st = statistics(&sp, &members).unwrap();
        assert_eq!(st.controllers[0].dlfnn_ntsmc_win_rate, None);
        let w = st.controllers[1].dlfnn_ntsmc_win_rate.unwrap();
        assert!((w[0] - 2.5 / 3.0).abs() < 1e-12, "{w:?}");
    }
}
