//! The soft Q-learning agent's per-step paths allocate nothing in steady state: acting (batch-1
//! forward + soft-policy draw, every environment step), the online agent's
//! observe-and-update (one single-sample update and one Benna-Fusi chain step per step), and
//! the multi-task agent's end-of-episode batch of 64 sequential single-sample updates.
//! Counted with a global allocator wrapper; this test binary holds only this test, so nothing
//! else allocates while it counts.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

use cascade_rl::agent::soft_q::{ChainSpec, Consolidation, SoftQ, SoftQParams};
use cascade_rl::rng;

struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

// SAFETY: forwards to the system allocator, only counting calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn acting_and_online_updates_do_not_allocate() {
    let mut multi = SoftQ::new(
        4,
        2,
        2,
        SoftQParams::default(),
        Consolidation::None,
        rng::stream(0, "a"),
    )
    .unwrap();
    let mut online = SoftQ::new(
        4,
        2,
        1,
        SoftQParams::online(),
        Consolidation::BennaFusi(ChainSpec {
            g12: 0.01,
            ..ChainSpec::default()
        }),
        rng::stream(1, "a"),
    )
    .unwrap();
    let obs: Vec<Vec<f64>> = (0..100)
        .map(|i| {
            let t = i as f64 * 0.01;
            vec![t, -t, 0.5 * t, 0.02]
        })
        .collect();
    // Fill the replay to capacity: its buffers are preallocated, and the sample buffer then
    // reaches its final size in the warm-up.
    for i in 0..2000 {
        let (o, n) = (&obs[i % 100], &obs[(i + 1) % 100]);
        multi.observe(o, i % 2, 1.0, n, i % 50 == 0, false).unwrap();
    }
    let mut step = |count: bool| {
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        for (i, o) in obs.iter().enumerate() {
            multi.set_epsilon(if i % 2 == 0 { 0.0 } else { 0.5 });
            let _ = multi.act(o);
            let _ = multi.act_test(o);
            let a = online.act(o);
            let next = &obs[(i + 1) % obs.len()];
            online.observe(o, a, 1.0, next, false, false).unwrap();
            multi.observe(o, a, 1.0, next, false, false).unwrap();
            if i % 25 == 0 {
                assert_eq!(multi.train().unwrap().unwrap().updates, 64);
            }
        }
        let n = ALLOCATIONS.load(Ordering::Relaxed) - before;
        if count {
            assert_eq!(n, 0, "{n} allocations in 100 steady-state steps");
        }
    };
    step(false); // warm-up: workspaces and scratch buffers reach their sizes
    step(true);
    assert_eq!(online.updates(), 200);
}
