//! `cairn-gcs`: the ground control station's reasoning (paper Sec. 2-4).
//!
//! - [`context`]: the mission as the GCS knows it: briefing, map facts, zones, waivers.
//! - [`belief`]: the Bayesian strategy model (Eq. 1) and the runtime belief (Eq. 2, 3).
//! - [`guardrails`]: stage 7, belief entropy and cost-benefit, giving a [`guardrails::Decision`].

pub mod belief;
pub mod context;
pub mod guardrails;
