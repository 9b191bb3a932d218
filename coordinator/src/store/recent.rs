//! The last minute's claims by owner, in memory, for `--max-share-per-owner`
//! (docs/api.md, "Fair shares"): the claim asks which owners are over their share
//! without reading a row.

use std::collections::{HashMap, VecDeque};

/// The window of the shares and rates shown: the last minute.
pub const SHARE_WINDOW_MS: i64 = 60_000;

/// Realizations claimed per owner over the last [`SHARE_WINDOW_MS`], by the second.
#[derive(Debug, Default)]
pub struct RecentClaims {
    /// (second, owner, realizations), oldest first.
    seconds: VecDeque<(i64, String, i64)>,
    by_owner: HashMap<String, i64>,
    total: i64,
}

impl RecentClaims {
    fn forget_before(&mut self, now_ms: i64) {
        let oldest = (now_ms - SHARE_WINDOW_MS) / 1000;
        while let Some((s, _, _)) = self.seconds.front() {
            if *s > oldest {
                break;
            }
            let (_, owner, n) = self.seconds.pop_front().expect("front exists");
            self.total -= n;
            if let Some(v) = self.by_owner.get_mut(&owner) {
                *v -= n;
                if *v <= 0 {
                    self.by_owner.remove(&owner);
                }
            }
        }
    }

    /// Count a claim of `n` realizations by `owner` at `now_ms`.
    pub fn add(&mut self, now_ms: i64, owner: &str, n: i64) {
        self.forget_before(now_ms);
        let second = now_ms / 1000;
        match self.seconds.back_mut() {
            Some((s, o, v)) if *s == second && o == owner => *v += n,
            _ => self.seconds.push_back((second, owner.to_string(), n)),
        }
        *self.by_owner.entry(owner.to_string()).or_default() += n;
        self.total += n;
    }

    /// The fraction of the last minute's claims that went to `owner` (None when nobody
    /// claimed). Only kept while a cap is set (`max_share < 1`).
    pub fn share_of(&mut self, now_ms: i64, owner: &str) -> Option<f64> {
        self.forget_before(now_ms);
        (self.total > 0)
            .then(|| self.by_owner.get(owner).copied().unwrap_or(0) as f64 / self.total as f64)
    }

    /// The owners whose share of the last minute's claims exceeds `max_share`.
    pub fn over(&mut self, now_ms: i64, max_share: f64) -> Vec<String> {
        self.forget_before(now_ms);
        if max_share >= 1.0 || self.total == 0 {
            return Vec::new();
        }
        let total = self.total as f64;
        self.by_owner
            .iter()
            .filter(|(_, n)| **n as f64 / total > max_share)
            .map(|(o, _)| o.clone())
            .collect()
    }
}
