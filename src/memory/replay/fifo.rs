//! The FIFO buffer (§5.1).

use super::*;

/// The usual replay database: the `N` most recent transitions; the oldest leaves first.
#[derive(Debug, Clone, PartialEq)]
pub struct Fifo {
    storage: Storage,
    fifo: FifoSlots,
}

impl Fifo {
    /// An empty FIFO of capacity `N = capacity`.
    pub fn new(dims: Dims, capacity: usize) -> Result<Self, ReplayError> {
        check_capacity(capacity, 1)?;
        Ok(Self {
            storage: Storage::new(dims, capacity),
            fifo: FifoSlots::new(0, capacity),
        })
    }
}

impl ReplayBuffer for Fifo {
    fn kind(&self) -> ReplayKind {
        ReplayKind::Fifo
    }

    fn storage(&self) -> &Storage {
        &self.storage
    }

    fn len(&self) -> usize {
        self.fifo.len
    }

    fn push(&mut self, t: &Transition<'_>, _rng: &mut Rng) {
        self.storage.check(t);
        let step = self.storage.next_step();
        let slot = self.fifo.push();
        self.storage.write(slot, t, step);
    }

    fn sample(&self, batch_size: usize, rng: &mut Rng, out: &mut Batch) {
        assert!(
            batch_size == 0 || !self.is_empty(),
            "cannot sample an empty buffer"
        );
        out.slots.clear();
        out.slots
            .extend((0..batch_size).map(|_| self.fifo.slot(uniform_index(rng, self.fifo.len))));
        self.storage.gather(out);
    }

    fn occupancy(&self) -> Vec<usize> {
        vec![self.fifo.len]
    }

    fn occupancy_labels(&self) -> Vec<String> {
        vec!["fifo".into()]
    }

    fn for_each_slot(&self, f: &mut dyn FnMut(u32)) {
        (0..self.fifo.len).for_each(|j| f(self.fifo.slot(j)));
    }

    fn heap_bytes(&self) -> usize {
        self.storage.heap_bytes()
    }

    fn to_parts(&self) -> ReplayParts {
        let state = PartsState::Fifo {
            next: self.fifo.next,
            len: self.fifo.len,
        };
        ReplayParts::parts_of(&self.storage, state, Vec::new(), Vec::new())
    }

    fn from_parts(mut parts: ReplayParts) -> Result<Self, ReplayError> {
        let PartsState::Fifo { next, len } = parts.state else {
            return Err(parts.wrong_kind(ReplayKind::Fifo));
        };
        let storage = parts.take_storage(1)?;
        let fifo = FifoSlots::restore(0, storage.capacity, next, len)?;
        Ok(Self { storage, fifo })
    }
}
