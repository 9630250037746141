//! The multi-timescale replay cascade (§5.3, Fig 5.1).

use super::*;

/// Multi-timescale replay (§5.3, Fig 5.1): a cascade of `nb` FIFO sub-buffers of `⌊N/nb⌋`
/// each, plus an overflow FIFO holding at most `N` minus what the cascade holds.
///
/// A new transition enters sub-buffer 0. A transition pushed out of a full sub-buffer `i`
/// moves to `i + 1` with probability `beta_mtr` (pushing out `i + 1`'s oldest in turn if it
/// is full), else to the overflow; out of the last sub-buffer, it passes beyond the cascade
/// (is discarded) with probability `beta_mtr`, else goes to the overflow. The overflow is then
/// trimmed oldest-first until the whole database holds at most `N`. Once the cascade is full
/// the overflow's limit is `N mod nb` (0 when `nb` divides `N`), so whatever leaves a
/// sub-buffer is discarded, as in the thesis.
#[derive(Debug, Clone, PartialEq)]
pub struct Mtr {
    storage: Storage,
    beta_mtr: f64,
    subs: Vec<Ring>,
    overflow: Ring,
    cascade_len: usize,
    /// Slots freed and not yet reused: at most one, since a push frees at most one slot
    /// (an overflow trim or a transition passing beyond the cascade) and then takes one.
    free: Vec<u32>,
    /// Slots `0..high_water` have been handed out at least once.
    high_water: usize,
}

impl Mtr {
    /// An empty MTR database of capacity `N = capacity` with `nb` sub-buffers and pass-on
    /// probability `beta_mtr`.
    pub fn new(dims: Dims, capacity: usize, nb: usize, beta_mtr: f64) -> Result<Self, ReplayError> {
        check_capacity(capacity, 1)?;
        Self::with_storage(Storage::new(dims, capacity), nb, beta_mtr)
    }

    pub(super) fn with_storage(
        storage: Storage,
        nb: usize,
        beta_mtr: f64,
    ) -> Result<Self, ReplayError> {
        let capacity = storage.capacity;
        check_mtr(capacity, nb, beta_mtr)?;
        let sub = capacity / nb;
        Ok(Self {
            storage,
            beta_mtr,
            subs: (0..nb).map(|_| Ring::new(sub)).collect(),
            overflow: Ring::new(capacity),
            cascade_len: 0,
            free: Vec::with_capacity(1),
            high_water: 0,
        })
    }

    /// `nb`: sub-buffers in the cascade.
    pub fn nb(&self) -> usize {
        self.subs.len()
    }

    /// `beta_mtr`: the pass-on probability.
    pub fn beta_mtr(&self) -> f64 {
        self.beta_mtr
    }

    /// `⌊N/nb⌋`: the size of each cascade sub-buffer.
    pub fn sub_buffer_capacity(&self) -> usize {
        self.subs[0].cap()
    }

    /// A view of cascade sub-buffer `i` (0-based: sub-buffer 0 takes new transitions).
    ///
    /// # Panics
    /// If `i >= nb`.
    pub fn sub_buffer(&self, i: usize) -> SubBuffer<'_> {
        SubBuffer {
            ring: &self.subs[i],
        }
    }

    /// A view of the overflow buffer.
    pub fn overflow(&self) -> SubBuffer<'_> {
        SubBuffer {
            ring: &self.overflow,
        }
    }

    /// `|D_cascade|`: transitions in the cascade (overflow excluded), as in eq. 5.12.
    pub fn cascade_len(&self) -> usize {
        self.cascade_len
    }

    /// Whether every sub-buffer is full (after about [`expected_fill_insertions`] insertions).
    pub fn cascade_is_full(&self) -> bool {
        self.subs.iter().all(Ring::is_full)
    }

    /// Draw `batch_size` transitions uniformly, with replacement, from cascade sub-buffer `i`
    /// alone: the per-sub-buffer batches of the IRM penalty (eq. 5.12–5.13), each weighted
    /// there by `|D_i| / |D_cascade|`.
    ///
    /// # Panics
    /// If `i >= nb`, or the sub-buffer is empty and `batch_size > 0`.
    pub fn sample_from(&self, i: usize, batch_size: usize, rng: &mut Rng, out: &mut Batch) {
        let ring = &self.subs[i];
        assert!(
            batch_size == 0 || ring.len > 0,
            "cannot sample empty sub-buffer {i}"
        );
        out.slots.clear();
        ring.draw(batch_size, rng, &mut out.slots);
        self.storage.gather(out);
    }

    pub(super) fn take_slot(&mut self) -> u32 {
        if let Some(s) = self.free.pop() {
            return s;
        }
        let s = self.high_water as u32;
        self.high_water += 1;
        s
    }
}

impl ReplayBuffer for Mtr {
    fn kind(&self) -> ReplayKind {
        ReplayKind::Mtr
    }

    fn storage(&self) -> &Storage {
        &self.storage
    }

    fn len(&self) -> usize {
        self.cascade_len + self.overflow.len
    }

    fn push(&mut self, t: &Transition<'_>, rng: &mut Rng) {
        self.storage.check(t);
        let step = self.storage.next_step();
        let nb = self.subs.len();
        // Make room in sub-buffer 0, then let what was pushed out travel down the cascade.
        let mut carry = if self.subs[0].is_full() {
            self.cascade_len -= 1;
            self.subs[0].pop_front()
        } else {
            None
        };
        let mut i = 0;
        while let Some(slot) = carry {
            carry = None;
            if rng.random_bool(self.beta_mtr) {
                if i + 1 == nb {
                    self.free.push(slot); // beyond the last sub-buffer: forgotten
                } else {
                    i += 1;
                    let next = &mut self.subs[i];
                    if next.is_full() {
                        carry = next.pop_front();
                    } else {
                        self.cascade_len += 1;
                    }
                    next.push_back(slot);
                }
            } else {
                self.overflow.push_back(slot);
            }
        }
        // The overflow's limit is N minus the cascade (counting the new transition).
        let limit = self.storage.capacity - (self.cascade_len + 1);
        while self.overflow.len > limit {
            let old = self.overflow.pop_front().expect("overflow is non-empty");
            self.free.push(old);
        }
        let slot = self.take_slot();
        self.storage.write(slot, t, step);
        self.subs[0].push_back(slot);
        self.cascade_len += 1;
    }

    fn sample(&self, batch_size: usize, rng: &mut Rng, out: &mut Batch) {
        assert!(
            batch_size == 0 || !self.is_empty(),
            "cannot sample an empty buffer"
        );
        out.slots.clear();
        if batch_size > 0 {
            let rings = || self.subs.iter().chain(std::iter::once(&self.overflow));
            let slots = &mut out.slots;
            allocate(
                rings().map(|r| r.len),
                self.len(),
                batch_size,
                rng,
                |part, n, rng| {
                    let ring = if part < self.subs.len() {
                        &self.subs[part]
                    } else {
                        &self.overflow
                    };
                    ring.draw(n, rng, slots);
                },
            );
        }
        self.storage.gather(out);
    }

    fn occupancy(&self) -> Vec<usize> {
        self.subs
            .iter()
            .chain(std::iter::once(&self.overflow))
            .map(|r| r.len)
            .collect()
    }

    fn occupancy_labels(&self) -> Vec<String> {
        (0..self.subs.len())
            .map(|i| format!("sub_{i}"))
            .chain(std::iter::once("overflow".to_string()))
            .collect()
    }

    fn for_each_slot(&self, f: &mut dyn FnMut(u32)) {
        for r in self.subs.iter().chain(std::iter::once(&self.overflow)) {
            r.iter().for_each(&mut *f);
        }
    }

    fn heap_bytes(&self) -> usize {
        self.storage.heap_bytes()
            + self.subs.capacity() * std::mem::size_of::<Ring>()
            + self
                .subs
                .iter()
                .map(|r| r.buf.capacity() * 4)
                .sum::<usize>()
            + self.overflow.buf.capacity() * 4
            + self.free.capacity() * 4
    }

    fn to_parts(&self) -> ReplayParts {
        let rings = || self.subs.iter().chain(std::iter::once(&self.overflow));
        let mut slots: Vec<u32> = rings().flat_map(Ring::iter).collect();
        slots.extend_from_slice(&self.free);
        let state = PartsState::Mtr {
            nb: self.subs.len(),
            beta_mtr: self.beta_mtr,
            ring_lens: rings().map(|r| r.len).collect(),
            high_water: self.high_water,
        };
        ReplayParts::parts_of(&self.storage, state, Vec::new(), slots)
    }

    fn from_parts(mut parts: ReplayParts) -> Result<Self, ReplayError> {
        let PartsState::Mtr {
            nb,
            beta_mtr,
            ref ring_lens,
            high_water,
        } = parts.state
        else {
            return Err(parts.wrong_kind(ReplayKind::Mtr));
        };
        let ring_lens = ring_lens.clone();
        let storage = parts.take_storage(1)?;
        let n = storage.capacity;
        let mut mtr = Self::with_storage(storage, nb, beta_mtr)?;
        let bad = |m: String| Err(ReplayError::Parts(m));
        if ring_lens.len() != nb + 1 {
            return bad(format!("{} ring lengths for nb = {nb}", ring_lens.len()));
        }
        let held: usize = ring_lens.iter().sum();
        if held > n || high_water > n || parts.slots.len() < held {
            return bad(format!(
                "{held} transitions held, {} slots listed, high water {high_water}, capacity {n}",
                parts.slots.len()
            ));
        }
        // Every listed slot (held or free) is below the high water mark and listed once,
        // and every slot below the mark is listed.
        let mut seen = vec![false; high_water];
        for &s in &parts.slots {
            let s = s as usize;
            if s >= high_water || std::mem::replace(&mut seen[s], true) {
                return bad(format!(
                    "slot {s} listed twice or above high water {high_water}"
                ));
            }
        }
        if parts.slots.len() != high_water {
            return bad(format!(
                "{} slots listed, high water {high_water}",
                parts.slots.len()
            ));
        }
        let mut at = 0;
        for (i, &len) in ring_lens.iter().enumerate() {
            let cap = if i < nb { mtr.subs[i].cap() } else { n };
            if len > cap {
                return bad(format!("ring {i} holds {len}, capacity {cap}"));
            }
            let ring = Ring::from_items(cap, &parts.slots[at..at + len]);
            at += len;
            if i < nb {
                mtr.subs[i] = ring;
            } else {
                mtr.overflow = ring;
            }
        }
        mtr.cascade_len = ring_lens[..nb].iter().sum();
        mtr.free.extend_from_slice(&parts.slots[at..]);
        mtr.high_water = high_water;
        Ok(mtr)
    }
}
