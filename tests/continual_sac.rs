//! End-to-end tests of continual SAC at tiny scale: every buffer, the IRM penalty, a gravity
//! schedule appended to the observation, and a stopped run resuming bit-identically with its
//! whole replay database restored.

use std::fs;
use std::path::Path;
use std::process::{Command, Output};

fn cascade(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cascade"))
        .args(args)
        .output()
        .expect("cascade runs")
}

fn ok(args: &[&str]) {
    let out = cascade(args);
    assert!(
        out.status.success(),
        "cascade {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

const TINY: &str = r#"
name = "sac_tiny"
seeds = [5]
[continual_sac]
env = "Pendulum-v1"
total_steps = 1400
log_every = 50
checkpoint_every = 300
append_gravity = true
sac = { hidden = [16, 16], batch_size = 16, learning_starts = 50 }
gravity = { kind = "sine", from = 8.0, to = 12.0, steps = 1400, interval = 100 }
eval = { every_episodes = 2, gravities = [8.0, 12.0] }
[[continual_sac.agents]]
name = "fifo"
replay = { kind = "fifo", capacity = 500 }
[[continual_sac.agents]]
name = "reservoir"
replay = { kind = "reservoir", capacity = 500 }
[[continual_sac.agents]]
name = "half"
replay = { kind = "half_reservoir_fifo", capacity = 500 }
[[continual_sac.agents]]
name = "mtr"
replay = { kind = "mtr", capacity = 500, nb = 5 }
[[continual_sac.agents]]
name = "mtr_irm"
replay = { kind = "mtr", capacity = 500, nb = 5 }
irm = true
"#;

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
    for f in [
        "returns.png",
        "returns.svg",
        "eval_by_gravity.png",
        "summary.json",
    ] {
        assert!(root.join(f).exists(), "missing {f}");
    }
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
