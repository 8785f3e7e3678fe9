//! Aggregate statistics of a comparison: the interquartile mean with a stratified bootstrap
//! confidence interval (as `rliable` reports few-seed RL results), and the paper's published
//! numbers for the same rows.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::Deserialize;

/// Mean, sample standard deviation (the `n − 1` convention) and standard error of the mean
/// of `values`; both spreads are 0 for fewer than two values (the mean of none is NaN). The
/// one mean/std of the workspace: tables, sweeps, the chain figures and the examples.
pub fn mean_std_se(values: &[f64]) -> (f64, f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    if values.len() < 2 {
        return (mean, 0.0, 0.0);
    }
    let var = values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt(), (var / n).sqrt())
}

/// The interquartile mean: the mean of the middle half of the sorted values, the quartile
/// boundaries weighted fractionally (so it is defined for any count; for 1–2 values it is
/// their mean, for 3 the middle value).
pub fn iqm(values: &[f64]) -> f64 {
    let n = values.len();
    if n == 0 {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    // Each value covers [i/n, (i+1)/n) of the distribution; keep the mass in [¼, ¾).
    let (lo, hi) = (0.25, 0.75);
    let (mut sum, mut mass) = (0.0, 0.0);
    for (i, &x) in v.iter().enumerate() {
        let (a, b) = (i as f64 / n as f64, (i + 1) as f64 / n as f64);
        let w = (b.min(hi) - a.max(lo)).max(0.0);
        sum += w * x;
        mass += w;
    }
    sum / mass
}

/// The IQM of all runs of `groups` (one group per task: that task's seeds) and its
/// `level` (e.g. 0.95) confidence interval from `resamples` stratified bootstrap resamples
/// (seeds resampled with replacement within each task), seeded.
pub fn iqm_with_ci(
    groups: &[Vec<f64>],
    resamples: usize,
    level: f64,
    seed: u64,
) -> (f64, f64, f64) {
    stratified_bootstrap(groups, iqm, resamples, level, seed)
}

/// `statistic` of all runs of `groups` (one group per task: that task's seeds) and its
/// `level` confidence interval from `resamples` stratified bootstrap resamples (seeds
/// resampled with replacement within each task, the tasks kept), seeded: the interval of
/// [`iqm_with_ci`] for any statistic (the mean of paired differences, say).
pub fn stratified_bootstrap(
    groups: &[Vec<f64>],
    statistic: impl Fn(&[f64]) -> f64,
    resamples: usize,
    level: f64,
    seed: u64,
) -> (f64, f64, f64) {
    let all: Vec<f64> = groups.iter().flatten().copied().collect();
    let point = statistic(&all);
    if all.is_empty() || resamples == 0 {
        return (point, point, point);
    }
    let mut rng = StdRng::seed_from_u64(seed);
    let mut stats = Vec::with_capacity(resamples);
    let mut sample = Vec::with_capacity(all.len());
    for _ in 0..resamples {
        sample.clear();
        for g in groups.iter().filter(|g| !g.is_empty()) {
            for _ in 0..g.len() {
                sample.push(g[rng.random_range(0..g.len())]);
            }
        }
        stats.push(statistic(&sample));
    }
    stats.sort_by(f64::total_cmp);
    let q = |p: f64| stats[((p * (stats.len() - 1) as f64).round() as usize).min(stats.len() - 1)];
    let tail = (1.0 - level) / 2.0;
    (point, q(tail), q(1.0 - tail))
}

#[derive(Deserialize)]
struct PaperTable {
    source: String,
    tasks: std::collections::BTreeMap<String, std::collections::BTreeMap<String, [f64; 2]>>,
}

/// The paper's published tables: Meta-World (Tables 1 and 3) and AntMaze (Table 2).
fn paper_tables() -> &'static [PaperTable] {
    static TABLES: std::sync::OnceLock<Vec<PaperTable>> = std::sync::OnceLock::new();
    TABLES.get_or_init(|| {
        [
            include_str!("../paper/metaworld.json"),
            include_str!("../paper/antmaze.json"),
        ]
        .iter()
        .filter_map(|text| serde_json::from_str(text).ok())
        .collect()
    })
}

fn paper_table_of(task: &str) -> Option<&'static PaperTable> {
    paper_tables().iter().find(|t| t.tasks.contains_key(task))
}

/// The ranks of `values` from 1, tied values sharing the mean of their ranks.
fn ranks(values: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&i, &j| values[i].total_cmp(&values[j]));
    let mut r = vec![0.0; values.len()];
    let mut start = 0;
    while start < order.len() {
        let mut end = start + 1;
        while end < order.len() && values[order[end]] == values[order[start]] {
            end += 1;
        }
        // Positions start..end (0-based) hold ranks start+1..=end: their mean.
        let shared = (start + end + 1) as f64 / 2.0;
        for &i in &order[start..end] {
            r[i] = shared;
        }
        start = end;
    }
    r
}

/// Spearman's rank correlation of two paired series (ties get their mean rank; the Pearson
/// correlation of the ranks, [`pref_model::pearson`]). `None` for fewer than three pairs or
/// when either series is constant (the correlation is undefined there, not 0).
pub fn spearman(a: &[f64], b: &[f64]) -> Option<f64> {
    let n = a.len().min(b.len());
    let constant = |v: &[f64]| v.iter().all(|&x| x == v[0]);
    if n < 3 || constant(&a[..n]) || constant(&b[..n]) {
        return None;
    }
    // Ranks are whole or half numbers far below 2^24: exact in f32.
    let to_f32 = |v: &[f64]| ranks(v).into_iter().map(|x| x as f32).collect::<Vec<f32>>();
    Some(pref_model::pearson(&to_f32(&a[..n]), &to_f32(&b[..n])))
}

/// The paper's score (mean, std over 5 seeds, 10 queries, paper scale) for `method` on
/// `task` (our `-v3` name of its Meta-World `-v2` task, or the D4RL AntMaze name), where it
/// published one: OPRL, PT, PT+PDS, OPRIDE and True Reward on the 30 Meta-World tasks of
/// its Table 3 and the six AntMaze datasets of its Table 2.
pub fn paper_score(task: &str, method: &str) -> Option<(f64, f64)> {
    paper_table_of(task)
        .and_then(|t| t.tasks.get(task))
        .and_then(|m| m.get(method))
        .map(|v| (v[0], v[1]))
}

/// Where [`paper_score`]'s numbers for `task` come from.
pub fn paper_source(task: &str) -> Option<&'static str> {
    paper_table_of(task).map(|t| t.source.as_str())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iqm_trims_the_outer_quartiles() {
        assert_eq!(iqm(&[1.0, 2.0, 3.0, 4.0]), 2.5);
        // 8 values: the middle four.
        assert_eq!(iqm(&[0.0, 0.0, 1.0, 2.0, 3.0, 4.0, 100.0, 100.0]), 2.5);
        assert_eq!(iqm(&[5.0, 1.0, 9.0]), 5.0);
        assert_eq!(iqm(&[7.0]), 7.0);
        let (p, lo, hi) = iqm_with_ci(&[vec![1.0, 2.0, 3.0], vec![10.0, 11.0, 12.0]], 500, 0.95, 0);
        assert!(lo <= p && p <= hi, "{lo} {p} {hi}");
        let (p, lo, hi) = iqm_with_ci(&[vec![4.0; 3], vec![4.0; 3]], 100, 0.95, 0);
        assert_eq!((p, lo, hi), (4.0, 4.0, 4.0));
    }

    #[test]
    fn spearman_is_the_rank_correlation_with_mean_ranks_for_ties() {
        assert_eq!(ranks(&[10.0, 30.0, 20.0, 20.0]), [1.0, 4.0, 2.5, 2.5]);
        // Monotone but not linear: 1 exactly; reversed: -1.
        let a = [1.0, 2.0, 3.0, 4.0, 5.0];
        let b = [1.0, 8.0, 27.0, 64.0, 125.0];
        assert!((spearman(&a, &b).unwrap() - 1.0).abs() < 1e-12);
        let rev: Vec<f64> = b.iter().rev().copied().collect();
        assert!((spearman(&a, &rev).unwrap() + 1.0).abs() < 1e-12);
        // With ties, by hand: ranks [1, 2, 3, 4] and [1.5, 1.5, 3, 4]; Pearson of those.
        let r = spearman(&[1.0, 2.0, 3.0, 4.0], &[5.0, 5.0, 6.0, 9.0]).unwrap();
        let expected = 4.5 / (5.0f64 * 4.5).sqrt();
        assert!((r - expected).abs() < 1e-6, "{r} vs {expected}");
        assert_eq!(spearman(&[1.0, 2.0], &[1.0, 2.0]), None);
        assert_eq!(spearman(&[1.0, 2.0, 3.0], &[8.0, 8.0, 8.0]), None);
    }

    #[test]
    fn the_paper_numbers_are_there_for_the_reproduced_rows() {
        assert_eq!(paper_score("push-v3", "opride"), Some((76.0, 0.2)));
        assert_eq!(paper_score("hammer-v3", "true-reward"), Some((96.3, 0.6)));
        assert_eq!(paper_score("coffee-push-v3", "oprl"), Some((1.7, 1.7)));
        assert_eq!(paper_score("push-v3", "pt-ob"), None);
        assert!(paper_source("push-v3").is_some_and(|s| s.contains("Table 3")));
        assert!(paper_source("antmaze-umaze-v2").is_some_and(|s| s.contains("Table 2")));
        assert_eq!(
            paper_score("antmaze-large-play-v2", "opride"),
            Some((27.5, 12.5))
        );
        assert_eq!(paper_source("maze-umaze"), None);
    }
}
