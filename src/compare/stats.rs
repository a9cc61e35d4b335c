//! Pure statistics used to compare networks: two-sample Kolmogorov-Smirnov,
//! Wasserstein-1, chi-square homogeneity on common bins, bootstrap confidence
//! intervals, Spearman's rho, and eigenvalues of symmetric matrices for the
//! spectral distance between wiring graphs.
//!
//! Everything here is implemented in a few dozen lines each rather than pulled
//! from a statistics crate: the functions needed are few, their numerics are
//! textbook (Numerical Recipes' incomplete gamma, Lanczos' log-gamma, the
//! Kolmogorov series), and the unit tests pin each against reference values
//! computed with SciPy 1.x, an independent implementation.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Result of a two-sample Kolmogorov-Smirnov test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ks {
    /// Largest distance between the two empirical CDFs, in [0, 1].
    pub statistic: f64,
    /// Two-sided p-value.
    pub p_value: f64,
    /// `exact` (lattice-path count, used when n*m <= EXACT_KS_LIMIT) or
    /// `asymptotic` (Kolmogorov distribution with Stephens' correction).
    pub method: &'static str,
}

/// Largest n*m for which the KS p-value is computed exactly.
pub const EXACT_KS_LIMIT: usize = 10_000;

fn sorted(v: &[f64]) -> Vec<f64> {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    s.sort_by(f64::total_cmp);
    s
}

/// The KS statistic D of two sorted samples (ties handled by stepping both
/// CDFs past equal values together).
fn ks_statistic_sorted(a: &[f64], b: &[f64]) -> f64 {
    let (n, m) = (a.len() as f64, b.len() as f64);
    let (mut i, mut j, mut d) = (0usize, 0usize, 0.0f64);
    while i < a.len() && j < b.len() {
        let x = a[i].min(b[j]);
        while i < a.len() && a[i] <= x {
            i += 1;
        }
        while j < b.len() && b[j] <= x {
            j += 1;
        }
        d = d.max((i as f64 / n - j as f64 / m).abs());
    }
    d
}

/// Two-sample KS test. `None` when either sample is empty.
pub fn ks_two_sample(a: &[f64], b: &[f64]) -> Option<Ks> {
    let (a, b) = (sorted(a), sorted(b));
    if a.is_empty() || b.is_empty() {
        return None;
    }
    let d = ks_statistic_sorted(&a, &b);
    let (n, m) = (a.len(), b.len());
    if n.saturating_mul(m) <= EXACT_KS_LIMIT {
        Some(Ks { statistic: d, p_value: ks_exact_p(n, m, d), method: "exact" })
    } else {
        let en = ((n * m) as f64 / (n + m) as f64).sqrt();
        let p = kolmogorov_q((en + 0.12 + 0.11 / en) * d);
        Some(Ks { statistic: d, p_value: p, method: "asymptotic" })
    }
}

/// Exact two-sided P(D >= d) for sample sizes n, m under H0 (no ties): the
/// fraction of monotone lattice paths from (0,0) to (n,m) that touch
/// |i/n - j/m| >= d. Path fractions are propagated directly
/// (P(i,j) = (i P(i-1,j) + j P(i,j-1)) / (i+j)) so nothing overflows.
pub fn ks_exact_p(n: usize, m: usize, d: f64) -> f64 {
    // d is |i/n - j/m| for some i, j, so d*n*m is (close to) an integer.
    let h = (d * (n * m) as f64).round() as i64;
    if h <= 0 {
        return 1.0;
    }
    let outside = |i: usize, j: usize| ((i * m) as i64 - (j * n) as i64).abs() >= h;
    let mut row = vec![0.0f64; m + 1];
    for i in 0..=n {
        for j in 0..=m {
            let v = if i == 0 && j == 0 {
                1.0
            } else if outside(i, j) {
                0.0
            } else {
                let up = if i > 0 { row[j] * i as f64 } else { 0.0 };
                let left = if j > 0 { row[j - 1] * j as f64 } else { 0.0 };
                (up + left) / (i + j) as f64
            };
            row[j] = v;
        }
    }
    (1.0 - row[m]).clamp(0.0, 1.0)
}

/// Survival function of the Kolmogorov distribution, P(K > lambda).
pub fn kolmogorov_q(lambda: f64) -> f64 {
    if lambda <= 0.0 {
        return 1.0;
    }
    if lambda < 1.18 {
        // The theta-function form converges fast for small lambda.
        let c = -std::f64::consts::PI.powi(2) / (8.0 * lambda * lambda);
        let s: f64 = (1..=8).map(|k| (c * ((2 * k - 1) as f64).powi(2)).exp()).sum();
        (1.0 - (2.0 * std::f64::consts::PI).sqrt() / lambda * s).clamp(0.0, 1.0)
    } else {
        let mut s = 0.0;
        for k in 1..=100 {
            let t = (-2.0 * (k * k) as f64 * lambda * lambda).exp();
            s += if k % 2 == 1 { t } else { -t };
            if t < 1e-17 {
                break;
            }
        }
        (2.0 * s).clamp(0.0, 1.0)
    }
}

/// Wasserstein-1 (earth mover's) distance between two samples, in their unit:
/// the integral of |F_a - F_b|. `None` when either is empty.
pub fn wasserstein1(a: &[f64], b: &[f64]) -> Option<f64> {
    let (a, b) = (sorted(a), sorted(b));
    if a.is_empty() || b.is_empty() {
        return None;
    }
    let (n, m) = (a.len() as f64, b.len() as f64);
    let mut all: Vec<f64> = a.iter().chain(b.iter()).copied().collect();
    all.sort_by(f64::total_cmp);
    let (mut i, mut j, mut w) = (0usize, 0usize, 0.0);
    for k in 0..all.len() - 1 {
        let x = all[k];
        while i < a.len() && a[i] <= x {
            i += 1;
        }
        while j < b.len() && b[j] <= x {
            j += 1;
        }
        w += (i as f64 / n - j as f64 / m).abs() * (all[k + 1] - x);
    }
    Some(w)
}

/// Chi-square homogeneity test of two binned samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Chi2 {
    pub statistic: f64,
    /// Degrees of freedom: bins used minus one.
    pub dof: usize,
    pub p_value: f64,
}

/// Merge adjacent bins, left to right, until each merged bin holds at least
/// `min_total` counts of the two samples together (the last bin absorbs any
/// remainder), so the chi-square approximation holds. Returns the merged
/// counts and, for each merged bin, the index of its first original bin.
pub fn merge_sparse_bins(r: &[u64], s: &[u64], min_total: u64) -> (Vec<u64>, Vec<u64>, Vec<usize>) {
    let (mut mr, mut ms, mut start) = (Vec::new(), Vec::new(), Vec::new());
    let (mut cr, mut cs, mut first) = (0u64, 0u64, 0usize);
    let len = r.len().max(s.len());
    for k in 0..len {
        if cr + cs == 0 {
            first = k;
        }
        cr += r.get(k).copied().unwrap_or(0);
        cs += s.get(k).copied().unwrap_or(0);
        if cr + cs >= min_total {
            mr.push(cr);
            ms.push(cs);
            start.push(first);
            cr = 0;
            cs = 0;
        }
    }
    if cr + cs > 0 {
        if let (Some(lr), Some(ls)) = (mr.last_mut(), ms.last_mut()) {
            *lr += cr;
            *ls += cs;
        } else {
            mr.push(cr);
            ms.push(cs);
            start.push(first);
        }
    }
    (mr, ms, start)
}

/// Pearson chi-square on the 2 x k table of counts `r`, `s` (no continuity
/// correction). Bins empty in both are skipped. `None` when either sample is
/// empty or fewer than two bins hold counts.
pub fn chi2_two_sample(r: &[u64], s: &[u64]) -> Option<Chi2> {
    let rt: u64 = r.iter().sum();
    let st: u64 = s.iter().sum();
    if rt == 0 || st == 0 {
        return None;
    }
    let n = (rt + st) as f64;
    let (mut chi, mut bins) = (0.0, 0usize);
    for k in 0..r.len().max(s.len()) {
        let (ri, si) = (r.get(k).copied().unwrap_or(0) as f64, s.get(k).copied().unwrap_or(0) as f64);
        let col = ri + si;
        if col == 0.0 {
            continue;
        }
        bins += 1;
        let er = col * rt as f64 / n;
        let es = col * st as f64 / n;
        chi += (ri - er).powi(2) / er + (si - es).powi(2) / es;
    }
    if bins < 2 {
        return None;
    }
    let dof = bins - 1;
    Some(Chi2 { statistic: chi, dof, p_value: chi2_sf(chi, dof as f64) })
}

/// Survival function of the chi-square distribution.
pub fn chi2_sf(x: f64, dof: f64) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    gamma_q(dof / 2.0, x / 2.0)
}

/// ln Gamma(x) for x > 0 (Lanczos, g = 7, 9 terms; relative error ~1e-15).
pub fn ln_gamma(x: f64) -> f64 {
    const G: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection formula.
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = G[0];
    let t = x + 7.5;
    for (k, g) in G.iter().enumerate().skip(1) {
        a += g / (x + k as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// Regularised upper incomplete gamma Q(a, x) = Gamma(a, x) / Gamma(a):
/// the series for x < a + 1, the continued fraction (modified Lentz) beyond.
pub fn gamma_q(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    let gln = ln_gamma(a);
    if x < a + 1.0 {
        let (mut ap, mut del) = (a, 1.0 / a);
        let mut sum = del;
        for _ in 0..1000 {
            ap += 1.0;
            del *= x / ap;
            sum += del;
            if del.abs() < sum.abs() * 1e-16 {
                break;
            }
        }
        (1.0 - sum * (-x + a * x.ln() - gln).exp()).clamp(0.0, 1.0)
    } else {
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..1000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if (del - 1.0).abs() < 1e-16 {
                break;
            }
        }
        ((-x + a * x.ln() - gln).exp() * h).clamp(0.0, 1.0)
    }
}

/// Arithmetic mean; `None` for an empty slice.
pub fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Percentile bootstrap confidence interval of the mean of `values`:
/// `resamples` resamples with replacement drawn from `ChaCha8Rng` seeded with
/// `seed` (stream 0), interval `[(1-level)/2, (1+level)/2]` quantiles.
/// `None` for an empty sample.
pub fn bootstrap_mean_ci(values: &[f64], level: f64, resamples: usize, seed: u64) -> Option<[f64; 2]> {
    if values.is_empty() || resamples == 0 {
        return None;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = values.len();
    let mut means: Vec<f64> = (0..resamples)
        .map(|_| (0..n).map(|_| values[rng.random_range(0..n)]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    let lo = quantile_sorted(&means, (1.0 - level) / 2.0);
    let hi = quantile_sorted(&means, (1.0 + level) / 2.0);
    Some([lo, hi])
}

/// Percentile bootstrap interval of mean(a) - mean(b), resampling each sample
/// independently (a one-element `a` is then a fixed value). Same RNG rules as
/// [`bootstrap_mean_ci`]. `None` when either is empty.
pub fn bootstrap_diff_ci(a: &[f64], b: &[f64], level: f64, resamples: usize, seed: u64) -> Option<[f64; 2]> {
    if a.is_empty() || b.is_empty() || resamples == 0 {
        return None;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let draw = |v: &[f64], rng: &mut ChaCha8Rng| {
        let n = v.len();
        (0..n).map(|_| v[rng.random_range(0..n)]).sum::<f64>() / n as f64
    };
    let mut d: Vec<f64> = (0..resamples)
        .map(|_| {
            let x = draw(a, &mut rng);
            x - draw(b, &mut rng)
        })
        .collect();
    d.sort_by(f64::total_cmp);
    Some([quantile_sorted(&d, (1.0 - level) / 2.0), quantile_sorted(&d, (1.0 + level) / 2.0)])
}

/// Linear-interpolated quantile (numpy's default) of a sorted, non-empty slice.
pub fn quantile_sorted(s: &[f64], q: f64) -> f64 {
    let pos = q.clamp(0.0, 1.0) * (s.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    s[lo] + (s[hi] - s[lo]) * (pos - lo as f64)
}

/// Ranks 1..n with ties given their average rank.
pub fn ranks(v: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..v.len()).collect();
    idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut r = vec![0.0; v.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
            j += 1;
        }
        let avg = (i + j) as f64 / 2.0 + 1.0;
        for &k in &idx[i..=j] {
            r[k] = avg;
        }
        i = j + 1;
    }
    r
}

/// Pearson correlation; `None` when fewer than two pairs or a constant series.
pub fn pearson(x: &[f64], y: &[f64]) -> Option<f64> {
    if x.len() != y.len() || x.len() < 2 {
        return None;
    }
    let (mx, my) = (mean(x)?, mean(y)?);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    if sxx == 0.0 || syy == 0.0 {
        return None;
    }
    Some(sxy / (sxx * syy).sqrt())
}

/// Spearman's rank correlation (Pearson on average ranks, as SciPy does).
pub fn spearman(x: &[f64], y: &[f64]) -> Option<f64> {
    if x.len() != y.len() {
        return None;
    }
    pearson(&ranks(x), &ranks(y))
}

/// Eigenvalues, ascending, of the symmetric `n x n` matrix `a` (row-major),
/// by cyclic Jacobi rotations. O(n^3) per sweep; meant for graphs of at most a
/// few hundred vertices, where it is exact to rounding and needs no LAPACK.
pub fn symmetric_eigenvalues(mut a: Vec<f64>, n: usize) -> Vec<f64> {
    assert_eq!(a.len(), n * n, "matrix is not n x n");
    let norm: f64 = a.iter().map(|x| x * x).sum::<f64>().sqrt();
    for _sweep in 0..100 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i * n + j] * a[i * n + j])
            .sum();
        if off.sqrt() <= 1e-14 * norm.max(1e-300) {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = a[p * n + q];
                if apq.abs() < 1e-300 {
                    continue;
                }
                let (app, aqq) = (a[p * n + p], a[q * n + q]);
                let theta = (aqq - app) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..n {
                    let (akp, akq) = (a[k * n + p], a[k * n + q]);
                    a[k * n + p] = c * akp - s * akq;
                    a[k * n + q] = s * akp + c * akq;
                }
                for k in 0..n {
                    let (apk, aqk) = (a[p * n + k], a[q * n + k]);
                    a[p * n + k] = c * apk - s * aqk;
                    a[q * n + k] = s * apk + c * aqk;
                }
            }
        }
    }
    let mut ev: Vec<f64> = (0..n).map(|i| a[i * n + i]).collect();
    ev.sort_by(f64::total_cmp);
    ev
}

/// Spectrum (ascending) of the normalised Laplacian L = I - D^-1/2 A D^-1/2 of
/// the undirected simple graph on `n` vertices with `edges` (duplicates and
/// self-loops ignored). Isolated vertices contribute eigenvalue 0 (Chung's
/// convention) without entering the matrix, which keeps Jacobi small.
pub fn normalized_laplacian_spectrum(n: usize, edges: &[(usize, usize)]) -> Vec<f64> {
    let e = simple_edges(n, edges);
    let deg = degrees(n, &e);
    // Compact index over non-isolated vertices.
    let mut idx = vec![usize::MAX; n];
    let mut k = 0;
    for v in 0..n {
        if deg[v] > 0 {
            idx[v] = k;
            k += 1;
        }
    }
    let mut l = vec![0.0; k * k];
    for v in 0..n {
        if deg[v] > 0 {
            l[idx[v] * k + idx[v]] = 1.0;
        }
    }
    for &(a, b) in &e {
        let w = -1.0 / ((deg[a] * deg[b]) as f64).sqrt();
        l[idx[a] * k + idx[b]] = w;
        l[idx[b] * k + idx[a]] = w;
    }
    let mut ev = symmetric_eigenvalues(l, k);
    ev.resize(n, 0.0);
    // Clamp rounding below 0 and sort again with the isolated zeros.
    for x in ev.iter_mut() {
        if x.abs() < 1e-12 {
            *x = 0.0;
        }
    }
    ev.sort_by(f64::total_cmp);
    ev
}

/// Undirected degree of each of `n` vertices (each distinct neighbour counted once).
pub fn degrees(n: usize, edges: &[(usize, usize)]) -> Vec<usize> {
    let mut d = vec![0usize; n];
    for (a, b) in simple_edges(n, edges) {
        d[a] += 1;
        d[b] += 1;
    }
    d
}

/// The edges of the undirected simple graph on `n` vertices: each distinct
/// pair once as (low, high), self-loops and out-of-range vertices dropped.
fn simple_edges(n: usize, edges: &[(usize, usize)]) -> Vec<(usize, usize)> {
    let mut e: Vec<(usize, usize)> = edges
        .iter()
        .filter(|(a, b)| a != b && *a < n && *b < n)
        .map(|&(a, b)| (a.min(b), a.max(b)))
        .collect();
    e.sort_unstable();
    e.dedup();
    e
}

/// Counts of `values` in bins of width `bin` from 0, `nbins` bins; values
/// beyond the last bin go into it, negative or non-finite values are dropped.
pub fn histogram(values: &[f64], bin: f64, nbins: usize) -> Vec<u64> {
    let mut h = vec![0u64; nbins];
    if nbins == 0 {
        return h;
    }
    for &v in values {
        if v.is_finite() && v >= 0.0 {
            let k = ((v / bin) as usize).min(nbins - 1);
            h[k] += 1;
        }
    }
    h
}

/// Positions (bin centres, in the values' unit) of the maxima of a histogram
/// after a 3-bin moving average: local maxima at least `min_fraction` of the
/// highest one, separated from a higher neighbouring maximum by a dip below
/// 80 % of the lower peak, so noise does not count as a second length scale.
pub fn histogram_peaks(counts: &[u64], bin: f64, min_fraction: f64) -> Vec<f64> {
    let n = counts.len();
    if n == 0 {
        return Vec::new();
    }
    let s: Vec<f64> = (0..n)
        .map(|i| {
            let lo = i.saturating_sub(1);
            let hi = (i + 1).min(n - 1);
            counts[lo..=hi].iter().sum::<u64>() as f64 / (hi - lo + 1) as f64
        })
        .collect();
    let top = s.iter().copied().fold(0.0, f64::max);
    if top <= 0.0 {
        return Vec::new();
    }
    let mut cand: Vec<usize> = (0..n)
        .filter(|&i| {
            let l = if i > 0 { s[i - 1] } else { -1.0 };
            let r = if i + 1 < n { s[i + 1] } else { -1.0 };
            s[i] >= min_fraction * top && s[i] > l && s[i] >= r
        })
        .collect();
    // Drop a maximum that is not separated from its neighbour by a real dip.
    let mut changed = true;
    while changed && cand.len() > 1 {
        changed = false;
        for w in 0..cand.len() - 1 {
            let (a, b) = (cand[w], cand[w + 1]);
            let dip = s[a..=b].iter().copied().fold(f64::INFINITY, f64::min);
            let lower = s[a].min(s[b]);
            if dip > 0.8 * lower {
                cand.remove(if s[a] < s[b] { w } else { w + 1 });
                changed = true;
                break;
            }
        }
    }
    cand.into_iter().map(|i| (i as f64 + 0.5) * bin).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() <= tol, "{a} vs {b} (tol {tol})");
    }

    // Reference samples shared with the SciPy reference script (values typed
    // here; the expected numbers below were computed from exactly these).
    const A: [f64; 12] = [12.0, 35.5, 40.1, 55.0, 61.2, 70.0, 88.8, 90.0, 102.5, 130.0, 150.2, 210.0];
    const B: [f64; 9] = [20.0, 25.5, 30.0, 33.3, 41.0, 47.5, 52.0, 60.0, 75.0];

    #[test]
    fn ks_matches_scipy_exact() {
        let ks = ks_two_sample(&A, &B).unwrap();
        assert_eq!(ks.method, "exact");
        close(ks.statistic, KS_D_AB, 1e-12);
        close(ks.p_value, KS_P_AB, 1e-9);
    }

    #[test]
    fn ks_identical_samples_p_one_and_disjoint_small_p() {
        let ks = ks_two_sample(&A, &A).unwrap();
        assert_eq!(ks.statistic, 0.0);
        assert_eq!(ks.p_value, 1.0);
        let hi: Vec<f64> = A.iter().map(|x| x + 1000.0).collect();
        let ks = ks_two_sample(&A, &hi).unwrap();
        assert_eq!(ks.statistic, 1.0);
        // 2 / C(24, 12)
        close(ks.p_value, 2.0 / 2_704_156.0, 1e-12);
        assert!(ks_two_sample(&[], &A).is_none());
    }

    #[test]
    fn kolmogorov_q_matches_scipy() {
        for (l, q) in KOLMOGOROV {
            close(kolmogorov_q(l), q, 1e-10);
        }
    }

    #[test]
    fn ks_asymptotic_for_large_samples() {
        let a: Vec<f64> = (0..200).map(|i| i as f64).collect();
        let b: Vec<f64> = (0..150).map(|i| i as f64 * 1.2 + 5.0).collect();
        let ks = ks_two_sample(&a, &b).unwrap();
        assert_eq!(ks.method, "asymptotic");
        close(ks.statistic, KS_D_LARGE, 1e-12);
        let en = (200.0 * 150.0 / 350.0f64).sqrt();
        close(ks.p_value, kolmogorov_q((en + 0.12 + 0.11 / en) * KS_D_LARGE), 1e-15);
        // The exact value, for comparison, agrees to two digits.
        close(ks.p_value, KS_P_LARGE_EXACT, 0.01);
    }

    #[test]
    fn wasserstein_matches_scipy() {
        close(wasserstein1(&A, &B).unwrap(), W1_AB, 1e-9);
        close(wasserstein1(&[0.0], &[5.0]).unwrap(), 5.0, 1e-12);
    }

    #[test]
    fn chi2_matches_scipy() {
        let r = [10u64, 20, 30, 15, 5];
        let s = [12u64, 18, 25, 25, 10];
        let c = chi2_two_sample(&r, &s).unwrap();
        close(c.statistic, CHI2_STAT, 1e-9);
        assert_eq!(c.dof, 4);
        close(c.p_value, CHI2_P, 1e-9);
        assert!(chi2_two_sample(&[0, 0], &[1, 2]).is_none());
    }

    #[test]
    fn incomplete_gamma_matches_scipy() {
        for (a, x, q) in GAMMAQ {
            close(gamma_q(a, x), q, 1e-12);
        }
        close(ln_gamma(10.0), (362_880.0f64).ln(), 1e-12);
        close(ln_gamma(0.5), std::f64::consts::PI.sqrt().ln(), 1e-13);
    }

    #[test]
    fn merge_bins_reaches_minimum() {
        let (r, s, start) = merge_sparse_bins(&[1, 0, 3, 8, 0, 1], &[0, 2, 3, 1, 0, 0], 5);
        assert_eq!(r, vec![4, 9]);
        assert_eq!(s, vec![5, 1]);
        assert_eq!(start, vec![0, 3]);
        assert_eq!(r.iter().sum::<u64>(), 13);
    }

    #[test]
    fn spearman_matches_scipy_with_ties() {
        let x = [1.0, 2.0, 2.0, 4.0, 5.0, 6.0];
        let y = [3.0, 1.0, 4.0, 4.0, 9.0, 2.0];
        close(spearman(&x, &y).unwrap(), SPEARMAN_XY, 1e-12);
        close(spearman(&x, &x).unwrap(), 1.0, 1e-12);
        assert!(spearman(&[1.0, 1.0], &[1.0, 2.0]).is_none());
    }

    #[test]
    fn bootstrap_is_seeded_and_covers_mean() {
        let v: Vec<f64> = (0..30).map(|i| (i as f64 * 0.37).sin()).collect();
        let a = bootstrap_mean_ci(&v, 0.95, 2000, 7).unwrap();
        let b = bootstrap_mean_ci(&v, 0.95, 2000, 7).unwrap();
        assert_eq!(a, b);
        let m = mean(&v).unwrap();
        assert!(a[0] < m && m < a[1], "{a:?} {m}");
        // Half-width close to 1.96 * sd / sqrt(n).
        let sd = (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / 29.0).sqrt();
        close((a[1] - a[0]) / 2.0, 1.96 * sd / 30f64.sqrt(), 0.2 * 1.96 * sd / 30f64.sqrt());
    }

    #[test]
    fn jacobi_matches_numpy() {
        let m = vec![4.0, 1.0, -2.0, 2.0, 1.0, 2.0, 0.0, 1.0, -2.0, 0.0, 3.0, -2.0, 2.0, 1.0, -2.0, -1.0];
        let ev = symmetric_eigenvalues(m, 4);
        for (a, b) in ev.iter().zip(EIG4) {
            close(*a, b, 1e-10);
        }
    }

    #[test]
    fn laplacian_spectrum_of_known_graphs() {
        // Path on 3 vertices: normalised Laplacian eigenvalues 0, 1, 2.
        let ev = normalized_laplacian_spectrum(3, &[(0, 1), (1, 2), (2, 1)]);
        for (a, b) in ev.iter().zip([0.0, 1.0, 2.0]) {
            close(*a, b, 1e-12);
        }
        // Complete graph K4: 0 and 4/3 (three times); plus an isolated vertex.
        let k4 = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)];
        let ev = normalized_laplacian_spectrum(5, &k4);
        for (a, b) in ev.iter().zip([0.0, 0.0, 4.0 / 3.0, 4.0 / 3.0, 4.0 / 3.0]) {
            close(*a, b, 1e-12);
        }
        assert_eq!(degrees(5, &k4), vec![3, 3, 3, 3, 0]);
    }

    #[test]
    fn peaks_find_two_length_scales() {
        let mut h = vec![0u64; 30];
        for (i, c) in h.iter_mut().enumerate() {
            let x = i as f64;
            *c = (40.0 * (-(x - 5.0).powi(2) / 4.0).exp() + 20.0 * (-(x - 20.0).powi(2) / 6.0).exp()) as u64;
        }
        let p = histogram_peaks(&h, 10.0, 0.1);
        assert_eq!(p, vec![55.0, 205.0]);
        assert_eq!(histogram(&[0.0, 9.9, 10.0, 500.0, -1.0], 10.0, 3), vec![2, 1, 1]);
    }

    // --- SciPy reference values (tests/peers/scipy_reference.py) ---
    include!("scipy_reference.rs");
}
