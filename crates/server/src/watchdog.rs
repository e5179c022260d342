//! Accounting of the work running in processing slots, and the watchdog over it.
//!
//! Each generation that took a slot is registered here with its deadline and its cancel flag
//! ([`crownsmith_pipeline::Options::cancel`]) and removed when its blocking task ends (an RAII
//! guard, so a panic or an early return cannot leak an entry). The watchdog sweep, run every
//! second by the server (every half `watchdog_grace_s` when that is shorter):
//! - sets the cancel flag of every request past its deadline (the pipeline stops at its next
//!   check and the slot comes back);
//! - reports once, as an error log naming the request, each request still running
//!   `grace` after its deadline (its hard limit): a stage that does not check for cancellation;
//! - counts those stuck requests; the server turns health NOT_SERVING while every slot is stuck,
//!   so that a load balancer stops sending work to a replica that can only time out.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

struct Entry {
    request_id: String,
    deadline: Instant,
    cancel: Arc<AtomicBool>,
    reported: bool,
}

/// The registry of running work (see the module docs).
#[derive(Default)]
pub struct Watchdog {
    running: Mutex<HashMap<u64, Entry>>,
    next: AtomicU64,
}

/// Removes its request from the [`Watchdog`] on drop.
pub struct Tracked {
    watchdog: Arc<Watchdog>,
    key: u64,
}

impl Drop for Tracked {
    fn drop(&mut self) {
        self.watchdog.lock().remove(&self.key);
    }
}

/// What one sweep found.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Sweep {
    /// Requests running now.
    pub running: usize,
    /// Requests past their deadline whose cancel flag this sweep set.
    pub cancelled: usize,
    /// Requests running longer than deadline + grace (their hard limit).
    pub stuck: usize,
    /// The (log-safe) ids of requests that became stuck in this sweep.
    pub newly_stuck: Vec<String>,
}

impl Watchdog {
    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<u64, Entry>> {
        self.running.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Registers a running request; keep the guard for as long as the work runs.
    pub fn track(
        self: &Arc<Self>,
        request_id: String,
        deadline: Instant,
        cancel: Arc<AtomicBool>,
    ) -> Tracked {
        let key = self.next.fetch_add(1, Ordering::Relaxed);
        self.lock().insert(
            key,
            Entry {
                request_id,
                deadline,
                cancel,
                reported: false,
            },
        );
        Tracked {
            watchdog: Arc::clone(self),
            key,
        }
    }

    /// Requests running now.
    pub fn running(&self) -> usize {
        self.lock().len()
    }

    /// One sweep at `now` (see the module docs).
    pub fn sweep(&self, now: Instant, grace: Duration) -> Sweep {
        let mut s = Sweep::default();
        let mut map = self.lock();
        s.running = map.len();
        for e in map.values_mut() {
            if now >= e.deadline && !e.cancel.swap(true, Ordering::AcqRel) {
                s.cancelled += 1;
            }
            if now >= e.deadline + grace {
                s.stuck += 1;
                if !e.reported {
                    e.reported = true;
                    s.newly_stuck.push(e.request_id.clone());
                }
            }
        }
        s
    }

    /// Sets every running request's cancel flag (the drain timeout passed); returns how many.
    pub fn cancel_all(&self) -> usize {
        let map = self.lock();
        for e in map.values() {
            e.cancel.store(true, Ordering::Release);
        }
        map.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overdue_work_is_cancelled_then_reported_once_and_guards_account_it() {
        let w = Arc::new(Watchdog::default());
        let t0 = Instant::now();
        let grace = Duration::from_secs(5);
        let c1 = Arc::new(AtomicBool::new(false));
        let c2 = Arc::new(AtomicBool::new(false));
        let g1 = w.track("a".into(), t0 + Duration::from_secs(1), Arc::clone(&c1));
        let g2 = w.track("b".into(), t0 + Duration::from_secs(100), Arc::clone(&c2));
        assert_eq!(w.sweep(t0, grace).cancelled, 0);
        let s = w.sweep(t0 + Duration::from_secs(2), grace);
        assert_eq!((s.running, s.cancelled, s.stuck), (2, 1, 0));
        assert!(c1.load(Ordering::Acquire) && !c2.load(Ordering::Acquire));
        let s = w.sweep(t0 + Duration::from_secs(7), grace);
        assert_eq!(
            (s.cancelled, s.stuck, s.newly_stuck.clone()),
            (0, 1, vec!["a".into()])
        );
        let s = w.sweep(t0 + Duration::from_secs(8), grace);
        assert_eq!((s.stuck, s.newly_stuck.len()), (1, 0), "reported once");
        drop(g1);
        let s = w.sweep(t0 + Duration::from_secs(8), grace);
        assert_eq!((s.running, s.stuck), (1, 0));
        assert_eq!(w.cancel_all(), 1);
        assert!(c2.load(Ordering::Acquire));
        drop(g2);
        assert_eq!(w.running(), 0);
    }
}
