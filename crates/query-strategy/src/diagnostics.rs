//! What a strategy's queries were: how their weight sums compare with the pool's, who won
//! them, how often one item or segment came back. These read a selection's flaws off its
//! labels (e.g. value-difference selection over randomly weighted items that picks the most
//! extreme weight sums and whose labels then follow the sums' signs).

use serde::{Deserialize, Serialize};

use datasets::{PreferenceLabel, PreferenceSet, WeightedSegment};

/// Selection diagnostics of one query loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SelectionDiagnostics {
    /// Labels looked at.
    pub queries: usize,
    /// Candidate (base) segments the strategy chose from.
    pub candidate_segments: usize,
    /// Items of the pool it chose from (`|D_aug|` with random weights, else the candidates).
    pub pool_items: usize,
    /// Mean `|Σ_h w_h|` of the chosen items (a segment's length when unweighted).
    pub chosen_mean_abs_weight_sum: f64,
    /// Mean `|Σ_h w_h|` over the pool's items.
    pub pool_mean_abs_weight_sum: f64,
    /// Of the non-tie labels whose two items have different weight sums, the share won by
    /// the item with the larger `Σw` (`None` when there are none).
    pub larger_weight_sum_wins: Option<f64>,
    /// Share of labels that are ties.
    pub tie_share: f64,
    /// Most labels one item (segment and weights) appears in.
    pub max_item_reuse: usize,
    /// Distinct base segments among the chosen items.
    pub distinct_segments: usize,
    /// Queries whose two sides are one segment under two weightings.
    pub same_segment_pairs: usize,
}

fn weight_sum(item: &WeightedSegment) -> f64 {
    item.weights
        .as_ref()
        .map_or(item.segment.length as f64, |w| {
            w.iter().map(|&v| f64::from(v)).sum()
        })
}

/// The diagnostics of `labels`, chosen from a pool of `candidate_segments` base segments
/// whose items have the weight sums `pool_weight_sums`.
pub fn selection_diagnostics(
    labels: &PreferenceSet,
    candidate_segments: usize,
    pool_weight_sums: &[f64],
) -> SelectionDiagnostics {
    let records = labels.records();
    let items: Vec<&WeightedSegment> = records.iter().flat_map(|r| [&r.first, &r.second]).collect();
    let mean_abs = |v: &mut dyn Iterator<Item = f64>| {
        let (sum, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x.abs(), n + 1));
        if n == 0 {
            0.0
        } else {
            sum / n as f64
        }
    };
    let (mut decided, mut larger_won, mut ties, mut same) = (0usize, 0usize, 0usize, 0usize);
    for r in records {
        if r.first.segment == r.second.segment {
            same += 1;
        }
        let (a, b) = (weight_sum(&r.first), weight_sum(&r.second));
        match r.label {
            PreferenceLabel::Tie => ties += 1,
            _ if a == b => {}
            label => {
                decided += 1;
                if (label == PreferenceLabel::First) == (a > b) {
                    larger_won += 1;
                }
            }
        }
    }
    let mut max_item_reuse = 0;
    for (k, item) in items.iter().enumerate() {
        if items[..k].contains(item) {
            continue;
        }
        // Counted per label: an item on both sides of one query counts once.
        let uses = records
            .iter()
            .filter(|r| &&r.first == item || &&r.second == item)
            .count();
        max_item_reuse = max_item_reuse.max(uses);
    }
    let mut segments: Vec<_> = items.iter().map(|i| i.segment).collect();
    segments.sort_unstable_by_key(|s| (s.episode, s.start, s.length));
    segments.dedup();
    SelectionDiagnostics {
        queries: records.len(),
        candidate_segments,
        pool_items: pool_weight_sums.len(),
        chosen_mean_abs_weight_sum: mean_abs(&mut items.iter().map(|i| weight_sum(i))),
        pool_mean_abs_weight_sum: mean_abs(&mut pool_weight_sums.iter().copied()),
        larger_weight_sum_wins: (decided > 0).then(|| larger_won as f64 / decided as f64),
        tie_share: if records.is_empty() {
            0.0
        } else {
            ties as f64 / records.len() as f64
        },
        max_item_reuse,
        distinct_segments: segments.len(),
        same_segment_pairs: same,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use datasets::{LabelRecord, Segment};

    fn record(
        first: WeightedSegment,
        second: WeightedSegment,
        label: PreferenceLabel,
    ) -> LabelRecord {
        LabelRecord {
            first,
            second,
            label,
            dataset_hash: "h".into(),
            segment_length: 2,
            teacher: "scripted".into(),
            strategy: "test".into(),
            round: 0,
            seed: 0,
        }
    }

    #[test]
    fn counts_weight_sums_winners_ties_and_reuse() {
        let seg = |e| Segment::new(e, 0, 2);
        let w = |e, a: f32, b: f32| WeightedSegment {
            segment: seg(e),
            weights: Some(vec![a, b]),
        };
        let mut labels = PreferenceSet::new();
        // Σw: 2 vs −2, the larger wins; 1 vs −1.5, the smaller wins; a tie; one segment twice.
        labels
            .push(record(
                w(0, 1.0, 1.0),
                w(1, -1.0, -1.0),
                PreferenceLabel::First,
            ))
            .unwrap();
        labels
            .push(record(
                w(0, 1.0, 1.0),
                w(2, -1.0, -0.5),
                PreferenceLabel::Second,
            ))
            .unwrap();
        labels
            .push(record(w(3, 0.5, 0.5), seg(4).into(), PreferenceLabel::Tie))
            .unwrap();
        labels
            .push(record(
                w(5, 1.0, 0.0),
                w(5, 0.0, -1.0),
                PreferenceLabel::First,
            ))
            .unwrap();
        let d = selection_diagnostics(&labels, 6, &[1.0, -1.0, 0.5, 3.0]);
        assert_eq!(d.queries, 4);
        assert_eq!((d.candidate_segments, d.pool_items), (6, 4));
        assert_eq!(d.larger_weight_sum_wins, Some(2.0 / 3.0));
        assert_eq!(d.tie_share, 0.25);
        assert_eq!(d.max_item_reuse, 2);
        assert_eq!(d.distinct_segments, 6);
        assert_eq!(d.same_segment_pairs, 1);
        assert!((d.pool_mean_abs_weight_sum - 1.375).abs() < 1e-12);
        let chosen = (2.0 + 2.0 + 2.0 + 1.5 + 1.0 + 2.0 + 1.0 + 1.0) / 8.0;
        assert!((d.chosen_mean_abs_weight_sum - chosen).abs() < 1e-12);
    }
}
