//! A blocking pool of exclusive resources (ONNX Runtime sessions: `run` takes `&mut self`).

use std::ops::{Deref, DerefMut};
use std::sync::{Condvar, Mutex};

/// A fixed set of `T`s handed out one caller at a time.
pub(crate) struct Pool<T> {
    free: Mutex<Vec<T>>,
    available: Condvar,
    size: usize,
}

impl<T> Pool<T> {
    pub(crate) fn new(items: Vec<T>) -> Self {
        let size = items.len();
        Pool {
            free: Mutex::new(items),
            available: Condvar::new(),
            size,
        }
    }

    pub(crate) fn len(&self) -> usize {
        self.size
    }

    /// Blocks until an item is free.
    pub(crate) fn acquire(&self) -> PoolGuard<'_, T> {
        let mut free = self.free.lock().unwrap_or_else(|p| p.into_inner());
        loop {
            if let Some(item) = free.pop() {
                return PoolGuard {
                    pool: self,
                    item: Some(item),
                };
            }
            free = self.available.wait(free).unwrap_or_else(|p| p.into_inner());
        }
    }
}

/// An item on loan; returned to the pool on drop.
pub(crate) struct PoolGuard<'a, T> {
    pool: &'a Pool<T>,
    item: Option<T>,
}

impl<T> Deref for PoolGuard<'_, T> {
    type Target = T;
    fn deref(&self) -> &T {
        // Invariant: `item` is Some until drop.
        self.item
            .as_ref()
            .expect("pool guard holds its item until drop")
    }
}

impl<T> DerefMut for PoolGuard<'_, T> {
    fn deref_mut(&mut self) -> &mut T {
        self.item
            .as_mut()
            .expect("pool guard holds its item until drop")
    }
}

impl<T> Drop for PoolGuard<'_, T> {
    fn drop(&mut self) {
        if let Some(item) = self.item.take() {
            let mut free = self.pool.free.lock().unwrap_or_else(|p| p.into_inner());
            free.push(item);
            self.pool.available.notify_one();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn items_are_exclusive_and_returned() {
        let pool = Arc::new(Pool::new(vec![0u32, 0u32]));
        let hs: Vec<_> = (0..8)
            .map(|_| {
                let p = Arc::clone(&pool);
                std::thread::spawn(move || {
                    for _ in 0..100 {
                        let mut g = p.acquire();
                        *g += 1;
                    }
                })
            })
            .collect();
        for h in hs {
            h.join().expect("thread");
        }
        let free = pool.free.lock().expect("lock");
        assert_eq!(free.len(), 2);
        assert_eq!(free.iter().sum::<u32>(), 800);
    }
}
