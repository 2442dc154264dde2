//! Clinical outcomes of an exercise session, computed off the control thread from the
//! recorded full-rate traces (slices of one joint's signals). Every metric is `None` (JSON
//! `null`), never 0, when the trace is too short for it or it cannot be computed.
//! Definitions and their limits: docs/assessments.md, "Session outcomes".

use serde::{Deserialize, Serialize};

/// A joint is moving while |θ̇| is above this (deg/s): 5× the 0.2 deg/s rate noise of the
/// simulated IMU (a wrist at rest crosses it in about one period in a million), and below the
/// paper's slowest exercise (Group 1 moves FE at about 2 deg/s once its first rise is over).
pub const ACTIVE_SPEED_DEG_S: f64 = 1.0;
/// Turning points of θd closer than this (deg) are wiggles, not repetitions.
pub const MIN_EXCURSION_DEG: f64 = 5.0;
/// A movement segment for SPARC lasts at least this long (s).
pub const MIN_SEGMENT_S: f64 = 0.3;
/// SPARC's cut-off frequency (Hz), amplitude threshold and zero-padding level
/// (Balasubramanian et al. 2015; the reference implementation's defaults).
pub const SPARC_FC_HZ: f64 = 10.0;
/// See [`SPARC_FC_HZ`].
pub const SPARC_AMP_TH: f64 = 0.05;
/// See [`SPARC_FC_HZ`].
pub const SPARC_PAD_LEVEL: u32 = 4;

/// The smallest and largest measured θ (deg); None for an empty or non-finite trace.
pub fn rom_reached_deg(theta_deg: &[f64]) -> Option<[f64; 2]> {
    if theta_deg.is_empty() || theta_deg.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let lo = theta_deg.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = theta_deg.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Some([lo, hi])
}

/// The excursions of θd between turning points at least `min_deg` apart (a turning point
/// counts once θd has come back from it by `min_deg`): their sizes (deg).
fn excursions(theta_d_deg: &[f64], min_deg: f64) -> Vec<f64> {
    let mut out = Vec::new();
    let Some(&first) = theta_d_deg.first() else {
        return out;
    };
    // The last confirmed turning point, the running extreme since, and its direction.
    let (mut anchor, mut extreme, mut dir) = (first, first, 0.0f64);
    for &x in theta_d_deg {
        if dir == 0.0 {
            if (x - anchor).abs() >= min_deg {
                dir = (x - anchor).signum();
                extreme = x;
            }
            continue;
        }
        if dir * (x - extreme) > 0.0 {
            extreme = x;
        } else if dir * (extreme - x) >= min_deg {
            out.push((extreme - anchor).abs());
            anchor = extreme;
            extreme = x;
            dir = -dir;
        }
    }
    if dir != 0.0 && (extreme - anchor).abs() >= min_deg {
        out.push((extreme - anchor).abs());
    }
    out
}

/// Full repetitions of the reference: pairs of excursions (out and back) of θd between
/// turning points at least [`MIN_EXCURSION_DEG`] apart. None for an empty trace.
pub fn repetitions(theta_d_deg: &[f64]) -> Option<usize> {
    if theta_d_deg.is_empty() {
        return None;
    }
    Some(excursions(theta_d_deg, MIN_EXCURSION_DEG).len() / 2)
}

/// Time moving (s): periods with |θ̇| above [`ACTIVE_SPEED_DEG_S`], times dt. None for an
/// empty trace or a bad dt.
pub fn active_time_s(omega_deg_s: &[f64], dt_s: f64) -> Option<f64> {
    if omega_deg_s.is_empty() || !(dt_s.is_finite() && dt_s > 0.0) {
        return None;
    }
    let n = omega_deg_s
        .iter()
        .filter(|w| w.abs() > ACTIVE_SPEED_DEG_S)
        .count();
    Some(n as f64 * dt_s)
}

/// Mean and peak resistance (N·m): the patient's torque against the motion.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Resistance {
    /// Mean of −sgn(θ̇)·T over the moving periods (N·m); negative when the patient helped.
    pub mean_nm: f64,
    /// The peak: the 95th percentile of −sgn(θ̇)·T over the moving periods (N·m). Not the
    /// maximum, which an estimate's noise would set (docs/assessments.md).
    pub peak_nm: f64,
}

/// The percentile the peak resistance is.
pub const PEAK_PERCENTILE: f64 = 0.95;

/// The part of the patient torque `torque_nm` (N·m, per period, positive toward +θ: T̂ from
/// [`crate::torque_sensor::estimate_nm`], or a simulation's truth) against the motion while
/// moving (|θ̇| above [`ACTIVE_SPEED_DEG_S`]). None when nothing moved or the lengths differ.
pub fn resistance(torque_nm: &[f64], omega_deg_s: &[f64]) -> Option<Resistance> {
    if torque_nm.len() != omega_deg_s.len() {
        return None;
    }
    let mut r: Vec<f64> = torque_nm
        .iter()
        .zip(omega_deg_s)
        .filter(|(_, w)| w.abs() > ACTIVE_SPEED_DEG_S)
        .map(|(t, w)| -w.signum() * t)
        .filter(|r| r.is_finite())
        .collect();
    if r.is_empty() {
        return None;
    }
    let mean_nm = r.iter().sum::<f64>() / r.len() as f64;
    let k = ((r.len() - 1) as f64 * PEAK_PERCENTILE).round() as usize;
    let (_, peak, _) = r.select_nth_unstable_by(k, f64::total_cmp);
    Some(Resistance {
        mean_nm,
        peak_nm: *peak,
    })
}

/// SPARC, the spectral arc length of a speed profile sampled at `fs_hz` (Balasubramanian,
/// Melendez-Calderon, Roby-Brami, Burdet 2015, J NeuroEng Rehabil 12:112; as their reference
/// implementation github.com/siva82kb/SPARC computes it): the magnitude spectrum of the
/// profile zero-padded to 2^(⌈log2 n⌉ + 4) points, normalised by its largest value, kept up
/// to 10 Hz and then to the last frequency where it is still above 0.05, and
/// −Σ √((Δf/(f_last − f_first))² + ΔM²) over that part. Only the bins up to 10 Hz are
/// computed (a direct DFT), so no FFT is needed. Smoother movements are closer to 0; a
/// minimum-jerk bell of 1 s at 1 kHz gives −1.40. None for fewer than 3 samples, a zero or non-finite
/// profile, or a bad rate.
pub fn sparc(speed: &[f64], fs_hz: f64) -> Option<f64> {
    let n = speed.len();
    if n < 3 || !(fs_hz.is_finite() && fs_hz > 0.0) || speed.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let nfft = 1usize << ((n as f64).log2().ceil() as u32 + SPARC_PAD_LEVEL);
    let df = fs_hz / nfft as f64;
    let bins = ((SPARC_FC_HZ / df).floor() as usize + 1).min(nfft / 2 + 1);
    let mag: Vec<f64> = (0..bins)
        .map(|b| {
            let w = std::f64::consts::TAU * b as f64 / nfft as f64;
            let (s, c) = (w.sin(), w.cos());
            // The rotation e^{−iwk} by recurrence, renormalised now and then.
            let (mut re, mut im, mut cr, mut ci) = (0.0, 0.0, 1.0f64, 0.0f64);
            for (k, &x) in speed.iter().enumerate() {
                re += x * cr;
                im -= x * ci;
                let (nr, ni) = (cr * c - ci * s, ci * c + cr * s);
                (cr, ci) = (nr, ni);
                if k % 1024 == 1023 {
                    let m = (cr * cr + ci * ci).sqrt();
                    cr /= m;
                    ci /= m;
                }
            }
            (re * re + im * im).sqrt()
        })
        .collect();
    let max = mag.iter().copied().fold(0.0, f64::max);
    if max <= 0.0 {
        return None;
    }
    let m: Vec<f64> = mag.iter().map(|v| v / max).collect();
    let first = m.iter().position(|&v| v >= SPARC_AMP_TH)?;
    let last = m.iter().rposition(|&v| v >= SPARC_AMP_TH)?;
    if last <= first {
        return None;
    }
    let span = (last - first) as f64 * df;
    let arc: f64 = (first..last)
        .map(|b| ((df / span).powi(2) + (m[b + 1] - m[b]).powi(2)).sqrt())
        .sum();
    Some(-arc)
}

/// The movement segments of a trace: runs of |θ̇| above [`ACTIVE_SPEED_DEG_S`] at least
/// [`MIN_SEGMENT_S`] long, as index ranges.
pub fn segments(omega_deg_s: &[f64], dt_s: f64) -> Vec<std::ops::Range<usize>> {
    let min = (MIN_SEGMENT_S / dt_s).ceil() as usize;
    let mut out = Vec::new();
    let mut start = None;
    for (k, w) in omega_deg_s.iter().enumerate() {
        match (w.abs() > ACTIVE_SPEED_DEG_S, start) {
            (true, None) => start = Some(k),
            (false, Some(s)) => {
                if k - s >= min {
                    out.push(s..k);
                }
                start = None;
            }
            _ => {}
        }
    }
    if let Some(s) = start
        && omega_deg_s.len() - s >= min
    {
        out.push(s..omega_deg_s.len());
    }
    out
}

/// The median SPARC over the trace's movement segments (speed = |θ̇|); None without a
/// segment.
pub fn sparc_median(omega_deg_s: &[f64], dt_s: f64) -> Option<f64> {
    if !(dt_s.is_finite() && dt_s > 0.0) {
        return None;
    }
    let mut v: Vec<f64> = segments(omega_deg_s, dt_s)
        .into_iter()
        .filter_map(|r| {
            let speed: Vec<f64> = omega_deg_s[r].iter().map(|w| w.abs()).collect();
            sparc(&speed, 1.0 / dt_s)
        })
        .collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

/// One joint's outcomes of a session; `null` = could not be computed.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointOutcomes {
    /// [min, max] of the measured θ (deg).
    pub rom_reached_deg: Option<[f64; 2]>,
    /// Full repetitions of the reference.
    pub repetitions: Option<usize>,
    /// Time moving (s).
    pub active_time_s: Option<f64>,
    /// Median SPARC of the movement segments.
    pub sparc_median: Option<f64>,
    /// Resistance against the motion (N·m), when a torque estimate was given.
    pub resistance: Option<Resistance>,
}

/// The outcomes of one joint from its recorded signals (all at the same rate).
pub fn joint_outcomes(
    dt_s: f64,
    theta_d_deg: &[f64],
    theta_deg: &[f64],
    omega_deg_s: &[f64],
    torque_nm: Option<&[f64]>,
) -> JointOutcomes {
    JointOutcomes {
        rom_reached_deg: rom_reached_deg(theta_deg),
        repetitions: repetitions(theta_d_deg),
        active_time_s: active_time_s(omega_deg_s, dt_s),
        sparc_median: sparc_median(omega_deg_s, dt_s),
        resistance: torque_nm.and_then(|t| resistance(t, omega_deg_s)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 1e-3;

    /// A minimum-jerk speed profile of `amp` deg over `t` s, starting at `t0`, sampled to `n`.
    fn bell(n: usize, t0: f64, t: f64, amp: f64) -> Vec<f64> {
        (0..n)
            .map(|k| {
                let s = ((k as f64 * DT - t0) / t).clamp(0.0, 1.0);
                amp * 30.0 * s * s * (1.0 - s) * (1.0 - s) / t
            })
            .collect()
    }

    #[test]
    fn sparc_of_known_signals() {
        let one = sparc(&bell(1000, 0.0, 1.0, 30.0), 1e3).unwrap();
        assert!((-1.65..=-1.4).contains(&one), "min-jerk bell {one}");
        // Scale- and duration-invariant.
        let big = sparc(&bell(2000, 0.0, 2.0, 60.0), 1e3).unwrap();
        assert!((big - one).abs() < 0.05, "{big} vs {one}");
        // Two submovements are less smooth, and more apart less smooth still.
        let two = |gap: f64| {
            let a = bell(2500, 0.0, 1.0, 15.0);
            let b = bell(2500, gap, 1.0, 15.0);
            sparc(
                &a.iter().zip(&b).map(|(x, y)| x + y).collect::<Vec<_>>(),
                1e3,
            )
            .unwrap()
        };
        let (near, far) = (two(0.5), two(0.9));
        assert!(
            near < one && far < near,
            "one {one}, near {near}, far {far}"
        );
        // A 4 Hz ripple (a tremor-like jerkiness) makes it more negative.
        let noisy: Vec<f64> = bell(1000, 0.0, 1.0, 30.0)
            .iter()
            .enumerate()
            .map(|(k, v)| v * (1.0 + 0.3 * (std::f64::consts::TAU * 4.0 * k as f64 * DT).sin()))
            .collect();
        let rippled = sparc(&noisy, 1e3).unwrap();
        println!(
            "SPARC: min-jerk {one:.3}, two bells 0.5 s apart {near:.3}, 0.9 s apart {far:.3}, 4 Hz ripple {rippled:.3}"
        );
        assert!(rippled < one - 0.3);
        assert_eq!(sparc(&[1.0, 2.0], 1e3), None);
        assert_eq!(sparc(&[0.0; 100], 1e3), None);
        assert_eq!(sparc(&[1.0, f64::NAN, 1.0], 1e3), None);
    }

    #[test]
    fn repetitions_ignore_wiggles() {
        // Three cycles of ±20° with a 1° wiggle on top.
        let th: Vec<f64> = (0..30_000)
            .map(|k| {
                let t = k as f64 * DT;
                20.0 * (std::f64::consts::TAU * 0.1 * t).sin()
                    + (std::f64::consts::TAU * 3.0 * t).sin()
            })
            .collect();
        assert_eq!(repetitions(&th), Some(3));
        assert_eq!(repetitions(&[0.0; 100]), Some(0));
        assert_eq!(repetitions(&[]), None);
    }

    #[test]
    fn every_metric_is_none_for_an_empty_trace_and_right_for_a_simple_one() {
        let o = joint_outcomes(DT, &[], &[], &[], None);
        assert_eq!(o.rom_reached_deg, None);
        assert_eq!(o.repetitions, None);
        assert_eq!(o.active_time_s, None);
        assert_eq!(o.sparc_median, None);
        let json = serde_json::to_string(&o).unwrap();
        assert!(json.contains(r#""sparc_median":null"#), "{json}");
        // Too short for a segment: SPARC None, not 0.
        let short = vec![10.0; 100];
        assert_eq!(sparc_median(&short, DT), None);
        // One bell out and back.
        let mut w = bell(1500, 0.1, 1.0, 30.0);
        w.extend(bell(1500, 0.1, 1.0, 30.0).iter().map(|v| -v));
        let mut th = vec![0.0];
        for v in &w[1..] {
            th.push(th.last().unwrap() + v * DT);
        }
        let o = joint_outcomes(DT, &th, &th, &w, Some(&vec![0.0; w.len()]));
        let [lo, hi] = o.rom_reached_deg.unwrap();
        assert!(lo.abs() < 0.1 && (hi - 30.0).abs() < 0.1);
        assert_eq!(o.repetitions, Some(1));
        let seg = segments(&w, DT);
        assert_eq!(seg.len(), 2);
        assert!(
            (o.active_time_s.unwrap() - (seg[0].len() + seg[1].len()) as f64 * DT).abs() < 1e-9
        );
        assert!(
            (-1.8..-1.3).contains(&o.sparc_median.unwrap()),
            "{:?}",
            o.sparc_median
        );
        assert_eq!(o.resistance.unwrap().mean_nm, 0.0);
    }

    #[test]
    fn resistance_is_the_torque_against_the_motion() {
        // T = −0.05 N·m while moving +: resisting; +0.05 while moving −: resisting too.
        let w = [10.0, 10.0, 0.0, -10.0, -10.0];
        let t = [-0.05, -0.05, 9.0, 0.05, 0.02];
        let r = resistance(&t, &w).unwrap();
        assert!((r.mean_nm - 0.17 / 4.0).abs() < 1e-12 && (r.peak_nm - 0.05).abs() < 1e-12);
        // The peak is the 95th percentile: one spike in 100 periods does not set it.
        let mut t = vec![-0.01; 100];
        t[40] = -5.0;
        t[41] = -0.2;
        let r = resistance(&t, &[10.0; 100]).unwrap();
        assert_eq!(r.peak_nm, 0.01);
        // A helping torque is negative resistance.
        let r = resistance(&[0.1, 0.1], &[10.0, 10.0]).unwrap();
        assert_eq!((r.mean_nm, r.peak_nm), (-0.1, -0.1));
        assert_eq!(resistance(&t, &[0.0; 5]), None);
        assert_eq!(resistance(&t, &[1.0; 4]), None);
    }
}
