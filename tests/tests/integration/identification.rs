//! Identification end to end, through the same `identify` the service uses. The
//! statistical behaviour of δ_opt (how far one experiment can be trusted) is tested in
//! `calibration.rs`.

use shared::identification::Task;
use shared::identification::identify;
use shared::job::JobSpec;

/// A synthetic experiment at δ_exp = 0.06 (experiment seed 2024) on the grid 0.02 …
/// 0.10, `realizations` per δ. Δt = 1e-3 s: on this model it changes the spectra by 5e-4 (relative L2)
/// against Δt = 2.5e-5 (see `spectra_converge_in_the_time_step`).
fn seed_2024_spec(realizations: usize) -> JobSpec {
    JobSpec::from_json(&format!(
        r#"{{"name": "synthetic-0.06",
            "model": {{"preset": "axial-torsional", "params": {{"dt": 0.001}}}},
            "deltas": [0.02, 0.03, 0.04, 0.05, 0.06, 0.07, 0.08, 0.09, 0.10],
            "experiment": {{"synthetic": {{"delta": 0.06, "seed": 2024}}}},
            "sampling": {{"seed": 1, "batch_size": 10, "min_realizations": {realizations},
                          "max_realizations": {realizations}}}}}"#
    ))
    .expect("valid spec")
}

/// Same spec, same bytes: with 1 and 2 threads, whatever the order in which the
/// realizations finish.
#[test]
fn identification_is_bit_identical_across_runs_and_threads() {
    let mut spec = seed_2024_spec(20);
    spec.deltas = vec![0.03, 0.06, 0.09].into();
    spec.sampling.batch_size = 5;
    let a = identify(&spec, 1, &mut |_| {}).expect("runs");
    let b = identify(&spec, 2, &mut |_| {}).expect("runs");
    let (ja, jb) = (
        serde_json::to_vec(&a).unwrap(),
        serde_json::to_vec(&b).unwrap(),
    );
    assert_eq!(ja, jb, "two runs of one spec differ");
    // The result records what it used: every model parameter and the seeds.
    assert_eq!(a.model_params.get("dt"), Some(&0.001));
    assert_eq!(a.model_params.get("f_c"), Some(&100e3));
    assert_eq!(a.spec.sampling.seed, 1);
    assert!(a.versions.contains_key("rand_chacha"));
    assert_eq!(a.curve.len(), 3);
    assert_eq!(a.figures.sample_omega.len(), 5);
}

/// A realization the solver cannot finish at the job's Δt no longer fails the job: with
/// Δt = 1e-3 s and sampling seed 106, realization 185 at δ = 0.09 does not converge at
/// t = 238.875 s even with 10 step halvings (its bit turns backwards). It is re-run from
/// t = 0 at Δt/2 and finishes (min ω_bit −0.031 rad/s: it sticks); the job completes with
/// every δ analysed and reports the re-run and the stick counts. (Such a realization is
/// rare: none among 720 of seed 99, one among ~3 000 searched; any change of the last
/// bits of G_b moves which one it is.)
#[test]
fn a_realization_that_fails_at_the_jobs_step_is_refined_and_the_job_completes() {
    let spec = JobSpec::from_json(
        r#"{"name": "seed-106",
            "model": {"preset": "axial-torsional", "params": {"dt": 0.001}},
            "deltas": [0.08, 0.09, 0.10],
            "experiment": {"synthetic": {"delta": 0.06, "seed": 2024}},
            "sampling": {"seed": 106, "min_realizations": 240, "max_realizations": 240}}"#,
    )
    .expect("valid spec");
    let job = spec.prepare().expect("valid");
    let mut at_job_step = job.clone();
    at_job_step.model.params.max_refinements = 0.0;
    let task = Task::Sample {
        delta_index: 1,
        index: 185,
    };
    let (unrefined, _) = at_job_step.run(task).expect("a sample never errs");
    let reason = unrefined.failure.expect("fails at the job's step");
    assert!(reason.contains("did not converge"), "{reason}");
    assert!(unrefined.spectrum.is_empty());

    let (refined, record) = job.run(task).expect("runs");
    assert_eq!(refined.failure, None);
    assert_eq!(refined.refined_dt, Some(5e-4));
    assert!(refined.stick);
    let min = record
        .omega_bit
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    assert!(min < 0.0, "min omega_bit {min}");

    let result = identify(&spec, 2, &mut |_| {}).expect("the job completes");
    assert!(
        result
            .curve
            .iter()
            .all(|p| p.log_likelihood.is_finite() && p.n_s == 240)
    );
    let d09 = &result.deltas[1];
    assert!(
        d09.refined_dt
            .iter()
            .any(|r| r.index == 185 && r.dt == 5e-4),
        "{:?}",
        d09.refined_dt
    );
    assert!(d09.failed.is_empty());
    assert!(d09.stick >= 1);
    assert_eq!(d09.rejected, 0, "sampling.reject is none by default");
    assert!(result.confidence_set.is_some());
}

/// A job on the full `seed` preset runs end to end through the same `identify` the
/// service uses, over a short window (Δt = 1e-3, 0–6 s, window 3–6 s, two δ, four
/// realizations each): every realization goes through the lateral families and the
/// fixed point, the result records the seed model (166 modal coordinates, every
/// parameter resolved), and it is the same bytes with one thread and with two.
#[test]
fn a_seed_job_identifies_end_to_end_deterministically() {
    let spec = JobSpec::from_json(
        r#"{"name": "seed-short",
            "model": {"preset": "seed", "params": {"dt": 0.001, "t_end": 6}},
            "deltas": [0.04, 0.08],
            "experiment": {"synthetic": {"delta": 0.06, "seed": 2024}},
            "sampling": {"seed": 1, "batch_size": 2, "min_realizations": 4, "max_realizations": 4},
            "analysis": {"t_window": [3.0, 6.0], "n_t": 300}}"#,
    )
    .expect("valid seed job");
    let one = identify(&spec, 1, &mut |_| {}).expect("identifies");
    let two = identify(&spec, 2, &mut |_| {}).expect("identifies");
    assert_eq!(
        serde_json::to_vec(&one).unwrap(),
        serde_json::to_vec(&two).unwrap()
    );
    assert_eq!(one.n_modes, 166);
    assert_eq!(one.model_params["n_lateral_modes"], 79.0);
    assert_eq!(one.model_params["impacts"], 1.0);
    assert_eq!(one.curve.len(), 2);
    assert!(one.curve.iter().all(|p| p.log_likelihood.is_finite()));
    assert!(one.curve.iter().all(|p| p.n_s == 4));
    // The solver counters show the fixed point at work in every realization.
    assert!(
        one.deltas
            .iter()
            .all(|d| d.solver.fixed_point_iterations >= d.solver.n_steps && d.solver.n_steps > 0)
    );
    assert!(
        one.experiment_spectrum
            .iter()
            .all(|v| v.is_finite() && *v >= 0.0)
    );
}
