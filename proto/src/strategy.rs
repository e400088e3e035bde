//! The paper's five search strategies (Sec. 2) and distributions over them.

use serde::{Deserialize, Serialize};
use std::fmt;

/// A high-level search strategy, the hidden variable of the Bayesian model (Sec. 2.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Strategy {
    /// Follow trails and paths from the LKP.
    Trail,
    /// Visit and orbit structures and shelters.
    Shelter,
    /// Search shorelines, streams and water bodies.
    Waterways,
    /// Follow elevation contours near the LKP's elevation.
    Contour,
    /// Probability-weighted rings around the LKP.
    Region,
}

impl Strategy {
    /// All five, in the fixed order used by [`StrategyDistribution`].
    pub const ALL: [Strategy; 5] = [
        Strategy::Trail,
        Strategy::Shelter,
        Strategy::Waterways,
        Strategy::Contour,
        Strategy::Region,
    ];

    /// Position in [`Strategy::ALL`].
    pub const fn index(self) -> usize {
        match self {
            Strategy::Trail => 0,
            Strategy::Shelter => 1,
            Strategy::Waterways => 2,
            Strategy::Contour => 3,
            Strategy::Region => 4,
        }
    }

    /// The wire name (`"trail"`, `"shelter"`, ...).
    pub const fn as_str(self) -> &'static str {
        match self {
            Strategy::Trail => "trail",
            Strategy::Shelter => "shelter",
            Strategy::Waterways => "waterways",
            Strategy::Contour => "contour",
            Strategy::Region => "region",
        }
    }
}

impl fmt::Display for Strategy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A name that is none of the five strategies.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown strategy `{name}`: expected one of trail, shelter, waterways, contour, region")]
pub struct UnknownStrategy {
    pub name: String,
}

impl std::str::FromStr for Strategy {
    type Err = UnknownStrategy;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let lower = s.trim().to_ascii_lowercase();
        let word = lower.trim_end_matches(" search");
        Strategy::ALL
            .into_iter()
            .find(|st| st.as_str() == word)
            .ok_or_else(|| UnknownStrategy { name: s.to_owned() })
    }
}

/// A value per strategy; on the wire an object with the five strategy names as keys.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct StrategyDistribution {
    pub trail: f64,
    pub shelter: f64,
    pub waterways: f64,
    pub contour: f64,
    pub region: f64,
}

impl StrategyDistribution {
    /// Tolerance on the sum of a probability distribution.
    pub const SUM_TOLERANCE: f64 = 1e-6;

    pub fn from_array(p: [f64; 5]) -> Self {
        Self {
            trail: p[0],
            shelter: p[1],
            waterways: p[2],
            contour: p[3],
            region: p[4],
        }
    }

    pub fn to_array(&self) -> [f64; 5] {
        [
            self.trail,
            self.shelter,
            self.waterways,
            self.contour,
            self.region,
        ]
    }

    /// Uniform belief, 0.2 each.
    pub fn uniform() -> Self {
        Self::from_array([0.2; 5])
    }

    pub fn get(&self, s: Strategy) -> f64 {
        self.to_array()[s.index()]
    }

    pub fn set(&mut self, s: Strategy, v: f64) {
        let mut a = self.to_array();
        a[s.index()] = v;
        *self = Self::from_array(a);
    }

    /// Strategies with their values, in [`Strategy::ALL`] order.
    pub fn iter(&self) -> impl Iterator<Item = (Strategy, f64)> + '_ {
        Strategy::ALL.into_iter().zip(self.to_array())
    }

    /// The strategy with the highest value (ties resolved in [`Strategy::ALL`] order).
    pub fn argmax(&self) -> Strategy {
        let mut best = Strategy::ALL[0];
        for (s, v) in self.iter() {
            if v > self.get(best) {
                best = s;
            }
        }
        best
    }

    /// Scales to sum 1; `None` when the sum is not positive and finite.
    pub fn normalized(&self) -> Option<Self> {
        let sum: f64 = self.to_array().iter().sum();
        if !(sum.is_finite() && sum > 0.0) {
            return None;
        }
        Some(Self::from_array(self.to_array().map(|v| v / sum)))
    }

    /// Normalised Shannon entropy in [0, 1] (H / log 5).
    pub fn normalized_entropy(&self) -> f64 {
        let h: f64 = self
            .to_array()
            .iter()
            .filter(|p| **p > 0.0)
            .map(|p| -p * p.ln())
            .sum();
        h / (Strategy::ALL.len() as f64).ln()
    }

    /// Checks that this is a probability distribution: each value finite in [0, 1], sum 1.
    pub fn check_probabilities(&self) -> Result<(), ProbabilityError> {
        for (s, v) in self.iter() {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err(ProbabilityError::OutOfRange {
                    strategy: s,
                    value: v,
                });
            }
        }
        let sum: f64 = self.to_array().iter().sum();
        if (sum - 1.0).abs() > Self::SUM_TOLERANCE {
            return Err(ProbabilityError::Sum { sum });
        }
        Ok(())
    }
}

/// Why a [`StrategyDistribution`] is not a probability distribution.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProbabilityError {
    /// One strategy's value is not finite in [0, 1].
    #[error("{strategy}: probability {value} is not in [0, 1]")]
    OutOfRange { strategy: Strategy, value: f64 },
    /// The values do not sum to 1 (within [`StrategyDistribution::SUM_TOLERANCE`]).
    #[error("probabilities sum to {sum}, not 1")]
    Sum { sum: f64 },
}

/// The paper's three-level scale for relevance and confidence (Sec. 2.2): High, Medium, Low.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Level {
    Low,
    Medium,
    High,
}

impl Level {
    /// The numeric value used in Eq. 3: High → 0.8, Medium → 0.4, Low → 0.1.
    pub const fn value(self) -> f64 {
        match self {
            Level::High => 0.8,
            Level::Medium => 0.4,
            Level::Low => 0.1,
        }
    }

    /// The level a continuous confidence in [0, 1] falls into (nearest of 0.1/0.4/0.8).
    pub fn from_score(score: f64) -> Level {
        if score >= 0.6 {
            Level::High
        } else if score >= 0.25 {
            Level::Medium
        } else {
            Level::Low
        }
    }
}

impl fmt::Display for Level {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Level::High => "high",
            Level::Medium => "medium",
            Level::Low => "low",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_has_maximal_entropy_and_point_mass_none() {
        assert!((StrategyDistribution::uniform().normalized_entropy() - 1.0).abs() < 1e-12);
        let point = StrategyDistribution::from_array([0.0, 0.0, 1.0, 0.0, 0.0]);
        assert_eq!(point.normalized_entropy(), 0.0);
        assert_eq!(point.argmax(), Strategy::Waterways);
    }

    #[test]
    fn strategy_parses_paper_spelling() {
        assert_eq!(
            "Waterways Search".parse::<Strategy>(),
            Ok(Strategy::Waterways)
        );
        assert_eq!(
            "lake".parse::<Strategy>().unwrap_err().to_string(),
            "unknown strategy `lake`: expected one of trail, shelter, waterways, contour, region"
        );
    }

    #[test]
    fn check_probabilities_names_the_bad_strategy() {
        let bad = StrategyDistribution::from_array([0.5, 0.5, f64::NAN, 0.0, 0.0]);
        let err = bad.check_probabilities().unwrap_err();
        assert!(err.to_string().contains("waterways"), "{err}");
        assert!(matches!(
            err,
            ProbabilityError::OutOfRange {
                strategy: Strategy::Waterways,
                ..
            }
        ));
    }
}
