//! A reproducible `exp`: scalar, four lanes at a time (AVX2 + FMA) and eight (AVX-512).
//!
//! The walkers' own-attractant discount (see `engine::sense`) takes an
//! `exp` per recent quantum of the walker's soma, every tick: with libm's
//! scalar `exp` that was 8% of a stripes-80 run. Eight lanes at a time in
//! AVX-512, or four in AVX2 + FMA, it is a few fused multiply-adds per
//! quantum. All paths do the
//! same operations in the same order (Cody-Waite reduction by ln 2 in two
//! fused steps, the degree-13 Taylor polynomial of `exp` on
//! `|r| <= ln 2 / 2` by Estrin's scheme in fused multiply-adds, scaling by
//! `2^k` in two exact halves), and each operation rounds once wherever it
//! runs, so the paths (scalar, four lanes in AVX2, eight in AVX-512) give the same bits on any x86-64 (the scalar `mul_add`
//! is correctly rounded with or without a hardware FMA).
//!
//! Accuracy: within 2 ulp of the true value for finite results (the
//! polynomial's truncation error is below 1e-17 relative; the rest is the
//! rounding of the polynomial's steps and of the reduction), checked against libm in
//! the tests. Arguments below -746 give 0 (true values under the smallest
//! subnormal), above 710 infinity; NaN gives 0 (the clamp's `max`, scalar and
//! vector alike, keeps the bound).

/// `1 / n!` for n = 0 ..= 13, each correctly rounded.
const INV_FACT: [f64; 14] = [
    1.0,
    1.0,
    0.5,
    0.16666666666666666,
    0.041666666666666664,
    0.008333333333333333,
    0.001388888888888889,
    0.0001984126984126984,
    2.48015873015873e-05,
    2.7557319223985893e-06,
    2.755731922398589e-07,
    2.505210838544172e-08,
    2.08767569878681e-09,
    1.6059043836821613e-10,
];

/// ln 2 split so that `k * LN2_HI` is exact for |k| < 2^20 (fdlibm's pair).
const LN2_HI: f64 = 6.931_471_803_691_238_164_90e-1;
const LN2_LO: f64 = 1.908_214_929_270_587_700_02e-10;

/// The argument range outside which the result is 0 or infinity anyway.
const LO: f64 = -746.0;
const HI: f64 = 710.0;

/// `2^k` for `k` in -1022 ..= 1023, from its bits.
#[inline(always)]
fn pow2(k: i64) -> f64 {
    f64::from_bits(((k + 1023) as u64) << 52)
}

/// `e^x`, reproducibly (see the module documentation).
#[inline]
pub fn exp(x: f64) -> f64 {
    let x = x.max(LO).min(HI);
    let k = (x * std::f64::consts::LOG2_E).round_ties_even();
    let r = (-k).mul_add(LN2_HI, x);
    let r = (-k).mul_add(LN2_LO, r);
    // Estrin's scheme: four levels of fused steps instead of Horner's 13
    // in a row (a walker's discount is one short batch, so its latency is
    // what it costs).
    let c = &INV_FACT;
    let r2 = r * r;
    let r4 = r2 * r2;
    let r8 = r4 * r4;
    let p: [f64; 7] = std::array::from_fn(|m| c[2 * m + 1].mul_add(r, c[2 * m]));
    let q = [p[1].mul_add(r2, p[0]), p[3].mul_add(r2, p[2]), p[5].mul_add(r2, p[4])];
    let s = [q[1].mul_add(r4, q[0]), p[6].mul_add(r4, q[2])];
    let p = s[1].mul_add(r8, s[0]);
    // k lies in -1076 ..= 1024: two halves keep each factor a normal
    // number, and the second product rounds into the subnormals or
    // overflows exactly as a single scaling would.
    let k = k as i64;
    let k1 = k >> 1;
    p * pow2(k1) * pow2(k - k1)
}

/// [`exp`] of eight lanes with AVX-512, bit for bit.
///
/// # Safety
/// AVX-512F must be present.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
pub unsafe fn exp8(x: std::arch::x86_64::__m512d) -> std::arch::x86_64::__m512d {
    use std::arch::x86_64::*;
    // max(x, LO) returns LO for a NaN x, as f64::max does.
    let x = _mm512_min_pd(_mm512_max_pd(x, _mm512_set1_pd(LO)), _mm512_set1_pd(HI));
    let k = _mm512_roundscale_pd::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(_mm512_mul_pd(x, _mm512_set1_pd(std::f64::consts::LOG2_E)));
    // -(k a) + x is (-k) a + x: the negation is exact.
    let r = _mm512_fnmadd_pd(k, _mm512_set1_pd(LN2_HI), x);
    let r = _mm512_fnmadd_pd(k, _mm512_set1_pd(LN2_LO), r);
    let c = &INV_FACT;
    let f = |a: __m512d, x: __m512d, b: __m512d| _mm512_fmadd_pd(a, x, b);
    let r2 = _mm512_mul_pd(r, r);
    let r4 = _mm512_mul_pd(r2, r2);
    let r8 = _mm512_mul_pd(r4, r4);
    let p: [__m512d; 7] = std::array::from_fn(|m| f(_mm512_set1_pd(c[2 * m + 1]), r, _mm512_set1_pd(c[2 * m])));
    let q = [f(p[1], r2, p[0]), f(p[3], r2, p[2]), f(p[5], r2, p[4])];
    let s = [f(q[1], r4, q[0]), f(p[6], r4, q[2])];
    let p = f(s[1], r8, s[0]);
    let k = _mm512_cvtepi32_epi64(_mm512_cvtpd_epi32(k));
    let k1 = _mm512_srai_epi64::<1>(k);
    let k2 = _mm512_sub_epi64(k, k1);
    let bias = _mm512_set1_epi64(1023);
    let s1 = _mm512_castsi512_pd(_mm512_slli_epi64::<52>(_mm512_add_epi64(k1, bias)));
    let s2 = _mm512_castsi512_pd(_mm512_slli_epi64::<52>(_mm512_add_epi64(k2, bias)));
    _mm512_mul_pd(_mm512_mul_pd(p, s1), s2)
}

/// [`exp`] of four lanes with AVX2 and FMA, bit for bit (the CPUs without
/// AVX-512: there the scalar `mul_add` and `round_ties_even` would be calls
/// into software routines, 38% of a stripes-80 run on an AMD EPYC).
///
/// # Safety
/// AVX2 and FMA must be present.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub unsafe fn exp4(x: std::arch::x86_64::__m256d) -> std::arch::x86_64::__m256d {
    use std::arch::x86_64::*;
    // max(x, LO) returns LO for a NaN x (maxpd gives its second operand
    // when either is NaN), as f64::max does.
    let x = _mm256_min_pd(_mm256_max_pd(x, _mm256_set1_pd(LO)), _mm256_set1_pd(HI));
    let k = _mm256_round_pd::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(_mm256_mul_pd(x, _mm256_set1_pd(std::f64::consts::LOG2_E)));
    let r = _mm256_fnmadd_pd(k, _mm256_set1_pd(LN2_HI), x);
    let r = _mm256_fnmadd_pd(k, _mm256_set1_pd(LN2_LO), r);
    let c = &INV_FACT;
    let f = |a: __m256d, x: __m256d, b: __m256d| _mm256_fmadd_pd(a, x, b);
    let r2 = _mm256_mul_pd(r, r);
    let r4 = _mm256_mul_pd(r2, r2);
    let r8 = _mm256_mul_pd(r4, r4);
    let p: [__m256d; 7] = std::array::from_fn(|m| f(_mm256_set1_pd(c[2 * m + 1]), r, _mm256_set1_pd(c[2 * m])));
    let q = [f(p[1], r2, p[0]), f(p[3], r2, p[2]), f(p[5], r2, p[4])];
    let s = [f(q[1], r4, q[0]), f(p[6], r4, q[2])];
    let p = f(s[1], r8, s[0]);
    // k is an integer in -1076 ..= 1024: exact in 32 bits; the halves as in
    // `exp` (an arithmetic shift is the scalar `>>`).
    let k = _mm256_cvtpd_epi32(k);
    let k1 = _mm_srai_epi32::<1>(k);
    let k2 = _mm_sub_epi32(k, k1);
    let bias = _mm_set1_epi32(1023);
    let s1 = _mm256_castsi256_pd(_mm256_slli_epi64::<52>(_mm256_cvtepi32_epi64(_mm_add_epi32(k1, bias))));
    let s2 = _mm256_castsi256_pd(_mm256_slli_epi64::<52>(_mm256_cvtepi32_epi64(_mm_add_epi32(k2, bias))));
    _mm256_mul_pd(_mm256_mul_pd(p, s1), s2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn ulps(a: f64, b: f64) -> u64 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs()
    }

    /// Within 2 ulp of libm (itself within 1 ulp) over the range the
    /// discount uses and beyond, including the subnormal results; exact
    /// limits outside the range.
    #[test]
    fn exp_is_accurate() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut worst = 0;
        for _ in 0..200_000 {
            let x: f64 = rng.random_range(-708.0..709.0);
            worst = worst.max(ulps(exp(x), x.exp()));
        }
        for _ in 0..20_000 {
            let x: f64 = rng.random_range(-2.0..2.0);
            worst = worst.max(ulps(exp(x), x.exp()));
        }
        assert!(worst <= 2, "worst {worst} ulp");
        // Subnormal results: absolute error within a few of the smallest step.
        for _ in 0..10_000 {
            let x: f64 = rng.random_range(-745.0..-708.5);
            assert!(ulps(exp(x), x.exp()) <= 2, "{x}: {} vs {}", exp(x), x.exp());
        }
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(-800.0), 0.0);
        assert_eq!(exp(f64::NEG_INFINITY), 0.0);
        assert_eq!(exp(800.0), f64::INFINITY);
        assert_eq!(exp(f64::NAN), 0.0);
        assert!(ulps(exp(1.0), std::f64::consts::E) <= 1);
    }

    /// The special values and random arguments of both vector tests.
    fn lanes_to_check(seed: u64) -> Vec<f64> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let special = [0.0, -0.0, 1.0, -1.0, -745.5, -746.0, -800.0, 709.9, 710.0, 800.0, f64::NAN, f64::NEG_INFINITY, f64::INFINITY, -708.4, -708.3];
        let mut xs: Vec<f64> = special.to_vec();
        xs.extend((0..80_000).map(|q| match q % 3 {
            0 => rng.random_range(-760.0..720.0),
            1 => rng.random_range(-1.0..1.0),
            _ => -rng.random_range(0.0..60.0f64),
        }));
        xs.resize(xs.len().div_ceil(8) * 8, 0.5);
        xs
    }

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn exp4_matches_exp_bit_for_bit() {
        use std::arch::x86_64::*;
        if !crate::simd::avx2_fma() {
            return;
        }
        for x in lanes_to_check(5).chunks(4) {
            let mut out = [0.0f64; 4];
            // SAFETY: AVX2 and FMA are present (checked); both arrays hold 4.
            unsafe { _mm256_storeu_pd(out.as_mut_ptr(), exp4(_mm256_loadu_pd(x.as_ptr()))) };
            for (o, &v) in out.iter().zip(x) {
                assert_eq!(o.to_bits(), exp(v).to_bits(), "exp({v})");
            }
        }
    }

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn exp8_matches_exp_bit_for_bit() {
        use std::arch::x86_64::*;
        if !std::arch::is_x86_feature_detected!("avx512f") {
            return;
        }
        for x in lanes_to_check(4).chunks(8) {
            let mut out = [0.0f64; 8];
            // SAFETY: AVX-512F is present (checked); both arrays hold 8.
            unsafe { _mm512_storeu_pd(out.as_mut_ptr(), exp8(_mm512_loadu_pd(x.as_ptr()))) };
            for (o, &v) in out.iter().zip(x) {
                assert_eq!(o.to_bits(), exp(v).to_bits(), "exp({v})");
            }
        }
    }
}
