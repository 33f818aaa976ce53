//! Summary statistics shared by every figure the trainer reports (benchmarks, the training
//! summary, `trainer report`, `trainer compare`), so that two commands never disagree on the
//! same numbers.

/// The median: the middle value, or the mean of the two middle values for an even count;
/// `None` for no values. NaNs sort last (`f64::total_cmp`).
pub fn median(values: &[f64]) -> Option<f64> {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(v[n / 2]),
        _ => Some((v[n / 2 - 1] + v[n / 2]) / 2.0),
    }
}

/// The mean and the sample standard deviation (with `n - 1`; `None` below two values) of
/// `values`; `None` for no values.
pub fn mean_sd(values: &[f64]) -> Option<(f64, Option<f64>)> {
    let n = values.len();
    if n == 0 {
        return None;
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    let sd = (n > 1).then(|| {
        let ss: f64 = values.iter().map(|v| (v - mean).powi(2)).sum();
        (ss / (n - 1) as f64).sqrt()
    });
    Some((mean, sd))
}

/// The Wilson score interval of a binomial proportion: `successes` of `n` trials at normal
/// quantile `z` ([`Z95`] for 95 %), as `[low, high]`; `[0, 1]` for no trials.
pub fn wilson(successes: u32, n: u32, z: f64) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let n = f64::from(n);
    let p = f64::from(successes) / n;
    let z2 = z * z;
    let centre = (p + z2 / (2.0 * n)) / (1.0 + z2 / n);
    let half = z / (1.0 + z2 / n) * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt();
    // At the ends the interval reaches 0 or 1 exactly (not by rounding).
    let low = if successes == 0 {
        0.0
    } else {
        (centre - half).max(0.0)
    };
    let high = if p == 1.0 {
        1.0
    } else {
        (centre + half).min(1.0)
    };
    [low, high]
}

/// The normal quantile of a two-sided 95 % interval.
pub const Z95: f64 = 1.959_963_984_540_054;

/// McNemar's exact test of paired binary outcomes: `b` pairs where only the first succeeded,
/// `c` where only the second did. The two-sided p-value of the discordant pairs under the null
/// (each discordant pair goes either way with probability 1/2): twice the smaller binomial
/// tail, capped at 1; 1 without discordant pairs (0 when the tail is below f64's range).
pub fn mcnemar_exact(b: u32, c: u32) -> f64 {
    let n = b + c;
    if n == 0 {
        return 1.0;
    }
    let k = b.min(c);
    // P(X <= k) for X ~ Binomial(n, 1/2), summed in log space.
    let ln_half_n = f64::from(n) * 0.5f64.ln();
    let mut ln_choose = 0.0; // ln C(n, 0)
    let mut tail = 0.0;
    for i in 0..=k {
        if i > 0 {
            ln_choose += f64::from(n - i + 1).ln() - f64::from(i).ln();
        }
        tail += (ln_choose + ln_half_n).exp();
    }
    (2.0 * tail).min(1.0)
}

/// The one-sided exact permutation test that `a`'s values are larger than `b`'s: the share
/// of the ways to split the pooled values into groups of `a`'s and `b`'s sizes whose
/// difference of means is at least the observed one (the observed split included, so never
/// 0). With three values each the smallest p is 1/20, when every value of `a` is above every
/// value of `b`. `None` when a group is empty or the pool holds more than 20 values.
pub fn permutation_p_greater(a: &[f64], b: &[f64]) -> Option<f64> {
    let (na, n) = (a.len(), a.len() + b.len());
    if a.is_empty() || b.is_empty() || n > 20 {
        return None;
    }
    let pool: Vec<f64> = a.iter().chain(b).copied().collect();
    let total: f64 = pool.iter().sum();
    // The difference of means is increasing in the first group's sum, so compare sums.
    let observed: f64 = a.iter().sum();
    let tolerance = 1e-9 * (1.0 + total.abs());
    let (mut splits, mut as_large) = (0u32, 0u32);
    for mask in 0u32..(1 << n) {
        if mask.count_ones() as usize != na {
            continue;
        }
        splits += 1;
        let sum: f64 = (0..n).filter(|i| mask >> i & 1 == 1).map(|i| pool[i]).sum();
        if sum >= observed - tolerance {
            as_large += 1;
        }
    }
    Some(f64::from(as_large) / f64::from(splits))
}

#[cfg(test)]
mod tests {
    use super::{Z95, mcnemar_exact, mean_sd, median, permutation_p_greater, wilson};

    #[test]
    fn the_permutation_test_counts_the_splits_at_least_as_extreme() {
        // Every value of a above every value of b: 1 of the C(6, 3) = 20 splits.
        let p = permutation_p_greater(&[3.0, 4.0, 5.0], &[0.0, 1.0, 2.0]).unwrap();
        assert!((p - 0.05).abs() < 1e-12, "{p}");
        // The other direction: every split is at least as large.
        assert_eq!(
            permutation_p_greater(&[0.0, 1.0, 2.0], &[3.0, 4.0, 5.0]),
            Some(1.0)
        );
        // Ties count as at least as large.
        assert_eq!(permutation_p_greater(&[1.0, 1.0], &[1.0, 1.0]), Some(1.0));
        // a = {2, 3} against b = {0, 1}: the 6 splits sum to 5 (observed), 4, 3, 3, 2 and 1.
        let p = permutation_p_greater(&[2.0, 3.0], &[0.0, 1.0]).unwrap();
        assert!((p - 1.0 / 6.0).abs() < 1e-12, "{p}");
        // One value each: p is 1/2 at best.
        assert_eq!(permutation_p_greater(&[2.0], &[1.0]), Some(0.5));
        assert_eq!(permutation_p_greater(&[], &[1.0]), None);
        assert_eq!(permutation_p_greater(&[0.0; 11], &[0.0; 10]), None);
    }

    #[test]
    fn wilson_matches_known_intervals() {
        // 8 of 10: the textbook interval [0.490, 0.943].
        let [lo, hi] = wilson(8, 10, Z95);
        assert!(
            (lo - 0.4902).abs() < 1e-3 && (hi - 0.9433).abs() < 1e-3,
            "{lo} {hi}"
        );
        let [lo, hi] = wilson(0, 20, Z95);
        assert_eq!(lo, 0.0);
        assert!((hi - 0.1611).abs() < 1e-3, "{hi}");
        assert_eq!(wilson(0, 0, Z95), [0.0, 1.0]);
        let [lo, hi] = wilson(50, 50, Z95);
        assert!(hi == 1.0 && lo > 0.9);
    }

    #[test]
    fn mcnemar_exact_matches_the_binomial_tail() {
        assert_eq!(mcnemar_exact(0, 0), 1.0);
        assert_eq!(mcnemar_exact(3, 3), 1.0);
        // 1 vs 9: 2 * P(X <= 1), X ~ B(10, 1/2) = 2 * 11 / 1024.
        assert!((mcnemar_exact(1, 9) - 22.0 / 1024.0).abs() < 1e-12);
        assert_eq!(mcnemar_exact(9, 1), mcnemar_exact(1, 9));
        // 0 vs 5: 2 / 32.
        assert!((mcnemar_exact(0, 5) - 0.0625).abs() < 1e-12);
        // Large counts stay finite and small.
        let p = mcnemar_exact(100, 300);
        assert!(p > 0.0 && p < 1e-20, "{p}");
    }

    #[test]
    fn mean_and_sample_standard_deviation() {
        assert_eq!(mean_sd(&[]), None);
        assert_eq!(mean_sd(&[2.0]), Some((2.0, None)));
        // Values 2, 4, 4, 4, 5, 5, 7, 9: mean 5, squares 32, sample variance 32 / 7.
        let (m, sd) = mean_sd(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]).unwrap();
        assert_eq!(m, 5.0);
        assert!((sd.unwrap() - (32.0f64 / 7.0).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn median_of_odd_even_and_empty() {
        assert_eq!(median(&[]), None);
        assert_eq!(median(&[3.0]), Some(3.0));
        assert_eq!(median(&[5.0, 1.0, 3.0]), Some(3.0));
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), Some(2.5));
    }
}
