//! The budget of failed authentications per peer address ([`FailureLimit`], the generic
//! cell rate algorithm): the bearer check ([`super::auth`]) looks at it before the
//! token, and charges it only when the token fails.

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// How many failed authentications an address may make: `burst` at once, then one
/// more every `interval` (`serve --auth-failure-burst`, `--auth-failures-per-minute`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FailureBudget {
    /// Failures at once.
    pub burst: u32,
    /// The time one more failure is allowed after.
    pub interval: Duration,
}

impl FailureBudget {
    /// `burst` failures at once, `per_minute` after (both at least 1).
    pub fn new(burst: u32, per_minute: u32) -> FailureBudget {
        FailureBudget {
            burst: burst.max(1),
            interval: Duration::from_secs(60) / per_minute.max(1),
        }
    }
}

impl Default for FailureBudget {
    fn default() -> Self {
        FailureBudget::new(20, 60)
    }
}

/// The failed authentications of each address, as the generic cell rate algorithm
/// keeps them: one instant per address, the theoretical arrival time (TAT) of its next
/// failure. A failure at `t` moves it to `max(TAT, t) + interval`; an address is over
/// its budget while `t < TAT − (burst − 1)·interval`. Unlike a limiter that counts
/// every request (`governor`, `tower_governor`), this one is looked at before the token
/// is checked and charged only when the check fails, which is what a budget of
/// *failures* needs.
pub struct FailureLimit {
    budget: FailureBudget,
    next_failure: Mutex<HashMap<IpAddr, Instant>>,
}

/// Addresses remembered at most; beyond, those whose budget is whole again are
/// forgotten first.
const MAX_ADDRESSES: usize = 65_536;

impl FailureLimit {
    /// No failure charged yet, every address within `budget`.
    pub fn new(budget: FailureBudget) -> FailureLimit {
        FailureLimit {
            budget,
            next_failure: Mutex::new(HashMap::new()),
        }
    }

    /// The key of a peer: its address, an IPv6 one cut to its /64.
    fn key(peer: IpAddr) -> IpAddr {
        match peer {
            IpAddr::V4(_) => peer,
            IpAddr::V6(v6) => match v6.to_ipv4_mapped() {
                Some(v4) => IpAddr::V4(v4),
                None => {
                    let bits = u128::from(v6) & !((1u128 << 64) - 1);
                    IpAddr::V6(bits.into())
                }
            },
        }
    }

    fn tolerance(&self) -> Duration {
        self.budget.interval * (self.budget.burst - 1)
    }

    /// How long `peer` must wait before a failure would be within its budget, if it is
    /// over it at `now`.
    pub fn blocked(&self, peer: IpAddr, now: Instant) -> Option<Duration> {
        let map = self.next_failure.lock().unwrap_or_else(|p| p.into_inner());
        let tat = *map.get(&Self::key(peer))?;
        let allowed_from = tat.checked_sub(self.tolerance()).unwrap_or(now);
        (now < allowed_from).then(|| allowed_from - now)
    }

    /// Charge one failed authentication of `peer` at `now`.
    pub fn fail(&self, peer: IpAddr, now: Instant) {
        let mut map = self.next_failure.lock().unwrap_or_else(|p| p.into_inner());
        if map.len() >= MAX_ADDRESSES {
            map.retain(|_, tat| *tat > now);
        }
        if map.len() >= MAX_ADDRESSES {
            // Every address still over its budget: forget them rather than grow.
            tracing::warn!(
                addresses = map.len(),
                "failed authentications from too many addresses: their budgets were reset"
            );
            map.clear();
        }
        let tat = map.entry(Self::key(peer)).or_insert(now);
        *tat = (*tat).max(now) + self.budget.interval;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The budget by the algorithm's definition: `burst` failures at one instant pass,
    /// the next waits one interval; after `k` intervals `k` more pass; another address
    /// and another /64 are untouched, the same /64 is the same budget.
    #[test]
    fn the_budget_is_a_burst_then_one_per_interval() {
        let limit = FailureLimit::new(FailureBudget::new(5, 60));
        let t0 = Instant::now();
        let a: IpAddr = "192.0.2.1".parse().unwrap();
        for k in 0..5 {
            assert_eq!(limit.blocked(a, t0), None, "failure {k}");
            limit.fail(a, t0);
        }
        assert_eq!(limit.blocked(a, t0), Some(Duration::from_secs(1)));
        assert_eq!(
            limit.blocked(a, t0 + Duration::from_millis(999)),
            Some(Duration::from_millis(1))
        );
        let t3 = t0 + Duration::from_secs(3);
        for _ in 0..3 {
            assert_eq!(limit.blocked(a, t3), None);
            limit.fail(a, t3);
        }
        assert!(limit.blocked(a, t3).is_some());
        // Being refused costs nothing: the wait does not grow while blocked.
        assert_eq!(limit.blocked(a, t3), Some(Duration::from_secs(1)));
        assert_eq!(limit.blocked("192.0.2.2".parse().unwrap(), t3), None);
        let v6: IpAddr = "2001:db8:1:2::7".parse().unwrap();
        for _ in 0..5 {
            limit.fail(v6, t0);
        }
        assert!(
            limit
                .blocked("2001:db8:1:2:ffff::1".parse().unwrap(), t0)
                .is_some()
        );
        assert_eq!(limit.blocked("2001:db8:1:3::7".parse().unwrap(), t0), None);
        // After a long quiet, the whole burst again.
        let later = t0 + Duration::from_secs(3600);
        for _ in 0..5 {
            assert_eq!(limit.blocked(a, later), None);
            limit.fail(a, later);
        }
        assert!(limit.blocked(a, later).is_some());
    }
}
