//! The δ grid of a job (docs/api.md, "The δ grid"): a list of candidates, or a range
//! `{"from", "to", "step"}` that may follow the data (`"adapt"`).
//!
//! Why the adaptation is written into the spec: a job's result is a pure function of its
//! spec, and the δ an adaptive grid adds are a pure function of the analyses of the grid
//! before them. Each stage appends the δ it adds, with the reason, to `deltas.stages`;
//! the grid the workers simulate is the range and every stage's δ. The in-process
//! identification and the coordinator run the same stages ([`Deltas::next_stage`]) on
//! the same analyses, so they end on the same grid and the same bytes, and the result's
//! spec holds the grid's history.
//!
//! Realization i of a δ uses germ i whatever the grid (common random numbers), so an
//! added δ's realizations are those a fixed grid holding it would have, and L(δ) stays
//! as smooth as on a fixed grid.

use serde::{Deserialize, Serialize};

use super::error::{JobError, err};
use crate::random::sg_plus::Dispersion;

/// The admissible bound of δ, √(3/7) (a 2×2 SG⁺ matrix, docs/method.md §3): a grid δ is
/// strictly below it.
pub fn delta_bound() -> f64 {
    (3.0f64 / 7.0).sqrt()
}

/// A range's points and an added δ on a decimal lattice of 10⁻¹² (so that 0.01 + 4 ×
/// 0.01 is the 0.05 a user writes, bit for bit, and a stage's δ equal a fixed grid's).
pub fn snap(x: f64) -> f64 {
    (x * 1e12).round() / 1e12
}

/// A candidate δ of a grid in the JSON Schema of the spec: in (0, √(3/7)).
pub struct DeltaValue;

impl schemars::JsonSchema for DeltaValue {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "DeltaValue".into()
    }
    fn inline_schema() -> bool {
        true
    }
    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "type": "number",
            "exclusiveMinimum": 0.0,
            "exclusiveMaximum": delta_bound(),
        })
    }
}

/// The `deltas` field.
#[derive(Clone, Debug, PartialEq, schemars::JsonSchema)]
#[schemars(untagged)]
pub enum Deltas {
    /// The candidates, strictly increasing.
    List(
        #[schemars(
            with = "Vec<DeltaValue>",
            length(min = 1, max = super::limits::MAX_DELTAS)
        )]
        Vec<f64>,
    ),
    /// from, from + step, …, to, and what the adaptation added.
    Range(DeltaRange),
}

/// The seed's trial grid δ ∈ {0.01, …, 0.10}.
pub fn seed_grid() -> Vec<f64> {
    (1..=10).map(|k| k as f64 / 100.0).collect()
}

impl Default for Deltas {
    fn default() -> Self {
        Deltas::List(seed_grid())
    }
}

impl From<Vec<f64>> for Deltas {
    fn from(v: Vec<f64>) -> Self {
        Deltas::List(v)
    }
}

impl Serialize for Deltas {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Deltas::List(v) => v.serialize(s),
            Deltas::Range(r) => r.serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for Deltas {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = Deltas;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str(
                    "an array of candidate deltas or a range {\"from\", \"to\", \"step\", \"adapt\"}",
                )
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, m: A) -> Result<Deltas, A::Error> {
                DeltaRange::deserialize(serde::de::value::MapAccessDeserializer::new(m))
                    .map(Deltas::Range)
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(self, q: A) -> Result<Deltas, A::Error> {
                Vec::<f64>::deserialize(serde::de::value::SeqAccessDeserializer::new(q))
                    .map(Deltas::List)
            }
        }
        d.deserialize_any(V)
    }
}

/// A range of candidates, with the adaptation's settings and stages.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DeltaRange {
    /// The first δ.
    #[schemars(with = "DeltaValue")]
    pub from: f64,
    /// The last δ: from + a whole number of steps.
    #[schemars(with = "DeltaValue")]
    pub to: f64,
    /// The spacing.
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    pub step: f64,
    /// How the grid follows the data (absent: a fixed range).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adapt: Option<AdaptSpec>,
    /// What the adaptation added, stage by stage: written by the identification, never
    /// by the user (docs/api.md, "Adaptive grids").
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub stages: Vec<GridStage>,
}

/// `deltas.adapt`: when and how far the grid grows.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct AdaptSpec {
    /// Steps added beyond an edge that δ_opt or the confidence set touches, per stage.
    #[serde(default = "two")]
    #[schemars(range(min = 1))]
    pub extend_steps: usize,
    /// A set of fewer grid points than this is refined: the midpoints of the grid
    /// inside it and next to it are added.
    #[serde(default = "three")]
    pub min_points: usize,
    /// The finest spacing is step / 2^max_halvings.
    #[serde(default = "two_u32")]
    #[schemars(range(max = 10))]
    pub max_halvings: u32,
    /// No δ above this is added (√(3/7), the admissible bound, when absent; a grid δ
    /// stays strictly below the bound).
    #[serde(default = "delta_bound")]
    #[schemars(extend("exclusiveMinimum" = 0.0), range(max = delta_bound()))]
    pub max_delta: f64,
    /// The realizations the whole job may draw: a stage is added only when the draws so
    /// far and max_realizations for each added δ fit in it.
    #[serde(default = "default_budget")]
    #[schemars(range(min = 1))]
    pub budget: usize,
    /// Stages at most.
    #[serde(default = "ten")]
    #[schemars(range(max = 50))]
    pub max_stages: usize,
}

fn two() -> usize {
    2
}
fn three() -> usize {
    3
}
fn two_u32() -> u32 {
    2
}
fn ten() -> usize {
    10
}
fn default_budget() -> usize {
    5_000
}

impl Default for AdaptSpec {
    fn default() -> Self {
        AdaptSpec {
            extend_steps: two(),
            min_points: three(),
            max_halvings: two_u32(),
            max_delta: delta_bound(),
            budget: default_budget(),
            max_stages: ten(),
        }
    }
}

/// Why a stage added its δ.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum StageReason {
    /// δ_opt or the set touched the grid's edge: whole steps beyond it.
    Edge,
    /// The set held fewer than min_points grid points: midpoints in and next to it.
    Narrow,
}

/// One stage of an adaptive grid: what the analysis before it found, and the δ it added.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct GridStage {
    /// Why.
    pub reason: StageReason,
    /// The δ added, increasing.
    pub added: Vec<f64>,
    /// δ_opt of the analysis before the stage.
    pub delta_opt: f64,
    /// Its confidence set's grid δ (empty without a calibration).
    pub set: Vec<f64>,
    /// The realizations drawn over every δ before the stage.
    pub realizations: usize,
}

/// Why an adaptive grid stopped growing, in the result (`adaptation.stopped`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// Neither δ_opt nor the set touches an edge, and the set is wide enough.
    Settled,
    /// An edge is touched, but the next δ is beyond max_delta, √(3/7) or 0.
    Bound,
    /// The set is narrow, but the spacing is at step / 2^max_halvings.
    Finest,
    /// The next stage would draw beyond the budget.
    Budget,
    /// max_stages stages ran.
    Stages,
    /// The next stage's grid is beyond the job's limits (`MAX_DELTAS`, the realizations
    /// per job).
    Limit,
}

/// What an analysis of an adaptive grid tells the next stage.
#[derive(Clone, Copy, Debug)]
pub struct StageOutcome<'a> {
    /// δ_opt.
    pub delta_opt: f64,
    /// The confidence set's grid δ (empty without a calibration).
    pub set: &'a [f64],
    /// The realizations drawn over every δ.
    pub realizations: usize,
}

/// After an analysis: the grid of the next stage, or why there is none.
#[derive(Clone, Debug, PartialEq)]
pub enum Next {
    /// The grid with one more stage (the job's limits not yet checked: a grid beyond
    /// them stops with [`StopReason::Limit`]).
    Stage(Deltas),
    /// The grid is final.
    Stop(StopReason),
}

impl Deltas {
    /// The grid, increasing: the list, or the range's points and every stage's δ. Not
    /// validated ([`JobSpec::prepare`](super::JobSpec::prepare) does that).
    pub fn grid(&self) -> Vec<f64> {
        match self {
            Deltas::List(v) => v.clone(),
            Deltas::Range(r) => {
                let mut g = r.points();
                g.extend(r.stages.iter().flat_map(|s| s.added.iter().copied()));
                g.sort_by(f64::total_cmp);
                g
            }
        }
    }

    /// The adaptation's settings (None: a fixed grid).
    pub fn adapt(&self) -> Option<&AdaptSpec> {
        match self {
            Deltas::Range(r) => r.adapt.as_ref(),
            Deltas::List(_) => None,
        }
    }

    /// The range's form checked (from, to, step, adapt, stages), naming the field.
    pub(super) fn check(&self) -> Result<(), JobError> {
        let Deltas::Range(r) = self else {
            return Ok(());
        };
        let positive = |field: &str, x: f64| {
            if x.is_finite() && x > 0.0 {
                Ok(())
            } else {
                err(format!("deltas.{field}"), format!("must be > 0, got {x}"))
            }
        };
        positive("from", r.from)?;
        positive("step", r.step)?;
        if !(r.to.is_finite() && r.to >= r.from) {
            return err(
                "deltas.to",
                format!("must be >= from ({}), got {}", r.from, r.to),
            );
        }
        let n = (r.to - r.from) / r.step;
        if (n - n.round()).abs() > 1e-6 {
            return err(
                "deltas.to",
                format!(
                    "to − from must be a whole number of steps: ({} − {}) / {} = {n}",
                    r.to, r.from, r.step
                ),
            );
        }
        if n.round() >= super::limits::MAX_DELTAS as f64 {
            return err(
                "deltas.step",
                format!("more than {} candidates", super::limits::MAX_DELTAS),
            );
        }
        for (name, d) in [("from", r.from), ("to", r.to)] {
            Dispersion::new(d).map_err(|e| JobError {
                field: format!("deltas.{name}"),
                message: e.to_string(),
            })?;
        }
        if let Some(a) = &r.adapt {
            let field = |f: &str| format!("deltas.adapt.{f}");
            if a.extend_steps == 0 {
                return err(field("extend_steps"), "must be >= 1");
            }
            if a.max_halvings > 10 {
                return err(field("max_halvings"), "must be <= 10");
            }
            if !(a.max_delta > 0.0 && a.max_delta <= delta_bound()) {
                return err(
                    field("max_delta"),
                    format!(
                        "must be in (0, √(3/7) = {}], got {}",
                        delta_bound(),
                        a.max_delta
                    ),
                );
            }
            if a.budget == 0 {
                return err(field("budget"), "must be >= 1");
            }
            if a.max_stages > 50 {
                return err(field("max_stages"), "must be <= 50");
            }
        } else if !r.stages.is_empty() {
            return err("deltas.stages", "stages without adapt");
        }
        Ok(())
    }
}

impl DeltaRange {
    /// from, from + step, …, to, each snapped ([`snap`]).
    fn points(&self) -> Vec<f64> {
        let n = ((self.to - self.from) / self.step).round();
        if !(n.is_finite() && (0.0..super::limits::MAX_DELTAS as f64).contains(&n)) {
            return Vec::new();
        }
        (0..=n as usize)
            .map(|k| snap(self.from + k as f64 * self.step))
            .collect()
    }
}

impl Deltas {
    /// After the analysis `outcome` of this spec's grid: the spec of the next stage of
    /// its adaptive grid, or why the grid is final. Extension first: `extend_steps` whole
    /// steps beyond each edge that δ_opt or the set touches, below √(3/7) and
    /// max_delta, above 0. Else, when the set holds fewer than `min_points` grid δ, the
    /// midpoints of the grid intervals from the set's lower neighbour to its upper one,
    /// down to a spacing of step / 2^max_halvings. A stage is then checked against the
    /// budget (the realizations drawn plus `max_realizations` per added δ), the stage
    /// count and the job's limits. `None` for a fixed grid.
    pub fn next_stage(&self, max_realizations: usize, outcome: &StageOutcome) -> Option<Next> {
        let Deltas::Range(range) = self else {
            return None;
        };
        let adapt = range.adapt.as_ref()?;
        let grid = self.grid();
        let (lo, hi) = (grid[0], grid[grid.len() - 1]);
        let bits = |a: f64, b: f64| a.to_bits() == b.to_bits();
        let touches =
            |edge: f64| bits(outcome.delta_opt, edge) || outcome.set.iter().any(|&d| bits(d, edge));
        let mut added = Vec::new();
        let mut reason = StageReason::Edge;
        let mut stop = StopReason::Settled;
        let edge = touches(lo) || touches(hi);
        if touches(hi) {
            added.extend(
                (1..=adapt.extend_steps)
                    .map(|j| snap(hi + j as f64 * range.step))
                    .filter(|&d| d < delta_bound() && d <= adapt.max_delta),
            );
        }
        if touches(lo) {
            added.extend(
                (1..=adapt.extend_steps)
                    .map(|j| snap(lo - j as f64 * range.step))
                    .filter(|&d| d > 0.0),
            );
        }
        if edge && added.is_empty() {
            stop = StopReason::Bound;
        }
        let in_set = if outcome.set.is_empty() {
            1
        } else {
            outcome.set.len()
        };
        if added.is_empty() && in_set < adapt.min_points {
            reason = StageReason::Narrow;
            let (set_lo, set_hi) = match outcome.set {
                [] => (outcome.delta_opt, outcome.delta_opt),
                s => (s[0], s[s.len() - 1]),
            };
            let below = grid.iter().rposition(|&d| d < set_lo).unwrap_or(0);
            let above = grid
                .iter()
                .position(|&d| d > set_hi)
                .unwrap_or(grid.len() - 1);
            let finest = range.step / f64::from(1u32 << adapt.max_halvings);
            for w in grid[below..=above].windows(2) {
                if w[1] - w[0] > finest * (1.0 + 1e-9) {
                    added.push(snap((w[0] + w[1]) / 2.0));
                }
            }
            if added.is_empty() {
                stop = StopReason::Finest;
            }
        }
        if added.is_empty() {
            return Some(Next::Stop(stop));
        }
        added.sort_by(f64::total_cmp);
        added.dedup_by(|a, b| bits(*a, *b));
        let draws = added.len().saturating_mul(max_realizations);
        if outcome.realizations.saturating_add(draws) > adapt.budget {
            return Some(Next::Stop(StopReason::Budget));
        }
        if range.stages.len() >= adapt.max_stages {
            return Some(Next::Stop(StopReason::Stages));
        }
        let mut next = range.clone();
        next.stages.push(GridStage {
            reason,
            added,
            delta_opt: outcome.delta_opt,
            set: outcome.set.to_vec(),
            realizations: outcome.realizations,
        });
        Some(Next::Stage(Deltas::Range(next)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::job::JobSpec;

    fn spec(deltas: &str) -> JobSpec {
        JobSpec::from_json(&format!(
            r#"{{"model": {{"preset": "axial-torsional"}}, "deltas": {deltas},
                "experiment": {{"synthetic": {{"delta": 0.08, "seed": 3}}}},
                "sampling": {{"max_realizations": 100}}}}"#
        ))
        .unwrap()
    }

    fn stage(s: &JobSpec, delta_opt: f64, set: &[f64], realizations: usize) -> Next {
        s.deltas
            .next_stage(
                s.sampling.max_realizations,
                &StageOutcome {
                    delta_opt,
                    set,
                    realizations,
                },
            )
            .expect("an adaptive grid")
    }

    /// The spec on the next stage's grid.
    fn grown(s: &JobSpec, next: &Next) -> JobSpec {
        let Next::Stage(deltas) = next else {
            panic!("no stage: {next:?}")
        };
        JobSpec {
            deltas: deltas.clone(),
            ..s.clone()
        }
    }

    fn stages(next: &Next) -> &[GridStage] {
        let Next::Stage(Deltas::Range(r)) = next else {
            panic!("no stage: {next:?}")
        };
        &r.stages
    }

    /// A range is the decimal grid a user writes, bit for bit, and reads back as given.
    #[test]
    fn a_range_is_the_grid_its_user_writes() {
        let s = spec(r#"{"from": 0.01, "to": 0.1, "step": 0.01}"#);
        assert_eq!(s.deltas.grid(), seed_grid());
        assert!(s.deltas.adapt().is_none());
        let edge = StageOutcome {
            delta_opt: 0.1,
            set: &[],
            realizations: 0,
        };
        assert!(s.deltas.next_stage(100, &edge).is_none());
        let json = serde_json::to_value(&s.deltas).unwrap();
        assert_eq!(
            json,
            serde_json::json!({"from": 0.01, "to": 0.1, "step": 0.01})
        );
        let a = spec(r#"{"from": 0.01, "to": 0.05, "step": 0.01, "adapt": {}}"#);
        // Every default written out.
        let json = serde_json::to_value(&a.deltas).unwrap();
        assert_eq!(json["adapt"]["budget"], 5000);
        assert_eq!(json["adapt"]["max_delta"], delta_bound());
        assert_eq!(spec(&json.to_string()), a);
        assert_eq!(spec("[0.02, 0.04]").deltas.grid(), vec![0.02, 0.04]);
    }

    #[test]
    fn a_range_that_is_not_one_is_named() {
        for (deltas, field) in [
            (r#"{"from": 0.01, "to": 0.055, "step": 0.01}"#, "deltas.to"),
            (r#"{"from": 0.05, "to": 0.01, "step": 0.01}"#, "deltas.to"),
            (r#"{"from": 0.0, "to": 0.1, "step": 0.01}"#, "deltas.from"),
            (r#"{"from": 0.01, "to": 0.1, "step": -0.01}"#, "deltas.step"),
            (r#"{"from": 0.01, "to": 0.7, "step": 0.01}"#, "deltas.to"),
            (
                r#"{"from": 0.00001, "to": 0.5, "step": 0.00001}"#,
                "deltas.step",
            ),
            (
                r#"{"from": 0.01, "to": 0.1, "step": 0.01, "adapt": {"extend_steps": 0}}"#,
                "deltas.adapt.extend_steps",
            ),
            (
                r#"{"from": 0.01, "to": 0.1, "step": 0.01, "adapt": {"max_delta": 0.7}}"#,
                "deltas.adapt.max_delta",
            ),
            (
                r#"{"from": 0.01, "to": 0.1, "step": 0.01, "adapt": {"budget": 0}}"#,
                "deltas.adapt.budget",
            ),
        ] {
            let e = spec(deltas).prepare().unwrap_err();
            assert_eq!(e.field, field, "{deltas}: {e}");
        }
    }

    /// δ_opt on the upper edge: two steps above it; the set on both edges: both ways;
    /// the bound √(3/7) and 0 are never crossed.
    #[test]
    fn an_edge_that_is_touched_is_extended_by_whole_steps() {
        let s = spec(r#"{"from": 0.01, "to": 0.05, "step": 0.01, "adapt": {}}"#);
        let next = stage(&s, 0.05, &[0.04, 0.05], 500);
        let st = stages(&next);
        assert_eq!(st.len(), 1);
        assert_eq!(
            (st[0].reason, st[0].added.clone()),
            (StageReason::Edge, vec![0.06, 0.07])
        );
        let grown = grown(&s, &next);
        assert_eq!(
            grown.deltas.grid(),
            vec![0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07]
        );
        // Its grid is the fixed grid's, bit for bit.
        assert_eq!(grown.deltas.grid(), seed_grid()[..7]);
        let wide =
            spec(r#"{"from": 0.03, "to": 0.05, "step": 0.01, "adapt": {"extend_steps": 3}}"#);
        let st = stages(&stage(&wide, 0.04, &[0.03, 0.04, 0.05], 0)).to_vec();
        assert_eq!(st[0].added, vec![0.01, 0.02, 0.06, 0.07, 0.08]);
        let top = spec(r#"{"from": 0.6, "to": 0.65, "step": 0.05, "adapt": {"min_points": 1}}"#);
        assert_eq!(stage(&top, 0.65, &[0.65], 0), Next::Stop(StopReason::Bound));
        let capped =
            spec(r#"{"from": 0.01, "to": 0.05, "step": 0.01, "adapt": {"max_delta": 0.06}}"#);
        assert_eq!(stages(&stage(&capped, 0.05, &[], 0))[0].added, vec![0.06]);
    }

    /// A set of one or two grid points gets the midpoints from its lower neighbour to its
    /// upper one, down to step / 2^max_halvings; a wide set inside the grid is final.
    #[test]
    fn a_narrow_set_is_refined_by_halving_the_step() {
        let s = spec(r#"{"from": 0.01, "to": 0.1, "step": 0.01, "adapt": {"max_halvings": 1}}"#);
        assert_eq!(
            stage(&s, 0.05, &[0.04, 0.05, 0.06], 0),
            Next::Stop(StopReason::Settled)
        );
        let next = stage(&s, 0.05, &[0.05, 0.06], 0);
        let st = stages(&next);
        assert_eq!(
            (st[0].reason, st[0].added.clone()),
            (StageReason::Narrow, vec![0.045, 0.055, 0.065])
        );
        let refined = grown(&s, &next);
        // At the finest spacing (0.005) already: final.
        assert_eq!(
            stage(&refined, 0.055, &[0.055], 0),
            Next::Stop(StopReason::Finest)
        );
    }

    #[test]
    fn the_budget_and_the_stage_count_stop_the_grid() {
        let s = spec(r#"{"from": 0.01, "to": 0.05, "step": 0.01, "adapt": {"budget": 700}}"#);
        assert!(matches!(stage(&s, 0.05, &[], 500), Next::Stage(_)));
        assert_eq!(stage(&s, 0.05, &[], 501), Next::Stop(StopReason::Budget));
        let one = spec(r#"{"from": 0.01, "to": 0.05, "step": 0.01, "adapt": {"max_stages": 1}}"#);
        let after = grown(&one, &stage(&one, 0.05, &[], 0));
        assert_eq!(stage(&after, 0.07, &[], 0), Next::Stop(StopReason::Stages));
        let big =
            spec(r#"{"from": 0.001, "to": 0.199, "step": 0.001, "adapt": {"budget": 1000000000}}"#);
        assert_eq!(big.deltas.grid().len(), 199);
        // The grown grid is beyond the job's 200 δ: its spec does not prepare, which
        // `identification::conclude` reads as StopReason::Limit.
        let beyond = grown(&big, &stage(&big, 0.199, &[], 0));
        assert_eq!(beyond.deltas.grid().len(), 201);
        assert_eq!(beyond.prepare().unwrap_err().field, "deltas");
    }
}
