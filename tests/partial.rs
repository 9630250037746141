//! Partial and damaged data (issue 28): `cascade plot` / `cascade report` on a stopped run of
//! each default-build kind say PARTIAL with every unfinished unit's progress (summary.json,
//! figure titles, report.md/csv/json), measure only what every included unit ran (an epoch
//! that never ran is neither "criterion never met" nor "never relearnt", final performance is
//! the last epoch within the horizon), list a unit without data as not started; a NaN in a
//! log a figure reads is refused in one line naming the file, line and column, and changes
//! nothing; a finished run carries none of it.

mod common;

use std::fs;
use std::path::{Path, PathBuf};

use common::{TINY_DEEP_Q, assert_refused_in_one_line, cascade, cell, ok, path, table, write};
use serde_json::Value;

fn json(p: &Path) -> Value {
    serde_json::from_str(&fs::read_to_string(p).unwrap()).unwrap()
}

/// `n` with thousands separators, as the marker writes it.
fn common_thousands(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * b.abs().max(1.0)
}

/// The unit `unit` of summary.json's `partial` field.
fn unit<'a>(summary: &'a Value, unit: &str) -> &'a Value {
    summary["partial"]["units"]
        .as_array()
        .expect("a partial field with units")
        .iter()
        .find(|u| u["unit"] == unit)
        .unwrap_or_else(|| panic!("no unit {unit}"))
}

/// Rows of a CSV log: its header and each line's fields.
fn csv(p: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = fs::read_to_string(p).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    (header, rows)
}

/// Column `name` of `rows` as numbers.
fn column(header: &[String], rows: &[Vec<String>], name: &str) -> Vec<f64> {
    let c = header.iter().position(|h| h == name).unwrap();
    rows.iter().map(|r| r[c].parse().unwrap()).collect()
}

/// The figure's SVG, which holds its title and note as text.
fn svg(root: &Path, stem: &str) -> String {
    fs::read_to_string(root.join(format!("{stem}.svg"))).unwrap()
}

/// A copy of the run directory `from` at `to` (every file, checkpoints included).
fn copy_dir(from: &Path, to: &Path) {
    for (p, bytes) in common::snapshot(from) {
        let dest = to.join(p.strip_prefix(from).unwrap());
        fs::create_dir_all(dest.parent().unwrap()).unwrap();
        fs::write(dest, bytes).unwrap();
    }
}

/// `log` with its data row `row` (1-based, after the header) holding `NaN` in `column`.
fn inject_nan(log: &Path, row: usize, column: &str) {
    let text = fs::read_to_string(log).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let c = lines[0].split(',').position(|h| h == column).unwrap();
    let mut fields: Vec<String> = lines[row].split(',').map(String::from).collect();
    fields[c] = "NaN".into();
    lines[row] = fields.join(",");
    fs::write(log, lines.join("\n") + "\n").unwrap();
}

/// A copy of `root` with a NaN in `log`'s row `row`, `column`: `cascade plot` and `cascade
/// report` refuse it in one line naming the file, its line and the column, and change no file.
fn nan_is_refused(tmp: &Path, root: &Path, log: &str, row: usize, column: &str) {
    let copy = tmp.join(format!(
        "nan_{}",
        root.file_name().unwrap().to_string_lossy()
    ));
    copy_dir(root, &copy);
    inject_nan(&copy.join(log), row, column);
    let before = common::snapshot(&copy);
    let line = format!("line {}, column '{column}'", row + 1);
    for args in [vec!["plot", path(&copy)], vec!["report", path(&copy)]] {
        assert_refused_in_one_line(&cascade(&args), &[log, &line, "NaN"]);
    }
    assert!(
        common::snapshot(&copy) == before,
        "a refused plot changed files"
    );
}

/// `cfg` run into `dir/out` stopped after `stop` episodes of each unit; the run directory.
fn stopped_run(dir: &Path, name: &str, text: &str, stop: u64) -> PathBuf {
    run_with(dir, name, text, &["--stop-after", &stop.to_string()])
}

/// `cfg` run quietly into `dir/out` with the extra arguments `args`; the run directory.
fn run_with(dir: &Path, name: &str, text: &str, args: &[&str]) -> PathBuf {
    let cfg = write(dir, &format!("{name}.toml"), text);
    let out = dir.join("out");
    let mut argv = vec!["run", path(&cfg), "--out", path(&out), "-q"];
    argv.extend_from_slice(args);
    ok(&argv);
    let toml: toml::Table = text.parse().unwrap();
    out.join(toml["name"].as_str().unwrap())
}

#[test]
fn a_finished_run_says_nothing_of_partial() {
    let tmp = tempfile::tempdir().unwrap();
    let root = common::tiny_gridworld_run(tmp.path(), None);
    assert!(json(&root.join("summary.json")).get("partial").is_none());
    assert!(json(&root.join("report.json")).get("partial").is_none());
    for f in ["report.md", "report.csv", "report.html", "fig3_2.svg"] {
        let text = fs::read_to_string(root.join(f)).unwrap();
        assert!(!text.contains("PARTIAL"), "{f} says PARTIAL");
    }
}

#[test]
fn a_stopped_grid_world_run_is_reported_as_partial_over_the_epochs_that_ran() {
    let tmp = tempfile::tempdir().unwrap();
    // 4 epochs of 40 episodes: every unit stops in epoch 2 (2 complete epochs) ...
    let root = common::tiny_gridworld_run(tmp.path(), Some(90));
    // ... but control/seed_3 (unit 0 of 6), which runs into epoch 3; and one unit has no data.
    ok(&[
        "resume",
        path(&root),
        "-q",
        "--shard",
        "0/6",
        "--stop-after",
        "50",
    ]);
    fs::remove_dir_all(root.join("modified_benna_fusi/seed_4")).unwrap();
    ok(&["plot", path(&root)]);

    let s = json(&root.join("summary.json"));
    let p = &s["partial"];
    assert_eq!(
        p["marker"],
        "PARTIAL: 6 of 6 units unfinished (5 stopped at 2–3 of 4 epochs, 1 not started)"
    );
    assert_eq!(p["counts"], "epochs");
    let u = unit(&s, "control/seed_3");
    assert_eq!(
        (&u["done"], &u["total"], &u["state"]),
        (&3.into(), &4.into(), &"partial".into())
    );
    let u = unit(&s, "benna_fusi/seed_4");
    assert_eq!((&u["done"], &u["state"]), (&2.into(), &"partial".into()));
    assert_eq!(
        unit(&s, "modified_benna_fusi/seed_4")["state"],
        "not_started"
    );
    for h in p["horizons"].as_array().unwrap() {
        assert_eq!(h["done"], 2, "{h}");
    }
    let fig = svg(&root, "fig3_2");
    assert!(fig.contains("PARTIAL RUN") && fig.contains("6 of 6 units unfinished"));

    // The report: marked in every format, the units' progress as structured fields.
    let md = fs::read_to_string(root.join("report.md")).unwrap();
    assert!(!md.contains("   "), "a note with a run of spaces: {md}");
    assert!(
        md.starts_with("# Continual-learning report: tiny — PARTIAL\n"),
        "{md}"
    );
    assert!(
        md.contains("> tiny: PARTIAL: 6 of 6 units unfinished"),
        "{md}"
    );
    assert!(
        md.contains("modified_benna_fusi/seed_4 (not started)"),
        "{md}"
    );
    assert!(
        md.contains("metrics over epochs 0–1 only (2 of 4)")
            && md.contains("final performance at epoch 0 for goal"),
        "{md}"
    );
    let r = json(&root.join("report.json"));
    assert_eq!(r["partial"][0]["run"], "tiny");
    assert_eq!(r["partial"][0]["units"].as_array().unwrap().len(), 6);
    let csv_text = fs::read_to_string(root.join("report.csv")).unwrap();
    assert!(
        csv_text.contains("\npartial,run,epochs,tiny,,,,,,,\"PARTIAL: 6 of 6 units unfinished"),
        "{csv_text}"
    );
    assert!(
        fs::read_to_string(root.join("report.html"))
            .unwrap()
            .contains("— PARTIAL")
    );

    // Final performance: each goal's last epoch within the horizon (epoch 0 and 1), over the
    // included seeds; control/seed_3's epoch 2 is not used, nor the unit without data.
    let fin = table(&r, "final_episode_length");
    let goals: Vec<String> = fin["settings"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| g.as_str().unwrap().to_string())
        .collect();
    assert_eq!(goals.len(), 2);
    let mut never = 0;
    for a in s["agents"].as_array().unwrap() {
        let name = a["name"].as_str().unwrap();
        let seeds: Vec<usize> = if name == "modified_benna_fusi" {
            vec![0]
        } else {
            vec![0, 1]
        };
        let per_seed = a["mean_length"]["per_seed"].as_array().unwrap();
        for (e, goal) in goals.iter().enumerate() {
            let want = mean(
                &seeds
                    .iter()
                    .map(|&k| per_seed[k][e].as_f64().unwrap())
                    .collect::<Vec<_>>(),
            );
            let c = cell(fin, name, goal);
            assert!(
                close(c["mean"].as_f64().unwrap(), want),
                "{name} {goal}: {c} vs {want}"
            );
            assert_eq!(c["seeds"], seeds.len());
        }
        for col in ["time_to_first_reward", "time_to_good_policy"] {
            let per_seed = a[col]["per_seed"].as_array().unwrap();
            never += seeds
                .iter()
                .map(|&k| (0..2).filter(|&e| per_seed[k][e].is_null()).count())
                .sum::<usize>();
        }
    }
    // No revisit ran in every included unit: no value, and no "never met" counted for one.
    let t = table(&r, "time_to_first_reward");
    for a in ["control", "benna_fusi", "modified_benna_fusi"] {
        assert!(cell(t, a, "all revisits (none in epochs 0–1)").is_null());
    }
    let counted = if never > 0 {
        format!("{never} agent-seed-epoch times are missing (criterion never met in the epoch)")
    } else {
        "criterion never met".into()
    };
    assert_eq!(md.contains(&counted), never > 0, "{md}");

    // A NaN in the epochs log: refused, nothing changed.
    nan_is_refused(
        tmp.path(),
        &root,
        "benna_fusi/seed_3/epochs.csv",
        2,
        "mean_length",
    );

    // An agent none of whose units started is listed, drawn without a curve, and the rest
    // is reported.
    fs::remove_dir_all(root.join("benna_fusi")).unwrap();
    ok(&["report", path(&root)]);
    assert!(svg(&root, "fig3_2").contains("benna_fusi (no data yet)"));
    let s = json(&root.join("summary.json"));
    assert_eq!(unit(&s, "benna_fusi/seed_3")["state"], "not_started");
    let r = json(&root.join("report.json"));
    let fin = table(&r, "final_episode_length");
    assert!(cell(fin, "benna_fusi", &goals[0]).is_null());
    assert!(!cell(fin, "control", &goals[0]).is_null());
}

#[test]
fn a_stopped_deep_q_run_measures_final_performance_at_the_last_epoch_every_seed_ran() {
    let tmp = tempfile::tempdir().unwrap();
    // 4 epochs of 30 episodes (Cart-Pole, Catcher, Cart-Pole, Catcher): every unit stops in
    // epoch 2, control/seed_5 (unit 0 of 4) in epoch 3; bf/seed_6 has no data.
    let root = stopped_run(tmp.path(), "deep", TINY_DEEP_Q, 70);
    ok(&[
        "resume",
        path(&root),
        "-q",
        "--shard",
        "0/4",
        "--stop-after",
        "35",
    ]);
    fs::remove_dir_all(root.join("bf/seed_6")).unwrap();
    let (_, rows) = csv(&root.join("control/seed_5/epochs.csv"));
    assert_eq!(rows.len(), 3);
    ok(&["report", path(&root)]);

    let s = json(&root.join("summary.json"));
    assert_eq!(
        s["partial"]["marker"],
        "PARTIAL: 4 of 4 units unfinished (3 stopped at 2–3 of 4 epochs, 1 not started)"
    );
    assert_eq!(unit(&s, "control/seed_5")["done"], 3);
    assert_eq!(unit(&s, "bf/seed_6")["state"], "not_started");
    assert!(svg(&root, "fig_tiny").contains("PARTIAL RUN"));

    let r = json(&root.join("report.json"));
    let md = fs::read_to_string(root.join("report.md")).unwrap();
    assert!(!md.contains("   "), "a note with a run of spaces: {md}");
    assert!(
        md.contains("final performance at epoch 0 (cart_pole), epoch 1 (catcher)"),
        "{md}"
    );
    assert!(md.contains("bf/seed_6 (not started)"), "{md}");
    // Only control/seed_5 ran Cart-Pole's revisit (epoch 2): no revisit time, rather than the
    // other seed's epoch 2 counted as "never relearnt".
    let ttl = table(&r, "time_to_relearn");
    for a in ["control", "bf"] {
        assert!(cell(ttl, a, "cart_pole: revisits").is_null(), "{a}");
    }
    // Final and mean test return: epoch 0 for Cart-Pole, epoch 1 for Catcher, over the
    // included seeds (control: both; bf: seed 5).
    let fin = table(&r, "final_test_return");
    let area = table(&r, "mean_test_return");
    for a in s["agents"].as_array().unwrap() {
        let name = a["name"].as_str().unwrap();
        let seeds: Vec<usize> = if name == "bf" { vec![0] } else { vec![0, 1] };
        for t in a["tasks"].as_array().unwrap() {
            let task = t["task"].as_str().unwrap();
            let per_seed = t["mean_test_return"]["per_seed"].as_array().unwrap();
            let want = mean(
                &seeds
                    .iter()
                    .map(|&k| per_seed[k][0].as_f64().unwrap())
                    .collect::<Vec<_>>(),
            );
            for tab in [fin, area] {
                let c = cell(tab, name, task);
                assert!(
                    close(c["mean"].as_f64().unwrap(), want),
                    "{name} {task}: {c} vs {want}"
                );
                assert_eq!(c["seeds"], seeds.len());
            }
        }
    }

    nan_is_refused(
        tmp.path(),
        &root,
        "control/seed_6/epochs.csv",
        1,
        "mean_test_return",
    );
}

#[test]
fn a_stopped_continual_sac_run_measures_its_finals_within_the_steps_that_ran() {
    let tmp = tempfile::tempdir().unwrap();
    // Pendulum episodes are 200 steps: 4 episodes, 800 of 1,400 steps.
    let root = stopped_run(
        tmp.path(),
        "sac",
        &common::with_agents(common::TINY_SAC, "continual_sac", &["fifo", "mtr"]),
        4,
    );
    ok(&["report", path(&root)]);
    let s = json(&root.join("summary.json"));
    assert_eq!(
        s["partial"]["marker"],
        "PARTIAL: fifo/seed_5 800 of 1,400 steps, mtr/seed_5 800 of 1,400 steps"
    );
    assert!(svg(&root, "returns").contains("PARTIAL RUN"));
    let r = json(&root.join("report.json"));
    let train = table(&r, "final_train_return");
    let fin = table(&r, "final_eval_return");
    for a in ["fifo", "mtr"] {
        // The last tenth of the 800 steps that ran (not of the 1,400 that did not).
        let (h, rows) = csv(&root.join(a).join("seed_5/episodes.csv"));
        let (step, ret) = (column(&h, &rows, "step"), column(&h, &rows, "return"));
        let tail: Vec<f64> = step
            .iter()
            .zip(&ret)
            .filter(|(s, _)| **s > 720.0)
            .map(|(_, r)| *r)
            .collect();
        let c = cell(train, a, "training (current gravity)");
        assert!(close(c["mean"].as_f64().unwrap(), mean(&tail)), "{a}: {c}");
        // Two evaluation bins of 700 steps: only the first lies within the 800 steps, so
        // the final evaluation is the one at step 400.
        let (h, rows) = csv(&root.join(a).join("seed_5/evals.csv"));
        let (step, g, ret) = (
            column(&h, &rows, "step"),
            column(&h, &rows, "gravity"),
            column(&h, &rows, "return"),
        );
        let at = |gravity: f64| {
            (0..step.len())
                .find(|&i| step[i] == 400.0 && g[i] == gravity)
                .map(|i| ret[i])
                .unwrap()
        };
        assert!(close(
            cell(fin, a, "g = 8")["mean"].as_f64().unwrap(),
            at(8.0)
        ));
    }
    let md = fs::read_to_string(root.join("report.md")).unwrap();
    assert!(md.contains("fifo: steps 0–800 of 1,400"), "{md}");

    nan_is_refused(tmp.path(), &root, "mtr/seed_5/evals.csv", 1, "return");
}

#[test]
fn a_stopped_policy_consolidation_run_averages_only_the_steps_that_ran() {
    let tmp = tempfile::tempdir().unwrap();
    // 6 episodes: about half of the 2,560 steps.
    let root = stopped_run(
        tmp.path(),
        "pc",
        &common::with_agents(common::TINY_PC, "policy_consolidation", &["pc", "clip"]),
        6,
    );
    ok(&["plot", path(&root)]);
    let s = json(&root.join("summary.json"));
    // How far each unit got: the step its last logged episode ended at.
    let done = |a: &str| {
        let (h, rows) = csv(&root.join(a).join("seed_3/episodes.csv"));
        column(&h, &rows, "step").into_iter().fold(0.0, f64::max)
    };
    let (d_pc, d_clip) = (done("pc"), done("clip"));
    assert!(d_pc > 0.0 && d_pc < 2560.0 && d_clip > 0.0 && d_clip < 2560.0);
    let steps = |d: f64| common_thousands(d as u64);
    assert_eq!(
        s["partial"]["marker"],
        format!(
            "PARTIAL: pc/seed_3 {} of 2,560 steps, clip/seed_3 {} of 2,560 steps",
            steps(d_pc),
            steps(d_clip)
        )
    );
    let horizon = d_pc.min(d_clip);
    assert!(svg(&root, "reward").contains("PARTIAL RUN"));
    let r = json(&root.join("report.json"));
    for a in ["pc", "clip"] {
        let (h, rows) = csv(&root.join(a).join("seed_3/episodes.csv"));
        let (step, ret) = (column(&h, &rows, "step"), column(&h, &rows, "return"));
        // Over the steps both units ran (the horizon): the mean, and the last tenth, present
        // rather than dropped for lack of episodes in the last tenth of the 2,560 steps.
        let within = |lo: f64| -> Vec<f64> {
            step.iter()
                .zip(&ret)
                .filter(|(s, _)| **s > lo && **s <= horizon)
                .map(|(_, r)| *r)
                .collect()
        };
        let avg = cell(table(&r, "mean_train_return"), a, "all");
        assert!(
            close(avg["mean"].as_f64().unwrap(), mean(&within(0.0))),
            "{a}: {avg}"
        );
        let tail = within(0.9 * horizon);
        let fin = cell(table(&r, "final_train_return"), a, "all");
        assert!(
            close(fin["mean"].as_f64().unwrap(), mean(&tail)),
            "{a}: {fin}"
        );
    }

    nan_is_refused(tmp.path(), &root, "clip/seed_3/episodes.csv", 2, "return");
}

#[test]
fn an_agent_with_no_unit_run_yet_is_named_excluded_and_left_out_of_the_horizon_note() {
    let tmp = tempfile::tempdir().unwrap();
    // Shard 0 of 2 is pc's one unit: clip's is never started.
    let root = run_with(
        tmp.path(),
        "pc",
        &common::with_agents(common::TINY_PC, "policy_consolidation", &["pc", "clip"]),
        &["--shard", "0/2"],
    );
    ok(&["plot", path(&root)]);
    let md = fs::read_to_string(root.join("report.md")).unwrap();
    assert!(md.contains("clip/seed_3 (not started)"), "{md}");
    assert!(md.contains("pc: steps 0–2,560 of 2,560"), "{md}");
    assert!(!md.contains("clip: steps"), "{md}");
}

#[test]
fn a_run_given_twice_and_an_out_that_is_a_file_are_refused_before_anything_is_read() {
    let tmp = tempfile::tempdir().unwrap();
    let root = common::tiny_gridworld_run(tmp.path(), None);
    let before = common::snapshot(&root);
    let again = root.parent().unwrap().join("../out/tiny");
    assert_refused_in_one_line(
        &cascade(&["report", path(&root), path(&again)]),
        &["given twice"],
    );
    let file = write(tmp.path(), "plain.txt", "x\n");
    assert_refused_in_one_line(
        &cascade(&["report", path(&root), "--out", path(&file)]),
        &["plain.txt", "is a file, not a directory"],
    );
    assert!(common::snapshot(&root) == before);
}
