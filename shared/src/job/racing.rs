//! Racing (docs/api.md, "Racing"): a δ that the data exclude with margin after every δ
//! has its first `min_realizations` stops drawing there, and the realizations go to the
//! δ that decide the answer.
//!
//! How it runs: a racing job first samples every δ to `min_realizations` only (the
//! prefix rule capped there) and is analysed, calibration included. A δ is raced when
//! it is outside that analysis' confidence set and none of its pseudo-experiments put
//! δ_opt within `guard` grid steps of the observed δ_opt: no calibrated set, at any
//! level, could hold it. The raced δ are written into the spec
//! (`sampling.racing.raced`), so the decision is part of the job's spec and of its
//! result, a pure function of the submitted spec; the other δ then sample by the full
//! rule, and the whole grid is analysed again, each raced δ with its first
//! `min_realizations`.

use serde::{Deserialize, Serialize};

use super::error::{JobError, err};
use crate::stats::convergence::ConvergenceRule;

/// `sampling.racing`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RacingSpec {
    /// A δ is raced only when none of its pseudo-experiments gave a δ_opt within this
    /// many grid steps of the observed one.
    #[serde(default = "one")]
    pub guard: usize,
    /// The δ raced, once decided: written by the identification after the first
    /// analysis, never by the user.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub raced: Option<Vec<f64>>,
}

fn one() -> usize {
    1
}

impl RacingSpec {
    /// The prefix rule of grid δ `delta` under `rule`: capped at `min_realizations`
    /// before the decision, and for a raced δ after it.
    pub fn rule_of(&self, delta: f64, rule: &ConvergenceRule) -> ConvergenceRule {
        let capped = match &self.raced {
            None => true,
            Some(raced) => raced.iter().any(|r| r.to_bits() == delta.to_bits()),
        };
        if capped {
            ConvergenceRule {
                max_realizations: rule.min_realizations,
                ..*rule
            }
        } else {
            *rule
        }
    }

    /// The δ of `grid` to race after the first analysis: outside the confidence set
    /// `set`, and with no pseudo-experiment count (`counts[i][j]`: how many of δ_i's
    /// pseudo-experiments gave grid δ_j as δ_opt) within `guard` steps of the observed
    /// δ_opt, grid index `observed`.
    pub fn decide(
        &self,
        grid: &[f64],
        set: &[f64],
        counts: &[Vec<usize>],
        observed: usize,
    ) -> Vec<f64> {
        let lo = observed.saturating_sub(self.guard);
        grid.iter()
            .zip(counts)
            .filter(|&(&d, row)| {
                let near: usize = row.iter().take(observed + self.guard + 1).skip(lo).sum();
                !set.iter().any(|s| s.to_bits() == d.to_bits()) && near == 0
            })
            .map(|(&d, _)| d)
            .collect()
    }

    /// The decided δ are on `grid`.
    pub(super) fn check(&self, grid: &[f64]) -> Result<(), JobError> {
        if let Some(raced) = &self.raced
            && let Some(d) = raced
                .iter()
                .find(|d| !grid.iter().any(|g| g.to_bits() == d.to_bits()))
        {
            return err(
                "sampling.racing.raced",
                format!("{d} is not a δ of the grid"),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rule() -> ConvergenceRule {
        ConvergenceRule {
            batch_size: 10,
            min_realizations: 50,
            max_realizations: 300,
            window: 3,
            tol: 1e-3,
        }
    }

    #[test]
    fn every_delta_is_capped_until_the_decision_and_the_raced_ones_after() {
        let undecided = RacingSpec {
            guard: 1,
            raced: None,
        };
        assert_eq!(undecided.rule_of(0.05, &rule()).max_realizations, 50);
        let decided = RacingSpec {
            guard: 1,
            raced: Some(vec![0.01, 0.02]),
        };
        assert_eq!(decided.rule_of(0.02, &rule()).max_realizations, 50);
        assert_eq!(decided.rule_of(0.05, &rule()), rule());
    }

    /// Observed δ_opt at 0.04 (index 3): 0.01 never gave δ_opt near it and is raced;
    /// 0.02 once gave 0.03 and 0.05 always gave 0.05, one step away, so both are kept
    /// with guard 1 and raced with guard 0; a δ in the set is never raced, whatever its
    /// counts.
    #[test]
    fn a_delta_is_raced_when_outside_the_set_and_far_from_every_pseudo_optimum() {
        let grid = [0.01, 0.02, 0.03, 0.04, 0.05];
        let counts = vec![
            vec![9, 1, 0, 0, 0],
            vec![3, 6, 1, 0, 0],
            vec![0, 2, 5, 3, 0],
            vec![0, 0, 3, 5, 2],
            vec![0, 0, 0, 0, 10],
        ];
        let set = [0.03, 0.04];
        let guard1 = RacingSpec {
            guard: 1,
            raced: None,
        };
        assert_eq!(guard1.decide(&grid, &set, &counts, 3), vec![0.01]);
        let guard0 = RacingSpec {
            guard: 0,
            raced: None,
        };
        assert_eq!(
            guard0.decide(&grid, &set, &counts, 3),
            vec![0.01, 0.02, 0.05]
        );
        assert_eq!(guard1.decide(&grid, &grid, &counts, 3), Vec::<f64>::new());
    }

    /// Racing needs a calibration other than keep-basis, does not run with an adaptive
    /// grid, and races only δ of the grid: each refusal names its field.
    #[test]
    fn a_racing_spec_that_cannot_run_is_named() {
        let spec = |sampling: &str, rest: &str| {
            crate::job::JobSpec::from_json(&format!(
                r#"{{"model": {{"preset": "axial-torsional"}},
                    "experiment": {{"synthetic": {{"delta": 0.05, "seed": 3}}}},
                    "sampling": {sampling}{rest}}}"#
            ))
            .unwrap()
        };
        let on = r#"{"racing": {}}"#;
        assert!(spec(on, "").prepare().is_ok());
        for (sampling, rest, field) in [
            (
                on,
                r#", "analysis": {"calibration": false}"#,
                "sampling.racing",
            ),
            (
                on,
                r#", "deltas": {"from": 0.01, "to": 0.05, "step": 0.01, "adapt": {}}"#,
                "sampling.racing",
            ),
            (
                on,
                r#", "analysis": {"calibration": {"method": "keep_basis"}}"#,
                "analysis.calibration.method",
            ),
            (
                r#"{"racing": {"raced": [0.015]}}"#,
                "",
                "sampling.racing.raced",
            ),
        ] {
            let e = spec(sampling, rest).prepare().unwrap_err();
            assert_eq!(e.field, field, "{sampling}{rest}: {e}");
        }
    }
}
