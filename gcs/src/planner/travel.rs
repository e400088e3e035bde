//! Direction of travel from relevant clues, as a likelihood over where the subject is.
//!
//! Koester (*Lost Person Behavior*, 2008) and the paper (Sec. 4, "clues establish direction of
//! travel"): a subject's clue lies on the way from the LKP to where the subject is now, so the
//! subject is beyond the clue, not behind it or off to the side. The model: for a subject at
//! `p`, the route from the LKP runs roughly straight to `p`, a clue dropped on it lies between
//! the LKP and `p`, and the route meanders sideways (trails and terrain bend real routes), most
//! half-way and least near its two ends, which are pinned: the spread at distance `a` along is
//! a Brownian bridge's, σ = 4 [`MEANDER_FRACTION`] a (|p| − a) / |p| + [`MEANDER_BASE_M`], so
//! [`MEANDER_FRACTION`] × |p| half-way. The clue speaks to the direction and to "beyond", not to how far: the distance is
//! the prior's (the ISRID rings already in each task's weight). A clue judged relevant with strength `s` is the
//! subject's with probability [`TRUST`] × `s`, and otherwise tells nothing, so each task's
//! prior value is multiplied by the mixture `(1 - q) + q · ℓ(clue | task) / E[ℓ]`, whose mean
//! over the prior is 1: probability moves towards the sector beyond the clue, none is made.

use super::tasks::Xy;

/// Sideways spread of a route half-way, as a fraction of the distance from the LKP.
pub const MEANDER_FRACTION: f64 = 0.2;
/// Sideways spread of a route at its ends, metres (the clue's position error, the first
/// steps from the LKP in any direction).
pub const MEANDER_BASE_M: f64 = 25.0;
/// How far a task's middle may lie before the clue (or behind the LKP) and still hold the
/// subject, metres: a task is hundreds of metres wide, its middle is only a proxy.
pub const EDGE_M: f64 = 120.0;
/// Probability that a clue judged highly relevant is the subject's.
pub const TRUST: f64 = 0.9;

/// ℓ(clue | subject at `p`), both metres East/North of the LKP, up to a constant.
pub fn likelihood(clue: Xy, p: Xy) -> f64 {
    let r = p[0].hypot(p[1]).max(MEANDER_BASE_M);
    let u = [p[0] / r, p[1] / r];
    let along = clue[0] * u[0] + clue[1] * u[1];
    let side = clue[0] * u[1] - clue[1] * u[0];
    // A route pinned at both ends (the LKP and the subject) wanders most half-way: the
    // spread at distance `a` along it is a Brownian bridge's, a (r - a) / r, scaled so that
    // half-way it is MEANDER_FRACTION × r.
    let a = along.clamp(0.0, r);
    let sigma = 4.0 * MEANDER_FRACTION * a * (r - a) / r + MEANDER_BASE_M;
    let lateral = (-(side * side) / (2.0 * sigma * sigma)).exp();
    let outside = if along < 0.0 {
        -along
    } else if along > r {
        along - r
    } else {
        0.0
    };
    let longitudinal = (-(outside * outside) / (2.0 * EDGE_M * EDGE_M)).exp();
    lateral * longitudinal
}

/// The factor each task's value is multiplied by for the clues, given the tasks' middles and
/// prior values (belief × the task's share of its strategy), and each clue's position and
/// strength in (0, 1]. A clue whose likelihood vanishes over every task is left out.
pub fn factors(anchors: &[Xy], prior: &[f64], clues: &[(Xy, f64)]) -> Vec<f64> {
    let mut f = vec![1.0; anchors.len()];
    let total: f64 = prior.iter().sum();
    if total <= 0.0 {
        return f;
    }
    for &(c, strength) in clues {
        let l: Vec<f64> = anchors.iter().map(|a| likelihood(c, *a)).collect();
        let mean = l.iter().zip(prior).map(|(l, p)| l * p).sum::<f64>() / total;
        if !(mean.is_finite() && mean > 0.0) {
            continue;
        }
        let q = TRUST * strength.clamp(0.0, 1.0);
        for (fi, li) in f.iter_mut().zip(&l) {
            *fi *= (1.0 - q) + q * li / mean;
        }
    }
    f
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_subject_is_beyond_the_clue_not_behind_it_or_opposite() {
        let clue = [0.0, 500.0];
        let beyond = likelihood(clue, [0.0, 900.0]);
        let aside = likelihood(clue, [900.0, 0.0]);
        let opposite = likelihood(clue, [0.0, -900.0]);
        let behind = likelihood(clue, [0.0, 150.0]);
        assert!(beyond > 10.0 * aside, "{beyond} vs aside {aside}");
        assert!(beyond > 1e3 * opposite, "{beyond} vs opposite {opposite}");
        assert!(beyond > 5.0 * behind, "{beyond} vs behind {behind}");
    }

    #[test]
    fn a_clue_near_the_lkp_still_shows_the_direction() {
        // The route is pinned at the LKP, so it has not wandered far by the first 150 m.
        let clue = [0.0, 150.0];
        let ahead = likelihood(clue, [0.0, 900.0]);
        let quarter = likelihood(clue, [900.0, 0.0]);
        assert!(ahead > 5.0 * quarter, "{ahead} vs {quarter}");
    }

    #[test]
    fn factors_move_value_towards_the_sector_and_keep_its_mean() {
        // A ring of tasks round the LKP, equal priors; a clue due north.
        let anchors: Vec<Xy> = (0..36)
            .map(|k| {
                let a = k as f64 * 10f64.to_radians();
                [800.0 * a.cos(), 800.0 * a.sin()]
            })
            .collect();
        let prior = vec![1.0; anchors.len()];
        let f = factors(&anchors, &prior, &[([0.0, 400.0], 1.0)]);
        let mean = f.iter().sum::<f64>() / f.len() as f64;
        assert!((mean - 1.0).abs() < 1e-9, "mean {mean}");
        let north = f[9];
        let south = f[27];
        assert!(north > 3.0, "north x{north}");
        assert!((south - (1.0 - TRUST)).abs() < 0.02, "south x{south}");
        // A medium clue moves less.
        let g = factors(&anchors, &prior, &[([0.0, 400.0], 0.5)]);
        assert!(g[9] < north && g[9] > 1.0);
    }

    #[test]
    fn no_clues_or_no_prior_changes_nothing() {
        let anchors = vec![[100.0, 0.0], [0.0, 100.0]];
        assert_eq!(factors(&anchors, &[1.0, 1.0], &[]), vec![1.0, 1.0]);
        assert_eq!(
            factors(&anchors, &[0.0, 0.0], &[([0.0, 50.0], 1.0)]),
            vec![1.0, 1.0]
        );
    }
}
