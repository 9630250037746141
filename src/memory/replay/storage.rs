//! Transitions, the slab that stores them, and the batches sampled from it.

use super::*;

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
    pub(super) fn record_words(&self) -> usize {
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
pub(super) struct Field {
    pub(super) offset: usize,
    pub(super) width: usize,
}

/// The record layout for one [`Dims`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Layout {
    pub(super) words: usize,
    pub(super) obs: Field,
    pub(super) next_obs: Field,
    pub(super) action: Field,
    pub(super) reward: Field,
    pub(super) terminated: Field,
    pub(super) mean: Field,
    pub(super) log_std: Field,
}

impl Layout {
    pub(super) fn new(d: Dims) -> Self {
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
    pub(super) dims: Dims,
    pub(super) capacity: usize,
    pub(super) layout: Layout,
    /// `capacity` records of `layout.words` words.
    pub(super) data: Vec<f32>,
    /// The insertion step of each slot's transition.
    pub(super) steps: Vec<u64>,
    /// Transitions pushed so far (the next insertion step).
    pub(super) inserted: u64,
}

impl Storage {
    pub(super) fn new(dims: Dims, capacity: usize) -> Self {
        let layout = Layout::new(dims);
        let data = vec![0.0; capacity * layout.words];
        Self::with_slab(dims, capacity, data, vec![0; capacity], 0)
    }

    /// A storage over an existing slab and step array (shapes checked by the caller), both
    /// advised to use huge pages. Fresh allocations get them as they are first written;
    /// already-written ones (a restored checkpoint) when the kernel's khugepaged collapses them.
    pub(super) fn with_slab(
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

    pub(super) fn field(&self, f: Field, slot: u32) -> &[f32] {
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
    pub(super) fn check(&self, t: &Transition<'_>) {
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
    pub(super) fn next_step(&mut self) -> u64 {
        let s = self.inserted;
        self.inserted += 1;
        s
    }

    pub(super) fn write(&mut self, slot: u32, t: &Transition<'_>, step: u64) {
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
    pub(super) fn gather(&self, out: &mut Batch) {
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
pub(super) fn advise_huge_pages<T>(v: &mut [T]) {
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
    pub(super) dims: Dims,
    pub(super) slots: Vec<u32>,
    pub(super) obs: Vec<f32>,
    pub(super) next_obs: Vec<f32>,
    pub(super) action: Vec<f32>,
    pub(super) reward: Vec<f32>,
    pub(super) terminated: Vec<f32>,
    pub(super) mean: Vec<f32>,
    pub(super) log_std: Vec<f32>,
    pub(super) steps: Vec<u64>,
    /// Scratch: the drawn records as stored, `len × record words`.
    pub(super) rows: Vec<f32>,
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

    pub(super) fn resize(&mut self, n: usize) {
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
