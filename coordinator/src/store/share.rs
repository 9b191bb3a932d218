//! Fair shares of the cluster between owners and their jobs (docs/api.md, "Fair
//! shares"): what the claim needs besides its statement, and what the job view and
//! `GET /v1/queue` show of it.
//!
//! The claim itself is one statement in [`Store::claim`](super::Store::claim): among the
//! jobs with a pending batch, the owner with the least virtual time `pass`, then that
//! owner's job with the least `pass`, then the job's first batch in index order. A claim
//! of c realizations advances both passes by c / the job's priority — stride scheduling,
//! so that over any stretch in which two jobs both have work, their claims are in the
//! ratio of their priorities, and a new job starts at once instead of after every batch
//! of the older ones. An owner (and a job) that comes back after a pause starts at the
//! least pass of those still competing, so it cannot bank the time it was away and
//! then hold the others back.
//!
//! `--max-share-per-owner` needs the shares of the last minute at every claim; they
//! are kept in memory ([`RecentClaims`](super::recent::RecentClaims), by the second, so
//! that the claim reads no rows for them.

use std::collections::BTreeMap;

use sqlx::Row;

use super::{Result, Store, now_ms};
use crate::lifecycle::{JobEvent, next_state};

/// Priorities a job may have (`priority` in the submission, `PATCH /v1/jobs/{id}`).
pub use shared::job::limits::PRIORITIES;

pub use super::recent::SHARE_WINDOW_MS;

/// Claims older than this are dropped by the upkeep.
pub const CLAIMS_KEPT_MS: i64 = 600_000;

/// Where one job stands in the queue.
#[derive(Clone, Debug, PartialEq)]
pub struct QueueStanding {
    /// 1-based rank among the queued and running jobs in the order the claims favour
    /// them now (least owner pass, then least job pass); None for a job past running.
    pub position: Option<i64>,
    /// Realizations claimed for it over the last minute, and by everyone.
    pub claimed_last_minute: i64,
    /// Realizations claimed by every job over the last minute.
    pub claimed_all_last_minute: i64,
    /// Realizations claimed for it per second, over the part of the last minute since
    /// its first claim in it (None before a claim 5 s old).
    pub rate: Option<f64>,
    /// Realizations in its open batches (pending or leased): the work planned and not
    /// done. The prefix rule may plan more,
    pub remaining: i64,
    /// … up to every δ not converged yet sampled to `max_realizations`: the most that
    /// is left.
    pub remaining_at_most: i64,
    /// Its priority (one of [`PRIORITIES`]): its claims are in the ratio of the priorities.
    pub priority: i64,
}

impl QueueStanding {
    /// The fraction of the last minute's claims it got (None when nobody claimed).
    pub fn share(&self) -> Option<f64> {
        (self.claimed_all_last_minute > 0)
            .then(|| self.claimed_last_minute as f64 / self.claimed_all_last_minute as f64)
    }

    /// Seconds until the most that is left is done at its rate of the last minute: an
    /// upper bound, since the prefix rule usually stops before the cap (None past
    /// running or before the rate is known).
    pub fn eta_seconds(&self) -> Option<f64> {
        self.position?;
        let rate = self.rate.filter(|r| *r > 0.0)?;
        Some(self.remaining.max(self.remaining_at_most) as f64 / rate)
    }
}

/// One owner in `GET /v1/queue`.
#[derive(Clone, Debug, PartialEq)]
pub struct OwnerStanding {
    /// The owner's user name.
    pub owner: String,
    /// Jobs queued or running.
    pub active_jobs: i64,
    /// Realizations claimed over the last minute.
    pub claimed_last_minute: i64,
}

/// The entry of `owner`, made empty if missing.
fn standing_of(owners: &mut BTreeMap<String, OwnerStanding>, owner: String) -> &mut OwnerStanding {
    owners
        .entry(owner.clone())
        .or_insert_with(|| OwnerStanding {
            owner,
            active_jobs: 0,
            claimed_last_minute: 0,
        })
}

/// What decides why a queued or running job waits (docs/api.md, "Why a job waits"),
/// read in one go; the service says which reasons hold.
#[derive(Clone, Debug, PartialEq)]
pub struct WaitInputs {
    /// Its pending batches (not leased, not done): the work nobody holds.
    pub pending: i64,
    /// Realizations in them.
    pub pending_realizations: i64,
    /// Whether its pin is among the fingerprints admitted (the claim's `numerics IN
    /// admitted`).
    pub admitted: bool,
    /// The distinct fingerprints of the workers seen since the `active_since` given.
    pub active_numerics: Vec<String>,
    /// Its owner is over `--max-share-per-owner`: (its share of the last minute).
    pub owner_share: Option<f64>,
    /// Whether the cap holds it back: its owner is over the cap and another owner, not
    /// over it, has a job the claims can take.
    pub capped: bool,
    /// Jobs the claim order puts before it (only when it can be claimed at all).
    pub ahead: i64,
}

/// Why a priority was not changed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PriorityOutcome {
    /// The priority was changed.
    Changed {
        /// The priority before the change.
        previous: i64,
    },
    /// The job belongs to another user.
    NotOwner {
        /// The job's owner.
        owner: String,
    },
    /// The job is past running, in this state.
    NotActive(super::JobState),
    /// No job has this id.
    NotFound,
}

impl Store {
    /// Where the jobs `job_ids` stand (those that exist).
    pub async fn queue_standings(&self, job_ids: &[i64]) -> Result<BTreeMap<i64, QueueStanding>> {
        let now = now_ms();
        let since = now - SHARE_WINDOW_MS;
        let ids = serde_json::to_string(job_ids).unwrap_or_else(|_| "[]".into());
        let position = self.claim_positions().await?;
        let claimed: BTreeMap<i64, (i64, i64)> = sqlx::query_as::<_, (i64, i64, i64)>(
            "SELECT job_id, SUM(realizations), MIN(at) FROM claims
             WHERE at > ? AND job_id IN (SELECT value FROM json_each(?)) GROUP BY job_id",
        )
        .bind(since)
        .bind(&ids)
        .fetch_all(&self.read)
        .await?
        .into_iter()
        .map(|(id, n, first)| (id, (n, first)))
        .collect();
        let all: i64 =
            sqlx::query_scalar("SELECT COALESCE(SUM(realizations), 0) FROM claims WHERE at > ?")
                .bind(since)
                .fetch_one(&self.read)
                .await?;
        let open: BTreeMap<i64, i64> = sqlx::query_as::<_, (i64, i64)>(
            "SELECT job_id, SUM(count) FROM batches
             WHERE job_id IN (SELECT value FROM json_each(?)) AND state IN ('pending', 'leased')
             GROUP BY job_id",
        )
        .bind(&ids)
        .fetch_all(&self.read)
        .await?
        .into_iter()
        .collect();
        let at_most = self.remaining_at_most(&ids).await?;
        let priorities: Vec<(i64, i64)> = sqlx::query_as(
            "SELECT id, priority FROM jobs WHERE id IN (SELECT value FROM json_each(?))",
        )
        .bind(&ids)
        .fetch_all(&self.read)
        .await?;
        Ok(priorities
            .into_iter()
            .map(|(id, priority)| {
                let (mine, first) = claimed.get(&id).copied().unwrap_or((0, now));
                let seconds = (now - first) as f64 / 1000.0;
                let standing = QueueStanding {
                    position: position.get(&id).copied(),
                    claimed_last_minute: mine,
                    claimed_all_last_minute: all,
                    rate: (mine > 0 && seconds >= 5.0).then(|| mine as f64 / seconds),
                    remaining: open.get(&id).copied().unwrap_or(0),
                    remaining_at_most: at_most.get(&id).copied().unwrap_or(0).max(0),
                    priority,
                };
                (id, standing)
            })
            .collect())
    }

    /// What a job's wait depends on: its pending batches, whether a worker may claim
    /// them (its pin among `admitted_json`, the fingerprints of the workers seen since
    /// `active_since`, unix ms), the owner cap (`max_share`) and the runnable jobs the
    /// claim statement ([`Store::claim`](super::Store::claim)) would take first, in its
    /// own order. None: no such job.
    pub async fn wait_inputs(
        &self,
        job_id: i64,
        admitted_json: &str,
        active_since: i64,
        max_share: f64,
    ) -> Result<Option<WaitInputs>> {
        let now = now_ms();
        let Some((owner, admitted)): Option<(String, bool)> = sqlx::query_as(
            "SELECT owner, numerics IN (SELECT value FROM json_each(?)) FROM jobs WHERE id = ?",
        )
        .bind(admitted_json)
        .bind(job_id)
        .fetch_optional(&self.read)
        .await?
        else {
            return Ok(None);
        };
        let (pending, pending_realizations): (i64, i64) = sqlx::query_as(
            "SELECT COUNT(*), COALESCE(SUM(count), 0) FROM batches WHERE job_id = ? AND state = 'pending'",
        )
        .bind(job_id)
        .fetch_one(&self.read)
        .await?;
        let active_numerics: Vec<String> = sqlx::query_scalar(
            "SELECT DISTINCT numerics FROM workers WHERE last_seen >= ? ORDER BY numerics",
        )
        .bind(active_since)
        .fetch_all(&self.read)
        .await?;
        let (over, owner_share) = {
            let mut recent = self.recent.lock().unwrap_or_else(|p| p.into_inner());
            let over = recent.over(now, max_share);
            let share = over
                .contains(&owner)
                .then(|| recent.share_of(now, &owner))
                .flatten();
            (over, share)
        };
        let capped_json = serde_json::to_string(&over).unwrap_or_else(|_| "[]".into());
        // The runnable jobs in the claim's order (its `runnable` and `chosen`): few, the
        // active ones.
        let order: Vec<(i64, String)> = sqlx::query_as(
            "SELECT j.id, j.owner FROM jobs j LEFT JOIN owners o ON o.owner = j.owner
             WHERE j.state IN ('queued', 'running')
               AND j.numerics IN (SELECT value FROM json_each(?))
               AND EXISTS (SELECT 1 FROM batches b WHERE b.state = 'pending' AND b.job_id = j.id)
             ORDER BY j.owner IN (SELECT value FROM json_each(?)), COALESCE(o.pass, 0), j.owner,
                      j.pass, j.id",
        )
        .bind(admitted_json)
        .bind(&capped_json)
        .fetch_all(&self.read)
        .await?;
        let ahead = order.iter().position(|(id, _)| *id == job_id).unwrap_or(0) as i64;
        let capped = owner_share.is_some() && order.iter().any(|(_, o)| !over.contains(o));
        Ok(Some(WaitInputs {
            pending,
            pending_realizations,
            admitted,
            active_numerics,
            owner_share,
            capped,
            ahead,
        }))
    }

    /// The 1-based rank of every job that can still claim (few: the active ones), in the
    /// order the claims favour them now.
    async fn claim_positions(&self) -> Result<BTreeMap<i64, i64>> {
        let order: Vec<i64> = sqlx::query_scalar(
            "SELECT j.id FROM jobs j LEFT JOIN owners o ON o.owner = j.owner
             WHERE j.state IN ('queued', 'running')
             ORDER BY COALESCE(o.pass, 0), j.owner, j.pass, j.id",
        )
        .fetch_all(&self.read)
        .await?;
        Ok(order
            .iter()
            .enumerate()
            .map(|(k, id)| (*id, k as i64 + 1))
            .collect())
    }

    /// The most realizations left per job of `ids` (a JSON array): every δ not
    /// converged (nor failed) up to its cap, the others' open batches, and the open
    /// fixed tasks.
    async fn remaining_at_most(&self, ids: &str) -> Result<BTreeMap<i64, i64>> {
        Ok(sqlx::query_as::<_, (i64, i64)>(
            "SELECT d.job_id, SUM(CASE WHEN d.n_s IS NULL AND d.error IS NULL
                 THEN MAX(d.planned, CAST(json_extract(j.spec, '$.sampling.max_realizations') AS INTEGER)) - d.stored
                 ELSE MAX(d.planned - d.stored, 0) END)
                 + (SELECT COUNT(*) FROM batches b WHERE b.job_id = d.job_id AND b.delta_index < 0
                        AND b.state IN ('pending', 'leased'))
             FROM job_deltas d JOIN jobs j ON j.id = d.job_id
             WHERE d.job_id IN (SELECT value FROM json_each(?)) GROUP BY d.job_id",
        )
        .bind(ids)
        .fetch_all(&self.read)
        .await?
        .into_iter()
        .collect())
    }

    /// Per owner with an active job or a claim in the last minute: its active jobs and
    /// the realizations claimed for it; and the total claimed.
    pub async fn owner_standings(&self) -> Result<(Vec<OwnerStanding>, i64)> {
        let since = now_ms() - SHARE_WINDOW_MS;
        let mut owners: BTreeMap<String, OwnerStanding> = BTreeMap::new();
        let active: Vec<(String, i64)> = sqlx::query_as(
            "SELECT owner, COUNT(*) FROM jobs WHERE state IN ('queued', 'running') GROUP BY owner",
        )
        .fetch_all(&self.read)
        .await?;
        for (owner, n) in active {
            standing_of(&mut owners, owner).active_jobs = n;
        }
        let claimed: Vec<(String, i64)> = sqlx::query_as(
            "SELECT owner, SUM(realizations) FROM claims WHERE at > ? GROUP BY owner",
        )
        .bind(since)
        .fetch_all(&self.read)
        .await?;
        let mut total = 0;
        for (owner, n) in claimed {
            total += n;
            standing_of(&mut owners, owner).claimed_last_minute = n;
        }
        Ok((owners.into_values().collect(), total))
    }

    /// Set the priority of an active job, if `by` owns it.
    pub async fn set_priority(
        &self,
        uid: &str,
        by: &str,
        priority: i64,
    ) -> Result<PriorityOutcome> {
        let mut tx = self.write.begin_with("BEGIN IMMEDIATE").await?;
        let Some(row) = sqlx::query("SELECT id, owner, state, priority FROM jobs WHERE uid = ?")
            .bind(uid)
            .fetch_optional(&mut *tx)
            .await?
        else {
            return Ok(PriorityOutcome::NotFound);
        };
        let owner: String = row.try_get("owner")?;
        if owner != by {
            return Ok(PriorityOutcome::NotOwner { owner });
        }
        let state: super::JobState = row.try_get::<String, _>("state")?.parse()?;
        if next_state(state, JobEvent::Reprioritize).is_none() {
            return Ok(PriorityOutcome::NotActive(state));
        }
        let previous: i64 = row.try_get("priority")?;
        sqlx::query("UPDATE jobs SET priority = ? WHERE id = ?")
            .bind(priority)
            .bind(row.try_get::<i64, _>("id")?)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(PriorityOutcome::Changed { previous })
    }

    /// Drop the claims older than [`CLAIMS_KEPT_MS`] (the upkeep); how many.
    pub async fn prune_claims(&self) -> Result<u64> {
        let mut conn = self.write.acquire().await?;
        Ok(sqlx::query("DELETE FROM claims WHERE at < ?")
            .bind(now_ms() - CLAIMS_KEPT_MS)
            .execute(&mut *conn)
            .await?
            .rows_affected())
    }

    /// The realizations claimed per job since `since_ms` (unix ms), from the claims kept.
    pub async fn claimed_since(&self, since_ms: i64) -> Result<BTreeMap<i64, i64>> {
        let rows: Vec<(i64, i64)> = sqlx::query_as(
            "SELECT job_id, SUM(realizations) FROM claims WHERE at >= ? GROUP BY job_id",
        )
        .bind(since_ms)
        .fetch_all(&self.read)
        .await?;
        Ok(rows.into_iter().collect())
    }
}
