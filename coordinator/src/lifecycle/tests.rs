//! Every transition of the lifecycle, without SQLite: table-driven, and a property test
//! that uploads arriving in any order give the same plan as in index order.

use proptest::prelude::*;

use shared::identification::{Drawn, Task};
use shared::job::{JobSpec, PreparedJob};
use shared::protocol::TaskKind;

use super::*;

/// A small job: 2 δ, batches of 2, the rule deciding from 4 realizations, at most 8 usable
/// (16 drawn), sticking realizations rejected; one synthetic experiment.
fn job() -> PreparedJob {
    let body = r#"{"name": "lifecycle", "model": {"preset": "axial-torsional", "params": {"dt": 0.001}},
            "deltas": [0.03, 0.06],
            "experiment": {"synthetic": {"delta": 0.06, "seed": 7}},
            "sampling": {"seed": 1, "batch_size": 2, "min_realizations": 4,
                          "max_realizations": 8, "window": 1, "tol": 1e-3,
                          "reject": "stick"},
            "analysis": {"t_window": [150.0, 250.0], "n_t": 1000, "band_hz": [0.0, 1.5],
                          "n_freq": 20, "calibration": false}}"#;
    JobSpec::from_json(body).unwrap().prepare().unwrap()
}

fn drawn(conv: f64) -> Drawn {
    Drawn {
        conv,
        failed: false,
        stick: false,
    }
}

fn failed() -> Drawn {
    Drawn {
        conv: 0.0,
        failed: true,
        stick: false,
    }
}

fn progress(planned: usize, drawn: &[Drawn]) -> DeltaProgress<'_> {
    DeltaProgress {
        delta: 0.06,
        planned,
        drawn,
    }
}

fn spans(batches: &[NewBatch]) -> Vec<(usize, usize, usize)> {
    batches
        .iter()
        .map(|b| match *b {
            NewBatch::Samples {
                delta_index,
                first,
                count,
            } => (delta_index, first, count),
            NewBatch::Fixed(t) => panic!("a fixed task {t:?} among samples"),
        })
        .collect()
}

#[test]
fn sample_batches_cover_the_range_and_clip_the_last() {
    assert_eq!(
        spans(&sample_batches(1, 20, 45, 10)),
        vec![(1, 20, 10), (1, 30, 10), (1, 40, 5)]
    );
    assert!(sample_batches(0, 10, 10, 10).is_empty());
}

#[test]
fn a_job_starts_with_its_fixed_tasks_then_what_the_rule_needs_of_every_delta() {
    let job = job();
    let (batches, planned) = Planner::new(0).first_batches(&job);
    assert_eq!(
        batches[..2],
        [
            NewBatch::Fixed(Task::Deterministic),
            NewBatch::Fixed(Task::Experiment { index: 0 })
        ]
    );
    // The rule decides nothing before min_realizations = 4: two batches of 2 per δ.
    assert_eq!(planned, vec![4, 4]);
    assert_eq!(
        spans(&batches[2..]),
        vec![(0, 0, 2), (0, 2, 2), (1, 0, 2), (1, 2, 2)]
    );
    // One batch of lookahead each.
    let (batches, planned) = Planner::new(1).first_batches(&job);
    assert_eq!(planned, vec![6, 6]);
    assert_eq!(batches.len(), 2 + 2 * 3);
}

/// Each outcome of the rule, against `shared::identification::plan` itself.
#[test]
fn plan_delta_turns_each_verdict_of_the_rule_into_its_decision() {
    let job = job();
    let planner = Planner::new(0);
    let steady: Vec<Drawn> = (0..4).map(|_| drawn(1.0)).collect();
    let reference = shared::identification::plan(&job, 1, &steady);
    let decision = planner.plan_delta(&job, 1, &progress(4, &steady));
    match (reference, &decision) {
        (
            Plan::Converged { n_s, consumed },
            DeltaDecision::Converged {
                n_s: n,
                consumed: c,
            },
        ) => assert_eq!((n_s, consumed), (*n, *c)),
        other => panic!("a steady prefix of 4: {other:?}"),
    }
    // Two failed of four: the rule needs two more usable ones; batches from `planned` on.
    let holes = [drawn(1.0), failed(), drawn(1.0), failed()];
    let Plan::NeedMore { up_to } = shared::identification::plan(&job, 1, &holes) else {
        panic!("two usable of four cannot decide")
    };
    assert_eq!(
        planner.plan_delta(&job, 1, &progress(4, &holes)),
        DeltaDecision::Enqueue {
            up_to,
            batches: sample_batches(1, 4, up_to, 2)
        }
    );
    // Already planned that far: nothing new to create, the planned count kept.
    assert_eq!(
        planner.plan_delta(&job, 1, &progress(up_to + 2, &holes)),
        DeltaDecision::Enqueue {
            up_to,
            batches: vec![]
        }
    );
    // Every one of the 16 drawn failed: exhausted, and the message names the δ.
    let all_failed = vec![failed(); 16];
    let DeltaDecision::Exhausted { message } =
        planner.plan_delta(&job, 1, &progress(16, &all_failed))
    else {
        panic!("16 failed realizations")
    };
    assert_eq!(
        message,
        "δ = 0.06 (deltas[1]) cannot be analysed: only 0 of its first 16 realizations are \
         usable (the others failed or were rejected by sampling.reject), fewer than \
         sampling.min_realizations"
    );
}

#[test]
fn the_lookahead_never_plans_past_the_index_cap() {
    let job = job();
    // Three usable of 14 drawn: one more is needed, and the lookahead of 100 batches
    // stops at the cap of 2 × max_realizations = 16.
    let holes: Vec<Drawn> = (0..14)
        .map(|i| if i % 5 == 0 { drawn(1.0) } else { failed() })
        .collect();
    assert!(matches!(
        shared::identification::plan(&job, 0, &holes),
        Plan::NeedMore { .. }
    ));
    let decision = Planner::new(100).plan_delta(&job, 0, &progress(14, &holes));
    assert_eq!(
        decision,
        DeltaDecision::Enqueue {
            up_to: 16,
            batches: sample_batches(0, 14, 16, 2)
        }
    );
}

#[test]
fn conv_of_the_status_page_is_the_mean_over_finished_realizations() {
    assert_eq!(conv_mean(&[]), None);
    assert_eq!(conv_mean(&[failed()]), None);
    assert_eq!(conv_mean(&[drawn(1.0), failed(), drawn(2.0)]), Some(1.5));
}

/// A δ's realizations as they will be: which fail, which stick, their conv.
fn outcomes() -> impl Strategy<Value = Vec<Drawn>> {
    prop::collection::vec(
        (0u8..10, 0.5f64..1.5).prop_map(|(kind, conv)| Drawn {
            conv: if kind == 0 { 0.0 } else { conv },
            failed: kind == 0,
            stick: kind == 1,
        }),
        16,
    )
}

/// Run a δ to its end as the service does: batches arrive in `order` (a permutation of
/// whatever is planned, taken as `pick` indices into the batches not yet arrived), each
/// arrival moves the contiguous prefix, and a moved prefix is planned again. Returns
/// the decision that ended it and every batch created.
fn run(
    job: &PreparedJob,
    planner: Planner,
    truth: &[Drawn],
    picks: &[usize],
) -> (DeltaDecision, Vec<NewBatch>) {
    run_seeing(job, planner, truth, picks, &|truth, _, prefix, moved| {
        (moved > 0).then(|| truth[..prefix].to_vec())
    })
}

/// What a planner is shown after an arrival: `seen(truth, stored, prefix, moved)`, None
/// for nothing to plan (the service plans when the prefix moved, on the prefix).
type Seen<'a> = &'a dyn Fn(&[Drawn], &[bool], usize, usize) -> Option<Vec<Drawn>>;

/// [`run`], the planner shown what `seen` shows it after each arrival.
fn run_seeing(
    job: &PreparedJob,
    planner: Planner,
    truth: &[Drawn],
    picks: &[usize],
    seen: Seen,
) -> (DeltaDecision, Vec<NewBatch>) {
    let (first, mut planned) = planner.first_batches(job);
    let mut waiting: Vec<NewBatch> = first
        .into_iter()
        .filter(|b| matches!(b, NewBatch::Samples { delta_index: 0, .. }))
        .collect();
    let mut created = waiting.clone();
    let mut stored = vec![false; truth.len()];
    let mut prefix = 0;
    let mut picks = picks.iter().cycle();
    while !waiting.is_empty() {
        let k = picks.next().copied().unwrap_or(0) % waiting.len();
        let NewBatch::Samples { first, count, .. } = waiting.remove(k) else {
            unreachable!()
        };
        stored[first..first + count]
            .iter_mut()
            .for_each(|s| *s = true);
        let moved = stored[prefix..].iter().take_while(|&&s| s).count();
        prefix += moved;
        let Some(shown) = seen(truth, &stored, prefix, moved) else {
            continue;
        };
        let decision = planner.plan_delta(job, 0, &progress(planned[0], &shown));
        match decision {
            DeltaDecision::Enqueue { up_to, ref batches } => {
                planned[0] = planned[0].max(up_to);
                waiting.extend(batches);
                created.extend(batches);
            }
            ended => return (ended, created),
        }
    }
    panic!("the δ ran out of batches without a decision")
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    /// Any order of uploads gives the decision of the uploads in index order, and never
    /// creates a batch twice.
    #[test]
    fn any_order_of_uploads_yields_the_same_plan(
        truth in outcomes(),
        picks in prop::collection::vec(0usize..64, 1..40),
        lookahead in 0usize..3,
    ) {
        let job = job();
        let planner = Planner::new(lookahead);
        let (in_order, _) = run(&job, planner, &truth, &[0]);
        let (shuffled, created) = run(&job, planner, &truth, &picks);
        prop_assert_eq!(&shuffled, &in_order);
        let mut covered = vec![0u8; truth.len()];
        for (_, first, count) in spans(&created) {
            covered[first..first + count].iter_mut().for_each(|c| *c += 1);
        }
        prop_assert!(covered.iter().all(|&c| c <= 1), "a realization planned twice: {covered:?}");
    }
}

/// The control: a planner that plans at every arrival on every realization up to the
/// highest stored one, those not stored yet taken as failed (what reading "all stored
/// rows" instead of the contiguous prefix amounts to), converges on other realizations
/// when realizations 2–5 arrive before 0–1; shown the contiguous prefix, as the service
/// does, it gives the decision of the in-order arrival.
#[test]
fn the_order_test_rejects_a_planner_that_reads_past_the_prefix() {
    let job = job();
    let planner = Planner::new(0);
    let truth = vec![drawn(1.0); 16];
    // The second waiting batch each time: 2–3, then the 4–5 it made the planner enqueue.
    let late_start = [1usize];
    let past_the_prefix = |truth: &[Drawn], stored: &[bool], _: usize, _: usize| {
        let last = stored.iter().rposition(|&s| s).map_or(0, |i| i + 1);
        Some(
            (0..last)
                .map(|i| if stored[i] { truth[i] } else { failed() })
                .collect(),
        )
    };
    let (in_order, _) = run_seeing(&job, planner, &truth, &[0], &past_the_prefix);
    let (late, _) = run_seeing(&job, planner, &truth, &late_start, &past_the_prefix);
    assert_eq!(
        in_order,
        DeltaDecision::Converged {
            n_s: 4,
            consumed: 4
        }
    );
    assert_eq!(
        late,
        DeltaDecision::Converged {
            n_s: 4,
            consumed: 6
        }
    );
    let (late, _) = run(&job, planner, &truth, &late_start);
    assert_eq!(late, in_order);
}

fn attempt<'a>(
    kind: TaskKind,
    failures_before: i64,
    history: Option<&'a str>,
) -> FailedAttempt<'a> {
    FailedAttempt {
        batch_id: 7,
        kind,
        delta_index: 1,
        delta: Some(0.06),
        first: 10,
        count: 5,
        failures_before,
        history,
        attempt: failures_before + 1,
        worker_id: "w1",
        error: "solver diverged",
    }
}

#[test]
fn a_failed_attempt_is_offered_again_until_the_last_then_fails_the_job() {
    let first = after_failure(&attempt(TaskKind::Sample, 0, None), 3);
    assert_eq!(
        first,
        FailDecision {
            failures: 1,
            history: "attempt 1 by worker 'w1': solver diverged".into(),
            job_fails: None,
        }
    );
    let second = after_failure(&attempt(TaskKind::Sample, 1, Some(&first.history)), 3);
    assert_eq!(second.job_fails, None);
    let third = after_failure(&attempt(TaskKind::Sample, 2, Some(&second.history)), 3);
    assert_eq!(
        third.job_fails,
        Some(JobFailure {
            error: "δ = 0.06 (deltas[1]) failed: realizations 10–14 (batch 7) failed on 3 \
                    attempts: attempt 1 by worker 'w1': solver diverged; attempt 2 by worker \
                    'w1': solver diverged; attempt 3 by worker 'w1': solver diverged"
                .into(),
            delta_failed: true,
        })
    );
    let experiment = after_failure(&attempt(TaskKind::Experiment, 0, None), 1);
    assert_eq!(
        experiment.job_fails.unwrap().error,
        "the experiment task (experiment #10) failed (batch 7) failed on 1 attempts: attempt 1 \
         by worker 'w1': solver diverged"
    );
    let deterministic = after_failure(&attempt(TaskKind::Deterministic, 0, None), 1);
    let failure = deterministic.job_fails.unwrap();
    assert!(!failure.delta_failed);
    assert!(
        failure
            .error
            .starts_with("the deterministic task failed (batch 7)"),
        "{}",
        failure.error
    );
}

#[test]
fn failure_history_fields_are_clipped_on_char_boundaries() {
    assert_eq!(clip("short", 10), "short");
    assert_eq!(clip("δδδδ", 2), "δδ…");
    assert_eq!(
        clip(&"x".repeat(1000), HISTORY_FIELD_CHARS).chars().count(),
        301
    );
    let long = "é".repeat(1000);
    let mut a = attempt(TaskKind::Sample, 0, None);
    a.worker_id = &long;
    a.error = &long;
    let d = after_failure(&a, 3);
    assert_eq!(
        d.history.chars().count(),
        "attempt 1 by worker '': ".len() + 2 * 301
    );
}

/// Every (event, state) pair against the table of docs/api.md's states.
#[test]
fn next_state_is_the_lifecycle_table() {
    use JobEvent::*;
    use JobState::*;
    let table: [(JobEvent, [Option<JobState>; 6]); 10] = [
        // queued, running, analyzing, done, failed, cancelled
        (
            Claimed,
            [Some(Running), Some(Running), None, None, None, None],
        ),
        (
            Converged,
            [Some(Analyzing), Some(Analyzing), None, None, None, None],
        ),
        (
            JobEvent::Failed,
            [
                Some(JobState::Failed),
                Some(JobState::Failed),
                Some(JobState::Failed),
                None,
                None,
                None,
            ],
        ),
        (
            Cancel,
            [
                Some(Cancelled),
                Some(Cancelled),
                Some(Cancelled),
                None,
                None,
                None,
            ],
        ),
        (Analysed, [None, None, Some(Done), None, None, None]),
        (
            Purge,
            [
                None,
                None,
                None,
                Some(Done),
                Some(JobState::Failed),
                Some(Cancelled),
            ],
        ),
        (
            Reprioritize,
            [
                Some(Queued),
                Some(Running),
                Some(Analyzing),
                None,
                None,
                None,
            ],
        ),
        (Reanalyse, [None, None, None, Some(Done), None, None]),
        (Grow, [None, None, None, Some(Queued), None, None]),
        (Adapt, [None, None, Some(Queued), None, None, None]),
    ];
    for (event, row) in table {
        for (from, expected) in JobState::ALL.into_iter().zip(row) {
            assert_eq!(next_state(from, event), expected, "{event:?} in {from:?}");
        }
    }
}

#[test]
fn refusals_name_the_job_and_its_state() {
    assert_eq!(
        refusal("j1", JobState::Done, JobEvent::Cancel),
        "job j1 is already done"
    );
    assert_eq!(
        refusal("j1", JobState::Running, JobEvent::Purge),
        "job j1 is running; cancel it first, then purge it"
    );
    assert_eq!(
        refusal("j1", JobState::Failed, JobEvent::Reprioritize),
        "job j1 is already failed: its priority no longer matters"
    );
    assert_eq!(
        refusal("j1", JobState::Running, JobEvent::Reanalyse),
        "job j1 is running: it can be reanalysed once it is done"
    );
    assert_eq!(
        refusal("j1", JobState::Cancelled, JobEvent::Grow),
        "job j1 is cancelled: it can grow once it is done"
    );
}

#[test]
fn states_read_back_from_their_names() {
    for s in JobState::ALL {
        assert_eq!(s.as_str().parse::<JobState>().unwrap(), s);
    }
    for s in BatchState::ALL {
        assert_eq!(s.as_str().parse::<BatchState>().unwrap(), s);
    }
    assert_eq!(
        "paused".parse::<JobState>().unwrap_err().to_string(),
        "unknown job state 'paused'"
    );
    assert_eq!(
        "lost".parse::<BatchState>().unwrap_err().to_string(),
        "unknown batch state 'lost'"
    );
}
