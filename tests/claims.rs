//! `cascade claims` on synthetic run directories whose answer is known (made from the
//! committed Fig 3.2 run by editing its per-seed numbers), on the committed results (the Fig
//! 3.2 and Fig 3.5 cross-checks), and the check that `docs/results/CLAIMS.md` is what the
//! command generates today.

use std::path::{Path, PathBuf};

use cascade_rl::analysis::claims::{self, Claim, Combined, Verdict};
use cascade_rl::analysis::partial::{Completeness, Counts, UnitProgress, UnitState};
use serde_json::Value;

const FIG3_2: &str = "docs/results/fig3_2";

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

/// A claim on the grid world's time to first reward over the revisits: `agent` better than
/// `than`.
fn claim(id: &str, agent: &str, than: &[&str]) -> Claim {
    claims::parse(&claim_toml(id, agent, than), "test.toml")
        .unwrap()
        .claims
        .remove(0)
}

/// [`claim`]'s `[[claim]]` entry as TOML.
fn claim_toml(id: &str, agent: &str, than: &[&str]) -> String {
    let than: Vec<String> = than.iter().map(|s| format!("\"{s}\"")).collect();
    format!(
        r#"[[claim]]
id = "{id}"
figure = "3.2"
section = "3.3.1"
quote = "q"
statement = "s"
metric = "time_to_first_reward"
setting = "all revisits (epochs 2–23)"
window = "epochs 2–23"
agent = "{agent}"
than = [{}]
direction = "better"
config = {{ kind = "gridworld", settings = {{ "gridworld.schedule.goals" = ["upper_right", "lower_left"] }} }}
thesis = {{ length = 240000, seeds = 3, description = "24 epochs × 10,000 episodes" }}
"#,
        than.join(", ")
    )
}

/// A copy of the committed Fig 3.2 run under `root/name`, its summary changed by `edit`
/// and its config's text by `config`.
fn run_dir(
    root: &Path,
    name: &str,
    edit: impl FnOnce(&mut Value),
    config: impl FnOnce(String) -> String,
) {
    let dir = root.join(name);
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = std::fs::read_to_string(repo(FIG3_2).join("config.toml")).unwrap();
    std::fs::write(dir.join("config.toml"), config(cfg)).unwrap();
    let mut s: Value =
        serde_json::from_str(&std::fs::read_to_string(repo(FIG3_2).join("summary.json")).unwrap())
            .unwrap();
    edit(&mut s);
    std::fs::write(dir.join("summary.json"), serde_json::to_string(&s).unwrap()).unwrap();
}

fn agent<'a>(s: &'a mut Value, name: &str) -> &'a mut Value {
    s["agents"]
        .as_array_mut()
        .unwrap()
        .iter_mut()
        .find(|a| a["name"] == name)
        .unwrap()
}

fn verdict(c: &Claim, dir: &Path) -> (Verdict, String, claims::Ledger) {
    let l = claims::evaluate(std::slice::from_ref(c), &[], &[dir.to_owned()]).unwrap();
    (l.claims[0].verdict, l.claims[0].label.clone(), l)
}

#[test]
fn a_clear_effect_is_supported_and_its_reverse_refuted() {
    let tmp = tempfile::tempdir().unwrap();
    run_dir(tmp.path(), "any_name", |_| {}, |c| c);
    let (v, label, l) = verdict(
        &claim("clear", "modified_benna_fusi", &["control"]),
        tmp.path(),
    );
    assert_eq!((v, label.as_str()), (Verdict::Supported, "supported"));
    let e = &l.claims[0].evaluations[0];
    assert_eq!((e.seeds, e.run.as_str()), (3, "any_name"));
    assert!((e.scale - 1.0).abs() < 1e-12);
    let (v, _, _) = verdict(
        &claim("reverse", "control", &["modified_benna_fusi"]),
        tmp.path(),
    );
    assert_eq!(v, Verdict::Refuted);
}

/// The modified agent's times to first reward become the control's, one seed a little
/// faster, one slower: the two overlap.
fn modified_like_control(s: &mut Value) {
    let control = agent(s, "control")["time_to_first_reward"].clone();
    let mut mine = control.clone();
    for (k, row) in mine["per_seed"]
        .as_array_mut()
        .unwrap()
        .iter_mut()
        .enumerate()
    {
        for v in row.as_array_mut().unwrap() {
            if let Some(x) = v.as_f64() {
                *v = (x * [0.9, 1.0, 1.1][k]).into();
            }
        }
    }
    agent(s, "modified_benna_fusi")["time_to_first_reward"] = mine;
}

#[test]
fn overlapping_seeds_are_inconclusive() {
    let tmp = tempfile::tempdir().unwrap();
    run_dir(tmp.path(), "r", modified_like_control, |c| c);
    let (v, _, l) = verdict(
        &claim("overlap", "modified_benna_fusi", &["control"]),
        tmp.path(),
    );
    assert_eq!(v, Verdict::Inconclusive);
    let e = &l.claims[0].evaluations[0];
    let ci = e.effects[0].ci95.unwrap();
    assert!(ci[0] < 0.0 && 0.0 < ci[1], "{ci:?}");
    assert!(
        e.notes.iter().any(|n| n.contains("straddles")),
        "{:?}",
        e.notes
    );
}

#[test]
fn one_seed_ranks_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    run_dir(
        tmp.path(),
        "r",
        |s| {
            for a in s["agents"].as_array_mut().unwrap() {
                for m in ["time_to_first_reward", "time_to_good_policy", "mean_length"] {
                    let rows = a[m]["per_seed"].as_array_mut().unwrap();
                    rows.truncate(1);
                }
            }
            s["seeds"] = serde_json::json!([0]);
        },
        |c| c.replacen("seeds = [\n    0,\n    1,\n    2,\n]", "seeds = [0]", 1),
    );
    let (v, label, l) = verdict(
        &claim("one", "modified_benna_fusi", &["control"]),
        tmp.path(),
    );
    assert_eq!(
        (v, label.as_str()),
        (Verdict::Inconclusive, "inconclusive — 1 seed")
    );
    let e = &l.claims[0].evaluations[0];
    assert_eq!(e.seeds, 1);
    assert!(
        e.notes.iter().any(|n| n.contains("1 seed")),
        "{:?}",
        e.notes
    );
}

#[test]
fn a_partial_run_is_evaluated_over_what_ran_and_says_so() {
    let tmp = tempfile::tempdir().unwrap();
    // Every unit ran 12 of its 24 epochs.
    let units: Vec<UnitProgress> = ["control", "benna_fusi", "modified_benna_fusi"]
        .iter()
        .flat_map(|a| {
            (0..3).map(move |seed| UnitProgress {
                unit: format!("{a}/seed_{seed}"),
                agent: a.to_string(),
                seed,
                done: 12,
                total: 24,
                state: UnitState::Partial,
            })
        })
        .collect();
    let c = Completeness::of(Counts::Epochs, units).unwrap();
    run_dir(
        tmp.path(),
        "r",
        |s| s["partial"] = serde_json::to_value(&c).unwrap(),
        |c| c,
    );
    let mut cl = claim("partial", "modified_benna_fusi", &["control"]);
    // Over 12 epochs the column of the revisits is epochs 2–11.
    cl.setting = Some("all revisits (epochs 2–11)".into());
    let (v, label, l) = verdict(&cl, tmp.path());
    assert_eq!(v, Verdict::Supported);
    assert_eq!(label, "supported — reduced (50 %), partial: over what ran");
    let e = &l.claims[0].evaluations[0];
    assert!((e.scale - 0.5).abs() < 1e-12);
    assert!(e.partial.as_deref().unwrap().starts_with("PARTIAL"));
}

#[test]
fn a_figure_without_a_run_is_not_run_and_the_folder_name_does_not_matter() {
    let tmp = tempfile::tempdir().unwrap();
    // A folder named like Fig 3.5 holding the grid world: still the grid world.
    run_dir(tmp.path(), "fig3_5", |_| {}, |c| c);
    let mut c = claim("other_figure", "benna_fusi", &["control_lr1e-3"]);
    c.config.kind = "deep_q".into();
    c.config.settings.clear();
    let (v, label, l) = verdict(&c, tmp.path());
    assert_eq!((v, label.as_str()), (Verdict::NotRun, "not run"));
    assert!(l.claims[0].evaluations.is_empty());
    // A setting the run's config does not have: not the figure either.
    let mut c = claim("other_goals", "modified_benna_fusi", &["control"]);
    c.config
        .settings
        .insert("gridworld.schedule.epochs".into(), toml::Value::Integer(40));
    assert_eq!(verdict(&c, tmp.path()).0, Verdict::NotRun);
    // A reduced run says so in its verdict: the unit's length over the thesis'.
    let mut c = claim("reduced", "modified_benna_fusi", &["control"]);
    c.thesis.length = Some(960_000);
    assert_eq!(verdict(&c, tmp.path()).1, "supported — reduced (25 %)");
}

#[test]
fn bad_claims_name_the_field_and_the_expected_form() {
    let good = std::fs::read_to_string(repo("experiments/claims.toml")).unwrap();
    let cases = [
        (
            good.replacen("metric = \"time_to_first_reward\"", "metric = \"speed\"", 1),
            "claim[0].metric: unknown 'speed': expected one of",
        ),
        (
            good.replacen("direction = \"better\"", "direction = \"sideways\"", 1),
            "claim[0].direction",
        ),
        (
            good.replacen("than = [\"control\", \"benna_fusi\"]\n", "", 1),
            "claim[0].than: missing",
        ),
        (
            good.replacen("quote =", "quotes =", 1),
            "unknown field `quotes`",
        ),
    ];
    for (text, want) in cases {
        let e = claims::parse(&text, "claims.toml").unwrap_err().to_string();
        assert!(e.contains(want) && e.starts_with("claims.toml: "), "{e}");
    }
    // Ids are unique.
    let twice = format!("{good}\n{}", &good[good.find("\n[[claim]]").unwrap()..]);
    let e = claims::parse(&twice, "c.toml").unwrap_err().to_string();
    assert!(e.contains("is used twice"), "{e}");
}

#[test]
fn the_committed_results_agree_with_the_recomputation() {
    let claims = claims::parse(claims::CLAIMS_TOML, "experiments/claims.toml").unwrap();
    let l = claims::evaluate(&claims.claims, &claims.combined, &[repo("docs/results")]).unwrap();
    let get = |id: &str| l.claims.iter().find(|c| c.claim.id == id).unwrap();
    // Fig 3.2: modified Benna-Fusi fastest to the first reward over epochs 2–23.
    let r = get("fig3_2_modified_fastest_first_reward");
    assert_eq!(r.label, "supported");
    let e = &r.evaluations[0];
    assert_eq!((e.run.as_str(), e.seeds), ("fig3_2", 3));
    let means: Vec<(String, i64, i64)> = e
        .effects
        .iter()
        .map(|x| {
            (
                x.against.clone(),
                x.mean.round() as i64,
                x.other.round() as i64,
            )
        })
        .collect();
    assert_eq!(
        means,
        [
            ("control".to_string(), 1689, 14645),
            ("benna_fusi".to_string(), 1689, 3561)
        ]
    );
    // Fig 3.5: Benna-Fusi's last-fifth test return against the controls, at full length.
    let r = get("fig3_5_benna_fusi_stable_online");
    let e = &r.evaluations[0];
    assert_eq!(e.run, "fig3_5/full_length");
    let tenths: Vec<(String, i64, i64)> = e
        .effects
        .iter()
        .map(|x| {
            (
                x.against.clone(),
                (x.mean * 10.0).round() as i64,
                (x.other * 10.0).round() as i64,
            )
        })
        .collect();
    assert_eq!(
        tenths,
        [
            ("control_lr1e-3".to_string(), 4953, 1021),
            ("control_lr1e-4".to_string(), 4953, 2949)
        ]
    );
    assert_eq!(r.verdict, Verdict::Supported);
    assert!(r.label.contains("2 of 4 compared"), "{}", r.label);
}

#[test]
fn claims_md_is_what_the_command_generates() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_cascade"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["claims", "docs/results", "--format", "md"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let committed = std::fs::read_to_string(repo("docs/results/CLAIMS.md")).unwrap();
    assert!(
        String::from_utf8_lossy(&out.stdout) == committed,
        "docs/results/CLAIMS.md differs from what `cascade claims docs/results` generates \
         from the committed results and experiments/claims.toml; regenerate it with \
         `cargo run -- claims docs/results --format md > docs/results/CLAIMS.md` and commit it"
    );
    // The other formats, and a bad directory.
    for f in ["json", "html"] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_cascade"))
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .args(["claims", "docs/results", "--format", f])
            .output()
            .unwrap();
        assert!(out.status.success());
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("fig3_2_modified_fastest_first_reward"));
        if f == "html" {
            assert!(!text.contains("http"));
        }
    }
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_cascade"))
        .args(["claims", "/no/such/dir"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("/no/such/dir") && !err.contains("panicked"),
        "{err}"
    );
}

/// A combined claim `id` of `all_of`.
fn combined(id: &str, all_of: &[&str]) -> Combined {
    Combined {
        id: id.into(),
        figure: "3.2".into(),
        section: "3.3.1".into(),
        quote: "q".into(),
        statement: "s".into(),
        all_of: all_of.iter().map(|p| p.to_string()).collect(),
        hinges_on: Vec::new(),
    }
}

/// The ledger of `parts` and `combined` over `dir`.
fn ledger(parts: &[Claim], combined: &[Combined], dir: &Path) -> claims::Ledger {
    let l = claims::evaluate(parts, combined, &[dir.to_owned()]).unwrap();
    assert_eq!(
        l.counts.values().sum::<usize>(),
        parts.len() + combined.len(),
        "each combined claim counts as one claim"
    );
    l
}

/// The verdict and label of the one combined claim `id` of `all_of` over `parts` on `dir`.
fn combined_verdict(parts: &[Claim], id: &str, all_of: &[&str], dir: &Path) -> (Verdict, String) {
    let l = ledger(parts, &[combined(id, all_of)], dir);
    (l.combined[0].verdict, l.combined[0].label.clone())
}

#[test]
fn a_combined_claim_takes_its_verdict_from_its_parts() {
    let tmp = tempfile::tempdir().unwrap();
    run_dir(tmp.path(), "r", |_| {}, |c| c);
    let dir = tmp.path();
    let mut elsewhere = claim("elsewhere", "benna_fusi", &["control_lr1e-3"]);
    elsewhere.config.kind = "deep_q".into();
    elsewhere.config.settings.clear();
    let mut elsewhere2 = elsewhere.clone();
    elsewhere2.id = "elsewhere2".into();
    let parts = [
        claim("modified", "modified_benna_fusi", &["control"]),
        claim("bf", "benna_fusi", &["control"]),
        claim("reverse", "control", &["modified_benna_fusi"]),
        elsewhere,
        elsewhere2,
    ];
    let verdicts: Vec<Verdict> = ledger(&parts, &[], dir)
        .claims
        .iter()
        .map(|r| r.verdict)
        .collect();
    use Verdict::*;
    assert_eq!(verdicts, [Supported, Supported, Refuted, NotRun, NotRun]);
    // Every part supported: supported.
    let v = combined_verdict(&parts, "c", &["modified", "bf"], dir);
    assert_eq!(v, (Supported, "supported".into()));
    // One part refuted: refuted, whatever the others are.
    let v = combined_verdict(&parts, "c", &["modified", "reverse"], dir);
    assert_eq!(v, (Refuted, "refuted".into()));
    let v = combined_verdict(&parts, "c", &["reverse", "elsewhere"], dir);
    assert_eq!(v, (Refuted, "refuted — 1 of 2 parts run".into()));
    // No part run: not run.
    let v = combined_verdict(&parts, "c", &["elsewhere", "elsewhere2"], dir);
    assert_eq!(v, (NotRun, "not run".into()));
    // Supported beside not run: inconclusive, saying how many parts ran.
    let v = combined_verdict(&parts, "c", &["modified", "elsewhere"], dir);
    assert_eq!(v, (Inconclusive, "inconclusive — 1 of 2 parts run".into()));
    // The combined claim's columns: its parts' verdicts, how many ran, their seeds and runs.
    let l = ledger(&parts, &[combined("c", &["modified", "elsewhere"])], dir);
    let r = &l.combined[0];
    assert_eq!(
        (r.parts_run, r.seeds, r.runs.clone()),
        (1, Some([3, 3]), vec!["r".to_string()])
    );
    let md = claims::markdown(&l);
    assert!(
        md.contains(
            "| **inconclusive — 1 of 2 parts run** | modified: supported; elsewhere: not run \
             | 1 of 2 parts run, down to 100 % | 3 | [r](r/) |"
        ),
        "{md}"
    );
    // A combined claim of combined claims, listed before its part: evaluated after it, and in
    // the table right after the last of its parts.
    let l = ledger(
        &parts,
        &[
            combined("outer", &["inner", "reverse"]),
            combined("inner", &["modified", "bf"]),
        ],
        dir,
    );
    let got: Vec<(&str, Verdict)> = l
        .combined
        .iter()
        .map(|r| (r.claim.id.as_str(), r.verdict))
        .collect();
    assert_eq!(got, [("outer", Refuted), ("inner", Supported)]);
    let md = claims::markdown(&l);
    let row = |id: &str| md.find(&format!("| [{id}](#")).unwrap();
    assert!(row("bf") < row("inner") && row("inner") < row("reverse"));
    assert!(row("reverse") < row("outer") && row("outer") < row("elsewhere"));
}

#[test]
fn a_combined_claim_of_a_supported_and_an_inconclusive_part_is_inconclusive() {
    let tmp = tempfile::tempdir().unwrap();
    run_dir(tmp.path(), "r", modified_like_control, |c| c);
    let parts = [
        claim("overlap", "modified_benna_fusi", &["control"]),
        claim("bf", "benna_fusi", &["control"]),
    ];
    let l = ledger(&parts, &[combined("c", &["overlap", "bf"])], tmp.path());
    let verdicts: Vec<Verdict> = l.claims.iter().map(|r| r.verdict).collect();
    assert_eq!(verdicts, [Verdict::Inconclusive, Verdict::Supported]);
    let r = &l.combined[0];
    assert_eq!(
        (r.verdict, r.label.as_str()),
        (Verdict::Inconclusive, "inconclusive")
    );
    assert_eq!(r.parts_run, 2);
}

#[test]
fn bad_combined_claims_name_the_claim_and_the_field() {
    let parts = format!(
        "{}\n{}",
        claim_toml("a", "modified_benna_fusi", &["control"]),
        claim_toml("b", "benna_fusi", &["control"])
    );
    let entry = |id: &str, all_of: &str| {
        format!(
            "\n[[combined]]\nid = \"{id}\"\nfigure = \"3.2\"\nsection = \"3.3.1\"\nquote = \"q\"\n\
             statement = \"s\"\nall_of = {all_of}\n"
        )
    };
    // A good one parses, placed anywhere in the file.
    let good = format!("{}{}", entry("c", "[\"a\", \"b\"]"), parts);
    let c = claims::parse(&good, "c.toml").unwrap();
    assert_eq!((c.claims.len(), c.combined[0].all_of.len()), (2, 2));
    let cases = [
        (
            entry("c", "[\"a\", \"nope\"]"),
            "combined[0].all_of: 'c' names 'nope', which is the id of no [[claim]] or \
             [[combined]] of this file",
        ),
        (
            entry("c", "[\"a\", \"c\"]"),
            "combined[0].all_of: 'c' names itself",
        ),
        (
            format!(
                "{}{}",
                entry("c", "[\"a\", \"d\"]"),
                entry("d", "[\"b\", \"c\"]")
            ),
            "combined[0].all_of: 'c' contains itself through its parts (c → d → c)",
        ),
        (entry("c", "[]"), "combined[0].all_of: 'c' has no parts"),
        (
            entry("c", "[\"a\", \"a\"]"),
            "combined[0].all_of: 'c' names 'a' twice",
        ),
        (entry("c", "\"a\""), "combined[0].all_of"),
        (entry("a", "[\"b\"]"), "combined[0].id: 'a' is used twice"),
        (
            entry("c", "[\"a\"]").replace("all_of", "any_of"),
            "unknown field `any_of`",
        ),
        (
            entry("c", "[\"a\"]").replace("all_of = [\"a\"]\n", ""),
            "missing field `all_of`",
        ),
    ];
    for (combined, want) in cases {
        let e = claims::parse(&format!("{parts}{combined}"), "c.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(want) && e.starts_with("c.toml: "),
            "{e}\nwanted: {want}"
        );
    }
    // Built by hand and handed to `evaluate`, an unknown part is the same error.
    let tmp = tempfile::tempdir().unwrap();
    let e = claims::evaluate(
        &[claim("a", "modified_benna_fusi", &["control"])],
        &[combined("c", &["a", "nope"])],
        &[tmp.path().to_owned()],
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("combined[0].all_of: 'c' names 'nope'"), "{e}");
}
