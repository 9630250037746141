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
//! (Table 5.1 defaults) builds one. All randomness comes from a caller-provided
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
    #[error("capacity must be in {min}..={max}, got {got}")]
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
    /// `N`: the most transitions the database holds (Table 5.1: 1e6).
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
// Transitions, storage and batches.

/// The shape of a transition.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Dims {
    /// Observation length (also the next observation's).
    pub obs: usize,
    /// Action length.
    pub action: usize,
    /// Whether the behaviour policy's Gaussian mean and log-std (`action` values each) are kept.
    pub behaviour: bool,
}

impl Dims {
    /// Transitions with the behaviour policy's mean and log-std (what SAC records, §5.8).
    pub fn new(obs: usize, action: usize) -> Self {
        Self {
            obs,
            action,
            behaviour: true,
        }
    }

    /// Transitions without the behaviour policy's parameters.
    pub fn without_behaviour(obs: usize, action: usize) -> Self {
        Self {
            obs,
            action,
            behaviour: false,
        }
    }

    /// Length of the mean and of the log-std: `action`, or 0 without behaviour parameters.
    pub fn policy(&self) -> usize {
        if self.behaviour { self.action } else { 0 }
    }

    /// Bytes of one transition at its fields' natural widths: `f32` observation, next
    /// observation, action, reward, mean and log-std, a 1-byte terminated flag and the
    /// `u64` insertion step. The yardstick for [`ReplayBuffer::heap_bytes`].
    pub fn raw_bytes(&self) -> usize {
        4 * (2 * self.obs + self.action + 1 + 2 * self.policy()) + 1 + 8
    }

    /// `f32` words in one stored record (the terminated flag takes a word).
    fn record_words(&self) -> usize {
        2 * self.obs + self.action + 2 + 2 * self.policy()
    }
}

/// One transition `(s_t, a_t, r_(t+1), s_(t+1))` to push, borrowed from the caller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition<'a> {
    /// `s_t` (`Dims::obs` values).
    pub obs: &'a [f32],
    /// `a_t` (`Dims::action` values).
    pub action: &'a [f32],
    /// `r_(t+1)`.
    pub reward: f32,
    /// `s_(t+1)` (`Dims::obs` values).
    pub next_obs: &'a [f32],
    /// Whether `s_(t+1)` is terminal (Gymnasium's `terminated`: no bootstrapping from it).
    pub terminated: bool,
    /// The behaviour policy's Gaussian mean at `s_t` (`Dims::policy()` values; empty without).
    pub mean: &'a [f32],
    /// The behaviour policy's Gaussian log-std at `s_t` (`Dims::policy()` values).
    pub log_std: &'a [f32],
}

/// Where a field sits in a record: word offset and width.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Field {
    offset: usize,
    width: usize,
}

/// The record layout for one [`Dims`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Layout {
    words: usize,
    obs: Field,
    next_obs: Field,
    action: Field,
    reward: Field,
    terminated: Field,
    mean: Field,
    log_std: Field,
}

impl Layout {
    fn new(d: Dims) -> Self {
        let mut at = 0;
        let mut field = |width| {
            let f = Field { offset: at, width };
            at += width;
            f
        };
        let (obs, next_obs, action) = (field(d.obs), field(d.obs), field(d.action));
        let (reward, terminated) = (field(1), field(1));
        let (mean, log_std) = (field(d.policy()), field(d.policy()));
        debug_assert_eq!(at, d.record_words());
        Self {
            words: at,
            obs,
            next_obs,
            action,
            reward,
            terminated,
            mean,
            log_std,
        }
    }
}

/// The slab of `N` transition records behind every buffer (see the module docs); read-only
/// outside this module. Slots are `u32` indices in `0..capacity`.
#[derive(Debug, Clone, PartialEq)]
pub struct Storage {
    dims: Dims,
    capacity: usize,
    layout: Layout,
    /// `capacity` records of `layout.words` words.
    data: Vec<f32>,
    /// The insertion step of each slot's transition.
    steps: Vec<u64>,
    /// Transitions pushed so far (the next insertion step).
    inserted: u64,
}

impl Storage {
    fn new(dims: Dims, capacity: usize) -> Self {
        let layout = Layout::new(dims);
        let data = vec![0.0; capacity * layout.words];
        Self::with_slab(dims, capacity, data, vec![0; capacity], 0)
    }

    /// A storage over an existing slab and step array (shapes checked by the caller), both
    /// advised to use huge pages. Fresh allocations get them as they are first written;
    /// already-written ones (a restored checkpoint) when the kernel's khugepaged collapses them.
    fn with_slab(
        dims: Dims,
        capacity: usize,
        mut data: Vec<f32>,
        mut steps: Vec<u64>,
        inserted: u64,
    ) -> Self {
        advise_huge_pages(&mut data);
        advise_huge_pages(&mut steps);
        Self {
            dims,
            capacity,
            layout: Layout::new(dims),
            data,
            steps,
            inserted,
        }
    }

    /// The transition shape.
    pub fn dims(&self) -> Dims {
        self.dims
    }

    /// `N`, the number of slots.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Transitions pushed so far, including any a reservoir discarded on arrival.
    pub fn inserted(&self) -> u64 {
        self.inserted
    }

    fn field(&self, f: Field, slot: u32) -> &[f32] {
        let o = slot as usize * self.layout.words + f.offset;
        &self.data[o..o + f.width]
    }

    /// `s_t` of the transition in `slot`.
    pub fn obs(&self, slot: u32) -> &[f32] {
        self.field(self.layout.obs, slot)
    }

    /// `s_(t+1)` of the transition in `slot`.
    pub fn next_obs(&self, slot: u32) -> &[f32] {
        self.field(self.layout.next_obs, slot)
    }

    /// `a_t` of the transition in `slot`.
    pub fn action(&self, slot: u32) -> &[f32] {
        self.field(self.layout.action, slot)
    }

    /// `r_(t+1)` of the transition in `slot`.
    pub fn reward(&self, slot: u32) -> f32 {
        self.field(self.layout.reward, slot)[0]
    }

    /// Whether the transition in `slot` ended in a terminal state.
    pub fn terminated(&self, slot: u32) -> bool {
        self.field(self.layout.terminated, slot)[0] != 0.0
    }

    /// The behaviour policy's mean for the transition in `slot` (empty without behaviour).
    pub fn mean(&self, slot: u32) -> &[f32] {
        self.field(self.layout.mean, slot)
    }

    /// The behaviour policy's log-std for the transition in `slot` (empty without behaviour).
    pub fn log_std(&self, slot: u32) -> &[f32] {
        self.field(self.layout.log_std, slot)
    }

    /// The insertion step of the transition in `slot`: how many transitions were pushed before it.
    pub fn step(&self, slot: u32) -> u64 {
        self.steps[slot as usize]
    }

    /// Bytes allocated for the records and steps.
    pub fn heap_bytes(&self) -> usize {
        self.data.capacity() * 4 + self.steps.capacity() * 8
    }

    /// Check `t` against the dims (a caller's programming error otherwise).
    fn check(&self, t: &Transition<'_>) {
        let d = self.dims;
        assert!(
            t.obs.len() == d.obs
                && t.next_obs.len() == d.obs
                && t.action.len() == d.action
                && t.mean.len() == d.policy()
                && t.log_std.len() == d.policy(),
            "transition shape (obs {}, next_obs {}, action {}, mean {}, log_std {}) does not \
             match the buffer's {d:?}",
            t.obs.len(),
            t.next_obs.len(),
            t.action.len(),
            t.mean.len(),
            t.log_std.len()
        );
    }

    /// The step of a new transition (counting it as inserted).
    fn next_step(&mut self) -> u64 {
        let s = self.inserted;
        self.inserted += 1;
        s
    }

    fn write(&mut self, slot: u32, t: &Transition<'_>, step: u64) {
        let l = self.layout;
        let row = &mut self.data[slot as usize * l.words..][..l.words];
        let mut put = |f: Field, v: &[f32]| row[f.offset..f.offset + f.width].copy_from_slice(v);
        put(l.obs, t.obs);
        put(l.next_obs, t.next_obs);
        put(l.action, t.action);
        put(l.reward, &[t.reward]);
        put(l.terminated, &[if t.terminated { 1.0 } else { 0.0 }]);
        put(l.mean, t.mean);
        put(l.log_std, t.log_std);
        self.steps[slot as usize] = step;
    }

    /// Copy the records of `out.slots` into `out`, in two passes: whole records into the
    /// batch's scratch rows (one plain copy per draw, so the cache misses of different draws
    /// overlap), then each field out of the cached rows into its matrix. This runs at the
    /// speed of the plain row copy; copying field by field straight from the slab is about
    /// half as fast, because each small copy waits on its own miss.
    fn gather(&self, out: &mut Batch) {
        assert_eq!(
            out.dims, self.dims,
            "the batch was made for other transition dims"
        );
        let n = out.slots.len();
        out.resize(n);
        let l = self.layout;
        let w = l.words;
        out.rows.resize(n * w, 0.0);
        for (k, &slot) in out.slots.iter().enumerate() {
            let s = slot as usize;
            out.rows[k * w..(k + 1) * w].copy_from_slice(&self.data[s * w..(s + 1) * w]);
            out.steps[k] = self.steps[s];
        }
        let rows = &out.rows;
        let split = |f: Field, dst: &mut [f32]| {
            if f.width == 1 {
                for (d, row) in dst.iter_mut().zip(rows.chunks_exact(w)) {
                    *d = row[f.offset];
                }
            } else if f.width > 0 {
                for (d, row) in dst.chunks_exact_mut(f.width).zip(rows.chunks_exact(w)) {
                    d.copy_from_slice(&row[f.offset..f.offset + f.width]);
                }
            }
        };
        split(l.obs, &mut out.obs);
        split(l.next_obs, &mut out.next_obs);
        split(l.action, &mut out.action);
        split(l.reward, &mut out.reward);
        split(l.terminated, &mut out.terminated);
        split(l.mean, &mut out.mean);
        split(l.log_std, &mut out.log_std);
    }
}

/// Ask Linux to back the 2 MiB-aligned interior of `v` with transparent huge pages (where the
/// system allows them on request: `/sys/kernel/mm/transparent_hugepage/enabled` = `madvise`
/// or `always`). A batch draws records from random places in the slab; with 4 KiB pages
/// nearly every draw also misses the TLB. A hint only: failure changes nothing.
fn advise_huge_pages<T>(v: &mut [T]) {
    #[cfg(target_os = "linux")]
    {
        const HUGE: usize = 2 << 20;
        let start = v.as_mut_ptr() as usize;
        let end = start + std::mem::size_of_val(v);
        let first = start.next_multiple_of(HUGE);
        if end >= first + HUGE {
            let len = (end - first) / HUGE * HUGE;
            // SAFETY: the range lies inside `v`'s allocation; MADV_HUGEPAGE changes how the
            // pages are backed, never their contents.
            unsafe { libc::madvise(first as *mut libc::c_void, len, libc::MADV_HUGEPAGE) };
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = v;
}

/// A sampled batch, owned by the caller and refilled by every [`ReplayBuffer::sample`]:
/// one row-major matrix per field (row `k` is draw `k`).
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    dims: Dims,
    slots: Vec<u32>,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    terminated: Vec<f32>,
    mean: Vec<f32>,
    log_std: Vec<f32>,
    steps: Vec<u64>,
    /// Scratch: the drawn records as stored, `len × record words`.
    rows: Vec<f32>,
}

impl Batch {
    /// An empty batch for transitions of `dims`, with room for `capacity` draws (it grows on
    /// demand, so sampling `capacity` or fewer never allocates).
    pub fn new(dims: Dims, capacity: usize) -> Self {
        let p = dims.policy();
        Self {
            dims,
            slots: Vec::with_capacity(capacity),
            obs: Vec::with_capacity(capacity * dims.obs),
            next_obs: Vec::with_capacity(capacity * dims.obs),
            action: Vec::with_capacity(capacity * dims.action),
            reward: Vec::with_capacity(capacity),
            terminated: Vec::with_capacity(capacity),
            mean: Vec::with_capacity(capacity * p),
            log_std: Vec::with_capacity(capacity * p),
            steps: Vec::with_capacity(capacity),
            rows: Vec::with_capacity(capacity * dims.record_words()),
        }
    }

    fn resize(&mut self, n: usize) {
        let d = self.dims;
        self.obs.resize(n * d.obs, 0.0);
        self.next_obs.resize(n * d.obs, 0.0);
        self.action.resize(n * d.action, 0.0);
        self.reward.resize(n, 0.0);
        self.terminated.resize(n, 0.0);
        self.mean.resize(n * d.policy(), 0.0);
        self.log_std.resize(n * d.policy(), 0.0);
        self.steps.resize(n, 0);
    }

    /// The transition shape.
    pub fn dims(&self) -> Dims {
        self.dims
    }

    /// Draws in the batch.
    pub fn len(&self) -> usize {
        self.slots.len()
    }

    /// Whether the batch holds no draws.
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// The storage slot of each draw.
    pub fn slots(&self) -> &[u32] {
        &self.slots
    }

    /// `s_t`, `len × obs`.
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }

    /// `s_(t+1)`, `len × obs`.
    pub fn next_obs(&self) -> &[f32] {
        &self.next_obs
    }

    /// `a_t`, `len × action`.
    pub fn action(&self) -> &[f32] {
        &self.action
    }

    /// `r_(t+1)`, one per draw.
    pub fn reward(&self) -> &[f32] {
        &self.reward
    }

    /// 1 where `s_(t+1)` is terminal, else 0, one per draw.
    pub fn terminated(&self) -> &[f32] {
        &self.terminated
    }

    /// Behaviour-policy means, `len × policy` (empty without behaviour parameters).
    pub fn mean(&self) -> &[f32] {
        &self.mean
    }

    /// Behaviour-policy log-stds, `len × policy` (empty without behaviour parameters).
    pub fn log_std(&self) -> &[f32] {
        &self.log_std
    }

    /// Insertion steps, one per draw.
    pub fn steps(&self) -> &[u64] {
        &self.steps
    }

    /// Bytes allocated by the batch.
    pub fn heap_bytes(&self) -> usize {
        4 * (self.slots.capacity()
            + self.obs.capacity()
            + self.next_obs.capacity()
            + self.action.capacity()
            + self.reward.capacity()
            + self.terminated.capacity()
            + self.mean.capacity()
            + self.log_std.capacity()
            + self.rows.capacity())
            + 8 * self.steps.capacity()
    }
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
// Index structures over the slab.

/// Systematic allocation of `batch` draws over parts of sizes `lens` (total `total > 0`):
/// calls `draw(part, count)` for every part, counts summing to `batch`, each `⌊q⌋` or `⌈q⌉`
/// of its quota `q = batch·len/total`, with expectation exactly `q`.
fn allocate(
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
fn uniform_index(rng: &mut Rng, n: usize) -> usize {
    rng.random_range(0..n as u64) as usize
}

/// A FIFO whose positions are slots `base..base + cap` themselves (no index array).
#[derive(Debug, Clone, PartialEq)]
struct FifoSlots {
    base: u32,
    cap: usize,
    /// The position the next transition is written to.
    next: usize,
    len: usize,
}

impl FifoSlots {
    fn new(base: u32, cap: usize) -> Self {
        Self {
            base,
            cap,
            next: 0,
            len: 0,
        }
    }

    /// The slot for a new transition (overwriting the oldest when full).
    fn push(&mut self) -> u32 {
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
    fn slot(&self, j: usize) -> u32 {
        self.base + j as u32
    }

    fn restore(base: u32, cap: usize, next: usize, len: usize) -> Result<Self, ReplayError> {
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
struct PriorityHeap {
    base: u32,
    cap: usize,
    keys: Vec<u64>,
}

impl PriorityHeap {
    fn new(base: u32, cap: usize) -> Self {
        Self {
            base,
            cap,
            keys: Vec::with_capacity(cap),
        }
    }

    fn len(&self) -> usize {
        self.keys.len()
    }

    /// Give a new transition a uniform random priority; the slot to write it to, or `None`
    /// if the heap is full and the new priority is below its minimum (the transition is
    /// discarded). When full, the lowest-priority transition leaves and its slot is reused.
    fn insert(&mut self, rng: &mut Rng) -> Option<u32> {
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
    fn slot(&self, j: usize) -> u32 {
        self.base + j as u32
    }

    fn restore(base: u32, cap: usize, keys: Vec<u64>) -> Result<Self, ReplayError> {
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
fn sift_up(keys: &mut [u64]) {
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
fn sift_down(keys: &mut [u64]) {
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
struct Ring {
    buf: Vec<u32>,
    head: usize,
    len: usize,
}

impl Ring {
    fn new(cap: usize) -> Self {
        Self {
            buf: vec![0; cap],
            head: 0,
            len: 0,
        }
    }

    fn cap(&self) -> usize {
        self.buf.len()
    }

    fn is_full(&self) -> bool {
        self.len == self.buf.len()
    }

    #[inline]
    fn wrap(&self, i: usize) -> usize {
        if i >= self.buf.len() {
            i - self.buf.len()
        } else {
            i
        }
    }

    fn push_back(&mut self, slot: u32) {
        debug_assert!(!self.is_full());
        let at = self.wrap(self.head + self.len);
        self.buf[at] = slot;
        self.len += 1;
    }

    fn pop_front(&mut self) -> Option<u32> {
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
    fn get(&self, j: usize) -> u32 {
        self.buf[self.wrap(self.head + j)]
    }

    fn iter(&self) -> impl Iterator<Item = u32> + '_ {
        (0..self.len).map(|j| self.get(j))
    }

    /// Append the slots of `n` uniform draws (with replacement) to `slots`: first the
    /// positions, then, in a separate tight loop, the slot indices at those positions, so
    /// that the (mostly missing) index loads overlap instead of waiting on the generator.
    fn draw(&self, n: usize, rng: &mut Rng, slots: &mut Vec<u32>) {
        let start = slots.len();
        slots.extend((0..n).map(|_| self.wrap(self.head + uniform_index(rng, self.len)) as u32));
        for s in &mut slots[start..] {
            *s = self.buf[*s as usize];
        }
    }

    fn from_items(cap: usize, items: &[u32]) -> Self {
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
    ring: &'a Ring,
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

// ---------------------------------------------------------------------------------------------
// Checkpoint parts.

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
    fn take_storage(&mut self, min_capacity: usize) -> Result<Storage, ReplayError> {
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

    fn parts_of(s: &Storage, state: PartsState, heap_keys: Vec<u64>, slots: Vec<u32>) -> Self {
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

    fn wrong_kind(&self, want: ReplayKind) -> ReplayError {
        ReplayError::Parts(format!("parts of a {} buffer, not {want}", self.kind()))
    }
}

// ---------------------------------------------------------------------------------------------
// The buffers.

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

    fn with_storage(storage: Storage, nb: usize, beta_mtr: f64) -> Result<Self, ReplayError> {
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

    fn take_slot(&mut self) -> u32 {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng;

    const DIMS: Dims = Dims {
        obs: 3,
        action: 2,
        behaviour: true,
    };

    /// Push transition number `i`, its fields all encoding `i` so the data can be checked.
    fn push_numbered(b: &mut impl ReplayBuffer, i: u64, rng: &mut Rng) {
        let x = i as f32;
        let obs = [x, x + 0.25, x + 0.5];
        let next = [x + 1.0, x + 1.25, x + 1.5];
        let action = [-x, 2.0 * x];
        let (mean, log_std) = ([x * 0.5, x * 0.25], [-x, -2.0 * x]);
        b.push(
            &Transition {
                obs: &obs,
                action: &action,
                reward: x * 10.0,
                next_obs: &next,
                terminated: i.is_multiple_of(3),
                mean: &mean,
                log_std: &log_std,
            },
            rng,
        );
    }

    /// Every stored record matches the transition of its insertion step.
    fn assert_records_intact(b: &impl ReplayBuffer) {
        let s = b.storage();
        let mut n = 0;
        b.for_each_slot(&mut |slot| {
            let x = s.step(slot) as f32;
            assert_eq!(s.obs(slot), &[x, x + 0.25, x + 0.5]);
            assert_eq!(s.next_obs(slot), &[x + 1.0, x + 1.25, x + 1.5]);
            assert_eq!(s.action(slot), &[-x, 2.0 * x]);
            assert_eq!(s.reward(slot), x * 10.0);
            assert_eq!(s.terminated(slot), s.step(slot).is_multiple_of(3));
            assert_eq!(s.mean(slot), &[x * 0.5, x * 0.25]);
            assert_eq!(s.log_std(slot), &[-x, -2.0 * x]);
            n += 1;
        });
        assert_eq!(n, b.len());
    }

    fn all_kinds(capacity: usize) -> Vec<AnyReplay> {
        [
            ReplayKind::Fifo,
            ReplayKind::Reservoir,
            ReplayKind::HalfReservoirFifo,
            ReplayKind::Mtr,
        ]
        .into_iter()
        .map(|kind| {
            ReplayConfig {
                kind,
                capacity,
                nb: 4,
                beta_mtr: 0.7,
            }
            .build(DIMS)
            .unwrap()
        })
        .collect()
    }

    #[test]
    fn buffers_work_behind_a_trait_object() {
        let mut rng = rng::stream(8, "replay");
        let mut buffers: Vec<Box<dyn ReplayBuffer>> = all_kinds(10)
            .into_iter()
            .map(|b| Box::new(b) as Box<dyn ReplayBuffer>)
            .collect();
        let mut batch = Batch::new(DIMS, 4);
        for b in &mut buffers {
            let (obs, action) = ([1.0; 3], [2.0; 2]);
            b.push(
                &Transition {
                    obs: &obs,
                    action: &action,
                    reward: 3.0,
                    next_obs: &obs,
                    terminated: true,
                    mean: &action,
                    log_std: &action,
                },
                &mut rng,
            );
            b.sample(4, &mut rng, &mut batch);
            assert_eq!(batch.reward(), &[3.0; 4]);
            assert_eq!(batch.terminated(), &[1.0; 4]);
        }
    }

    #[test]
    fn defaults_follow_table_5_1() {
        let c = ReplayConfig::default();
        assert_eq!((c.capacity, c.nb, c.beta_mtr), (1_000_000, 20, 0.85));
        assert_eq!(DEFAULT_BATCH_SIZE, 256);
    }

    #[test]
    fn bad_settings_are_rejected() {
        assert!(Fifo::new(DIMS, 0).is_err());
        assert!(HalfReservoirFifo::new(DIMS, 1).is_err());
        assert_eq!(
            Mtr::new(DIMS, 10, 11, 0.5),
            Err(ReplayError::Nb {
                nb: 11,
                capacity: 10
            })
        );
        assert_eq!(Mtr::new(DIMS, 10, 2, 1.5), Err(ReplayError::Beta(1.5)));
        assert!(Mtr::new(DIMS, 10, 2, f64::NAN).is_err());
    }

    #[test]
    fn records_survive_moves_and_fifo_keeps_the_latest() {
        let mut rng = rng::stream(1, "replay");
        for mut b in all_kinds(40) {
            for i in 0..500 {
                push_numbered(&mut b, i, &mut rng);
                assert!(b.len() <= 40);
                if i.is_multiple_of(50) {
                    assert_records_intact(&b);
                }
            }
            assert_records_intact(&b);
            assert_eq!(b.inserted(), 500);
            assert_eq!(b.occupancy().iter().sum::<usize>(), b.len());
            assert_eq!(b.occupancy().len(), b.occupancy_labels().len());
            if b.kind() == ReplayKind::Fifo {
                let mut steps = vec![];
                b.for_each_slot(&mut |s| steps.push(b.storage().step(s)));
                steps.sort_unstable();
                assert_eq!(steps, (460..500).collect::<Vec<_>>());
            }
        }
    }

    #[test]
    fn mtr_moves_transitions_down_the_cascade_in_order() {
        let mut rng = rng::stream(2, "replay");
        let mut m = Mtr::new(DIMS, 40, 4, 0.7).unwrap();
        for i in 0..2000 {
            push_numbered(&mut m, i, &mut rng);
            assert_eq!(m.len() as u64, (i + 1).min(40));
            // Each sub-buffer is FIFO: steps increase from oldest to newest, and every
            // transition in sub-buffer i is older than every one in i - 1.
            let mut newer = u64::MAX;
            for k in 0..m.nb() {
                let steps: Vec<u64> = m.sub_buffer(k).iter().map(|s| m.storage.step(s)).collect();
                assert!(steps.windows(2).all(|w| w[0] < w[1]));
                if let Some(&last) = steps.last() {
                    assert!(last < newer);
                    newer = steps[0];
                }
            }
        }
        assert!(m.cascade_is_full());
        assert_eq!(m.overflow().len(), 0);
        assert_records_intact(&m);
    }

    #[test]
    fn sampling_fills_the_callers_batch_without_reallocating() {
        let mut rng = rng::stream(3, "replay");
        for mut b in all_kinds(64) {
            for i in 0..100 {
                push_numbered(&mut b, i, &mut rng);
            }
            let mut batch = Batch::new(DIMS, 32);
            b.sample(32, &mut rng, &mut batch);
            let bytes = batch.heap_bytes();
            for _ in 0..10 {
                b.sample(32, &mut rng, &mut batch);
                assert_eq!(batch.heap_bytes(), bytes);
            }
            assert_eq!(batch.len(), 32);
            assert_eq!(batch.obs().len(), 32 * 3);
            for k in 0..32 {
                let x = batch.steps()[k] as f32;
                assert_eq!(&batch.obs()[3 * k..3 * k + 3], &[x, x + 0.25, x + 0.5]);
                assert_eq!(
                    &batch.next_obs()[3 * k..3 * k + 3],
                    &[x + 1.0, x + 1.25, x + 1.5]
                );
                assert_eq!(&batch.action()[2 * k..2 * k + 2], &[-x, 2.0 * x]);
                assert_eq!(batch.reward()[k], 10.0 * x);
                let term = if batch.steps()[k].is_multiple_of(3) {
                    1.0
                } else {
                    0.0
                };
                assert_eq!(batch.terminated()[k], term);
                assert_eq!(&batch.mean()[2 * k..2 * k + 2], &[x * 0.5, x * 0.25]);
                assert_eq!(&batch.log_std()[2 * k..2 * k + 2], &[-x, -2.0 * x]);
                assert_eq!(b.storage().step(batch.slots()[k]), batch.steps()[k]);
            }
        }
    }

    #[test]
    fn sample_from_draws_only_from_that_sub_buffer() {
        let mut rng = rng::stream(4, "replay");
        let mut m = Mtr::new(DIMS, 100, 5, 0.8).unwrap();
        for i in 0..1000 {
            push_numbered(&mut m, i, &mut rng);
        }
        let mut batch = Batch::new(DIMS, 64);
        for k in 0..5 {
            let members: Vec<u32> = m.sub_buffer(k).iter().collect();
            m.sample_from(k, 64, &mut rng, &mut batch);
            assert!(batch.slots().iter().all(|s| members.contains(s)));
        }
    }

    #[test]
    fn restored_buffers_continue_identically() {
        for b in all_kinds(50) {
            let mut a = b;
            let mut rng = rng::stream(5, "replay");
            for i in 0..137 {
                push_numbered(&mut a, i, &mut rng);
            }
            let mut restored = AnyReplay::from_parts(a.to_parts()).unwrap();
            assert_eq!(restored, a);
            // Through JSON as well (what a checkpoint header could hold).
            let json = serde_json::to_string(&a.to_parts()).unwrap();
            let parsed: ReplayParts = serde_json::from_str(&json).unwrap();
            assert_eq!(AnyReplay::from_parts(parsed).unwrap(), a);
            let mut rng2 = rng.clone();
            let (mut ba, mut bb) = (Batch::new(DIMS, 16), Batch::new(DIMS, 16));
            for i in 137..400 {
                push_numbered(&mut a, i, &mut rng);
                push_numbered(&mut restored, i, &mut rng2);
                a.sample(16, &mut rng, &mut ba);
                restored.sample(16, &mut rng2, &mut bb);
                assert_eq!(ba, bb);
            }
            assert_eq!(a.to_parts(), restored.to_parts());
        }
    }

    #[test]
    fn inconsistent_parts_are_rejected() {
        let mut rng = rng::stream(6, "replay");
        for mut b in all_kinds(20) {
            for i in 0..30 {
                push_numbered(&mut b, i, &mut rng);
            }
            let good = b.to_parts();
            let mut p = good.clone();
            p.data.pop();
            assert!(AnyReplay::from_parts(p).is_err(), "{}", b.kind());
            let mut p = good.clone();
            p.capacity += 1;
            assert!(AnyReplay::from_parts(p).is_err(), "{}", b.kind());
            match b.kind() {
                ReplayKind::Reservoir | ReplayKind::HalfReservoirFifo => {
                    let mut p = good.clone();
                    p.heap_keys.swap(0, 1);
                    assert!(AnyReplay::from_parts(p).is_err());
                }
                ReplayKind::Mtr => {
                    let mut p = good.clone();
                    p.slots[1] = p.slots[0];
                    assert!(AnyReplay::from_parts(p).is_err());
                }
                ReplayKind::Fifo => {
                    let mut p = good.clone();
                    p.state = PartsState::Fifo { next: 25, len: 20 };
                    assert!(AnyReplay::from_parts(p).is_err());
                }
            }
            // Parts of one kind do not restore another.
            let wrong = if b.kind() == ReplayKind::Fifo {
                Reservoir::from_parts(good).map(|_| ())
            } else {
                Fifo::from_parts(good).map(|_| ())
            };
            assert!(wrong.is_err(), "{}", b.kind());
        }
    }

    #[test]
    fn eq_5_10_fill_time_and_eq_5_7_ages() {
        let n = expected_fill_insertions(1_000_000, 20, 0.85);
        assert!((n - 7.03e6).abs() < 0.01e6, "{n}");
        // Closed form of eq. 5.7 equals the sum of eq. 5.6.
        for k in [1, 5, 20] {
            let closed = 50_000.0 * 0.85 / 0.15 * (0.85f64.powi(-(k as i32)) - 1.0);
            let sum = expected_age_at_end(k, 1_000_000, 20, 0.85);
            assert!((closed - sum).abs() < 1e-6 * sum);
            // Eq. 5.9 at t̂_k is beta_mtr^k (eq. 5.8).
            let r = retention_probability(sum, 1_000_000, 20, 0.85);
            assert!((r - 0.85f64.powi(k as i32)).abs() < 1e-12);
        }
    }

    #[test]
    fn memory_stays_near_the_raw_transition_bytes() {
        let dims = Dims::new(27, 8);
        assert_eq!(dims.raw_bytes(), 325);
        let n = 20_000;
        let mut rng = rng::stream(7, "replay");
        let (obs, action) = (vec![0.5; 27], vec![0.25; 8]);
        let t = Transition {
            obs: &obs,
            action: &action,
            reward: 1.0,
            next_obs: &obs,
            terminated: false,
            mean: &action,
            log_std: &action,
        };
        for kind in [
            ReplayKind::Fifo,
            ReplayKind::Reservoir,
            ReplayKind::HalfReservoirFifo,
            ReplayKind::Mtr,
        ] {
            let cfg = ReplayConfig {
                kind,
                capacity: n,
                ..ReplayConfig::default()
            };
            let mut b = cfg.build(dims).unwrap();
            let bytes = b.heap_bytes();
            let ratio = bytes as f64 / (n * dims.raw_bytes()) as f64;
            assert!(ratio <= 1.035, "{kind}: {ratio}");
            // Everything is allocated up front: filling (and overfilling) adds nothing.
            for _ in 0..3 * n {
                b.push(&t, &mut rng);
            }
            assert_eq!(b.heap_bytes(), bytes, "{kind}");
        }
    }
}
