//! The reservoir buffer (§5.3, [IC18]).

use super::*;

/// A uniform sample of the whole history (§5.3, \[IC18\]): each new transition gets a uniform
/// random priority; once full, the lowest priority leaves (a binary min-heap), and a new
/// transition whose priority is below the heap's minimum is itself discarded.
#[derive(Debug, Clone, PartialEq)]
pub struct Reservoir {
    storage: Storage,
    heap: PriorityHeap,
}

impl Reservoir {
    /// An empty reservoir of capacity `N = capacity`.
    pub fn new(dims: Dims, capacity: usize) -> Result<Self, ReplayError> {
        check_capacity(capacity, 1)?;
        Ok(Self {
            storage: Storage::new(dims, capacity),
            heap: PriorityHeap::new(0, capacity),
        })
    }
}

impl ReplayBuffer for Reservoir {
    fn kind(&self) -> ReplayKind {
        ReplayKind::Reservoir
    }

    fn storage(&self) -> &Storage {
        &self.storage
    }

    fn len(&self) -> usize {
        self.heap.len()
    }

    fn push(&mut self, t: &Transition<'_>, rng: &mut Rng) {
        self.storage.check(t);
        let step = self.storage.next_step();
        if let Some(slot) = self.heap.insert(rng) {
            self.storage.write(slot, t, step);
        }
    }

    fn sample(&self, batch_size: usize, rng: &mut Rng, out: &mut Batch) {
        assert!(
            batch_size == 0 || !self.is_empty(),
            "cannot sample an empty buffer"
        );
        out.slots.clear();
        let n = self.heap.len();
        out.slots
            .extend((0..batch_size).map(|_| self.heap.slot(uniform_index(rng, n))));
        self.storage.gather(out);
    }

    fn occupancy(&self) -> Vec<usize> {
        vec![self.heap.len()]
    }

    fn occupancy_labels(&self) -> Vec<String> {
        vec!["reservoir".into()]
    }

    fn for_each_slot(&self, f: &mut dyn FnMut(u32)) {
        (0..self.heap.len()).for_each(|j| f(self.heap.slot(j)));
    }

    fn heap_bytes(&self) -> usize {
        self.storage.heap_bytes() + self.heap.keys.capacity() * 8
    }

    fn to_parts(&self) -> ReplayParts {
        let keys = self.heap.keys.clone();
        ReplayParts::parts_of(&self.storage, PartsState::Reservoir, keys, Vec::new())
    }

    fn from_parts(mut parts: ReplayParts) -> Result<Self, ReplayError> {
        if parts.state != PartsState::Reservoir {
            return Err(parts.wrong_kind(ReplayKind::Reservoir));
        }
        let storage = parts.take_storage(1)?;
        let heap = PriorityHeap::restore(0, storage.capacity, parts.heap_keys)?;
        Ok(Self { storage, heap })
    }
}
