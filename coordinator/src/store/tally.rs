//! How many jobs and batches are in each state, and how many realizations are stored,
//! kept in memory beside the rows: counted in SQL once when the store opens, then moved
//! by every write that commits (each transaction gathers its `Changes` and applies
//! them after its commit). `/metrics` and the claims read these numbers without a
//! query. The coordinator's tests (`tests/service/app.rs`, `tests/service/hostile.rs`) check them
//! against a fresh count ([`Store::count_rows`](super::Store::count_rows)) after claims,
//! expiries, uploads, failures, cancels and analyses.

use std::sync::atomic::{AtomicI64, Ordering};

use super::{BatchState, JobState};

/// Rows by state.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counts {
    /// Indexed like [`JobState::ALL`].
    pub jobs: [i64; 6],
    /// Indexed like [`BatchState::ALL`].
    pub batches: [i64; 4],
    /// Realizations stored, of every kind.
    pub realizations: i64,
}

impl Counts {
    /// Jobs in `state`.
    pub fn jobs_in(&self, state: JobState) -> i64 {
        self.jobs[job_slot(state)]
    }

    /// Batches in `state`.
    pub fn batches_in(&self, state: BatchState) -> i64 {
        self.batches[batch_slot(state)]
    }

    /// Jobs queued, running or analyzing.
    pub fn active_jobs(&self) -> i64 {
        JobState::ALL
            .into_iter()
            .filter(|s| s.is_active())
            .map(|s| self.jobs_in(s))
            .sum()
    }
}

pub(super) fn job_slot(state: JobState) -> usize {
    JobState::ALL
        .iter()
        .position(|s| *s == state)
        .expect("every state is in ALL")
}

pub(super) fn batch_slot(state: BatchState) -> usize {
    BatchState::ALL
        .iter()
        .position(|s| *s == state)
        .expect("every state is in ALL")
}

/// The counts, shared by the store's clones.
#[derive(Debug, Default)]
pub struct Tally {
    jobs: [AtomicI64; 6],
    batches: [AtomicI64; 4],
    realizations: AtomicI64,
}

impl Tally {
    /// The counts now, each read by itself: a write committing meanwhile may show in some
    /// and not yet in others.
    pub fn snapshot(&self) -> Counts {
        let load = |a: &AtomicI64| a.load(Ordering::Relaxed);
        Counts {
            jobs: std::array::from_fn(|k| load(&self.jobs[k])),
            batches: std::array::from_fn(|k| load(&self.batches[k])),
            realizations: load(&self.realizations),
        }
    }

    pub(super) fn set(&self, counts: Counts) {
        for (a, n) in self.jobs.iter().zip(counts.jobs) {
            a.store(n, Ordering::Relaxed);
        }
        for (a, n) in self.batches.iter().zip(counts.batches) {
            a.store(n, Ordering::Relaxed);
        }
        self.realizations
            .store(counts.realizations, Ordering::Relaxed);
    }

    /// Apply the changes of a committed transaction.
    pub(super) fn apply(&self, c: &Changes) {
        let add = |a: &AtomicI64, n: i64| {
            if n != 0 {
                a.fetch_add(n, Ordering::Relaxed);
            }
        };
        for (a, &n) in self.jobs.iter().zip(&c.0.jobs) {
            add(a, n);
        }
        for (a, &n) in self.batches.iter().zip(&c.0.batches) {
            add(a, n);
        }
        add(&self.realizations, c.0.realizations);
    }
}

/// What one transaction changed: differences of [`Counts`].
#[derive(Debug, Default)]
pub(super) struct Changes(Counts);

impl Changes {
    /// `n` jobs went from `from` (None: inserted) to `to`.
    pub fn jobs(&mut self, from: Option<JobState>, to: JobState, n: u64) {
        let n = n as i64;
        if let Some(from) = from {
            self.0.jobs[job_slot(from)] -= n;
        }
        self.0.jobs[job_slot(to)] += n;
    }

    /// `n` batches went from `from` (None: inserted) to `to`.
    pub fn batches(&mut self, from: Option<BatchState>, to: BatchState, n: u64) {
        let n = n as i64;
        if let Some(from) = from {
            self.0.batches[batch_slot(from)] -= n;
        }
        self.0.batches[batch_slot(to)] += n;
    }

    pub fn realizations(&mut self, n: u64) {
        self.0.realizations += n as i64;
    }

    /// `n` jobs in `state` were deleted.
    pub fn jobs_deleted(&mut self, state: JobState, n: u64) {
        self.0.jobs[job_slot(state)] -= n as i64;
    }

    /// `n` batches in `state` were deleted.
    pub fn batches_deleted(&mut self, state: BatchState, n: u64) {
        self.0.batches[batch_slot(state)] -= n as i64;
    }

    /// `n` realizations were deleted.
    pub fn realizations_deleted(&mut self, n: u64) {
        self.0.realizations -= n as i64;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn changes_move_counts_between_states() {
        let t = Tally::default();
        let mut c = Changes::default();
        c.jobs(None, JobState::Queued, 1);
        c.jobs(Some(JobState::Queued), JobState::Running, 1);
        c.batches(None, BatchState::Pending, 5);
        c.batches(Some(BatchState::Pending), BatchState::Leased, 2);
        c.realizations(3);
        t.apply(&c);
        let s = t.snapshot();
        assert_eq!(s.jobs_in(JobState::Running), 1);
        assert_eq!(s.jobs_in(JobState::Queued), 0);
        assert_eq!(s.active_jobs(), 1);
        assert_eq!(s.batches_in(BatchState::Pending), 3);
        assert_eq!(s.batches_in(BatchState::Leased), 2);
        assert_eq!(s.realizations, 3);
    }
}
