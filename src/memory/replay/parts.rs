//! Checkpoint parts: a buffer's complete state as flat vectors and a serialisable header.

use super::*;

/// Per-kind positions in [`ReplayParts`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum PartsState {
    /// [`Fifo`]: the next write position and the length.
    Fifo {
        /// The position the next transition goes to.
        next: usize,
        /// Transitions held.
        len: usize,
    },
    /// [`Reservoir`]: everything is in the heap keys.
    Reservoir,
    /// [`HalfReservoirFifo`]: the FIFO half's position and length (the reservoir half is in
    /// the heap keys).
    HalfReservoirFifo {
        /// The position the next FIFO transition goes to.
        fifo_next: usize,
        /// Transitions in the FIFO half.
        fifo_len: usize,
    },
    /// [`Mtr`]: its setting and how many slots of `ReplayParts::slots` each ring holds.
    Mtr {
        /// `nb`.
        nb: usize,
        /// `beta_mtr`.
        beta_mtr: f64,
        /// Lengths of sub-buffers `0..nb`, then of the overflow; free slots follow in `slots`.
        ring_lens: Vec<usize>,
        /// Slots `0..high_water` have been used at least once.
        high_water: usize,
    },
}

/// A buffer's complete state as flat vectors plus a small header, for checkpoints.
/// `state` and the scalars are small (serialisable as JSON); the vectors are large.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayParts {
    /// The transition shape.
    pub dims: Dims,
    /// `N`.
    pub capacity: usize,
    /// Transitions pushed so far.
    pub inserted: u64,
    /// Per-kind positions.
    pub state: PartsState,
    /// The slab: `capacity` records.
    pub data: Vec<f32>,
    /// The insertion step of each slot.
    pub steps: Vec<u64>,
    /// The reservoir heap's keys, in heap order (reservoir kinds only).
    pub heap_keys: Vec<u64>,
    /// Slot indices: MTR sub-buffers then overflow, oldest first, then the free list (MTR only).
    pub slots: Vec<u32>,
}

impl ReplayParts {
    /// The buffer kind these parts restore.
    pub fn kind(&self) -> ReplayKind {
        match self.state {
            PartsState::Fifo { .. } => ReplayKind::Fifo,
            PartsState::Reservoir => ReplayKind::Reservoir,
            PartsState::HalfReservoirFifo { .. } => ReplayKind::HalfReservoirFifo,
            PartsState::Mtr { .. } => ReplayKind::Mtr,
        }
    }

    /// Check the slab's shape and move it out of the parts.
    pub(super) fn take_storage(&mut self, min_capacity: usize) -> Result<Storage, ReplayError> {
        check_capacity(self.capacity, min_capacity)?;
        let layout = Layout::new(self.dims);
        if self.data.len() != self.capacity * layout.words || self.steps.len() != self.capacity {
            return Err(ReplayError::Parts(format!(
                "{} data words and {} steps for {} slots of {} words",
                self.data.len(),
                self.steps.len(),
                self.capacity,
                layout.words
            )));
        }
        Ok(Storage::with_slab(
            self.dims,
            self.capacity,
            std::mem::take(&mut self.data),
            std::mem::take(&mut self.steps),
            self.inserted,
        ))
    }

    pub(super) fn parts_of(
        s: &Storage,
        state: PartsState,
        heap_keys: Vec<u64>,
        slots: Vec<u32>,
    ) -> Self {
        Self {
            dims: s.dims,
            capacity: s.capacity,
            inserted: s.inserted,
            state,
            data: s.data.clone(),
            steps: s.steps.clone(),
            heap_keys,
            slots,
        }
    }

    pub(super) fn wrong_kind(&self, want: ReplayKind) -> ReplayError {
        ReplayError::Parts(format!("parts of a {} buffer, not {want}", self.kind()))
    }
}
