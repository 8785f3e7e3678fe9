//! Segments of episodes and their per-step weights.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// A contiguous window of one episode: steps `start .. start + length` of episode `episode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Segment {
    /// Episode index in the dataset.
    pub episode: usize,
    /// First step, relative to the episode start.
    pub start: usize,
    /// Number of steps.
    pub length: usize,
}

impl Segment {
    /// A segment of `length` steps of `episode` starting at `start`.
    pub fn new(episode: usize, start: usize, length: usize) -> Self {
        Self {
            episode,
            start,
            length,
        }
    }
}

impl std::fmt::Display for Segment {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "episode {} steps {}..{}",
            self.episode,
            self.start,
            self.start + self.length
        )
    }
}

/// A segment with one weight per step: the query item `(w, τ)` of the paper, whose return is
/// `R(w, τ) = Σ_h w_h r(s_h, a_h)`. `weights == None` is the unweighted case (all ones).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WeightedSegment {
    /// The underlying segment.
    #[serde(flatten)]
    pub segment: Segment,
    /// Per-step weights (`segment.length` of them); `None` means all ones.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights: Option<Vec<f32>>,
}

impl WeightedSegment {
    /// The unweighted item (all weights one).
    pub fn unweighted(segment: Segment) -> Self {
        Self {
            segment,
            weights: None,
        }
    }

    /// A weighted item; fails when the weights do not match the length or are not finite.
    pub fn weighted(segment: Segment, weights: Vec<f32>) -> Result<Self> {
        let item = Self {
            segment,
            weights: Some(weights),
        };
        item.check()?;
        Ok(item)
    }

    /// Number of steps.
    pub fn len(&self) -> usize {
        self.segment.length
    }

    /// True for an empty segment.
    pub fn is_empty(&self) -> bool {
        self.segment.length == 0
    }

    /// Weight of step `h` (one when unweighted).
    pub fn weight(&self, h: usize) -> f32 {
        self.weights.as_ref().map_or(1.0, |w| w[h])
    }

    /// Checks that the weights, when present, have one finite value per step.
    pub fn check(&self) -> Result<()> {
        if let Some(w) = &self.weights {
            if w.len() != self.segment.length {
                return Err(Error::WeightLength {
                    segment: self.segment.to_string(),
                    expected: self.segment.length,
                    found: w.len(),
                });
            }
            if let Some((index, &value)) = w.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(Error::NonFinite {
                    what: format!("weights of {}", self.segment),
                    index,
                    value,
                });
            }
        }
        Ok(())
    }

    /// `Σ_h w_h x_h` for per-step values `x` of this segment (the weighted return when `x` are
    /// rewards). `values.len()` must equal the segment length.
    pub fn weighted_sum(&self, values: &[f32]) -> f64 {
        debug_assert_eq!(values.len(), self.segment.length);
        match &self.weights {
            None => values.iter().map(|&v| f64::from(v)).sum(),
            Some(w) => values
                .iter()
                .zip(w)
                .map(|(&v, &w)| f64::from(v) * f64::from(w))
                .sum(),
        }
    }
}

impl From<Segment> for WeightedSegment {
    fn from(segment: Segment) -> Self {
        Self::unweighted(segment)
    }
}
