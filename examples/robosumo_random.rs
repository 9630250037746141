//! Random-policy statistics of the RoboSumo Ant-vs-Ant ring (issue 13): both players act
//! uniformly at random in [−1, 1]; episode `i` is reset with seed `i` and draws its actions
//! from its own stream, so the per-episode results do not depend on how episodes are spread
//! over threads — the printed digest is the same for every thread count.
//!
//! ```sh
//! cargo run --release --features mujoco --example robosumo_random -- [episodes] [threads] [limit]
//! ```
//! (defaults 1000, 1, 500). Prints the mean episode length, the outcome frequencies, the
//! digest of every episode's (length, outcome), and the env steps per second (both players
//! stepped) over the whole run.

use cascade_rl::env::robosumo::{ACT_DIM, Outcome, RoboSumo, TRAIN_STEPS};
use rand::Rng as _;
use rayon::prelude::*;

fn episode(env: &mut RoboSumo, i: u64) -> (u32, Outcome) {
    env.reset(Some(i));
    let mut rng = cascade_rl::rng::stream(i, "robosumo_random_policy");
    loop {
        let a: [[f64; ACT_DIM]; 2] =
            std::array::from_fn(|_| std::array::from_fn(|_| rng.random_range(-1.0..=1.0)));
        if let Some(o) = env.step([&a[0], &a[1]]).outcome {
            return (env.steps(), o);
        }
    }
}

fn main() {
    let args: Vec<u64> = std::env::args()
        .skip(1)
        .map(|a| {
            a.parse()
                .expect("arguments: [episodes] [threads] [limit], whole numbers")
        })
        .collect();
    let episodes = args.first().copied().unwrap_or(1000);
    let threads = args.get(1).copied().unwrap_or(1) as usize;
    let limit = args.get(2).copied().unwrap_or(u64::from(TRAIN_STEPS)) as u32;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a thread pool");
    let t0 = std::time::Instant::now();
    let results: Vec<(u32, Outcome)> = pool.install(|| {
        (0..episodes)
            .into_par_iter()
            .map_init(
                || RoboSumo::new(limit).expect("the scene compiles"),
                episode,
            )
            .collect()
    });
    let secs = t0.elapsed().as_secs_f64();
    let steps: u64 = results.iter().map(|r| u64::from(r.0)).sum();
    let count = |f: &dyn Fn(Outcome) -> bool| results.iter().filter(|r| f(r.1)).count();
    let n = results.len() as f64;
    let pct = |k: usize| 100.0 * k as f64 / n;
    let (w0, w1) = (
        count(&|o| o == Outcome::Win(0)),
        count(&|o| o == Outcome::Win(1)),
    );
    let (both, draw) = (
        count(&|o| o == Outcome::BothOut),
        count(&|o| o == Outcome::Draw),
    );
    // FNV-1a over (length, outcome) of every episode in order.
    let digest = results
        .iter()
        .fold(0xcbf2_9ce4_8422_2325u64, |h, (len, o)| {
            let code = match o {
                Outcome::Win(p) => *p as u64,
                Outcome::BothOut => 2,
                Outcome::Draw => 3,
            };
            [u64::from(*len), code]
                .iter()
                .fold(h, |h, &x| (h ^ x).wrapping_mul(0x0100_0000_01b3))
        });
    println!("episodes {episodes}, limit {limit}, threads {threads}");
    println!("mean episode length {:.2} steps", steps as f64 / n);
    println!(
        "player 0 wins {w0} ({:.1} %), player 1 wins {w1} ({:.1} %), both out {both} ({:.1} %), \
         draws {draw} ({:.1} %)",
        pct(w0),
        pct(w1),
        pct(both),
        pct(draw)
    );
    println!("digest {digest:016x}");
    println!(
        "{steps} env steps in {secs:.1} s: {:.0} env steps/s (both players stepped)",
        steps as f64 / secs
    );
}
