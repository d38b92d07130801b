//! A preallocated single-producer single-consumer ring of fixed-size
//! slots. [`channel`] makes the only [`Producer`] and the only
//! [`Consumer`] of a ring: neither is `Clone` nor `Sync`, and both push
//! and pop take `&mut self`, so the type system enforces one producer and
//! one consumer (each may move to its own thread). Pushing and popping are
//! atomics and a copy: no allocation, lock, system call or blocking.

use std::cell::{Cell, UnsafeCell};
use std::marker::PhantomData;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

struct Ring {
    slots: Box<[UnsafeCell<u8>]>,
    slot_len: usize,
    capacity: usize,
    head: AtomicUsize, // next slot the producer writes (monotonic)
    tail: AtomicUsize, // next slot the consumer reads (monotonic)
}

// SAFETY: the one producer writes only slot `head` while `head - tail <
// capacity`, and publishes it by advancing `head` (Release); the one
// consumer reads only slots in [tail, head) (Acquire) and releases them by
// advancing `tail` (Release). Uniqueness of each side is guaranteed by
// `channel` (one of each, neither Clone) and `&mut self` on push/pop.
unsafe impl Sync for Ring {}
// SAFETY: the slots are plain bytes; see above for the access rules.
unsafe impl Send for Ring {}

impl Ring {
    fn slot(&self, i: usize) -> *mut u8 {
        let at = (i % self.capacity) * self.slot_len;
        // SAFETY: `at + slot_len <= slots.len()`; the pointer is derived
        // from the whole slice, so it may cover the whole slot.
        unsafe { UnsafeCell::raw_get(self.slots.as_ptr().add(at)) }
    }
}

/// Marker making a type `!Sync` (but `Send`).
type NotSync = PhantomData<Cell<()>>;

/// The producing side: the only one of its ring.
pub struct Producer {
    ring: Arc<Ring>,
    _not_sync: NotSync,
}

/// The consuming side: the only one of its ring.
pub struct Consumer {
    ring: Arc<Ring>,
    _not_sync: NotSync,
}

/// A ring of `capacity` slots of `slot_len` bytes (allocated here, once),
/// and its one producer and one consumer.
///
/// # Panics
/// When `capacity` or `slot_len` is zero or their product overflows
/// (construction-time programming errors; the recorder checks first).
pub fn channel(slot_len: usize, capacity: usize) -> (Producer, Consumer) {
    assert!(slot_len > 0 && capacity > 0, "empty ring");
    let bytes = slot_len.checked_mul(capacity).expect("ring size overflows");
    let ring = Arc::new(Ring {
        slots: (0..bytes).map(|_| UnsafeCell::new(0)).collect(),
        slot_len,
        capacity,
        head: AtomicUsize::new(0),
        tail: AtomicUsize::new(0),
    });
    (
        Producer {
            ring: ring.clone(),
            _not_sync: PhantomData,
        },
        Consumer {
            ring,
            _not_sync: PhantomData,
        },
    )
}

impl Producer {
    /// Bytes per slot.
    pub fn slot_len(&self) -> usize {
        self.ring.slot_len
    }

    /// Fills the next free slot with `fill` and publishes it; false (and
    /// `fill` not called) when the ring is full.
    pub fn push(&mut self, fill: impl FnOnce(&mut [u8])) -> bool {
        let r = &self.ring;
        let head = r.head.load(Ordering::Relaxed);
        let tail = r.tail.load(Ordering::Acquire);
        if head.wrapping_sub(tail) >= r.capacity {
            return false;
        }
        // SAFETY: slot `head` is free (head - tail < capacity), the consumer
        // does not read it until `head` is published below, and `&mut self`
        // on the only producer excludes any other writer (even re-entrant).
        let slot = unsafe { std::slice::from_raw_parts_mut(r.slot(head), r.slot_len) };
        fill(slot);
        r.head.store(head.wrapping_add(1), Ordering::Release);
        true
    }
}

impl Consumer {
    /// Bytes per slot.
    pub fn slot_len(&self) -> usize {
        self.ring.slot_len
    }

    /// Copies the oldest published slot into `buf` (`slot_len` bytes) and
    /// frees it; false when the ring is empty.
    pub fn pop(&mut self, buf: &mut [u8]) -> bool {
        let r = &self.ring;
        let head = r.head.load(Ordering::Acquire);
        let tail = r.tail.load(Ordering::Relaxed);
        if tail == head {
            return false;
        }
        let n = r.slot_len.min(buf.len());
        // SAFETY: slot `tail` was published (head > tail) and is not reused
        // until `tail` is advanced below.
        unsafe { std::ptr::copy_nonoverlapping(r.slot(tail), buf.as_mut_ptr(), n) };
        r.tail.store(tail.wrapping_add(1), Ordering::Release);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fifo_full_and_empty() {
        let (mut p, mut c) = channel(4, 3);
        let mut buf = [0u8; 4];
        assert!(!c.pop(&mut buf));
        for i in 0..3u8 {
            assert!(p.push(|s| s.fill(i)));
        }
        assert!(!p.push(|_| panic!("not called when full")));
        for i in 0..3u8 {
            assert!(c.pop(&mut buf));
            assert_eq!(buf, [i; 4]);
        }
        assert!(!c.pop(&mut buf));
    }

    #[test]
    fn across_threads_in_order() {
        let (mut p, mut c) = channel(8, 16);
        let t = std::thread::spawn(move || {
            let mut next = 0u64;
            let mut buf = [0u8; 8];
            while next < 10_000 {
                if c.pop(&mut buf) {
                    assert_eq!(u64::from_le_bytes(buf), next);
                    next += 1;
                }
            }
        });
        let mut i = 0u64;
        while i < 10_000 {
            if p.push(|s| s.copy_from_slice(&i.to_le_bytes())) {
                i += 1;
            }
        }
        t.join().unwrap();
    }
}
