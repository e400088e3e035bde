//! The Bayesian network's node definitions and CPTs (placeholder until its issue lands).
