//! Batch metrics of one joint over a full-rate trace (DESIGN §3.6, docs/metrics.md):
//! e_m, t_s, RMSE (eq 58), band error, constraint violations, max |u|, and the recovery after
//! a disturbance pulse.
//!
//! Sample k of a trace is at t_k = k·dt. Windows are half-open in time and are turned into
//! sample indices with a tolerance of 1e-9 samples, so "t ≥ 10 s" includes the sample at
//! k·dt = 10 s even when k·dt rounds to 9.999999999999998.
//!
//! Conventions (see docs/metrics.md):
//! - an empty window contributes 0.0 (max and RMSE), never NaN;
//! - a non-finite e1 or u counts as an infinitely large value: maxima and RMSE become
//!   `f64::INFINITY`, such a sample is never inside the band, and a non-finite constrained
//!   quantity is a violation. (serde_json writes infinity as `null`; callers storing JSON must
//!   handle that.)

use serde::{Deserialize, Serialize};

use crate::{BoundTarget, Bounds, Joint};

/// Length of the window after the pulse start in which recovery and the maximum deviation
/// are measured (s).
pub const RECOVERY_WINDOW_S: f64 = 5.0;

/// What the metrics are computed over, and how.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MetricsConfig {
    /// Sampling period of the trace (s), finite and > 0.
    pub dt_s: f64,
    /// e_m is the maximum |e1| over t < `e_m_window_s` (paper: 5 s).
    pub e_m_window_s: f64,
    /// RMSE, band and the settled state are evaluated over t ≥ `steady_from_s` (paper: 10 s).
    pub steady_from_s: f64,
    /// The abrupt-disturbance window (start, end) in s, if the run has one.
    pub pulse_window_s: Option<(f64, f64)>,
    /// How long after the pulse end samples stay excluded from band and t_s (s), default 1.
    pub recovery_allowance_s: f64,
    /// The constraint bounds that define a violation.
    pub bounds: Bounds,
}

impl MetricsConfig {
    /// The paper's conventions: e_m over the first 5 s, RMSE and band from 10 s, 1 s recovery
    /// allowance after the pulse.
    pub fn paper(dt_s: f64, pulse: Option<(f64, f64)>, bounds: Bounds) -> Self {
        Self {
            dt_s,
            e_m_window_s: 5.0,
            steady_from_s: 10.0,
            pulse_window_s: pulse,
            recovery_allowance_s: 1.0,
            bounds,
        }
    }

    /// Check that dt is finite and > 0, the windows are finite and ≥ 0, the pulse window is
    /// finite and ordered, and the bounds are valid. [`joint_metrics`] does not call this.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.dt_s.is_finite() && self.dt_s > 0.0) {
            return Err(format!("dt_s must be finite and > 0, got {}", self.dt_s));
        }
        for (what, x) in [
            ("e_m_window_s", self.e_m_window_s),
            ("steady_from_s", self.steady_from_s),
            ("recovery_allowance_s", self.recovery_allowance_s),
        ] {
            if !(x.is_finite() && x >= 0.0) {
                return Err(format!("{what} must be finite and >= 0, got {x}"));
            }
        }
        if let Some((s, e)) = self.pulse_window_s
            && !(s.is_finite() && e.is_finite() && s <= e)
        {
            return Err(format!(
                "pulse_window_s must be finite with start <= end, got ({s}, {e})"
            ));
        }
        self.bounds.validate()
    }
}

/// One joint's full-rate trace. Sample k is at t = k·dt_s. The slices should have the same
/// length; e1-based metrics use `e1_deg`, violations use the common prefix of the two
/// constrained quantities, max |u| uses `u_bar`.
#[derive(Clone, Copy, Debug)]
pub struct JointTrace<'a> {
    /// Which joint this is (selects its bounds).
    pub joint: Joint,
    /// Tracking error e1 = θ − θd (deg).
    pub e1_deg: &'a [f64],
    /// Tracking error e2 = θ̇ − θ̇d (deg/s).
    pub e2_deg_s: &'a [f64],
    /// Joint angle θ (deg).
    pub theta_deg: &'a [f64],
    /// Joint angular velocity θ̇ (deg/s).
    pub omega_deg_s: &'a [f64],
    /// Control input u = ΔP (bar).
    pub u_bar: &'a [f64],
}

/// The metrics of one joint (all zero, with no pulse figures, by default). JSON field names
/// are a contract.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointMetrics {
    /// max |e1| over t < e_m_window_s (deg): the paper's e_m (its "overshoot" figures).
    pub e_m_deg: f64,
    /// Settling time (s): the earliest T with |e1(t)| ≤ band for every t ≥ T outside the
    /// excluded pulse interval; 0 if the error never leaves the band.
    pub t_s_s: f64,
    /// sqrt(mean e1²) over t ≥ steady_from_s, every sample including the pulse (deg), eq 58.
    pub rmse_deg: f64,
    /// max |e1| over t ≥ steady_from_s outside [pulse start, pulse end + allowance) (deg).
    pub band_deg: f64,
    /// Number of distinct entries into violation (|x| ≥ θ̄ or |v| ≥ θ̄v).
    pub violations: u32,
    /// Number of violating samples × dt (s).
    pub violation_time_s: f64,
    /// max |u| over the whole trace (bar).
    pub max_abs_u_bar: f64,
    /// With a pulse: time from the pulse start until |e1| is back within the band for the
    /// rest of the recovery window (s); 0 if it never leaves. `None` without a pulse or when
    /// the trace ends before the pulse starts.
    pub recovery_s: Option<f64>,
    /// With a pulse: max |e1| in [pulse start, pulse start + 5 s) (deg). `None` as above.
    pub pulse_max_dev_deg: Option<f64>,
}

/// The first sample index k with k·dt ≥ t (tolerance 1e-9 samples). Saturates: a negative or
/// NaN ratio gives 0, an infinite one `usize::MAX`.
fn index_at(t_s: f64, dt_s: f64) -> usize {
    // `as` saturates float-to-integer casts (NaN → 0).
    (t_s / dt_s - 1e-9).ceil() as usize
}

/// |x|, with a non-finite x counting as infinitely large.
#[inline]
fn abs_err(x: f64) -> f64 {
    if x.is_finite() {
        x.abs()
    } else {
        f64::INFINITY
    }
}

/// max |x| over the samples; 0 for none.
fn max_abs<'a>(xs: impl Iterator<Item = &'a f64>) -> f64 {
    xs.fold(0.0f64, |m, &x| m.max(abs_err(x)))
}

/// True when e1 is outside the band (a non-finite sample is never inside).
#[inline]
fn outside_band(e1: f64, band: f64) -> bool {
    !e1.is_finite() || e1.abs() > band
}

/// The metrics of one joint. See [`JointMetrics`] for each definition and the module docs for
/// empty windows and non-finite samples. `cfg` should pass [`MetricsConfig::validate`];
/// otherwise the result is unspecified (times may be NaN if dt is).
pub fn joint_metrics(cfg: &MetricsConfig, tr: &JointTrace) -> JointMetrics {
    let dt = cfg.dt_s;
    let e1 = tr.e1_deg;
    let n = e1.len();

    let k_em = index_at(cfg.e_m_window_s, dt).min(n);
    let e_m_deg = max_abs(e1[..k_em].iter());

    let k_ss = index_at(cfg.steady_from_s, dt).min(n);
    let steady = &e1[k_ss..];
    let rmse_deg = if steady.is_empty() {
        0.0
    } else {
        let sum_sq: f64 = steady.iter().map(|&x| abs_err(x) * abs_err(x)).sum();
        (sum_sq / steady.len() as f64).sqrt()
    };

    // Excluded sample range [k0, k1) around the pulse.
    let excluded = cfg.pulse_window_s.map(|(start, end)| {
        (
            index_at(start, dt),
            index_at(end + cfg.recovery_allowance_s, dt),
        )
    });
    let is_excluded = |k: usize| excluded.is_some_and(|(k0, k1)| k >= k0 && k < k1);

    let band_deg = (k_ss..n)
        .filter(|&k| !is_excluded(k))
        .fold(0.0f64, |m, k| m.max(abs_err(e1[k])));

    let t_s_s = (0..n)
        .rev()
        .find(|&k| !is_excluded(k) && outside_band(e1[k], band_deg))
        .map_or(0.0, |k| (k + 1) as f64 * dt);

    let (violations, violating_samples) = count_violations(&cfg.bounds, tr);

    let (recovery_s, pulse_max_dev_deg) = match cfg.pulse_window_s {
        Some((start, _)) if index_at(start, dt) < n => {
            let k0 = index_at(start, dt);
            let k1 = index_at(start + RECOVERY_WINDOW_S, dt).min(n);
            let recovery = (k0..k1)
                .rev()
                .find(|&k| outside_band(e1[k], band_deg))
                .map_or(0.0, |k| ((k + 1) as f64 * dt - start).max(0.0));
            (Some(recovery), Some(max_abs(e1[k0..k1].iter())))
        }
        _ => (None, None),
    };

    JointMetrics {
        e_m_deg,
        t_s_s,
        rmse_deg,
        band_deg,
        violations,
        violation_time_s: violating_samples as f64 * dt,
        max_abs_u_bar: max_abs(tr.u_bar.iter()),
        recovery_s,
        pulse_max_dev_deg,
    }
}

/// The indices, in order, of the samples greater than every later sample (right-to-left
/// maxima), with their |e1| (non-finite as +∞). For any threshold, the last sample outside it
/// is the last entry outside it: an entry's every successor is smaller, so the last sample
/// over a threshold is always one of them. Holds as many entries as the error has "records
/// from the right" (at most the window's length; a decaying error keeps them all).
#[derive(Clone, Debug, Default)]
struct LastAbove {
    entries: Vec<(usize, f64)>,
}

impl LastAbove {
    fn push(&mut self, k: usize, v: f64) {
        while self.entries.last().is_some_and(|&(_, w)| w <= v) {
            self.entries.pop();
        }
        self.entries.push((k, v));
    }

    /// The last index whose value is outside the band (see [`outside_band`]).
    fn last_outside(&self, band: f64) -> Option<usize> {
        // Values fall along the entries; find the last one outside.
        let n = self
            .entries
            .partition_point(|&(_, v)| v.is_infinite() || v > band);
        n.checked_sub(1).map(|i| self.entries[i].0)
    }
}

/// [`joint_metrics`] computed sample by sample, holding no trace: bit for bit the same
/// result (a test holds them equal). Memory: the right-to-left maxima of |e1| before the
/// steady window and in the recovery window, at most their lengths (10 s and 5 s of samples
/// with the paper's windows), whatever the run's length.
#[derive(Clone, Debug)]
pub struct OnlineMetrics {
    cfg: MetricsConfig,
    joint: usize,
    k: usize,
    k_em: usize,
    k_ss: usize,
    excluded: Option<(usize, usize)>,
    recovery: Option<(usize, usize)>,
    e_m: f64,
    sum_sq: f64,
    steady_n: usize,
    band: f64,
    /// Samples before the steady window that may end up outside the band.
    before_steady: LastAbove,
    /// The last non-finite sample in the steady window (never inside the band).
    last_bad_steady: Option<usize>,
    in_recovery: LastAbove,
    recovery_max: f64,
    entries: u32,
    violating: u64,
    was_violating: bool,
    max_u: f64,
}

impl OnlineMetrics {
    /// An accumulator for joint `joint` under `cfg` (which should pass
    /// [`MetricsConfig::validate`]).
    pub fn new(cfg: &MetricsConfig, joint: Joint) -> Self {
        let dt = cfg.dt_s;
        OnlineMetrics {
            cfg: *cfg,
            joint: joint.index(),
            k: 0,
            k_em: index_at(cfg.e_m_window_s, dt),
            k_ss: index_at(cfg.steady_from_s, dt),
            excluded: cfg.pulse_window_s.map(|(start, end)| {
                (
                    index_at(start, dt),
                    index_at(end + cfg.recovery_allowance_s, dt),
                )
            }),
            recovery: cfg
                .pulse_window_s
                .map(|(start, _)| (index_at(start, dt), index_at(start + RECOVERY_WINDOW_S, dt))),
            e_m: 0.0,
            sum_sq: 0.0,
            steady_n: 0,
            band: 0.0,
            before_steady: LastAbove::default(),
            last_bad_steady: None,
            in_recovery: LastAbove::default(),
            recovery_max: 0.0,
            entries: 0,
            violating: 0,
            was_violating: false,
            max_u: 0.0,
        }
    }

    /// Add the next sample: e1, e2 (deg, deg/s), θ, θ̇ (deg, deg/s) and u (bar).
    #[inline]
    pub fn push(
        &mut self,
        e1_deg: f64,
        e2_deg_s: f64,
        theta_deg: f64,
        omega_deg_s: f64,
        u_bar: f64,
    ) {
        let k = self.k;
        self.k += 1;
        let a = abs_err(e1_deg);
        if k < self.k_em {
            self.e_m = self.e_m.max(a);
        }
        let excluded = self.excluded.is_some_and(|(k0, k1)| k >= k0 && k < k1);
        if k >= self.k_ss {
            self.sum_sq += a * a;
            self.steady_n += 1;
            if !excluded {
                self.band = self.band.max(a);
                if !e1_deg.is_finite() {
                    self.last_bad_steady = Some(k);
                }
            }
        } else if !excluded {
            self.before_steady.push(k, a);
        }
        if let Some((k0, k1)) = self.recovery
            && k >= k0
            && k < k1
        {
            self.in_recovery.push(k, a);
            self.recovery_max = self.recovery_max.max(a);
        }
        let j = self.joint;
        let b = &self.cfg.bounds;
        let (x, v) = match b.target {
            BoundTarget::Error => (e1_deg, e2_deg_s),
            BoundTarget::State => (theta_deg, omega_deg_s),
        };
        let violating = abs_err(x) >= b.theta_max_deg[j] || abs_err(v) >= b.theta_v_max_deg_s[j];
        if violating {
            self.violating += 1;
            if !self.was_violating {
                self.entries = self.entries.saturating_add(1);
            }
        }
        self.was_violating = violating;
        self.max_u = self.max_u.max(abs_err(u_bar));
    }

    /// The metrics of the samples pushed so far.
    pub fn finish(&self) -> JointMetrics {
        let dt = self.cfg.dt_s;
        let n = self.k;
        let band = self.band;
        let rmse_deg = if self.steady_n == 0 {
            0.0
        } else {
            (self.sum_sq / self.steady_n as f64).sqrt()
        };
        let t_s_s = self
            .last_bad_steady
            .or_else(|| self.before_steady.last_outside(band))
            .map_or(0.0, |k| (k + 1) as f64 * dt);
        let (recovery_s, pulse_max_dev_deg) = match (self.cfg.pulse_window_s, self.recovery) {
            (Some((start, _)), Some((k0, _))) if k0 < n => {
                let recovery = self
                    .in_recovery
                    .last_outside(band)
                    .map_or(0.0, |k| ((k + 1) as f64 * dt - start).max(0.0));
                (Some(recovery), Some(self.recovery_max))
            }
            _ => (None, None),
        };
        JointMetrics {
            e_m_deg: self.e_m,
            t_s_s,
            rmse_deg,
            band_deg: band,
            violations: self.entries,
            violation_time_s: self.violating as f64 * dt,
            max_abs_u_bar: self.max_u,
            recovery_s,
            pulse_max_dev_deg,
        }
    }
}

/// (number of entries into violation, number of violating samples).
fn count_violations(bounds: &Bounds, tr: &JointTrace) -> (u32, u64) {
    let j = tr.joint.index();
    let (x_max, v_max) = (bounds.theta_max_deg[j], bounds.theta_v_max_deg_s[j]);
    let (xs, vs) = match bounds.target {
        BoundTarget::Error => (tr.e1_deg, tr.e2_deg_s),
        BoundTarget::State => (tr.theta_deg, tr.omega_deg_s),
    };
    let mut entries = 0u32;
    let mut samples = 0u64;
    let mut was_violating = false;
    for (&x, &v) in xs.iter().zip(vs) {
        let violating = abs_err(x) >= x_max || abs_err(v) >= v_max;
        if violating {
            samples += 1;
            if !was_violating {
                entries = entries.saturating_add(1);
            }
        }
        was_violating = violating;
    }
    (entries, samples)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A trace with e1 given and the other signals zero (or given).
    struct Owned {
        e1: Vec<f64>,
        e2: Vec<f64>,
        theta: Vec<f64>,
        omega: Vec<f64>,
        u: Vec<f64>,
    }

    impl Owned {
        fn from_e1(e1: Vec<f64>) -> Self {
            let n = e1.len();
            Self {
                e1,
                e2: vec![0.0; n],
                theta: vec![0.0; n],
                omega: vec![0.0; n],
                u: vec![0.0; n],
            }
        }

        fn trace(&self, joint: Joint) -> JointTrace<'_> {
            JointTrace {
                joint,
                e1_deg: &self.e1,
                e2_deg_s: &self.e2,
                theta_deg: &self.theta,
                omega_deg_s: &self.omega,
                u_bar: &self.u,
            }
        }
    }

    fn signal(n: usize, dt: f64, f: impl Fn(f64) -> f64) -> Vec<f64> {
        (0..n).map(|k| f(k as f64 * dt)).collect()
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn constant_error() {
        let dt = 0.01;
        let mut o = Owned::from_e1(vec![-0.7; 2000]);
        o.u = signal(2000, dt, |t| 1.5 * (t).sin() - 0.2);
        let m = joint_metrics(
            &MetricsConfig::paper(dt, None, Bounds::PAPER),
            &o.trace(Joint::FE),
        );
        assert!(close(m.rmse_deg, 0.7, 1e-12), "{m:?}");
        assert_eq!((m.e_m_deg, m.band_deg, m.t_s_s), (0.7, 0.7, 0.0));
        assert_eq!((m.violations, m.violation_time_s), (0, 0.0));
        assert!(close(m.max_abs_u_bar, 1.7, 1e-3), "{m:?}");
        assert_eq!((m.recovery_s, m.pulse_max_dev_deg), (None, None));
    }

    #[test]
    fn ramps() {
        let dt = 0.01;
        let n = 2000; // 0 .. 19.99 s
        let cfg = MetricsConfig::paper(dt, None, Bounds::PAPER);
        // Rising: e1 = t. The band is the last value, so the error never leaves it.
        let o = Owned::from_e1(signal(n, dt, |t| t));
        let m = joint_metrics(&cfg, &o.trace(Joint::FE));
        assert!(close(m.e_m_deg, 4.99, 1e-12));
        assert!(close(m.band_deg, 19.99, 1e-12));
        assert_eq!(m.t_s_s, 0.0);
        // RMSE over k = 1000..1999: Σk² = S(1999) − S(999), S(N) = N(N+1)(2N+1)/6.
        let s = |n: f64| n * (n + 1.0) * (2.0 * n + 1.0) / 6.0;
        let want = ((s(1999.0) - s(999.0)) / 1000.0).sqrt() * dt;
        assert!(close(m.rmse_deg, want, 1e-9), "{} vs {want}", m.rmse_deg);
        // Falling: e1 = 20 − t. Band = e1(10 s) = 10; it is exceeded up to 9.99 s.
        let o = Owned::from_e1(signal(n, dt, |t| 20.0 - t));
        let m = joint_metrics(&cfg, &o.trace(Joint::FE));
        assert!(close(m.band_deg, 10.0, 1e-9));
        assert!(close(m.t_s_s, 10.0, 1e-9), "{m:?}");
        assert_eq!(m.e_m_deg, 20.0);
    }

    #[test]
    fn decaying_exponential_with_steady_ripple() {
        // e1 = 3e^(−t) + 0.1·sin(2πt), 60 s at 1 kHz.
        let dt = 1e-3;
        let o = Owned::from_e1(signal(60_000, dt, |t| {
            3.0 * (-t).exp() + 0.1 * (2.0 * std::f64::consts::PI * t).sin()
        }));
        let m = joint_metrics(
            &MetricsConfig::paper(dt, None, Bounds::PAPER),
            &o.trace(Joint::AA),
        );
        // de1/dt(0) = −3 + 0.2π < 0: the maximum is at t = 0.
        assert_eq!(m.e_m_deg, 3.0);
        // Band: the ripple plus at most 3e^(−10) of the transient.
        assert!(
            m.band_deg >= 0.1 && m.band_deg <= 0.1 + 3.0 * (-10f64).exp(),
            "{m:?}"
        );
        // The last excursion above the band is on the ripple peak near 9.25 s: with δ = t − 9.25,
        // 0.05(2πδ)² < 3e^(−9.25) − 3e^(−10.25) gives δ < 0.0097.
        assert!(m.t_s_s > 9.25 && m.t_s_s < 9.27, "{m:?}");
        // RMSE of the ripple alone is 0.1/√2 (the transient adds < 1e-6 after 10 s).
        assert!(close(m.rmse_deg, 0.1 / 2f64.sqrt(), 1e-5), "{m:?}");
        assert!(m.rmse_deg <= m.band_deg);
        // 3 deg is below θ̄ = 5: no violations.
        assert_eq!(m.violations, 0);
    }

    #[test]
    fn violations_on_a_square_wave() {
        // 6° (≥ θ̄ = 5°) for 0.5 s of every 2 s, over 10 s at 100 Hz: 5 entries, 2.5 s.
        let dt = 0.01;
        let o = Owned::from_e1(
            (0..1000)
                .map(|k| if k % 200 < 50 { 6.0 } else { 0.0 })
                .collect(),
        );
        let cfg = MetricsConfig::paper(dt, None, Bounds::PAPER);
        let m = joint_metrics(&cfg, &o.trace(Joint::FE));
        assert_eq!(m.violations, 5);
        assert!(close(m.violation_time_s, 2.5, 1e-12), "{m:?}");
        // A velocity error of exactly θ̄v counts, at isolated samples and merged with runs.
        let mut o = o;
        o.e2[120] = 10.0; // isolated: a new entry
        o.e2[121] = -10.0; // same run
        o.e2[49] = 50.0; // inside an existing run
        o.e2[50] = 50.0; // extends that run by one sample
        let m = joint_metrics(&cfg, &o.trace(Joint::FE));
        assert_eq!(m.violations, 6);
        assert!(close(m.violation_time_s, 2.53, 1e-12), "{m:?}");
    }

    #[test]
    fn state_and_error_targets_use_their_own_signals_and_joint_bounds() {
        let dt = 0.01;
        let mut o = Owned::from_e1(vec![0.0; 100]);
        o.theta = vec![6.0; 100];
        let error = Bounds {
            theta_max_deg: [5.0, 7.0, 5.0],
            ..Bounds::PAPER
        };
        let state = Bounds {
            target: BoundTarget::State,
            ..error
        };
        let m = |o: &Owned, b: Bounds, j: Joint| {
            joint_metrics(&MetricsConfig::paper(dt, None, b), &o.trace(j))
        };
        assert_eq!(m(&o, error, Joint::FE).violations, 0);
        let fe = m(&o, state, Joint::FE);
        assert_eq!(fe.violations, 1);
        assert!(close(fe.violation_time_s, 1.0, 1e-12));
        // AA's bound is 7°: the same 6° is fine there.
        assert_eq!(m(&o, state, Joint::AA).violations, 0);
        // State speed limit.
        o.omega[10] = -10.5;
        assert_eq!(m(&o, state, Joint::AA).violations, 1);
        assert_eq!(m(&o, error, Joint::AA).violations, 0);
    }

    /// e1 = 2° for 3 s, then 0.1°, plus a sin² bump of height 1 on [41.5, 43) s; 60 s at 1 kHz.
    fn bump_trace() -> Owned {
        let dt = 1e-3;
        Owned::from_e1(
            (0..60_000)
                .map(|k| {
                    let t = k as f64 * dt;
                    let base = if k < 3000 { 2.0 } else { 0.1 };
                    let bump = if (41_500..43_000).contains(&k) {
                        (std::f64::consts::PI * (t - 41.5) / 1.5).sin().powi(2)
                    } else {
                        0.0
                    };
                    base + bump
                })
                .collect(),
        )
    }

    #[test]
    fn pulse_is_excluded_from_band_and_settling_and_measured_as_recovery() {
        let o = bump_trace();
        let cfg = MetricsConfig::paper(1e-3, Some((41.5, 42.5)), Bounds::PAPER);
        let m = joint_metrics(&cfg, &o.trace(Joint::FE));
        // The bump lies inside [41.5, 43.5): band and t_s see only the 0.1° floor and the
        // initial 2° step.
        assert!(close(m.band_deg, 0.1, 1e-15), "{m:?}");
        assert!(close(m.t_s_s, 3.0, 1e-9), "{m:?}");
        assert_eq!(m.e_m_deg, 2.0);
        // Back in the band for good at 43.0 s: 1.5 s after the pulse start; peak 1.1° at 42.25 s.
        assert!(close(m.recovery_s.unwrap(), 1.5, 1e-9), "{m:?}");
        assert!(close(m.pulse_max_dev_deg.unwrap(), 1.1, 1e-9), "{m:?}");
        // The RMSE keeps the pulse: ∫(0.1 + sin²)² over 50 s is 0.01·50 + 0.2·∫sin² + ∫sin⁴
        // with ∫sin² = 1.5/2 and ∫sin⁴ = 1.5·3/8 over the 1.5 s bump.
        let want = ((0.01 * 50.0 + 0.2 * 0.75 + 0.5625) / 50.0f64).sqrt();
        assert!(close(m.rmse_deg, want, 1e-6), "{} vs {want}", m.rmse_deg);
        // Without the pulse window the bump's peak becomes the band (the paper would report
        // 1.1° instead of 0.1°); t_s still ends the initial 2° step.
        let cfg = MetricsConfig::paper(1e-3, None, Bounds::PAPER);
        let m = joint_metrics(&cfg, &o.trace(Joint::FE));
        assert!(close(m.band_deg, 1.1, 1e-9));
        assert!(close(m.t_s_s, 3.0, 1e-9), "{m:?}");
        assert_eq!((m.recovery_s, m.pulse_max_dev_deg), (None, None));
    }

    #[test]
    fn recovery_is_zero_when_the_pulse_does_nothing() {
        let o = Owned::from_e1(vec![0.1; 50_000]);
        let cfg = MetricsConfig::paper(1e-3, Some((41.5, 42.5)), Bounds::PAPER);
        let m = joint_metrics(&cfg, &o.trace(Joint::FE));
        assert_eq!(m.recovery_s, Some(0.0));
        assert_eq!(m.pulse_max_dev_deg, Some(0.1));
        // The trace ends before the pulse: nothing to report.
        let o = Owned::from_e1(vec![0.1; 40_000]);
        let m = joint_metrics(&cfg, &o.trace(Joint::FE));
        assert_eq!((m.recovery_s, m.pulse_max_dev_deg), (None, None));
    }

    #[test]
    fn short_and_empty_traces_are_nan_free() {
        let cfg = MetricsConfig::paper(0.01, Some((41.5, 42.5)), Bounds::PAPER);
        // 3 s of 1°: e_m sees it; the steady window is empty, so rmse = band = 0 and the error
        // is outside that band to the end: t_s = the trace length.
        let o = Owned::from_e1(vec![1.0; 300]);
        let m = joint_metrics(&cfg, &o.trace(Joint::FE));
        assert_eq!((m.e_m_deg, m.rmse_deg, m.band_deg), (1.0, 0.0, 0.0));
        assert!(close(m.t_s_s, 3.0, 1e-12));
        assert_eq!((m.recovery_s, m.pulse_max_dev_deg), (None, None));
        let o = Owned::from_e1(vec![]);
        let m = joint_metrics(&cfg, &o.trace(Joint::FE));
        assert_eq!(
            m,
            JointMetrics {
                e_m_deg: 0.0,
                t_s_s: 0.0,
                rmse_deg: 0.0,
                band_deg: 0.0,
                violations: 0,
                violation_time_s: 0.0,
                max_abs_u_bar: 0.0,
                recovery_s: None,
                pulse_max_dev_deg: None,
            }
        );
    }

    #[test]
    fn non_finite_samples_never_look_good() {
        let dt = 0.01;
        let cfg = MetricsConfig::paper(dt, None, Bounds::PAPER);
        let mut o = Owned::from_e1(vec![0.1; 3000]);
        o.e1[2000] = f64::NAN; // at 20 s
        o.u[5] = f64::NEG_INFINITY;
        let m = joint_metrics(&cfg, &o.trace(Joint::FE));
        assert_eq!(m.rmse_deg, f64::INFINITY);
        assert_eq!(m.band_deg, f64::INFINITY);
        assert!(close(m.t_s_s, 20.01, 1e-9), "{m:?}");
        assert_eq!(m.e_m_deg, 0.1);
        assert_eq!(m.max_abs_u_bar, f64::INFINITY);
        assert_eq!((m.violations, m.violation_time_s), (1, dt));
        // In the e_m window, and in the pulse window.
        o.e1[100] = f64::INFINITY;
        let cfg = MetricsConfig::paper(dt, Some((15.0, 16.0)), Bounds::PAPER);
        o.e1[1550] = f64::NAN;
        let m = joint_metrics(&cfg, &o.trace(Joint::FE));
        assert_eq!(m.e_m_deg, f64::INFINITY);
        assert_eq!(m.pulse_max_dev_deg, Some(f64::INFINITY));
        assert!(close(m.recovery_s.unwrap(), 0.51, 1e-9), "{m:?}");
        assert_eq!(m.violations, 3);
    }

    #[test]
    fn config_validation() {
        let ok = MetricsConfig::paper(1e-3, Some((41.5, 42.5)), Bounds::PAPER);
        assert!(ok.validate().is_ok());
        assert!(MetricsConfig { dt_s: 0.0, ..ok }.validate().is_err());
        assert!(
            MetricsConfig {
                dt_s: f64::NAN,
                ..ok
            }
            .validate()
            .is_err()
        );
        let backwards = MetricsConfig {
            pulse_window_s: Some((43.0, 42.0)),
            ..ok
        };
        assert!(backwards.validate().is_err());
        assert!(
            MetricsConfig {
                steady_from_s: -1.0,
                ..ok
            }
            .validate()
            .is_err()
        );
    }

    #[test]
    fn sample_at_window_boundary_belongs_to_the_later_window() {
        // 0.1·k is not exact in binary; the sample at 10 s must still be "t ≥ 10".
        let dt = 0.1;
        let mut e1 = vec![0.0; 200];
        e1[100] = 1.0;
        e1[49] = 2.0; // 4.9 s: inside e_m's window
        e1[50] = 3.0; // 5.0 s: outside it
        let o = Owned::from_e1(e1);
        let m = joint_metrics(
            &MetricsConfig::paper(dt, None, Bounds::PAPER),
            &o.trace(Joint::FE),
        );
        assert_eq!(m.band_deg, 1.0);
        assert_eq!(m.e_m_deg, 2.0);
    }

    proptest! {
        #[test]
        fn metrics_are_ordered_and_in_range(
            e1 in prop::collection::vec(-20.0f64..20.0, 0..3000),
            dt in prop::sample::select(vec![1e-3, 5e-3, 1e-2]),
            pulse_start in 0.0f64..20.0,
            with_pulse in any::<bool>(),
        ) {
            let n = e1.len();
            let o = Owned::from_e1(e1);
            let duration = n as f64 * dt;
            let cfg = MetricsConfig::paper(dt, None, Bounds::PAPER);
            let m = joint_metrics(&cfg, &o.trace(Joint::PS));
            prop_assert!(m.e_m_deg >= 0.0 && m.band_deg >= 0.0 && m.rmse_deg >= 0.0);
            // Without a pulse RMSE and band share the window: RMS ≤ max.
            prop_assert!(m.rmse_deg <= m.band_deg * (1.0 + 1e-12), "{:?}", m);
            prop_assert!(m.t_s_s >= 0.0 && m.t_s_s <= duration * (1.0 + 1e-12), "{:?}", m);
            prop_assert!(m.violation_time_s <= duration * (1.0 + 1e-12));
            prop_assert!(m.violations as f64 * dt <= m.violation_time_s * (1.0 + 1e-12));
            if with_pulse {
                let cfg = MetricsConfig::paper(dt, Some((pulse_start, pulse_start + 1.0)), Bounds::PAPER);
                let p = joint_metrics(&cfg, &o.trace(Joint::PS));
                prop_assert!(p.t_s_s >= 0.0 && p.t_s_s <= duration * (1.0 + 1e-12), "{:?}", p);
                prop_assert!(p.band_deg <= m.band_deg);
                prop_assert_eq!(p.rmse_deg, m.rmse_deg);
                if let Some(r) = p.recovery_s {
                    prop_assert!((0.0..=RECOVERY_WINDOW_S + dt).contains(&r));
                    prop_assert!(p.pulse_max_dev_deg.unwrap() >= 0.0);
                }
            }
        }

        /// The online accumulator gives the batch metrics bit for bit, non-finite samples,
        /// pulses and both bound targets included.
        #[test]
        fn online_metrics_equal_the_batch_metrics(
            e1 in prop::collection::vec(prop_oneof![
                20 => -8.0f64..8.0,
                1 => Just(f64::NAN),
                1 => Just(f64::INFINITY),
            ], 0..4000),
            dt in prop::sample::select(vec![1e-3, 5e-3, 1e-2]),
            pulse_start in 0.0f64..30.0,
            with_pulse in any::<bool>(),
            state in any::<bool>(),
        ) {
            let n = e1.len();
            let mut o = Owned::from_e1(e1);
            o.e2 = signal(n, dt, |t| 12.0 * (3.0 * t).sin());
            o.theta = signal(n, dt, |t| 6.0 * (0.7 * t).cos());
            o.omega = signal(n, dt, |t| 11.0 * (2.0 * t).sin());
            o.u = signal(n, dt, |t| 2.0 * (5.0 * t).sin());
            let bounds = Bounds {
                target: if state { BoundTarget::State } else { BoundTarget::Error },
                ..Bounds::PAPER
            };
            let pulse = with_pulse.then_some((pulse_start, pulse_start + 1.0));
            let cfg = MetricsConfig::paper(dt, pulse, bounds);
            let batch = joint_metrics(&cfg, &o.trace(Joint::AA));
            let mut online = OnlineMetrics::new(&cfg, Joint::AA);
            for k in 0..n {
                online.push(o.e1[k], o.e2[k], o.theta[k], o.omega[k], o.u[k]);
            }
            let got = online.finish();
            // Compare bits (NaN never appears; infinities compare equal).
            prop_assert_eq!(format!("{got:?}"), format!("{batch:?}"));
        }
    }
}
