//! Bounded concurrency with a bounded queue: at most `max_concurrent` requests run, at most
//! `max_queue` wait; one more is refused at once (RESOURCE_EXHAUSTED) instead of piling up.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tokio::time::Instant;

use crate::metrics::Metrics;

/// Why a request was not admitted.
#[derive(Debug, PartialEq, Eq)]
pub enum Refused {
    /// `max_concurrent` are running and `max_queue` are waiting.
    Full {
        /// Running.
        running: usize,
        /// Waiting.
        queued: usize,
    },
    /// The deadline passed while waiting.
    Deadline,
}

/// The admission controller.
pub struct Admission {
    slots: Arc<Semaphore>,
    waiting: AtomicUsize,
    max_concurrent: usize,
    max_queue: usize,
    metrics: Metrics,
}

/// A running slot; released on drop.
pub struct Slot {
    _permit: OwnedSemaphorePermit,
    metrics: Metrics,
}

impl Drop for Slot {
    fn drop(&mut self) {
        self.metrics.in_flight.dec();
    }
}

/// A reserved queue place; given back on drop (also when the waiting future is dropped).
struct QueuePlace<'a> {
    admission: &'a Admission,
}

impl<'a> QueuePlace<'a> {
    /// Wraps a place already counted in `waiting`.
    fn new(admission: &'a Admission) -> Self {
        admission.metrics.queue_depth.inc();
        QueuePlace { admission }
    }
}

impl Drop for QueuePlace<'_> {
    fn drop(&mut self) {
        self.admission.waiting.fetch_sub(1, Ordering::AcqRel);
        self.admission.metrics.queue_depth.dec();
    }
}

impl Admission {
    /// Requests waiting for a slot now.
    pub fn queued(&self) -> usize {
        self.waiting.load(Ordering::Acquire)
    }

    /// Slots taken now (running requests, including any stuck past their deadline).
    pub fn running(&self) -> usize {
        self.max_concurrent - self.slots.available_permits()
    }

    /// The number of slots.
    pub fn capacity(&self) -> usize {
        self.max_concurrent
    }

    /// `max_concurrent` ≥ 1 slots, `max_queue` waiting places.
    pub fn new(max_concurrent: usize, max_queue: usize, metrics: Metrics) -> Admission {
        Admission {
            slots: Arc::new(Semaphore::new(max_concurrent.max(1))),
            waiting: AtomicUsize::new(0),
            max_concurrent: max_concurrent.max(1),
            max_queue,
            metrics,
        }
    }

    /// Takes a slot, waiting up to `deadline` in the queue when all are busy.
    pub async fn acquire(&self, deadline: Instant) -> Result<Slot, Refused> {
        let slot = |p| {
            self.metrics.in_flight.inc();
            Slot {
                _permit: p,
                metrics: self.metrics.clone(),
            }
        };
        if let Ok(p) = Arc::clone(&self.slots).try_acquire_owned() {
            return Ok(slot(p));
        }
        // Reserve a queue place atomically.
        let mut cur = self.waiting.load(Ordering::Acquire);
        loop {
            if cur >= self.max_queue {
                return Err(Refused::Full {
                    running: self.max_concurrent,
                    queued: cur,
                });
            }
            match self
                .waiting
                .compare_exchange(cur, cur + 1, Ordering::AcqRel, Ordering::Acquire)
            {
                Ok(_) => break,
                Err(now) => cur = now,
            }
        }
        // The place is given back by a guard: tonic drops this future when the client's
        // deadline passes or it cancels, and code after the `.await` would then never run.
        let _place = QueuePlace::new(self);
        let r = tokio::time::timeout_at(deadline, Arc::clone(&self.slots).acquire_owned()).await;
        match r {
            Ok(Ok(p)) => Ok(slot(p)),
            Ok(Err(_)) | Err(_) => Err(Refused::Deadline),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[tokio::test]
    async fn one_past_the_queue_is_refused_and_a_freed_slot_admits() {
        let a = Arc::new(Admission::new(1, 1, Metrics::new().expect("metrics")));
        let far = Instant::now() + Duration::from_secs(10);
        let s1 = a.acquire(far).await.expect("first runs");
        let a2 = Arc::clone(&a);
        let waiter = tokio::spawn(async move { a2.acquire(far).await.map(|_| ()) });
        tokio::time::sleep(Duration::from_millis(50)).await;
        assert_eq!(
            a.acquire(far).await.err(),
            Some(Refused::Full {
                running: 1,
                queued: 1
            })
        );
        drop(s1);
        assert_eq!(waiter.await.expect("join"), Ok(()));
    }

    #[tokio::test]
    async fn queue_places_come_back_when_waiters_are_cancelled() {
        // tonic drops a handler's future when the client's deadline passes or the client
        // cancels: a request waiting in the queue then never returns from `acquire`.
        let a = Arc::new(Admission::new(1, 4, Metrics::new().expect("metrics")));
        let far = Instant::now() + Duration::from_secs(30);
        let held = a.acquire(far).await.expect("first runs");
        for _round in 0..3 {
            let mut waiters = Vec::new();
            for _ in 0..4 {
                let a2 = Arc::clone(&a);
                waiters.push(tokio::spawn(
                    async move { a2.acquire(far).await.map(|_| ()) },
                ));
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
            assert_eq!(a.queued(), 4, "all four wait");
            for w in &waiters {
                w.abort();
            }
            for w in waiters {
                let _ = w.await;
            }
            assert_eq!(a.queued(), 0, "cancelled waiters give their places back");
        }
        drop(held);
        assert_eq!(a.running(), 0);
        let s = a.acquire(far).await.expect("a slot after the cancels");
        assert_eq!(a.running(), 1);
        drop(s);
        assert_eq!(a.running(), 0);
    }

    #[tokio::test]
    async fn deadline_while_queued() {
        let a = Admission::new(1, 4, Metrics::new().expect("metrics"));
        let _s = a
            .acquire(Instant::now() + Duration::from_secs(1))
            .await
            .expect("slot");
        let r = a.acquire(Instant::now() + Duration::from_millis(20)).await;
        assert_eq!(r.err(), Some(Refused::Deadline));
    }
}
