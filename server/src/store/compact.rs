//! The compact chunk encoding (format 2, issue 15): about a ninth of format 1's 22 f64 per
//! sample, with t, θ, θ̇, θd, e1 and e2 bit-exact and u and D̂ to the nearest f32.
//!
//! A chunk is the 22 channels of up to [`super::samples::CHUNK`] samples (t, then per joint θd,
//! θ, θ̇, e1, e2, u, D̂ in the order of [`Sample::columns`]), each written with the first of
//! these that reproduces every one of its values bit for bit (u and D̂: their f32), checked
//! while encoding:
//!
//! - **time**: t = k·T, recomputed from the period index (nothing stored);
//! - **quantum**: the device's integers: θ = n·0.1 (the simulated IMU) or n / 100 (the serial
//!   link's 0.01°), delta-coded;
//! - **difference**: e1 = θ − θd recomputed from the two decoded channels (nothing stored); or
//!   e2 = θ̇ − a for a series a (≈ θ̇d) that is found while encoding and stored as a smooth series;
//! - **smooth**: a polynomial extrapolation (order 0–3) of the previous values, and the
//!   difference of the value from it in units in the last place (zig-zag coded);
//! - **f32**: u and D̂ rounded to f32, then as a smooth series in f32 ulp (docs/storage.md says
//!   why, and what downstream reads them);
//! - **raw**: the f64 as they are (any value that is not finite, say).
//!
//! Residuals are written as byte planes (the first value whole, then every later value's low
//! byte, then every one's next byte, as many planes as the largest needs), and the whole chunk
//! is compressed with zstd, which codes the mostly-zero high planes and the runs of a still
//! channel in next to nothing. (Rice codes instead of planes came out a few per cent larger
//! after zstd on the same sessions.) Predictions use only finite IEEE-754 arithmetic
//! (no fused multiply-add, no NaN payloads), so a chunk decodes to the same bits on any
//! platform that decodes it. Changing any formula here is a new format, not an edit: old chunks
//! must keep decoding (the round-trip tests and the migration test pin this).

use crate::rt::control::{PERIOD_NS, Sample};

/// The format number stored with each chunk written by [`encode`].
pub const FORMAT: i64 = 2;
/// Channels per sample: t and 7 per joint.
const CH: usize = 1 + 7 * 3;
/// zstd level: 19 stores 4 % less than zstd's default 3 on a Group 2 session (18.8 against 19.6 kB
/// per session-second), at a few ms per chunk, once a second, on the writer task.
const ZSTD_LEVEL: i32 = 19;

/// Channel numbers: `base(c) + j` for per-joint column `c` of [`Sample::COLUMNS`].
const fn base(c: usize) -> usize {
    1 + 3 * c
}
const THETA_D: usize = base(0);
const THETA: usize = base(1);
const OMEGA: usize = base(2);
const E1: usize = base(3);
const E2: usize = base(4);

/// Session time of period `k` (s), as the control thread computes it.
pub fn t_of_k(k: u64) -> f64 {
    k as f64 * PERIOD_NS as f64 * 1e-9
}

/// A chunk that cannot be decoded: corrupt, truncated or of a newer format.
#[derive(Debug)]
pub struct CodecError(String);

impl CodecError {
    /// An error that says `what`.
    pub fn new(what: impl Into<String>) -> CodecError {
        CodecError(what.into())
    }
}

impl std::fmt::Display for CodecError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "sample chunk cannot be decoded: {}", self.0)
    }
}

impl std::error::Error for CodecError {}

fn bad(what: impl Into<String>) -> CodecError {
    CodecError::new(what)
}

// Mode bytes.
const RAW: u8 = 0;
const TIME: u8 = 1;
const QUANTUM_MUL: u8 = 2;
const QUANTUM_DIV: u8 = 3;
const SMOOTH: u8 = 4;
const DIFF: u8 = 5;
const DIFF_AUX: u8 = 6;
const F32: u8 = 7;

/// The channels kept within f32 (u and D̂, the controller's outputs): their low f64 bits are
/// rounding noise of the controller's arithmetic, incompressible (~6 bytes a value), and
/// nothing downstream reads them to more than f32's 7 digits (docs/storage.md).
const fn within_f32(c: usize) -> bool {
    c >= base(5)
}

/// Quanta tried for the device's channels, as `n · q` and as `n / d`.
const QUANTA_MUL: [f64; 3] = [0.1, 0.01, 0.001];
const QUANTA_DIV: [f64; 3] = [10.0, 100.0, 1000.0];

/// Encode samples for storage (consecutive periods from `samples[0].k`).
pub fn encode(samples: &[Sample]) -> Vec<u8> {
    let n = samples.len();
    let k0 = samples.first().map_or(0, |s| s.k);
    let cols: Vec<Vec<f64>> = (0..CH)
        .map(|c| samples.iter().map(|s| s.channel(c)).collect())
        .collect();
    let mut out = Vec::with_capacity(n * 4);
    for (c, x) in cols.iter().enumerate() {
        encode_channel(c, x, &cols, k0, &mut out);
    }
    zstd::bulk::compress(&out, ZSTD_LEVEL).unwrap_or_else(|_| {
        // zstd fails only on allocation; store the channels uncompressed (level 0 frame).
        zstd::bulk::compress(&out, 0).unwrap_or_default()
    })
}

/// Decode `n` samples from a chunk whose first sample is period `k0`.
pub fn decode(k0: u64, n: usize, data: &[u8]) -> Result<Vec<Sample>, CodecError> {
    let (cols, _) = columns(k0, n, data)?;
    Ok((0..n)
        .map(|i| Sample::from_channels(k0 + i as u64, |c| cols[c][i]))
        .collect())
}

/// The channels of a chunk, and the mode each was written in.
fn columns(k0: u64, n: usize, data: &[u8]) -> Result<(Vec<Vec<f64>>, Vec<u8>), CodecError> {
    // Raw, the largest mode, takes 8 bytes a value plus the mode byte: the capacity bounds what
    // a corrupt chunk can make us allocate.
    let bytes =
        zstd::bulk::decompress(data, CH * (n * 8 + 16)).map_err(|e| bad(format!("zstd: {e}")))?;
    let mut r = Reader { b: &bytes, at: 0 };
    let mut cols: Vec<Vec<f64>> = Vec::with_capacity(CH);
    let mut modes = Vec::with_capacity(CH);
    for c in 0..CH {
        modes.push(r.b.get(r.at).copied().unwrap_or(RAW));
        let col = decode_channel(c, n, k0, &cols, &mut r)?;
        cols.push(col);
    }
    if r.at != bytes.len() {
        return Err(bad(format!("{} bytes left over", bytes.len() - r.at)));
    }
    Ok((cols, modes))
}

fn same(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits()
}

fn encode_channel(c: usize, x: &[f64], cols: &[Vec<f64>], k0: u64, out: &mut Vec<u8>) {
    if c == 0
        && x.iter()
            .enumerate()
            .all(|(i, &t)| same(t, t_of_k(k0 + i as u64)))
    {
        out.push(TIME);
        return;
    }
    let finite = x.iter().all(|v| v.is_finite());
    if !finite {
        return raw(x, out);
    }
    if (THETA..E1).contains(&c)
        && let Some(q) = quantum(x)
    {
        return q.write(x, out);
    }
    // e1 = θ − θd, e2 = θ̇ − θ̇d.
    if let Some(a) = minuend(c) {
        if c < E2 {
            let b = THETA_D + (c - E1);
            if (0..x.len()).all(|i| same(x[i], cols[a][i] - cols[b][i])) {
                out.push(DIFF);
                out.push(b as u8);
                return;
            }
        }
        if let Some(aux) = subtrahend(&cols[a], x) {
            out.push(DIFF_AUX);
            return smooth(&aux, key, out);
        }
    }
    if within_f32(c) && x.iter().all(|v| v.abs() <= f32::MAX as f64) {
        let x32: Vec<f64> = x.iter().map(|&v| v as f32 as f64).collect();
        out.push(F32);
        return smooth(&x32, key32, out);
    }
    out.push(SMOOTH);
    smooth(x, key, out)
}

fn raw(x: &[f64], out: &mut Vec<u8>) {
    out.push(RAW);
    for v in x {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

/// The minuend of channel `c`'s difference mode, if it has one: θ for e1, θ̇ for e2.
fn minuend(c: usize) -> Option<usize> {
    if (E1..E2).contains(&c) {
        Some(THETA + (c - E1))
    } else if (E2..E2 + 3).contains(&c) {
        Some(OMEGA + (c - E2))
    } else {
        None
    }
}

/// A device channel's quantum.
enum Quantum {
    Mul(f64),
    Div(f64),
}

impl Quantum {
    fn value(&self, n: i64) -> f64 {
        match *self {
            Quantum::Mul(q) => n as f64 * q,
            Quantum::Div(d) => n as f64 / d,
        }
    }

    fn count(&self, x: f64) -> i64 {
        match *self {
            Quantum::Mul(q) => (x / q).round() as i64,
            Quantum::Div(d) => (x * d).round() as i64,
        }
    }

    /// The count of `x`, doubled, plus 1 for −0 (which `n · q` never gives).
    fn code(&self, x: f64) -> i64 {
        if same(x, -0.0) { 1 } else { 2 * self.count(x) }
    }

    fn decode(&self, code: i64) -> Result<f64, CodecError> {
        match (code >> 1, code & 1) {
            (0, 1) => Ok(-0.0),
            (n, 0) => Ok(self.value(n)),
            _ => Err(bad(format!("quantum code {code}"))),
        }
    }

    fn write(&self, x: &[f64], out: &mut Vec<u8>) {
        let (mode, q) = match *self {
            Quantum::Mul(q) => (QUANTUM_MUL, q),
            Quantum::Div(d) => (QUANTUM_DIV, d),
        };
        out.push(mode);
        out.extend_from_slice(&q.to_le_bytes());
        let mut prev = 0i64;
        let z: Vec<u64> = x
            .iter()
            .map(|&v| {
                let code = self.code(v);
                let d = zigzag(code.wrapping_sub(prev));
                prev = code;
                d
            })
            .collect();
        put_residuals(out, &z);
    }
}

/// The first quantum that gives back every value of `x` exactly.
fn quantum(x: &[f64]) -> Option<Quantum> {
    let fits = |q: &Quantum| {
        x.iter().all(|&v| {
            let n = q.count(v);
            same(v, -0.0) || (n.unsigned_abs() < 1 << 52 && same(q.value(n), v))
        })
    };
    QUANTA_MUL
        .iter()
        .map(|&q| Quantum::Mul(q))
        .chain(QUANTA_DIV.iter().map(|&d| Quantum::Div(d)))
        .find(fits)
}

/// A series `a` with `m − a == d` bit for bit at every sample, as smooth as the reference it
/// stands for: of the values within a few ulp of `m − d` that give `d`, the one nearest the
/// extrapolation of the earlier ones. `None` if some sample has none.
fn subtrahend(m: &[f64], d: &[f64]) -> Option<Vec<f64>> {
    let mut a: Vec<f64> = Vec::with_capacity(m.len());
    for (&m, &d) in m.iter().zip(d) {
        let guess = if a.is_empty() {
            m - d
        } else {
            predict(&a, a.len(), 2)
        };
        let mut best: Option<f64> = None;
        let mut lo = m - d;
        let mut hi = lo;
        for _ in 0..=8 {
            for c in [lo, hi] {
                if c.is_finite()
                    && same(m - c, d)
                    && best.is_none_or(|b| (c - guess).abs() < (b - guess).abs())
                {
                    best = Some(c);
                }
            }
            lo = lo.next_down();
            hi = hi.next_up();
        }
        a.push(best?);
    }
    Some(a)
}

/// The value predicted for sample `i` of `x` by extrapolating `order` + 1 earlier values (fewer
/// at the start; 0 before the first).
fn predict(x: &[f64], i: usize, order: u8) -> f64 {
    let o = (order as usize).min(i.saturating_sub(1));
    if i == 0 {
        return 0.0;
    }
    let p = match o {
        0 => x[i - 1],
        1 => 2.0 * x[i - 1] - x[i - 2],
        2 => 3.0 * x[i - 1] - 3.0 * x[i - 2] + x[i - 3],
        _ => 4.0 * x[i - 1] - 6.0 * x[i - 2] + 4.0 * x[i - 3] - x[i - 4],
    };
    if p.is_finite() { p } else { x[i - 1] }
}

/// A total order on f64 bit patterns as integers (adjacent floats differ by 1).
fn key(x: f64) -> i64 {
    let b = x.to_bits();
    if b >> 63 == 1 {
        -((b & !SIGN) as i64) - 1
    } else {
        b as i64
    }
}

fn unkey(k: i64) -> f64 {
    f64::from_bits(if k < 0 {
        (-(k + 1)) as u64 | SIGN
    } else {
        k as u64
    })
}

const SIGN: u64 = 1 << 63;

/// [`key`] of the f32 nearest `x`.
fn key32(x: f64) -> i64 {
    let b = (x as f32).to_bits();
    if b >> 31 == 1 {
        -i64::from(b & !(1 << 31)) - 1
    } else {
        i64::from(b)
    }
}

fn unkey32(k: i64) -> f64 {
    let b = if k < 0 {
        (-(k + 1)) as u32 | 1 << 31
    } else {
        k as u32
    };
    f64::from(f32::from_bits(b))
}

/// Write `x` as its best extrapolation order and the residuals in the units of `key` (f64 or
/// f32 ulp): the order whose residuals take the fewest significant bits.
fn smooth(x: &[f64], key: fn(f64) -> i64, out: &mut Vec<u8>) {
    let (order, z) = (0..=3u8)
        .map(|order| {
            let z: Vec<u64> = (0..x.len())
                .map(|i| zigzag(key(x[i]).wrapping_sub(key(predict(x, i, order)))))
                .collect();
            (order, z)
        })
        .min_by_key(|(_, z)| z.iter().map(|v| 64 - v.leading_zeros()).sum::<u32>())
        .unwrap_or_default();
    out.push(order);
    put_residuals(out, &z);
}

/// Residuals: the first as a u64, then the others as byte planes: their width in bytes, then
/// plane 0 (every low byte), plane 1, ...
fn put_residuals(out: &mut Vec<u8>, z: &[u64]) {
    let Some((first, rest)) = z.split_first() else {
        return;
    };
    out.extend_from_slice(&first.to_le_bytes());
    let width = rest
        .iter()
        .map(|v| 8 - v.leading_zeros() / 8)
        .max()
        .unwrap_or(0);
    out.push(width as u8);
    for plane in 0..width {
        out.extend(rest.iter().map(|v| (v >> (8 * plane)) as u8));
    }
}

fn decode_channel(
    c: usize,
    n: usize,
    k0: u64,
    cols: &[Vec<f64>],
    r: &mut Reader<'_>,
) -> Result<Vec<f64>, CodecError> {
    let mode = r.byte()?;
    let series = |r: &mut Reader<'_>, key: fn(f64) -> i64, unkey: fn(i64) -> f64| {
        let order = r.byte()?;
        if order > 3 {
            return Err(bad(format!("channel {c}: order {order}")));
        }
        let z = r.residuals(n)?;
        let mut x = Vec::with_capacity(n);
        for (i, z) in z.into_iter().enumerate() {
            let p = predict(&x, i, order);
            x.push(unkey(key(p).wrapping_add(unzigzag(z))));
        }
        Ok(x)
    };
    let smooth_series = |r: &mut Reader<'_>| series(r, key, unkey);
    Ok(match mode {
        RAW => (0..n).map(|_| r.f64()).collect::<Result<Vec<_>, _>>()?,
        TIME if c == 0 => (0..n).map(|i| t_of_k(k0 + i as u64)).collect(),
        QUANTUM_MUL | QUANTUM_DIV => {
            let v = r.f64()?;
            let q = if mode == QUANTUM_MUL {
                Quantum::Mul(v)
            } else {
                Quantum::Div(v)
            };
            let mut prev = 0i64;
            r.residuals(n)?
                .into_iter()
                .map(|z| {
                    prev = prev.wrapping_add(unzigzag(z));
                    q.decode(prev)
                })
                .collect::<Result<Vec<_>, _>>()?
        }
        SMOOTH => smooth_series(r)?,
        F32 if within_f32(c) => series(r, key32, unkey32)?,
        DIFF => {
            let b = r.byte()? as usize;
            let a = minuend(c)
                .filter(|&a| a < c && b < c)
                .ok_or_else(|| bad(format!("channel {c}: difference of {b}")))?;
            (0..n).map(|i| cols[a][i] - cols[b][i]).collect()
        }
        DIFF_AUX => {
            let a = minuend(c).ok_or_else(|| bad(format!("channel {c}: no difference mode")))?;
            let aux = smooth_series(r)?;
            (0..n).map(|i| cols[a][i] - aux[i]).collect()
        }
        m => return Err(bad(format!("channel {c}: mode {m}"))),
    })
}

struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn byte(&mut self) -> Result<u8, CodecError> {
        let v = *self.b.get(self.at).ok_or_else(|| bad("truncated"))?;
        self.at += 1;
        Ok(v)
    }

    fn f64(&mut self) -> Result<f64, CodecError> {
        let s = self
            .b
            .get(self.at..self.at + 8)
            .ok_or_else(|| bad("truncated"))?;
        self.at += 8;
        Ok(f64::from_le_bytes(
            s.try_into().map_err(|_| bad("truncated"))?,
        ))
    }

    fn residuals(&mut self, n: usize) -> Result<Vec<u64>, CodecError> {
        if n == 0 {
            return Ok(Vec::new());
        }
        let first = self.f64()?.to_bits();
        let width = usize::from(self.byte()?);
        if width > 8 {
            return Err(bad(format!("residual width {width}")));
        }
        let m = n - 1;
        let planes = self
            .b
            .get(self.at..self.at + width * m)
            .ok_or_else(|| bad("truncated"))?;
        self.at += width * m;
        let mut z = Vec::with_capacity(n);
        z.push(first);
        z.extend(
            (0..m).map(|i| (0..width).fold(0, |v, p| v | u64::from(planes[p * m + i]) << (8 * p))),
        );
        Ok(z)
    }
}

fn zigzag(v: i64) -> u64 {
    ((v << 1) ^ (v >> 63)) as u64
}

fn unzigzag(v: u64) -> i64 {
    ((v >> 1) as i64) ^ -((v & 1) as i64)
}

/// Test support: that `got` is what chunks of `chunk` `samples` decode to (every channel bit for bit,
/// u and D̂ to the nearest f32 where every value of the channel has one).
#[cfg(test)]
pub(crate) fn assert_stored_as(got: &[Sample], samples: &[Sample], chunk: usize) {
    let want: Vec<Sample> = samples.chunks(chunk.max(1)).flat_map(as_stored).collect();
    assert_bit_exact(got, &want);
}

#[cfg(test)]
/// Bit-for-bit equality (f64 `==` has NaN ≠ NaN and 0 = −0).
fn assert_bit_exact(got: &[Sample], want: &[Sample]) {
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(want) {
        assert_eq!(g.k, w.k);
        assert_eq!(
            super::samples::encode_v1(&[*g]),
            super::samples::encode_v1(&[*w]),
            "sample {}: {g:?} != {w:?}",
            w.k
        );
    }
}

/// What a chunk of `samples` decodes to: every channel bit for bit, but u and D̂ to the
/// nearest f32 where every value of the channel has one.
pub fn as_stored(samples: &[Sample]) -> Vec<Sample> {
    let mut out = samples.to_vec();
    for c in (0..CH).filter(|&c| within_f32(c)) {
        let (col, j) = ((c - 1) / 3, (c - 1) % 3);
        let x: Vec<f64> = samples.iter().map(|s| s.channel(c)).collect();
        if x.iter()
            .all(|v| v.is_finite() && v.abs() <= f32::MAX as f64)
        {
            for s in &mut out {
                let v = if col == 5 {
                    &mut s.u_bar[j]
                } else {
                    &mut s.d_hat_deg_s2[j]
                };
                *v = *v as f32 as f64;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use carpal_control::controllers::ControllerKind;
    use carpal_control::trajectory::Trajectory;
    use proptest::prelude::*;

    fn round_trip(samples: &[Sample]) -> usize {
        let k0 = samples.first().map_or(0, |s| s.k);
        let bytes = encode(samples);
        assert_stored_as(
            &decode(k0, samples.len(), &bytes).unwrap(),
            samples,
            samples.len(),
        );
        bytes.len()
    }

    fn from_channels(k0: u64, n: usize, f: impl Fn(usize, usize) -> f64) -> Vec<Sample> {
        (0..n)
            .map(|i| Sample::from_channels(k0 + i as u64, |c| f(c, i)))
            .collect()
    }

    #[test]
    fn a_simulated_session_round_trips_bit_for_bit_in_under_20_kb_per_second() {
        // The paper's controller on Group 2 (all three joints move), 20 s with sensor noise.
        let samples = crate::rt::control::record_simulated(
            ControllerKind::DlfnnNtsmc,
            Trajectory::Group2,
            20.0,
            3,
        )
        .unwrap();
        assert_eq!(samples.len(), 20_000);
        let bytes: usize = samples.chunks(1000).map(round_trip).sum();
        let per_s = bytes as f64 / 20.0;
        eprintln!("{per_s:.0} B per session-second");
        assert!(per_s <= 20_000.0, "{per_s:.0} B per session-second");
    }

    #[test]
    fn device_and_derived_channels_take_their_cheap_modes() {
        // θ = n·0.1 (the simulated IMU), θ̇ = n / 10 (the serial link), t = k·T, e1 = θ − θd,
        // e2 = θ̇ − θ̇d: none of them costs more than a few bits per value.
        let samples = from_channels(5000, 1000, |c, i| {
            let t = t_of_k(5000 + i as u64);
            let theta_d = |j: usize| 10.0 * (t * (j + 1) as f64).sin();
            let omega_d = |j: usize| 10.0 * (j + 1) as f64 * (t * (j + 1) as f64).cos();
            let theta = |j: usize| (theta_d(j) / 0.1).round() * 0.1;
            let omega = |j: usize| (omega_d(j) * 10.0 + 3.0).round() / 10.0;
            match c {
                0 => t,
                c if c < THETA => theta_d(c - THETA_D),
                c if c < OMEGA => theta(c - THETA),
                c if c < E1 => omega(c - OMEGA),
                c if c < E2 => theta(c - E1) - theta_d(c - E1),
                c if c < E2 + 3 => omega(c - E2) - omega_d(c - E2),
                _ => 0.25,
            }
        });
        let bytes = round_trip(&samples);
        // 22 channels of 1000 f64 are 176 000 bytes; the smooth θd and its derived channels
        // take a few bytes a sample.
        assert!(bytes < 12_000, "{bytes} bytes");
        let (_, modes) = columns(5000, 1000, &encode(&samples)).unwrap();
        let want = |c: usize| match c {
            0 => TIME,
            c if c < THETA => SMOOTH,
            c if c < OMEGA => QUANTUM_MUL,
            c if c < E1 => QUANTUM_DIV,
            c if c < E2 => DIFF,
            c if c < E2 + 3 => DIFF_AUX,
            _ => F32,
        };
        assert_eq!(modes, (0..CH).map(want).collect::<Vec<_>>());
    }

    #[test]
    fn values_that_are_not_finite_are_kept_as_they_are() {
        let odd = [
            f64::NAN,
            -0.0,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MIN_POSITIVE / 3.0,
            f64::MAX,
        ];
        let samples = from_channels(0, 30, |c, i| odd[(c + i) % odd.len()]);
        round_trip(&samples);
        // A NaN with a payload, and −0 against 0 in a derived channel.
        let nan = f64::from_bits(0x7ff8_dead_beef_0001);
        let samples = from_channels(7, 3, |c, i| {
            if c == E1 && i == 1 {
                nan
            } else if c == THETA_D {
                -0.0
            } else {
                0.0
            }
        });
        round_trip(&samples);
    }

    #[test]
    fn a_corrupt_chunk_is_an_error_not_a_panic_or_wrong_numbers() {
        let samples =
            crate::rt::control::record_simulated(ControllerKind::Pid, Trajectory::Group1, 1.0, 1)
                .unwrap();
        let bytes = encode(&samples);
        assert!(decode(0, samples.len(), &bytes[..bytes.len() / 2]).is_err());
        // One sample more than was stored: the channels run out.
        assert!(decode(0, samples.len() + 1, &bytes).is_err());
        assert!(decode(0, samples.len() - 1, &bytes).is_err());
        assert!(decode(0, 10, b"not zstd").is_err());
    }

    /// A chunk in format 2 as this encoder wrote it (tests/fixtures/chunk-format-2.bin, made
    /// with `CARPAL_WRITE_FIXTURE=1`): later encoders may write other bytes, but every decoder
    /// must give back these values. Polynomials and quotients only, so the values themselves
    /// are the same on every platform.
    #[test]
    fn a_chunk_written_by_the_first_format_2_encoder_still_decodes() {
        let samples = from_channels(123_000, 200, |c, i| {
            let x = i as f64;
            let theta_d = |j: usize| 1e-4 * x * x - 3.7 + j as f64;
            let theta = |j: usize| ((theta_d(j) * 10.0).round() + (i % 3) as f64) * 0.1;
            let omega = |j: usize| ((2e-4 * x + j as f64) * 100.0).round() / 10.0;
            match c {
                0 => t_of_k(123_000 + i as u64),
                c if c < THETA => theta_d(c - THETA_D),
                c if c < OMEGA => theta(c - THETA),
                c if c < E1 => omega(c - OMEGA),
                c if c < E2 => theta(c - E1) - theta_d(c - E1),
                c if c < E2 + 3 => omega(c - E2) - 2e-4 * x,
                _ => 1.0 / (x + c as f64),
            }
        });
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../tests/fixtures/chunk-format-2.bin"
        );
        if std::env::var_os("CARPAL_WRITE_FIXTURE").is_some() {
            std::fs::write(path, encode(&samples)).unwrap();
        }
        let stored = std::fs::read(path).expect("the fixture");
        assert_stored_as(&decode(123_000, 200, &stored).unwrap(), &samples, 200);
        // Every mode but raw is in it.
        let (_, mut modes) = columns(123_000, 200, &stored).unwrap();
        modes.sort();
        modes.dedup();
        assert_eq!(
            modes,
            [TIME, QUANTUM_MUL, QUANTUM_DIV, SMOOTH, DIFF, DIFF_AUX, F32]
        );
    }

    proptest! {
        #[test]
        fn any_bits_round_trip(
            k0 in 0u64..1 << 40,
            bits in proptest::collection::vec(any::<u64>(), CH..CH * 40),
        ) {
            let n = bits.len() / CH;
            let samples = from_channels(k0, n, |c, i| f64::from_bits(bits[c * n + i]));
            round_trip(&samples);
        }

        #[test]
        fn smooth_quantised_and_derived_series_round_trip(
            k0 in 0u64..1 << 30,
            n in 1usize..1200,
            a in -60.0f64..60.0,
            w in 0.0f64..20.0,
            q in prop::sample::select(vec![0.1f64, 0.01, 0.001]),
            noise in any::<u64>(),
        ) {
            let samples = from_channels(k0, n, |c, i| {
                let t = t_of_k(k0 + i as u64);
                let jitter = ((noise.rotate_left((c * 7 + i) as u32 % 64) & 0xff) as f64 - 128.0) * 1e-3;
                let theta_d = a * (w * t).sin();
                let theta = ((theta_d + jitter) / q).round() * q;
                match c {
                    0 => t,
                    c if c < THETA => theta_d,
                    c if c < OMEGA => theta,
                    c if c < E1 => ((a * w * (w * t).cos() + jitter) * 10.0).round() / 10.0,
                    c if c < E2 => theta - theta_d,
                    c if c < E2 + 3 => jitter - a * w * (w * t).cos(),
                    _ => jitter * a,
                }
            });
            round_trip(&samples);
        }

        #[test]
        fn random_bytes_never_panic(n in 0usize..2000, bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
            let _ = decode(0, n, &bytes);
            let framed = zstd::bulk::compress(&bytes, 1).unwrap();
            let _ = decode(0, n, &framed);
        }
    }
}
