//! The half-reservoir-half-FIFO baseline (§5.4).

use super::*;

/// The half-reservoir-half-FIFO baseline (§5.4): a FIFO of `⌊N/2⌋` and a reservoir of
/// `⌈N/2⌉`; each new transition goes to one of them with probability ½.
#[derive(Debug, Clone, PartialEq)]
pub struct HalfReservoirFifo {
    storage: Storage,
    fifo: FifoSlots,
    reservoir: PriorityHeap,
}

impl HalfReservoirFifo {
    /// An empty buffer of total capacity `N = capacity` (at least 2).
    pub fn new(dims: Dims, capacity: usize) -> Result<Self, ReplayError> {
        check_capacity(capacity, 2)?;
        let half = capacity / 2;
        Ok(Self {
            storage: Storage::new(dims, capacity),
            fifo: FifoSlots::new(0, half),
            reservoir: PriorityHeap::new(half as u32, capacity - half),
        })
    }

    /// Transitions in the FIFO half.
    pub fn fifo_len(&self) -> usize {
        self.fifo.len
    }

    /// Transitions in the reservoir half.
    pub fn reservoir_len(&self) -> usize {
        self.reservoir.len()
    }
}

impl ReplayBuffer for HalfReservoirFifo {
    fn kind(&self) -> ReplayKind {
        ReplayKind::HalfReservoirFifo
    }

    fn storage(&self) -> &Storage {
        &self.storage
    }

    fn len(&self) -> usize {
        self.fifo.len + self.reservoir.len()
    }

    fn push(&mut self, t: &Transition<'_>, rng: &mut Rng) {
        self.storage.check(t);
        let step = self.storage.next_step();
        let slot = if rng.random_bool(0.5) {
            Some(self.fifo.push())
        } else {
            self.reservoir.insert(rng)
        };
        if let Some(slot) = slot {
            self.storage.write(slot, t, step);
        }
    }

    fn sample(&self, batch_size: usize, rng: &mut Rng, out: &mut Batch) {
        assert!(
            batch_size == 0 || !self.is_empty(),
            "cannot sample an empty buffer"
        );
        out.slots.clear();
        if batch_size > 0 {
            let lens = [self.fifo.len, self.reservoir.len()];
            let slots = &mut out.slots;
            allocate(
                lens.into_iter(),
                self.len(),
                batch_size,
                rng,
                |part, n, rng| {
                    for _ in 0..n {
                        let j = uniform_index(rng, lens[part]);
                        slots.push(if part == 0 {
                            self.fifo.slot(j)
                        } else {
                            self.reservoir.slot(j)
                        });
                    }
                },
            );
        }
        self.storage.gather(out);
    }

    fn occupancy(&self) -> Vec<usize> {
        vec![self.fifo.len, self.reservoir.len()]
    }

    fn occupancy_labels(&self) -> Vec<String> {
        vec!["fifo".into(), "reservoir".into()]
    }

    fn for_each_slot(&self, f: &mut dyn FnMut(u32)) {
        (0..self.fifo.len).for_each(|j| f(self.fifo.slot(j)));
        (0..self.reservoir.len()).for_each(|j| f(self.reservoir.slot(j)));
    }

    fn heap_bytes(&self) -> usize {
        self.storage.heap_bytes() + self.reservoir.keys.capacity() * 8
    }

    fn to_parts(&self) -> ReplayParts {
        let state = PartsState::HalfReservoirFifo {
            fifo_next: self.fifo.next,
            fifo_len: self.fifo.len,
        };
        let keys = self.reservoir.keys.clone();
        ReplayParts::parts_of(&self.storage, state, keys, Vec::new())
    }

    fn from_parts(mut parts: ReplayParts) -> Result<Self, ReplayError> {
        let PartsState::HalfReservoirFifo {
            fifo_next,
            fifo_len,
        } = parts.state
        else {
            return Err(parts.wrong_kind(ReplayKind::HalfReservoirFifo));
        };
        let storage = parts.take_storage(2)?;
        let n = storage.capacity;
        let half = n / 2;
        let fifo = FifoSlots::restore(0, half, fifo_next, fifo_len)?;
        let reservoir = PriorityHeap::restore(half as u32, n - half, parts.heap_keys)?;
        Ok(Self {
            storage,
            fifo,
            reservoir,
        })
    }
}
