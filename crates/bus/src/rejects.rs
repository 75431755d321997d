//! Counting bad input: a dropped message is counted by kind and logged the
//! first time its kind is seen (then every 1000th time), so a flood of
//! garbage cannot flood the log or stop the service.

use std::collections::BTreeMap;
use std::sync::Mutex;

/// Counters of rejected messages, keyed by `"{topic kind}/{error kind}"`.
#[derive(Debug, Default)]
pub struct Rejects {
    counts: Mutex<BTreeMap<String, u64>>,
}

impl Rejects {
    pub fn new() -> Self {
        Self::default()
    }

    /// Counts one rejected message of `kind`, logging `detail` the first
    /// time (and every 1000th time) that kind is seen. Returns the new count.
    pub fn reject(&self, kind: &str, detail: &dyn std::fmt::Display) -> u64 {
        let mut counts = self.counts.lock().unwrap_or_else(|p| p.into_inner());
        let n = counts.entry(kind.to_string()).or_insert(0);
        *n += 1;
        if *n == 1 || *n % 1000 == 0 {
            tracing::warn!("dropped message ({kind}, {n} so far): {detail}");
        }
        *n
    }

    /// A snapshot of all counters.
    pub fn snapshot(&self) -> BTreeMap<String, u64> {
        self.counts
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Total rejected messages.
    pub fn total(&self) -> u64 {
        self.snapshot().values().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_by_kind() {
        let r = Rejects::new();
        assert_eq!(r.reject("action/malformed", &"x"), 1);
        assert_eq!(r.reject("action/malformed", &"x"), 2);
        assert_eq!(r.reject("action/stale", &"y"), 1);
        let s = r.snapshot();
        assert_eq!(s["action/malformed"], 2);
        assert_eq!(r.total(), 3);
    }
}
