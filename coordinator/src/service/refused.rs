//! The workers whose claims were refused (docs/api.md, `GET /v1/workers`): in memory
//! since the coordinator started, so that a refusal stores nothing in the database.

use std::collections::HashMap;
use std::sync::Mutex;

/// The most refused workers remembered; past it, the one refused longest ago is dropped.
pub const MAX_REFUSED: usize = 1000;

/// Why a claim was refused.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RefusalReason {
    /// 409 `numerics`: a fingerprint this coordinator does not admit.
    Numerics,
    /// 409 `protocol`: another protocol version (the worker's).
    Protocol(u32),
}

impl RefusalReason {
    /// Its name, the `detail.reason` of the 409.
    pub fn name(&self) -> &'static str {
        match self {
            RefusalReason::Numerics => "numerics",
            RefusalReason::Protocol(_) => "protocol",
        }
    }
}

/// A worker whose claims were refused, by its last refusal.
#[derive(Clone, Debug, PartialEq)]
pub struct RefusedWorker {
    /// Its id, as it claims.
    pub id: String,
    /// Its host name.
    pub host: String,
    /// Its build.
    pub build: String,
    /// Its numerics fingerprint.
    pub numerics: String,
    /// Why its last claim was refused.
    pub reason: RefusalReason,
    /// Its first and last refusal, unix ms.
    pub first_refused: i64,
    /// Its last refusal, unix ms.
    pub last_refused: i64,
    /// How many of its claims were refused.
    pub refusals: u64,
}

/// The refused workers by id.
#[derive(Debug, Default)]
pub struct Refusals(Mutex<HashMap<String, RefusedWorker>>);

impl Refusals {
    /// Count a refused claim of `worker` (its id, host, build and numerics) at `now`.
    pub fn record(
        &self,
        (id, host, build, numerics): (&str, &str, &str, &str),
        reason: RefusalReason,
        now: i64,
    ) {
        let mut map = self.0.lock().unwrap_or_else(|p| p.into_inner());
        if !map.contains_key(id) && map.len() >= MAX_REFUSED {
            let oldest = map
                .values()
                .min_by_key(|w| w.last_refused)
                .map(|w| w.id.clone());
            if let Some(oldest) = oldest {
                map.remove(&oldest);
            }
        }
        let entry = map.entry(id.to_string()).or_insert_with(|| RefusedWorker {
            id: id.to_string(),
            host: String::new(),
            build: String::new(),
            numerics: String::new(),
            reason: reason.clone(),
            first_refused: now,
            last_refused: now,
            refusals: 0,
        });
        entry.host = host.to_string();
        entry.build = build.to_string();
        entry.numerics = numerics.to_string();
        entry.reason = reason;
        entry.last_refused = now;
        entry.refusals += 1;
    }

    /// The refused workers, the most recently refused first.
    pub fn list(&self) -> Vec<RefusedWorker> {
        let map = self.0.lock().unwrap_or_else(|p| p.into_inner());
        let mut list: Vec<RefusedWorker> = map.values().cloned().collect();
        list.sort_by(|a, b| b.last_refused.cmp(&a.last_refused).then(a.id.cmp(&b.id)));
        list
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_worker_is_counted_once_by_id_and_the_oldest_goes_past_the_bound() {
        let r = Refusals::default();
        let w = |id: &str| {
            (
                id.to_string(),
                "h".to_string(),
                "b".to_string(),
                "n".to_string(),
            )
        };
        let record = |id: &str, at: i64| {
            let (i, h, b, n) = w(id);
            r.record((&i, &h, &b, &n), RefusalReason::Numerics, at);
        };
        record("a", 1);
        record("a", 5);
        let list = r.list();
        assert_eq!(list.len(), 1);
        assert_eq!(
            (
                list[0].first_refused,
                list[0].last_refused,
                list[0].refusals
            ),
            (1, 5, 2)
        );
        for k in 0..MAX_REFUSED {
            record(&format!("w{k}"), 10 + k as i64);
        }
        let list = r.list();
        assert_eq!(list.len(), MAX_REFUSED);
        assert!(list.iter().all(|w| w.id != "a"), "the oldest is dropped");
        assert_eq!(list[0].id, format!("w{}", MAX_REFUSED - 1));
    }
}
