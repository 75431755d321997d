//! Saying when a service's input has stopped: a service that waits on
//! another (the mapper and the policy on the sim) logs once that it is
//! waiting, and once that the input is back, instead of idling silently
//! while the service it depends on is down or restarting.

use std::time::{Duration, Instant};

/// How long without input before a service says it is waiting.
pub const WAITING_AFTER: Duration = Duration::from_secs(3);

/// Watches one input (e.g. the observations) for silence.
#[derive(Debug)]
pub struct IdleWatch {
    what: String,
    last: Option<Instant>,
    waiting: bool,
}

impl IdleWatch {
    /// A watch on `what` (named in the log lines, e.g. `observations on
    /// mast/sim/*/obs`). Nothing is said before the first input arrives.
    pub fn new(what: impl Into<String>) -> IdleWatch {
        IdleWatch {
            what: what.into(),
            last: None,
            waiting: false,
        }
    }

    /// Input arrived now.
    pub fn seen(&mut self) {
        self.seen_at(Instant::now());
    }

    fn seen_at(&mut self, now: Instant) {
        if self.waiting {
            tracing::info!("{} again; going on", self.what);
            self.waiting = false;
        }
        self.last = Some(now);
    }

    /// Called periodically (the status tick): logs once when the input has
    /// been silent for [`WAITING_AFTER`]. Returns whether it is waiting.
    pub fn check(&mut self) -> bool {
        self.check_at(Instant::now())
    }

    fn check_at(&mut self, now: Instant) -> bool {
        if let Some(last) = self.last {
            let silent = now.saturating_duration_since(last);
            if !self.waiting && silent >= WAITING_AFTER {
                tracing::info!(
                    "no {} for {:.0} s; waiting (is it down or restarting?)",
                    self.what,
                    silent.as_secs_f32()
                );
                self.waiting = true;
            }
        }
        self.waiting
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn waits_only_after_input_went_silent_and_recovers() {
        let t0 = Instant::now();
        let mut w = IdleWatch::new("observations");
        assert!(
            !w.check_at(t0 + 10 * WAITING_AFTER),
            "silent before any input: not waiting"
        );
        w.seen_at(t0);
        assert!(!w.check_at(t0 + WAITING_AFTER / 2));
        assert!(w.check_at(t0 + WAITING_AFTER));
        assert!(w.check_at(t0 + 2 * WAITING_AFTER), "still waiting");
        w.seen_at(t0 + 3 * WAITING_AFTER);
        assert!(!w.check_at(t0 + 3 * WAITING_AFTER + WAITING_AFTER / 2));
    }
}
