//! Index structures over the slab, shared by the buffers: FIFO slots, the reservoir's priority
//! heap, rings of slot indices (MTR's sub-buffers and overflow) and systematic allocation.

use super::*;

/// Systematic allocation of `batch` draws over parts of sizes `lens` (total `total > 0`):
/// calls `draw(part, count)` for every part, counts summing to `batch`, each `⌊q⌋` or `⌈q⌉`
/// of its quota `q = batch·len/total`, with expectation exactly `q`.
pub(super) fn allocate(
    lens: impl Iterator<Item = usize>,
    total: usize,
    batch: usize,
    rng: &mut Rng,
    mut draw: impl FnMut(usize, usize, &mut Rng),
) {
    let offset = rng.random_range(0..total as u64) as u128;
    let (b, t) = (batch as u128, total as u128);
    let (mut cum, mut prev) = (0u128, 0u128);
    for (i, len) in lens.enumerate() {
        cum += len as u128;
        let upto = (b * cum + offset) / t;
        let n = (upto - prev) as usize;
        prev = upto;
        if n > 0 {
            draw(i, n, rng);
        }
    }
    debug_assert_eq!(prev, b);
}

/// A uniform index in `0..n` (`n > 0`).
#[inline]
pub(super) fn uniform_index(rng: &mut Rng, n: usize) -> usize {
    rng.random_range(0..n as u64) as usize
}

/// A FIFO whose positions are slots `base..base + cap` themselves (no index array).
#[derive(Debug, Clone, PartialEq)]
pub(super) struct FifoSlots {
    pub(super) base: u32,
    pub(super) cap: usize,
    /// The position the next transition is written to.
    pub(super) next: usize,
    pub(super) len: usize,
}

impl FifoSlots {
    pub(super) fn new(base: u32, cap: usize) -> Self {
        Self {
            base,
            cap,
            next: 0,
            len: 0,
        }
    }

    /// The slot for a new transition (overwriting the oldest when full).
    pub(super) fn push(&mut self) -> u32 {
        let slot = self.base + self.next as u32;
        self.next = if self.next + 1 == self.cap {
            0
        } else {
            self.next + 1
        };
        self.len = (self.len + 1).min(self.cap);
        slot
    }

    /// The `j`-th filled slot (any order: filled slots are always `base..base + len`).
    pub(super) fn slot(&self, j: usize) -> u32 {
        self.base + j as u32
    }

    /// The `j`-th oldest filled slot (`j < len`).
    pub(super) fn oldest(&self, j: usize) -> u32 {
        self.base + ((self.next + self.cap - self.len + j) % self.cap) as u32
    }

    pub(super) fn restore(
        base: u32,
        cap: usize,
        next: usize,
        len: usize,
    ) -> Result<Self, ReplayError> {
        let ok = len <= cap && next < cap.max(1) && (len == cap || next == len);
        if !ok {
            return Err(ReplayError::Parts(format!(
                "FIFO position {next} and length {len} do not fit capacity {cap}"
            )));
        }
        Ok(Self {
            base,
            cap,
            next,
            len,
        })
    }
}

/// The reservoir's binary min-heap over slots `base..base + cap`: each key is a transition's
/// random priority (high 32 bits) and its slot (low 32 bits), so keys are distinct and the
/// heap's minimum is the lowest priority.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct PriorityHeap {
    pub(super) base: u32,
    pub(super) cap: usize,
    pub(super) keys: Vec<u64>,
}

impl PriorityHeap {
    pub(super) fn new(base: u32, cap: usize) -> Self {
        Self {
            base,
            cap,
            keys: Vec::with_capacity(cap),
        }
    }

    pub(super) fn len(&self) -> usize {
        self.keys.len()
    }

    /// Give a new transition a uniform random priority; the slot to write it to, or `None`
    /// if the heap is full and the new priority is below its minimum (the transition is
    /// discarded). When full, the lowest-priority transition leaves and its slot is reused.
    pub(super) fn insert(&mut self, rng: &mut Rng) -> Option<u32> {
        let priority = rng.random::<u32>() as u64;
        if self.keys.len() < self.cap {
            let slot = self.base + self.keys.len() as u32;
            self.keys.push(priority << 32 | slot as u64);
            sift_up(&mut self.keys);
            return Some(slot);
        }
        let min = self.keys[0];
        if priority < min >> 32 {
            return None;
        }
        let slot = min as u32;
        self.keys[0] = priority << 32 | slot as u64;
        sift_down(&mut self.keys);
        Some(slot)
    }

    /// The `j`-th filled slot (filled slots are always `base..base + len`).
    pub(super) fn slot(&self, j: usize) -> u32 {
        self.base + j as u32
    }

    pub(super) fn restore(base: u32, cap: usize, keys: Vec<u64>) -> Result<Self, ReplayError> {
        let n = keys.len();
        if n > cap {
            return Err(ReplayError::Parts(format!(
                "reservoir holds {n} keys, capacity {cap}"
            )));
        }
        let mut seen = vec![false; n];
        for (i, &k) in keys.iter().enumerate() {
            let j = (k as u32).wrapping_sub(base) as usize;
            if j >= n || std::mem::replace(&mut seen[j], true) {
                return Err(ReplayError::Parts(format!(
                    "reservoir key {i} names slot {} outside {base}..{} or twice",
                    k as u32,
                    base as usize + n
                )));
            }
            if i > 0 && keys[(i - 1) / 2] > k {
                return Err(ReplayError::Parts(format!(
                    "reservoir keys break the heap order at {i}"
                )));
            }
        }
        let mut heap = Self::new(base, cap);
        heap.keys.extend_from_slice(&keys);
        Ok(heap)
    }
}

/// Restore the heap order after appending the last key.
pub(super) fn sift_up(keys: &mut [u64]) {
    let mut i = keys.len() - 1;
    let x = keys[i];
    while i > 0 {
        let parent = (i - 1) / 2;
        if keys[parent] <= x {
            break;
        }
        keys[i] = keys[parent];
        i = parent;
    }
    keys[i] = x;
}

/// Restore the heap order after raising the root key.
pub(super) fn sift_down(keys: &mut [u64]) {
    let n = keys.len();
    let x = keys[0];
    let mut i = 0;
    loop {
        let mut c = 2 * i + 1;
        if c >= n {
            break;
        }
        if c + 1 < n && keys[c + 1] < keys[c] {
            c += 1;
        }
        if keys[c] >= x {
            break;
        }
        keys[i] = keys[c];
        i = c;
    }
    keys[i] = x;
}

/// A FIFO of slot indices (MTR sub-buffers and overflow). Two rings are equal when they
/// hold the same slots in the same order, wherever their heads are.
#[derive(Debug, Clone)]
pub(super) struct Ring {
    pub(super) buf: Vec<u32>,
    pub(super) head: usize,
    pub(super) len: usize,
}

impl Ring {
    pub(super) fn new(cap: usize) -> Self {
        Self {
            buf: vec![0; cap],
            head: 0,
            len: 0,
        }
    }

    pub(super) fn cap(&self) -> usize {
        self.buf.len()
    }

    pub(super) fn is_full(&self) -> bool {
        self.len == self.buf.len()
    }

    #[inline]
    pub(super) fn wrap(&self, i: usize) -> usize {
        if i >= self.buf.len() {
            i - self.buf.len()
        } else {
            i
        }
    }

    pub(super) fn push_back(&mut self, slot: u32) {
        debug_assert!(!self.is_full());
        let at = self.wrap(self.head + self.len);
        self.buf[at] = slot;
        self.len += 1;
    }

    pub(super) fn pop_front(&mut self) -> Option<u32> {
        if self.len == 0 {
            return None;
        }
        let slot = self.buf[self.head];
        self.head = self.wrap(self.head + 1);
        self.len -= 1;
        Some(slot)
    }

    /// The `j`-th oldest slot.
    #[inline]
    pub(super) fn get(&self, j: usize) -> u32 {
        self.buf[self.wrap(self.head + j)]
    }

    pub(super) fn iter(&self) -> impl Iterator<Item = u32> + '_ {
        (0..self.len).map(|j| self.get(j))
    }

    /// Append the slots of `n` uniform draws (with replacement) to `slots`: first the
    /// positions, then, in a separate tight loop, the slot indices at those positions, so
    /// that the (mostly missing) index loads overlap instead of waiting on the generator.
    pub(super) fn draw(&self, n: usize, rng: &mut Rng, slots: &mut Vec<u32>) {
        let start = slots.len();
        slots.extend((0..n).map(|_| self.wrap(self.head + uniform_index(rng, self.len)) as u32));
        for s in &mut slots[start..] {
            *s = self.buf[*s as usize];
        }
    }

    pub(super) fn from_items(cap: usize, items: &[u32]) -> Self {
        let mut r = Self::new(cap);
        r.buf[..items.len()].copy_from_slice(items);
        r.len = items.len();
        r
    }
}

impl PartialEq for Ring {
    fn eq(&self, other: &Self) -> bool {
        self.cap() == other.cap() && self.len == other.len && self.iter().eq(other.iter())
    }
}

/// A read-only view of one MTR sub-buffer (or the overflow): its slots, oldest first.
#[derive(Debug, Clone, Copy)]
pub struct SubBuffer<'a> {
    pub(super) ring: &'a Ring,
}

impl<'a> SubBuffer<'a> {
    /// Transitions held.
    pub fn len(&self) -> usize {
        self.ring.len
    }

    /// Whether it holds nothing.
    pub fn is_empty(&self) -> bool {
        self.ring.len == 0
    }

    /// The most it can hold (`⌊N/nb⌋` for a cascade sub-buffer, `N` for the overflow, whose
    /// actual limit is `N` minus what the cascade holds).
    pub fn capacity(&self) -> usize {
        self.ring.cap()
    }

    /// The slot of the `j`-th oldest transition.
    ///
    /// # Panics
    /// If `j >= len()`.
    pub fn slot(&self, j: usize) -> u32 {
        assert!(j < self.ring.len, "index {j} beyond {}", self.ring.len);
        self.ring.get(j)
    }

    /// The slots, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = u32> + use<'a> {
        let ring = self.ring;
        (0..ring.len).map(move |j| ring.get(j))
    }
}
