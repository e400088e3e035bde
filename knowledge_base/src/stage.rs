//! The clue pipeline's reasoning stages (paper Sec. 3, Table 1) that read the knowledge base.

use serde::{Deserialize, Serialize};
use std::fmt;

/// A pipeline stage that has a prompt and retrieves guidance entries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Stage 2: open-world re-classification when `C_cv` is low.
    Reclassify,
    /// Stage 3: relevance of the clue to this lost person (High/Medium/Low).
    Relevance,
    /// Stage 4: tactical implication and `C_interp`.
    Tactics,
    /// Stage 5: strategic plan — the strategy to update and the tasks.
    Plan,
    /// Stage 6: the Safety advocate (MIL-STD-882E hazard assessment).
    AdvocateSafety,
    /// Stage 6: the Ethics advocate (privacy, humanitarian conduct, proportionality).
    AdvocateEthics,
    /// Stage 6: the Regulatory advocate (FAA 14 CFR Part 107).
    AdvocateRegulatory,
    /// Stage 7: autonomy decision (belief entropy, cost-benefit).
    Autonomy,
}

impl Stage {
    /// Every stage, in pipeline order.
    pub const ALL: [Stage; 8] = [
        Stage::Reclassify,
        Stage::Relevance,
        Stage::Tactics,
        Stage::Plan,
        Stage::AdvocateSafety,
        Stage::AdvocateEthics,
        Stage::AdvocateRegulatory,
        Stage::Autonomy,
    ];

    /// The data-file name, e.g. `advocate_safety`; also the prompt's file stem.
    pub const fn as_str(self) -> &'static str {
        match self {
            Stage::Reclassify => "reclassify",
            Stage::Relevance => "relevance",
            Stage::Tactics => "tactics",
            Stage::Plan => "plan",
            Stage::AdvocateSafety => "advocate_safety",
            Stage::AdvocateEthics => "advocate_ethics",
            Stage::AdvocateRegulatory => "advocate_regulatory",
            Stage::Autonomy => "autonomy",
        }
    }

    /// The stage's number in the paper's pipeline (Table 1).
    pub const fn paper_stage(self) -> u8 {
        match self {
            Stage::Reclassify => 2,
            Stage::Relevance => 3,
            Stage::Tactics => 4,
            Stage::Plan => 5,
            Stage::AdvocateSafety | Stage::AdvocateEthics | Stage::AdvocateRegulatory => 6,
            Stage::Autonomy => 7,
        }
    }
}

impl fmt::Display for Stage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A name that is no pipeline stage.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown stage `{name}`: expected one of {}", Stage::ALL.map(Stage::as_str).join(", "))]
pub struct UnknownStage {
    pub name: String,
}

impl std::str::FromStr for Stage {
    type Err = UnknownStage;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Stage::ALL
            .into_iter()
            .find(|st| st.as_str() == s)
            .ok_or_else(|| UnknownStage { name: s.to_owned() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stages_parse_by_name_and_an_unknown_one_lists_them() {
        for st in Stage::ALL {
            assert_eq!(st.as_str().parse::<Stage>(), Ok(st));
        }
        let e = "stage9".parse::<Stage>().unwrap_err().to_string();
        let names: Vec<&str> = Stage::ALL.iter().map(|s| s.as_str()).collect();
        assert_eq!(
            e,
            format!(
                "unknown stage `stage9`: expected one of {}",
                names.join(", ")
            )
        );
    }
}
