//! A checkpoint altered after it was written is never trusted: one flipped bit anywhere in it
//! (seeded trials in its 8-byte length, its run state, its stamp, its checksum, its format
//! marker and each tensor) or a cut inside its tensors' data is refused by `cascade resume` in
//! one line naming the unit and the file, every file of the run is left as it was, and
//! `cascade status` shows the unit as `damaged` — for every experiment kind of the default
//! build, each on one stopped unit copied per trial (self-play and its snapshots:
//! tests/self_play.rs). And a checkpoint of the format before checksums, from a committed run
//! archive, is still read.

mod common;
mod integrity;

use std::fs;
use std::path::Path;

use cascade_rl::run::rundir::{self, Format, Role};
use common::{TINY_DEEP_Q, TINY_GRIDWORLD, TINY_PC, TINY_SAC, ok, path, write};

/// Run `cfg_text` (an experiment of one unit, `unit`, named `name`) under `tmp`, stopped
/// after `stop_after` of its units, and return the run directory; its unit has a checkpoint
/// and is shown as stopped.
fn stopped_run(
    tmp: &Path,
    cfg_text: &str,
    name: &str,
    unit: &str,
    stop_after: &str,
) -> std::path::PathBuf {
    let cfg = write(tmp, "one_unit.toml", cfg_text);
    let out = tmp.join("run");
    ok(&[
        "run",
        path(&cfg),
        "--out",
        path(&out),
        "-q",
        "--stop-after",
        stop_after,
    ]);
    let root = out.join(name);
    let j: serde_json::Value =
        serde_json::from_str(&ok(&["status", path(&root), "--json"])).unwrap();
    assert_eq!(j["units"].as_array().unwrap().len(), 1, "one unit: {j}");
    assert_eq!(j["units"][0]["unit"], unit);
    assert_eq!(j["units"][0]["state"], "stopped", "{j}");
    root
}

/// The flip and cut trials on the checkpoint of the one unit of `cfg_text`.
fn damaged_checkpoints_are_refused(
    cfg_text: &str,
    name: &str,
    unit: &str,
    stop_after: &str,
    seed: u64,
) {
    let tmp = tempfile::tempdir().unwrap();
    let root = stopped_run(tmp.path(), cfg_text, name, unit, stop_after);
    let good = fs::read(root.join(unit).join("checkpoint.safetensors")).unwrap();
    let damages = integrity::damages(&good, seed, 3, 3);
    let n = integrity::each_damage_refused(&root, unit, &[], &tmp.path().join("trials"), &damages);
    let regions: Vec<String> = integrity::regions(&good).into_iter().map(|r| r.0).collect();
    eprintln!("{unit}: {n} damaged copies refused; regions {regions:?}");
    assert!(n >= 3 * 6 + 3, "{n} trials");
    // The unaltered checkpoint still resumes.
    ok(&["resume", path(&root), "-q"]);
}

/// `text` with its seeds replaced by `seeds`.
fn seeds(text: &str, from: &str, to: &str) -> String {
    assert!(text.contains(from), "{from}");
    text.replace(from, to)
}

/// `text` up to its first `[[<section>.agents]]`, then `agent` (one agent's table).
fn only_agent(text: &str, section: &str, agent: &str) -> String {
    let at = text.find(&format!("[[{section}.agents]]")).unwrap();
    format!("{}{agent}", &text[..at])
}

#[test]
fn a_damaged_gridworld_checkpoint_is_refused_and_shown_damaged() {
    let text = seeds(TINY_GRIDWORLD, "seeds = [3, 4]", "seeds = [3]")
        + "\n[[gridworld.agents]]\nname = \"benna_fusi\"\nconsolidation = \"benna_fusi\"\n";
    damaged_checkpoints_are_refused(&text, "tiny", "benna_fusi/seed_3", "30", 1);
}

#[test]
fn a_damaged_deep_q_checkpoint_is_refused_and_shown_damaged() {
    let text = seeds(TINY_DEEP_Q, "seeds = [5, 6]", "seeds = [5]").replace(
        "[[deep_q.agents]]\nname = \"control\"\nconsolidation = \"none\"\n",
        "",
    );
    damaged_checkpoints_are_refused(&text, "tiny_deep", "bf/seed_5", "10", 2);
}

#[test]
fn a_damaged_sac_checkpoint_is_refused_and_shown_damaged() {
    let text = only_agent(
        TINY_SAC,
        "continual_sac",
        "[[continual_sac.agents]]\nname = \"mtr\"\nreplay = { kind = \"mtr\", capacity = 500, nb = 5 }\n",
    );
    damaged_checkpoints_are_refused(&text, "sac_tiny", "mtr/seed_5", "3", 3);
}

#[test]
fn a_damaged_policy_consolidation_checkpoint_is_refused_and_shown_damaged() {
    let text = only_agent(
        TINY_PC,
        "policy_consolidation",
        "[[policy_consolidation.agents]]\nname = \"pc\"\nobjective = \"cascade\"\nbeta = 0.5\nn_policies = 3\n",
    );
    damaged_checkpoints_are_refused(&text, "pc_tiny", "pc/seed_3", "3", 4);
}

/// A checkpoint moved over from a snapshot's place (a file of the other role) is refused as
/// well, and so is an empty file.
#[test]
fn a_snapshot_or_an_empty_file_in_place_of_a_checkpoint_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let text = seeds(TINY_GRIDWORLD, "seeds = [3, 4]", "seeds = [3]")
        + "\n[[gridworld.agents]]\nname = \"control\"\nconsolidation = \"none\"\n";
    let root = stopped_run(tmp.path(), &text, "tiny", "control/seed_3", "30");
    let ck = root.join("control/seed_3/checkpoint.safetensors");
    let loaded = rundir::load_checkpoint::<serde_json::Value>(&ck)
        .unwrap()
        .unwrap();
    assert_eq!(loaded.format, Format::Checked);
    let tensors: Vec<(String, Vec<f64>)> = loaded.f64s.into_iter().collect();
    let views: Vec<(&str, rundir::Tensor<'_>)> = tensors
        .iter()
        .map(|(n, v)| (n.as_str(), rundir::Tensor::F64(v)))
        .collect();
    rundir::save(
        &ck,
        Role::Snapshot,
        &views,
        &loaded.state,
        loaded.stamp.as_ref(),
    )
    .unwrap();
    integrity::resume_refused_and_status_damaged(
        &root,
        "control/seed_3",
        &[],
        "a snapshot in its place",
    );
    fs::write(&ck, b"").unwrap();
    integrity::resume_refused_and_status_damaged(&root, "control/seed_3", &[], "an empty file");
}

/// The committed self-play archive (written before checksums): its checkpoint and a snapshot
/// are read as the old format, `cascade status` shows the unit as it stood (not damaged),
/// and the tournament's check accepts the snapshot. Only three files are taken out of it.
#[test]
fn checkpoints_and_snapshots_of_the_format_before_checksums_are_still_read() {
    let archive = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("docs/results/fig4_3_self_play_reduced/self_play_run.tar.xz");
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("fig4_3_self_play_reduced");
    let members = [
        "config.toml",
        "pc/seed_0/checkpoint.safetensors",
        "pc/seed_0/snapshots/update_0000080.safetensors",
    ];
    let mut tar = std::process::Command::new("tar");
    tar.arg("-xJf").arg(&archive).arg("-C").arg(tmp.path());
    for m in members {
        tar.arg(format!("fig4_3_self_play_reduced/{m}"));
    }
    let status = tar.status().expect("tar runs (with xz)");
    assert!(
        status.success(),
        "tar could not extract {members:?} from {}",
        archive.display()
    );

    let ck = root.join("pc/seed_0/checkpoint.safetensors");
    let head = rundir::read_checkpoint_head(&ck).unwrap().unwrap();
    assert_eq!(head.format, Format::Unchecked);
    assert!(head.stamp.is_some(), "a stamped checkpoint of format 1");
    let loaded = rundir::load_checkpoint::<serde_json::Value>(&ck)
        .unwrap()
        .unwrap();
    assert_eq!(loaded.format, Format::Unchecked);
    assert!(!loaded.f32s.is_empty() && !loaded.f64s.is_empty());
    let snap = root.join("pc/seed_0/snapshots/update_0000080.safetensors");
    let s = rundir::load::<serde_json::Value>(&snap, Role::Snapshot)
        .unwrap()
        .unwrap();
    assert_eq!(
        (s.format, s.state["update"].as_u64()),
        (Format::Unchecked, Some(80))
    );
    // An old checkpoint (it has a stamp) is no snapshot. (An old snapshot read as a
    // checkpoint has no stamp, as the checkpoints before stamps: its run state is what a
    // resume refuses it for.)
    let why = rundir::read_head(&ck, Role::Snapshot)
        .unwrap_err()
        .to_string();
    assert!(why.contains("not a snapshot"), "{why}");

    let j: serde_json::Value =
        serde_json::from_str(&ok(&["status", path(&root), "--json"])).unwrap();
    let unit = j["units"]
        .as_array()
        .unwrap()
        .iter()
        .find(|u| u["unit"] == "pc/seed_0")
        .unwrap();
    assert!(
        unit["state"] == "finished" || unit["state"] == "stopped",
        "{unit}"
    );
    assert!(unit["done"].as_u64().unwrap() > 0, "{unit}");

    let cfg = cascade_rl::experiment::ExperimentConfig::load(&root.join("config.toml")).unwrap();
    let want = cfg.unit_identity(0, 0).unwrap();
    assert_eq!(want.unit, "pc/seed_0");
    let snaps =
        cascade_rl::experiment::self_play::checked_snapshots(&root.join("pc/seed_0"), &want)
            .unwrap();
    assert_eq!(snaps.len(), 1);
    assert_eq!(snaps[0].0, 80);
}
