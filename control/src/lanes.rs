//! `exp` over a whole array at once, for the DLFNN's Gaussian memberships.
//!
//! The DLFNN evaluates 22 memberships per joint and period, each an `exp`. glibc's `exp` is a
//! call per value (about 4 ns here) and was a quarter of a closed-loop run. [`exp_lanes`] has
//! no branches or calls, so the compiler evaluates two lanes per SSE2 instruction:
//! Cody–Waite reduction x = n·ln 2 + r with |r| ≤ ln 2 / 2, then exp(r) by its Taylor series to
//! degree 13 (the first term left out, r¹⁴/14!, is below 5·10⁻¹⁸), then a scale by 2ⁿ built from
//! the exponent bits in two halves, so that results in the subnormal range are right too.
//!
//! Only IEEE additions, multiplications and integer operations, and no fused multiply-add: the
//! same bits on every machine, whereas libm picks its implementation by CPU (here
//! `__exp_fma`). The result is within 1 ulp of glibc's; about 9 % of the memberships'
//! arguments land on the neighbouring double (tests below). No printed result of
//! `carpal compare` changed. (RBFNN-SMC's 11 memberships per joint stay on libm: through this
//! function its step measured slower, 243 against 216 ns in three alternating runs.)

/// ln 2 split so that n·LN2_HI is exact for |n| < 2²¹ (fdlibm's constants).
const LN2_HI: f64 = f64::from_bits(0x3FE6_2E42_FEE0_0000);
const LN2_LO: f64 = f64::from_bits(0x3DEA_39EF_3579_3C76);
/// 1.5·2⁵²: adding it rounds to an integer, which its low mantissa bits then hold.
const SHIFT: f64 = 6_755_399_441_055_744.0;
/// Below this exp is 0 (half the least subnormal is 2.47·10⁻³²⁴ = exp(−745.13)); above the
/// upper one it is +∞. Clamping there keeps n inside what the two-step scale can represent.
const X_MIN: f64 = -746.0;
const X_MAX: f64 = 710.0;

/// 1/k! for k = 2..=13, highest first (Horner order).
const INV_FACT: [f64; 12] = {
    let mut c = [0.0; 12];
    let mut f = 1.0;
    let mut k = 2;
    while k <= 13 {
        f *= k as f64;
        c[13 - k] = 1.0 / f;
        k += 1;
    }
    c
};

/// exp of every lane; NaN gives NaN, −∞ gives 0, +∞ gives +∞.
///
/// Written stage by stage, each a plain loop over the lanes, so that the loop vectoriser takes
/// every stage. Written as one loop per lane it was slower than libm in the fat-LTO build, 0.88
/// against 0.68 µs per DLFNN-NTSMC step.
#[inline(always)]
pub fn exp_lanes<const N: usize>(x: &[f64; N]) -> [f64; N] {
    let mut xc = [0.0; N];
    let mut t = [0.0; N];
    let mut r = [0.0; N];
    for i in 0..N {
        // Comparisons are false for NaN, which then flows through the arithmetic to the result.
        let v = if x[i] < X_MIN { X_MIN } else { x[i] };
        xc[i] = if v > X_MAX { X_MAX } else { v };
    }
    for i in 0..N {
        t[i] = xc[i] * std::f64::consts::LOG2_E + SHIFT;
    }
    for i in 0..N {
        let n = t[i] - SHIFT;
        r[i] = (xc[i] - n * LN2_HI) - n * LN2_LO;
    }
    let mut q = [INV_FACT[0]; N];
    for &c in &INV_FACT[1..] {
        for i in 0..N {
            q[i] = q[i] * r[i] + c;
        }
    }
    let mut out = [0.0; N];
    for i in 0..N {
        let p = r[i] * r[i] * q[i] + r[i] + 1.0;
        // 2ⁿ as 2^h·2^(n − h), h = ⌊n/2⌋: each half is a normal number for n in [−1077, 1024].
        // n + 2048 > 0 for every clamped x, so the halving is a logical shift (SSE2 has no
        // 64-bit arithmetic shift).
        let n_biased = t[i]
            .to_bits()
            .wrapping_sub(SHIFT.to_bits())
            .wrapping_add(2048);
        let half = n_biased >> 1;
        let s1 = f64::from_bits((half - 1) << 52);
        let s2 = f64::from_bits((n_biased - half - 1) << 52);
        out[i] = p * s1 * s2;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Distance in units in the last place between two finite non-negative doubles.
    fn ulps(a: f64, b: f64) -> u64 {
        a.to_bits().abs_diff(b.to_bits())
    }

    fn worst_over(xs: impl Iterator<Item = f64>) -> (u64, f64, usize, usize) {
        let (mut worst, mut at, mut differ, mut n) = (0, 0.0, 0, 0);
        let xs: Vec<f64> = xs.collect();
        for chunk in xs.chunks_exact(8) {
            let x: [f64; 8] = chunk.try_into().unwrap();
            let got = exp_lanes(&x);
            for (&xi, &g) in x.iter().zip(&got) {
                let d = ulps(g, xi.exp());
                n += 1;
                differ += (d != 0) as usize;
                if d > worst {
                    (worst, at) = (d, xi);
                }
            }
        }
        (worst, at, differ, n)
    }

    #[test]
    fn within_one_ulp_of_libm_over_the_membership_range() {
        // Memberships take exp(−z²/b²): every argument is ≤ 0. A dense grid, including the
        // subnormal results below −708.4 and the underflow to 0 at −745.13.
        let (worst, at, differ, n) = worst_over((0..4_000_000).map(|i| -746.0 * i as f64 / 4e6));
        assert!(worst <= 1, "{worst} ulp at x = {at}");
        // Mostly the same bits as libm's answer (about 9 % are 1 ulp apart).
        assert!(differ * 100 < 15 * n, "{differ} of {n} differ");
    }

    #[test]
    fn within_one_ulp_of_libm_for_small_and_positive_arguments() {
        let small = (1..200_000).map(|i| -1e-3 * i as f64 / 2e5);
        let (worst, at, _, _) = worst_over(small);
        assert!(worst <= 1, "{worst} ulp at x = {at}");
        let positive = (0..1_000_000).map(|i| 709.7 * i as f64 / 1e6);
        let (worst, at, _, _) = worst_over(positive);
        assert!(worst <= 1, "{worst} ulp at x = {at}");
    }

    #[test]
    fn the_split_of_ln2_is_exact_where_it_must_be() {
        // 21 trailing zero bits: n·LN2_HI needs at most 32 + 11 significant bits.
        assert!(LN2_HI.to_bits().trailing_zeros() >= 21);
        assert_eq!(LN2_HI + LN2_LO, std::f64::consts::LN_2);
    }

    #[test]
    fn edges_are_exact() {
        let x = [
            0.0,
            -0.0,
            f64::NEG_INFINITY,
            -745.2,
            f64::INFINITY,
            709.8,
            f64::NAN,
            1.0,
        ];
        let y = exp_lanes(&x);
        assert_eq!(y[0], 1.0);
        assert_eq!(y[1], 1.0);
        assert_eq!(y[2], 0.0);
        assert_eq!(y[3], 0.0);
        assert_eq!(y[4], f64::INFINITY);
        assert_eq!(y[5], f64::INFINITY);
        assert!(y[6].is_nan());
        assert!(ulps(y[7], std::f64::consts::E) <= 1);
        // The least subnormal, exp(−745.1) = 4.9·10⁻³²⁴, is not lost to the scaling.
        assert_eq!(exp_lanes(&[-745.1])[0], (-745.1f64).exp());
    }
}
