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

    /// Empty the buffer: the next transition goes to slot 0 (the slab keeps its records,
    /// unread, and [`ReplayBuffer::inserted`] goes on counting).
    pub fn clear(&mut self) {
        self.fifo = FifoSlots::new(self.fifo.base, self.fifo.cap);
    }

    /// The slot of the `j`-th oldest transition (`j < len`), for callers that sample by age.
    pub fn oldest(&self, j: usize) -> u32 {
        self.fifo.oldest(j)
    }

    /// The slot the next transition goes to.
    pub fn write_position(&self) -> usize {
        self.fifo.next
    }

    /// Set the write position and the length, as [`Fifo::write_position`] and
    /// [`ReplayBuffer::len`] gave them (restoring a checkpoint kept in another form than
    /// [`ReplayParts`]); refused unless they describe a FIFO of this capacity.
    pub fn set_position(&mut self, next: usize, len: usize) -> Result<(), ReplayError> {
        self.fifo = FifoSlots::restore(self.fifo.base, self.fifo.cap, next, len)?;
        Ok(())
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
