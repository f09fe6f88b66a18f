//! The queue between a subscription's receive path and its consumer.
//!
//! Bounded, and on overflow it drops the *oldest* message (counted): a slow consumer of a
//! control stream must see the newest command, never a backlog. Capacity 1 is "latest value".
//! Consumers may wait asynchronously (services) or block (real-time device threads).

use std::collections::VecDeque;
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::Notify;

#[derive(Debug)]
pub struct DropOldestQueue<T> {
    capacity: usize,
    items: Mutex<VecDeque<T>>,
    async_wakeup: Notify,
    sync_wakeup: Condvar,
}

impl<T> DropOldestQueue<T> {
    #[must_use]
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        Self {
            capacity,
            items: Mutex::new(VecDeque::with_capacity(capacity)),
            async_wakeup: Notify::new(),
            sync_wakeup: Condvar::new(),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, VecDeque<T>> {
        self.items.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Adds an item; returns `true` if the oldest one had to be dropped to make room.
    pub fn push(&self, item: T) -> bool {
        let dropped = {
            let mut q = self.lock();
            let dropped = if q.len() >= self.capacity { q.pop_front().is_some() } else { false };
            q.push_back(item);
            dropped
        };
        self.async_wakeup.notify_one();
        self.sync_wakeup.notify_one();
        dropped
    }

    #[must_use]
    pub fn try_pop(&self) -> Option<T> {
        self.lock().pop_front()
    }

    /// Takes the newest item and discards any older ones.
    #[must_use]
    pub fn pop_latest(&self) -> Option<T> {
        let mut q = self.lock();
        let last = q.pop_back();
        q.clear();
        last
    }

    #[must_use]
    pub fn len(&self) -> usize {
        self.lock().len()
    }

    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Waits for an item (async). Cancel-safe: dropping the future loses nothing.
    pub async fn pop(&self) -> T {
        loop {
            let notified = self.async_wakeup.notified();
            if let Some(item) = self.try_pop() {
                return item;
            }
            notified.await;
        }
    }

    /// Blocks the calling thread up to `timeout` for an item.
    pub fn pop_blocking(&self, timeout: Duration) -> Option<T> {
        let deadline = Instant::now() + timeout;
        let mut q = self.lock();
        loop {
            if let Some(item) = q.pop_front() {
                return Some(item);
            }
            let now = Instant::now();
            if now >= deadline {
                return None;
            }
            q = match self.sync_wakeup.wait_timeout(q, deadline - now) {
                Ok((guard, _)) => guard,
                Err(p) => p.into_inner().0,
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn drops_oldest_when_full() {
        let q = DropOldestQueue::new(2);
        assert!(!q.push(1));
        assert!(!q.push(2));
        assert!(q.push(3));
        assert_eq!(q.try_pop(), Some(2));
        assert_eq!(q.try_pop(), Some(3));
        assert_eq!(q.try_pop(), None);
        q.push(4);
        q.push(5);
        assert_eq!(q.pop_latest(), Some(5));
        assert!(q.is_empty());
    }

    #[test]
    fn blocking_pop_wakes_and_times_out() {
        let q = Arc::new(DropOldestQueue::new(4));
        assert_eq!(q.pop_blocking(Duration::from_millis(1)), None);
        let q2 = Arc::clone(&q);
        let t = std::thread::spawn(move || q2.pop_blocking(Duration::from_secs(30)));
        q.push(9);
        assert_eq!(t.join().expect("thread"), Some(9));
    }

    #[tokio::test]
    async fn async_pop_wakes() {
        let q = Arc::new(DropOldestQueue::new(4));
        let q2 = Arc::clone(&q);
        let h = tokio::spawn(async move { q2.pop().await });
        tokio::task::yield_now().await;
        q.push(7);
        let got = tokio::time::timeout(Duration::from_secs(30), h).await.expect("in time").expect("task");
        assert_eq!(got, 7);
    }
}
