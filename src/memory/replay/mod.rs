//! Replay buffers (thesis ch. 5): FIFO, reservoir, half-reservoir-half-FIFO, and the
//! multi-timescale replay (MTR) cascade of §5.3.
//!
//! # Thesis names
//! - `N` (`capacity`): the most transitions a buffer holds, whatever its kind (Table 5.1: 1e6).
//! - `nb`: the number of FIFO sub-buffers in the MTR cascade, each of `N / nb` transitions
//!   (Table 5.1: 20). When `nb` does not divide `N`, each sub-buffer holds `⌊N / nb⌋` and the
//!   overflow keeps the remainder once the cascade is full; every formula below uses the
//!   sub-buffer size `⌊N / nb⌋` where the thesis writes `N / nb`.
//! - `beta_mtr`: the probability that a transition pushed out of sub-buffer `i` moves on to
//!   sub-buffer `i + 1`; with probability `1 − beta_mtr` it goes to the overflow buffer
//!   instead (Table 5.1: 0.85).
//! - the overflow buffer: a FIFO whose maximum size is `N` minus what the cascade holds, so it
//!   fills the database while the cascade is young and is empty once the cascade is full.
//! - `t̂_k`: the expected age of a transition at the end of sub-buffer `k`
//!   (eq. 5.6–5.7, [`expected_age_at_end`]).
//! - retention: the probability that a transition is still in the cascade `t` insertions after
//!   it arrived, `≈ 1 / (t · nb/N · (1 − beta_mtr)/beta_mtr + 1)`, falling as `1/t`
//!   (eq. 5.9, [`retention_probability`]).
//! - fill time: the expected number of insertions before the cascade is full,
//!   `Σ_(i=1..nb) N/nb · beta_mtr^-(i-1)`, about 7 M for the defaults (eq. 5.10,
//!   [`expected_fill_insertions`]).
//!
//! # The buffers
//! | type | keeps | thesis |
//! | --- | --- | --- |
//! | [`Fifo`] | the `N` most recent transitions | §5.1, the usual replay database |
//! | [`Reservoir`] | a uniform sample of the whole history | §5.3: random priorities in a binary min-heap \[IC18\] |
//! | [`HalfReservoirFifo`] | a FIFO half and a reservoir half, each new transition to one of them with probability ½ | §5.4 baseline |
//! | [`Mtr`] | `nb` FIFO sub-buffers at growing timescales plus an overflow FIFO | §5.3, Fig 5.1 |
//!
//! All four implement [`ReplayBuffer`]; [`AnyReplay`] holds any of them and [`ReplayConfig`]
//! (Table 5.1 defaults) builds one. One file per buffer (`fifo.rs`, `reservoir.rs`, `half.rs`,
//! `mtr.rs`); `storage.rs` holds the slab and batches they share, `slots.rs` the index
//! structures over it, `parts.rs` the checkpoint state, and this file the trait, the
//! configuration and §5.3.1's formulas. All randomness comes from a caller-provided
//! [`crate::rng::Rng`], so a buffer plus its generator replays identically.
//!
//! # Storage: indices move, data stay
//! A buffer owns one [`Storage`]: a slab of `N` slots, each a fixed-width record of `f32`
//! (observation, next observation, action, reward, terminated flag as 0/1, and the behaviour
//! policy's Gaussian mean and log-std per action dimension, kept for importance sampling,
//! ReF-ER and BRAC, §5.8), beside one `u64` per slot: the transition's insertion step (the
//! number of transitions pushed into the buffer before it, counting those a reservoir
//! discards). A record is written once, when its transition arrives; afterwards only slot
//! indices (`u32`) move: a transition passing from one MTR sub-buffer to the next changes one
//! index. Records are rows of one slab (not one array per field) because sampling reads
//! whole transitions at random slots, and a row is a few adjacent cache lines; the caller's
//! [`Batch`] is a struct of arrays (one matrix per field), as networks want it.
//!
//! Memory beyond the raw transition bytes ([`Dims::raw_bytes`]): the terminated flag takes 4
//! bytes instead of 1; the indices take nothing for [`Fifo`] (its ring position is the slot),
//! 8 bytes per slot for [`Reservoir`] (a heap key: priority and slot), 4 on average for
//! [`HalfReservoirFifo`] (heap keys for its reservoir half) and 8 for [`Mtr`] (one `u32` per
//! slot in the sub-buffer rings, one in the overflow ring, which is allocated for `N`). For
//! the Ant-sized transition of the benchmarks (obs 27, action 8, 325 raw bytes) the whole
//! buffer is at most 1.034× the raw bytes ([`ReplayBuffer::heap_bytes`] counts every
//! allocation; it does not grow as the buffer fills).
//!
//! # Sampling
//! A batch of `B` is drawn with replacement into a caller-owned [`Batch`] (no allocation once
//! the batch has grown to `B`). Buffers made of several parts ([`Mtr`]: sub-buffers and
//! overflow; [`HalfReservoirFifo`]: its halves) give each part a number of draws in
//! proportion to its share of the total (§5.3), by systematic allocation: part `i` gets
//! `⌊B·len_i/len⌋` or `⌈B·len_i/len⌉` draws, `B` in all, with expectation exactly
//! `B·len_i/len`; within a part, draws are uniform. The batch lists its parts' draws one part
//! after another. [`Mtr::sample_from`] draws a batch from one cascade sub-buffer alone, for the
//! IRM penalty of eq. 5.12–5.13.
//!
//! # Checkpoints
//! [`ReplayBuffer::to_parts`] gives the complete state as flat vectors plus a small
//! serialisable header ([`ReplayParts`]); [`ReplayBuffer::from_parts`] checks it and restores
//! the buffer exactly: given generators in the same state, the restored buffer inserts and
//! samples exactly as the original would have.

use rand::Rng as _;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::rng::Rng;

mod fifo;
mod half;
mod mtr;
mod parts;
mod reservoir;
mod slots;
mod storage;
#[cfg(test)]
mod tests;

pub use fifo::Fifo;
pub use half::HalfReservoirFifo;
pub use mtr::Mtr;
pub use parts::*;
pub use reservoir::Reservoir;
use slots::*;
pub use storage::*;

/// Table 5.1: replay database size `N`, all buffers.
pub const DEFAULT_CAPACITY: usize = 1_000_000;
/// Table 5.1: the number of MTR sub-buffers `nb`.
pub const DEFAULT_NB: usize = 20;
/// Table 5.1: `beta_mtr`.
pub const DEFAULT_BETA_MTR: f64 = 0.85;
/// Table 5.1: batch size.
pub const DEFAULT_BATCH_SIZE: usize = 256;

// ---------------------------------------------------------------------------------------------
// The formulas of §5.3.1.

/// `t̂_k`, the expected age of a transition when it reaches the end of sub-buffer `k`
/// (1-based), with a full cascade: `Σ_(i=1..k) (N/nb) · beta_mtr^-(i-1)` (eq. 5.6), which is
/// `N/nb · beta_mtr/(1 − beta_mtr) · (beta_mtr^-k − 1)` for `beta_mtr < 1` (eq. 5.7).
pub fn expected_age_at_end(k: usize, capacity: usize, nb: usize, beta_mtr: f64) -> f64 {
    let sub = (capacity / nb.max(1)) as f64;
    (0..k).map(|i| sub / beta_mtr.powi(i as i32)).sum()
}

/// Eq. 5.9: the probability that a transition is still in the full cascade `t` insertions
/// after it arrived, `1 / (t · (nb/N) · (1 − beta_mtr)/beta_mtr + 1)` — roughly `∝ 1/t` for
/// `t ≫ N/nb · beta_mtr/(1 − beta_mtr)`. Derived by approximating the age at the end of
/// sub-buffer `k` by its mean `t̂_k` (eq. 5.8); it is 1 for `beta_mtr = 1`.
pub fn retention_probability(t: f64, capacity: usize, nb: usize, beta_mtr: f64) -> f64 {
    if beta_mtr >= 1.0 {
        return 1.0;
    }
    let sub = (capacity / nb.max(1)) as f64;
    1.0 / (t / sub * (1.0 - beta_mtr) / beta_mtr + 1.0)
}

/// Eq. 5.10: the expected number of insertions before the MTR cascade is full (and the
/// overflow empty), `Σ_(i=1..nb) (N/nb) · beta_mtr^-(i-1)` = `t̂_nb`. Sub-buffer `i` fills
/// only once `i − 1` is full, after which each insertion reaches it with probability
/// `beta_mtr^(i-1)`, so the sum is exact, not an approximation. About 7.03 M for `N = 1e6`,
/// `nb = 20`, `beta_mtr = 0.85`.
pub fn expected_fill_insertions(capacity: usize, nb: usize, beta_mtr: f64) -> f64 {
    expected_age_at_end(nb, capacity, nb, beta_mtr)
}

// ---------------------------------------------------------------------------------------------
// Errors, kinds and configuration.

/// Why a buffer setting or a saved state was rejected.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ReplayError {
    /// The capacity `N` is out of range.
    #[error("buffer_size (the capacity) must be in {min}..={max}, got {got}")]
    Capacity {
        /// The smallest capacity this buffer kind supports.
        min: usize,
        /// The largest (slot indices are `u32`).
        max: usize,
        /// The value given.
        got: usize,
    },
    /// `nb` must be at least 1 and at most `N`.
    #[error("nb must be in 1..={capacity} (the capacity), got {nb}")]
    Nb {
        /// The value given.
        nb: usize,
        /// The buffer's capacity.
        capacity: usize,
    },
    /// `beta_mtr` must be a probability.
    #[error("beta_mtr must be in [0, 1], got {0}")]
    Beta(f64),
    /// A saved state does not describe a valid buffer.
    #[error("replay state is inconsistent: {0}")]
    Parts(String),
}

/// The four kinds of buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReplayKind {
    /// [`Fifo`].
    Fifo,
    /// [`Reservoir`].
    Reservoir,
    /// [`HalfReservoirFifo`].
    HalfReservoirFifo,
    /// [`Mtr`].
    Mtr,
}

impl std::fmt::Display for ReplayKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ReplayKind::Fifo => "fifo",
            ReplayKind::Reservoir => "reservoir",
            ReplayKind::HalfReservoirFifo => "half_reservoir_fifo",
            ReplayKind::Mtr => "mtr",
        })
    }
}

/// A replay database setting, with the thesis' defaults (Table 5.1; MTR by default).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReplayConfig {
    /// Which buffer.
    pub kind: ReplayKind,
    /// `N`: the most transitions the database holds (Table 5.1: 1e6). `buffer_size` in a
    /// config (SB3's name, as soft-Q's); `capacity`, the name before, is read too.
    #[serde(rename = "buffer_size", alias = "capacity")]
    pub capacity: usize,
    /// `nb`: MTR sub-buffers (Table 5.1: 20; MTR only).
    pub nb: usize,
    /// `beta_mtr`: MTR pass-on probability (Table 5.1: 0.85; MTR only).
    pub beta_mtr: f64,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            kind: ReplayKind::Mtr,
            capacity: DEFAULT_CAPACITY,
            nb: DEFAULT_NB,
            beta_mtr: DEFAULT_BETA_MTR,
        }
    }
}

impl ReplayConfig {
    /// Check the setting without allocating a buffer.
    pub fn check(&self) -> Result<(), ReplayError> {
        let min = if self.kind == ReplayKind::HalfReservoirFifo {
            2
        } else {
            1
        };
        check_capacity(self.capacity, min)?;
        if self.kind == ReplayKind::Mtr {
            check_mtr(self.capacity, self.nb, self.beta_mtr)?;
        }
        Ok(())
    }

    /// An empty buffer of this setting for transitions of `dims`.
    pub fn build(&self, dims: Dims) -> Result<AnyReplay, ReplayError> {
        Ok(match self.kind {
            ReplayKind::Fifo => AnyReplay::Fifo(Fifo::new(dims, self.capacity)?),
            ReplayKind::Reservoir => AnyReplay::Reservoir(Reservoir::new(dims, self.capacity)?),
            ReplayKind::HalfReservoirFifo => {
                AnyReplay::HalfReservoirFifo(HalfReservoirFifo::new(dims, self.capacity)?)
            }
            ReplayKind::Mtr => {
                AnyReplay::Mtr(Mtr::new(dims, self.capacity, self.nb, self.beta_mtr)?)
            }
        })
    }
}

fn check_capacity(capacity: usize, min: usize) -> Result<(), ReplayError> {
    let max = u32::MAX as usize;
    if (min..=max).contains(&capacity) {
        Ok(())
    } else {
        Err(ReplayError::Capacity {
            min,
            max,
            got: capacity,
        })
    }
}

fn check_mtr(capacity: usize, nb: usize, beta_mtr: f64) -> Result<(), ReplayError> {
    if !(1..=capacity).contains(&nb) {
        return Err(ReplayError::Nb { nb, capacity });
    }
    if !(0.0..=1.0).contains(&beta_mtr) {
        return Err(ReplayError::Beta(beta_mtr));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// The trait.

/// A fixed-capacity replay database of transitions.
pub trait ReplayBuffer {
    /// Which kind of buffer.
    fn kind(&self) -> ReplayKind;

    /// The slab of transition records.
    fn storage(&self) -> &Storage;

    /// The transition shape.
    fn dims(&self) -> Dims {
        self.storage().dims()
    }

    /// `N`: the most transitions the buffer holds.
    fn capacity(&self) -> usize {
        self.storage().capacity()
    }

    /// Transitions held now (never above `N`).
    fn len(&self) -> usize;

    /// Whether the buffer holds nothing.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Transitions pushed so far (the next one's insertion step).
    fn inserted(&self) -> u64 {
        self.storage().inserted()
    }

    /// Push one transition; its insertion step is [`ReplayBuffer::inserted`] before the call.
    ///
    /// # Panics
    /// If the transition's slices do not match [`ReplayBuffer::dims`].
    fn push(&mut self, t: &Transition<'_>, rng: &mut Rng);

    /// Draw `batch_size` transitions with replacement into `out` (see the module docs for how
    /// draws are spread over a buffer's parts).
    ///
    /// # Panics
    /// If the buffer is empty and `batch_size > 0`, or `out` was made for other dims.
    fn sample(&self, batch_size: usize, rng: &mut Rng, out: &mut Batch);

    /// Transitions held by each part, in the order of [`ReplayBuffer::occupancy_labels`]
    /// (a diagnostic to log).
    fn occupancy(&self) -> Vec<usize>;

    /// Names of the parts: `["fifo"]`, `["reservoir"]`, `["fifo", "reservoir"]`, or
    /// `["sub_0", …, "sub_(nb-1)", "overflow"]`.
    fn occupancy_labels(&self) -> Vec<String>;

    /// Call `f` with the slot of every stored transition.
    fn for_each_slot(&self, f: &mut dyn FnMut(u32));

    /// Bytes allocated by the buffer (records, steps and indices).
    fn heap_bytes(&self) -> usize;

    /// The complete state as flat vectors (for checkpoints).
    fn to_parts(&self) -> ReplayParts;

    /// Restore a buffer from [`ReplayBuffer::to_parts`], checking that the parts describe a
    /// valid buffer of this kind.
    fn from_parts(parts: ReplayParts) -> Result<Self, ReplayError>
    where
        Self: Sized;
}

// ---------------------------------------------------------------------------------------------
// Any buffer.

/// Any of the four buffers, chosen at run time (by a [`ReplayConfig`]).
#[derive(Debug, Clone, PartialEq)]
pub enum AnyReplay {
    /// [`Fifo`].
    Fifo(Fifo),
    /// [`Reservoir`].
    Reservoir(Reservoir),
    /// [`HalfReservoirFifo`].
    HalfReservoirFifo(HalfReservoirFifo),
    /// [`Mtr`].
    Mtr(Mtr),
}

impl AnyReplay {
    /// The MTR buffer, if this is one (for the IRM variant's sub-buffer batches).
    pub fn as_mtr(&self) -> Option<&Mtr> {
        match self {
            AnyReplay::Mtr(m) => Some(m),
            _ => None,
        }
    }
}

macro_rules! each {
    ($self:expr, $b:ident => $e:expr) => {
        match $self {
            AnyReplay::Fifo($b) => $e,
            AnyReplay::Reservoir($b) => $e,
            AnyReplay::HalfReservoirFifo($b) => $e,
            AnyReplay::Mtr($b) => $e,
        }
    };
}

impl ReplayBuffer for AnyReplay {
    fn kind(&self) -> ReplayKind {
        each!(self, b => b.kind())
    }

    fn storage(&self) -> &Storage {
        each!(self, b => b.storage())
    }

    fn len(&self) -> usize {
        each!(self, b => b.len())
    }

    fn push(&mut self, t: &Transition<'_>, rng: &mut Rng) {
        each!(self, b => b.push(t, rng))
    }

    fn sample(&self, batch_size: usize, rng: &mut Rng, out: &mut Batch) {
        each!(self, b => b.sample(batch_size, rng, out))
    }

    fn occupancy(&self) -> Vec<usize> {
        each!(self, b => b.occupancy())
    }

    fn occupancy_labels(&self) -> Vec<String> {
        each!(self, b => b.occupancy_labels())
    }

    fn for_each_slot(&self, f: &mut dyn FnMut(u32)) {
        each!(self, b => b.for_each_slot(f))
    }

    fn heap_bytes(&self) -> usize {
        each!(self, b => b.heap_bytes())
    }

    fn to_parts(&self) -> ReplayParts {
        each!(self, b => b.to_parts())
    }

    fn from_parts(parts: ReplayParts) -> Result<Self, ReplayError> {
        Ok(match parts.kind() {
            ReplayKind::Fifo => AnyReplay::Fifo(Fifo::from_parts(parts)?),
            ReplayKind::Reservoir => AnyReplay::Reservoir(Reservoir::from_parts(parts)?),
            ReplayKind::HalfReservoirFifo => {
                AnyReplay::HalfReservoirFifo(HalfReservoirFifo::from_parts(parts)?)
            }
            ReplayKind::Mtr => AnyReplay::Mtr(Mtr::from_parts(parts)?),
        })
    }
}
