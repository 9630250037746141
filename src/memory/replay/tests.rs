//! Tests of the replay buffers.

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
            let steps: Vec<u64> = m
                .sub_buffer(k)
                .iter()
                .map(|s| m.storage().step(s))
                .collect();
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

#[test]
fn fifo_ages_clear_and_position_follow_the_ring() {
    let mut rng = rng::stream(2, "replay");
    let mut b = Fifo::new(DIMS, 5).unwrap();
    // Not yet full: the j-th oldest is slot j.
    for i in 0..3 {
        push_numbered(&mut b, i, &mut rng);
    }
    let ages = |b: &Fifo| -> Vec<u64> {
        (0..b.len())
            .map(|j| b.storage().step(b.oldest(j)))
            .collect()
    };
    assert_eq!((ages(&b), b.write_position()), (vec![0, 1, 2], 3));
    // Wrapped: oldest first from the write position.
    for i in 3..8 {
        push_numbered(&mut b, i, &mut rng);
    }
    assert_eq!((ages(&b), b.write_position()), (vec![3, 4, 5, 6, 7], 3));
    // A position set from another buffer's reads back the same.
    let mut c = b.clone();
    c.clear();
    assert_eq!((c.len(), c.write_position(), c.inserted()), (0, 0, 8));
    c.set_position(3, 5).unwrap();
    assert_eq!(c, b);
    assert!(c.set_position(5, 5).is_err() && c.set_position(2, 1).is_err());
    c.set_position(1, 1).unwrap();
    assert_eq!(c.storage().step(c.oldest(0)), 5);
}
