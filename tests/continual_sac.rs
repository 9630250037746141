//! End-to-end tests of continual SAC at tiny scale: every buffer, the IRM penalty, a gravity
//! schedule appended to the observation, and a stopped run resuming bit-identically with its
//! whole replay database restored.

mod common;

use common::{TINY_SAC as TINY, assert_has, cascade, metrics_files, ok};
use std::fs;
use std::path::Path;

fn metrics(root: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    for agent in ["fifo", "reservoir", "half", "mtr", "mtr_irm"] {
        for f in ["episodes.csv", "evals.csv", "updates.csv"] {
            let p = root.join(agent).join("seed_5").join(f);
            out.push((
                format!("{agent}/{f}"),
                fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())),
            ));
        }
    }
    out.push((
        "summary.json".into(),
        fs::read(root.join("summary.json")).unwrap(),
    ));
    out
}

#[test]
fn every_buffer_runs_and_a_stopped_run_resumes_bit_identically() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("tiny.toml");
    fs::write(&cfg, TINY).unwrap();
    let cfg = cfg.to_str().unwrap();
    let (whole, parts) = (tmp.path().join("whole"), tmp.path().join("parts"));
    ok(&["run", cfg, "--out", whole.to_str().unwrap(), "-q"]);
    let root = whole.join("sac_tiny");
    assert_has(
        &root,
        &[
            "returns.png",
            "returns.svg",
            "eval_by_gravity.png",
            "summary.json",
        ],
    );
    let updates = fs::read_to_string(root.join("mtr_irm/seed_5/updates.csv")).unwrap();
    let last = updates.lines().last().unwrap();
    let irm: f64 = last.split(',').nth(4).unwrap().parse().unwrap();
    assert!(irm > 0.0, "the IRM agent logs a positive penalty: {last}");
    // Stop 3 episodes in (one checkpoint at step 400 behind), twice, then finish.
    ok(&[
        "run",
        cfg,
        "--out",
        parts.to_str().unwrap(),
        "-q",
        "--stop-after",
        "3",
    ]);
    let proot = parts.join("sac_tiny");
    ok(&["resume", proot.to_str().unwrap(), "-q", "--stop-after", "3"]);
    ok(&["resume", proot.to_str().unwrap(), "-q"]);
    assert_eq!(metrics(&root), metrics(&proot));
}

#[test]
fn irm_without_mtr_is_a_config_error() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("bad.toml");
    fs::write(
        &cfg,
        "name = \"b\"\n[continual_sac]\nenv = \"Pendulum-v1\"\ntotal_steps = 10\n\
         [[continual_sac.agents]]\nname = \"x\"\nirm = true\nreplay = { kind = \"fifo\" }\n",
    )
    .unwrap();
    let out = cascade(&[
        "run",
        cfg.to_str().unwrap(),
        "--out",
        tmp.path().to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("continual_sac.agents[0].irm"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

/// §5.8's options and the multitask (uniform) gravity, with two seeds: each of the two
/// shards runs half of the 3 × 2 grid, then `plot` draws the figure; the metrics equal those
/// of one un-sharded run bit for bit. A stopped run of the same config resumes bit-identically
/// (ReF-ER's β and the uniform gravity stream survive the checkpoint).
const OPTIONS: &str = r#"
name = "sac_options"
seeds = [1, 2]
[continual_sac]
env = "Pendulum-v1"
total_steps = 900
log_every = 50
checkpoint_every = 200
append_gravity = true
episode_steps = 100
sac = { hidden = [16, 16], batch_size = 16, learning_starts = 50 }
gravity = { kind = "uniform", from = 8.0, to = 12.0, interval = 100 }
eval = { every_episodes = 3, gravities = [8.0, 12.0] }
[[continual_sac.agents]]
name = "fifo_is"
replay = { kind = "fifo", capacity = 400 }
importance_sampling = "policy"
[[continual_sac.agents]]
name = "reservoir_refer"
replay = { kind = "reservoir", capacity = 400 }
refer = { c_max = 1.5, eta = 0.05 }
[[continual_sac.agents]]
name = "mtr_brac"
replay = { kind = "mtr", capacity = 400, nb = 4 }
brac_alpha = 0.1
"#;

#[test]
fn two_shards_then_plot_equal_one_run_and_options_resume_bit_identically() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("options.toml");
    fs::write(&cfg, OPTIONS).unwrap();
    let cfg = cfg.to_str().unwrap();
    let dir = |n: &str| tmp.path().join(n).to_str().unwrap().to_string();
    let (whole, sharded, parts) = (dir("whole"), dir("sharded"), dir("parts"));
    ok(&["run", cfg, "--out", &whole, "-q"]);
    let root = Path::new(&whole).join("sac_options");
    // Shard 1/2 first: order does not matter.
    ok(&["run", cfg, "--out", &sharded, "-q", "--shard", "1/2"]);
    let sroot = Path::new(&sharded).join("sac_options");
    assert!(
        !sroot.join("summary.json").exists(),
        "a shard draws no figure"
    );
    // Units 1, 3, 5 of the agent-major grid: fifo_is/seed 2, reservoir_refer/seed 2, ….
    assert!(sroot.join("fifo_is/seed_2/episodes.csv").exists());
    assert!(!sroot.join("fifo_is/seed_1").exists());
    ok(&["run", cfg, "--out", &sharded, "-q", "--shard", "0/2"]);
    ok(&["plot", sroot.to_str().unwrap()]);
    assert_eq!(metrics_files(&root), metrics_files(&sroot));
    // `resume` on a finished sharded directory skips every unit and re-plots.
    ok(&["resume", sroot.to_str().unwrap(), "-q"]);
    assert_eq!(metrics_files(&root), metrics_files(&sroot));

    // The options did something: IS weights above 1, ReF-ER's β moved, BRAC's KL logged.
    let last = |agent: &str, col: usize| -> f64 {
        let t = fs::read_to_string(root.join(agent).join("seed_1/updates.csv")).unwrap();
        t.lines()
            .last()
            .unwrap()
            .split(',')
            .nth(col)
            .unwrap()
            .parse()
            .unwrap()
    };
    assert!(last("fifo_is", 10) > 1.0);
    assert!(last("reservoir_refer", 12) < 1.0);
    assert!(last("mtr_brac", 13) > 0.0);
    // The training gravity varies (uniform, redrawn every 100 steps).
    let eps = fs::read_to_string(root.join("fifo_is/seed_1/episodes.csv")).unwrap();
    let gs: std::collections::BTreeSet<String> = eps
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(4).unwrap().to_string())
        .collect();
    assert!(gs.len() > 3, "{gs:?}");

    ok(&["run", cfg, "--out", &parts, "-q", "--stop-after", "4"]);
    let proot = Path::new(&parts).join("sac_options");
    ok(&["resume", proot.to_str().unwrap(), "-q"]);
    assert_eq!(metrics_files(&root), metrics_files(&proot));
}

#[test]
fn a_bad_shard_is_a_clear_error() {
    for bad in ["2/2", "1", "a/3", "-1/2", "0/0"] {
        let out = cascade(&["reproduce", "fig5.4", "--shard", bad]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success());
        assert!(
            err.contains("--shard: expected i/n with 0 ≤ i < n"),
            "{bad}: {err}"
        );
    }
}

#[test]
fn list_jobs_prints_one_command_per_shard_and_the_plot() {
    let out = cascade(&["reproduce", "fig5.4", "--scale", "0.01", "--list-jobs", "3"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 3 + 2, "{text}");
    assert_eq!(
        lines[0],
        "cascade reproduce fig5.4 --scale 0.01 --shard 0/3"
    );
    assert_eq!(lines[3], "cascade plot runs/fig5_4_halfcheetah_fixed");
    assert_eq!(lines[4], "cascade plot runs/fig5_4_ant_fixed");
}

/// Without the `mujoco` feature a MuJoCo config fails on one line saying what to do, before
/// making a run directory.
#[cfg(not(feature = "mujoco"))]
#[test]
fn mujoco_envs_without_the_feature_are_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let out_dir = tmp.path().join("out");
    let out = cascade(&[
        "reproduce",
        "fig5.5",
        "--out",
        out_dir.to_str().unwrap(),
        "-q",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("HalfCheetah-v5"), "{err}");
    assert!(err.contains("scripts/setup_mujoco.sh"), "{err}");
    assert!(err.contains("--features mujoco"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(!out_dir.join("fig5_5_halfcheetah_linear").exists());
}

/// Every chapter-5 figure end to end at a tiny scale: each catalogued config with one seed,
/// 16-unit networks, 300 steps (its gravity schedule compressed by the same `scale`),
/// 100-step episodes, evaluation after every episode and small buffers.
#[cfg(feature = "mujoco")]
#[test]
fn every_chapter_5_figure_runs_at_tiny_scale() {
    use cascade_rl::run::catalog;
    let tmp = tempfile::tempdir().unwrap();
    let figures = [
        "fig5.4", "fig5.5", "fig5.6", "fig5.7", "fig5.8", "fig5.9", "fig5.10", "fig5.11", "fig5.12",
    ];
    for fig in figures {
        for mut cfg in catalog::configs_for(fig).unwrap() {
            let c = cfg.continual_sac.as_mut().expect("a continual-SAC figure");
            cfg.seeds = vec![0];
            cfg.scale = 300.0 / c.total_steps as f64;
            c.episode_steps = Some(100);
            c.checkpoint_every = 150;
            c.log_every = 50;
            c.sac.hidden = vec![16, 16];
            c.sac.batch_size = 16;
            c.sac.learning_starts = 50;
            c.eval.every_episodes = 1;
            for a in &mut c.agents {
                a.options.replay.capacity = 200;
                a.options.replay.nb = a.options.replay.nb.min(4);
            }
            let (n_agents, per_g) = (c.agents.len(), c.eval.gravities.len() > 1);
            let name = cfg.name.clone();
            let path = tmp.path().join(format!("{name}.toml"));
            fs::write(&path, cfg.to_toml().unwrap()).unwrap();
            let out = tmp.path().join(fig);
            ok(&[
                "run",
                path.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
                "-q",
            ]);
            let root = out.join(&name);
            for f in ["returns.png", "returns.svg", "summary.json"] {
                assert!(root.join(f).exists(), "{fig}: {name}: missing {f}");
            }
            let summary: serde_json::Value =
                serde_json::from_str(&fs::read_to_string(root.join("summary.json")).unwrap())
                    .unwrap();
            let ranked = summary["ranking_final_train"].as_array().unwrap();
            assert_eq!(ranked.len(), n_agents, "{fig}: {summary}");
            assert_eq!(root.join("eval_by_gravity.png").exists(), per_g, "{fig}");
        }
    }
}
