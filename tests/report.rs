//! `cascade report` end to end: the tables every kind writes at the end of a run (tiny grid
//! world, deep Q, continual SAC and policy consolidation runs), their numbers recomputed here
//! from `summary.json`, several directories in one report, forward transfer against a
//! reference, byte-identical reruns, and `report.html` rendered in headless Chromium
//! (`CASCADE_CHROMIUM_TEST=1`, which scripts/test.sh sets after scripts/setup_chromium.sh:
//! then an unusable Chromium fails the test).

mod common;

use std::fs;
use std::io::ErrorKind;
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::Command;

use common::{TINY_DEEP_Q, TINY_GRIDWORLD, TINY_PC, TINY_SAC, ok, write};
use serde_json::Value;

fn json(path: &Path) -> Value {
    serde_json::from_str(&fs::read_to_string(path).unwrap()).unwrap()
}

fn run(dir: &Path, name: &str, text: &str) -> PathBuf {
    let cfg = write(dir, &format!("{name}.toml"), text);
    let out = dir.join("out");
    ok(&[
        "run",
        cfg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "-q",
    ]);
    let toml: toml::Table = text.parse().unwrap();
    out.join(toml["name"].as_str().unwrap())
}

fn table<'a>(report: &'a Value, metric: &str) -> &'a Value {
    report["tables"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["metric"] == metric)
        .unwrap_or_else(|| panic!("no {metric} table"))
}

/// The cell of `agent` in `setting`.
fn cell<'a>(t: &'a Value, agent: &str, setting: &str) -> &'a Value {
    let s = t["settings"]
        .as_array()
        .unwrap()
        .iter()
        .position(|x| x == setting)
        .unwrap_or_else(|| panic!("no setting {setting} in {}", t["settings"]));
    let row = t["rows"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["agent"] == agent)
        .unwrap_or_else(|| panic!("no agent {agent}"));
    &row["cells"][s]
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

#[test]
fn every_kind_reports_its_tables_and_the_numbers_are_the_summarys() {
    let tmp = tempfile::tempdir().unwrap();
    let grid = run(tmp.path(), "grid", TINY_GRIDWORLD);
    let deep = run(tmp.path(), "deep", TINY_DEEP_Q);
    let sac = run(tmp.path(), "sac", TINY_SAC);
    let pc = run(tmp.path(), "pc", TINY_PC);
    for d in [&grid, &deep, &sac, &pc] {
        for f in ["report.md", "report.csv", "report.json", "report.html"] {
            assert!(d.join(f).exists(), "{} has no {f}", d.display());
        }
    }

    // Grid world: the revisits' time to first reward, recomputed from summary.json.
    let r = json(&grid.join("report.json"));
    let s = json(&grid.join("summary.json"));
    let t = table(&r, "time_to_first_reward");
    for a in s["agents"].as_array().unwrap() {
        let per_seed = a["time_to_first_reward"]["per_seed"].as_array().unwrap();
        // 4 epochs, 2 goals: epochs 2 and 3 are revisits.
        let seed_means: Vec<f64> = per_seed
            .iter()
            .map(|s| (f(&s[2]) + f(&s[3])) / 2.0)
            .collect();
        let want = seed_means.iter().sum::<f64>() / seed_means.len() as f64;
        let c = cell(t, a["name"].as_str().unwrap(), "all revisits (epochs 2–3)");
        assert!((f(&c["mean"]) - want).abs() < 1e-9 * want.abs().max(1.0));
        assert_eq!(c["seeds"], 2);
        let (lo, hi) = (f(&c["ci95"][0]), f(&c["ci95"][1]));
        let (min, max) = seed_means
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
        assert!(
            min <= lo && lo <= hi && hi <= max,
            "[{lo}, {hi}] in [{min}, {max}]"
        );
        assert!(f(&c["ci90"][0]) >= lo && f(&c["ci90"][1]) <= hi);
    }
    assert!(!t["comparisons"].as_array().unwrap().is_empty());

    // Continual SAC (1 seed): forgetting is best-so-far − last of the gravity's curve, and
    // the interval has zero width.
    let r = json(&sac.join("report.json"));
    let s = json(&sac.join("summary.json"));
    let t = table(&r, "forgetting");
    let a = &s["agents"][0];
    let (g, curve) = (&a["eval_by_gravity"][0][0], &a["eval_by_gravity"][0][1]);
    let ys: Vec<f64> = curve["per_seed"][0]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_f64)
        .collect();
    let best = ys.iter().copied().fold(f64::MIN, f64::max);
    let c = cell(t, a["name"].as_str().unwrap(), &format!("g = {g}"));
    assert!((f(&c["mean"]) - (best - ys[ys.len() - 1])).abs() < 1e-9);
    assert_eq!(
        (f(&c["ci95"][0]), f(&c["ci95"][1])),
        (f(&c["mean"]), f(&c["mean"]))
    );
    assert!(
        t["comparisons"]
            .as_array()
            .unwrap()
            .iter()
            .all(|c| c["verdict"] == "not testable (one seed)")
    );
    let md = fs::read_to_string(sac.join("report.md")).unwrap();
    assert!(md.contains("(1 seed)") && md.contains("not testable with one seed"));

    // Deep Q and policy consolidation have their tables.
    let r = json(&deep.join("report.json"));
    for m in ["time_to_relearn", "final_test_return", "mean_test_return"] {
        table(&r, m);
    }
    let r = json(&pc.join("report.json"));
    for m in [
        "mean_train_return",
        "final_train_return",
        "final_eval_return",
    ] {
        table(&r, m);
    }

    // Several directories in one report, rows prefixed by their run; written to --out.
    let both = tmp.path().join("both");
    let text = ok(&[
        "report",
        grid.to_str().unwrap(),
        sac.to_str().unwrap(),
        "--out",
        both.to_str().unwrap(),
    ]);
    assert!(text.contains("| tiny: control |") && text.contains("| sac_tiny: fifo |"));
    assert_eq!(fs::read_to_string(both.join("report.md")).unwrap(), text);

    // Forward transfer of a run against itself: each agent's mean is 0.
    let text = ok(&[
        "report",
        deep.to_str().unwrap(),
        "--reference",
        deep.to_str().unwrap(),
        "--format",
        "json",
    ]);
    let r: Value = serde_json::from_str(&text).unwrap();
    let t = table(&r, "forward_transfer");
    for row in t["rows"].as_array().unwrap() {
        for c in row["cells"].as_array().unwrap() {
            if !c.is_null() {
                assert!(f(&c["mean"]).abs() < 1e-9, "{c}");
            }
        }
    }

    // The same inputs give the same bytes; the CSV has a row per cell and comparison.
    let snap = |d: &Path| -> Vec<Vec<u8>> {
        ["report.md", "report.csv", "report.json", "report.html"]
            .iter()
            .map(|f| fs::read(d.join(f)).unwrap())
            .collect()
    };
    let before = snap(&grid);
    ok(&["report", grid.to_str().unwrap(), "--format", "csv"]);
    ok(&["report", grid.to_str().unwrap(), "--format", "html"]);
    assert_eq!(before, snap(&grid));
    let csv = fs::read_to_string(grid.join("report.csv")).unwrap();
    assert!(csv.starts_with("metric,kind,setting,agent,mean,"));
    assert!(csv.contains(",difference,"));
}

/// A committed result directory without its units' metrics files is reported from its
/// summary.json, leaving its other files as they are.
#[test]
fn a_committed_result_is_reported_from_its_summary() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = copy_result(tmp.path(), "fig3_2");
    let text = ok(&["report", dir.to_str().unwrap()]);
    assert!(text.contains("## Time to first reward"));
    assert!(text.contains("| modified_benna_fusi |"));
    assert_eq!(
        fs::read(dir.join("summary.json")).unwrap(),
        fs::read(result("fig3_2").join("summary.json")).unwrap()
    );
}

fn result(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("docs/results")
        .join(name)
}

fn copy_result(to: &Path, name: &str) -> PathBuf {
    let dir = to.join(name);
    fs::create_dir_all(&dir).unwrap();
    for e in fs::read_dir(result(name)).unwrap() {
        let p = e.unwrap().path();
        if p.is_file() {
            fs::copy(&p, dir.join(p.file_name().unwrap())).unwrap();
        }
    }
    dir
}

/// Chromium, headless, on `url`, with every request sent to a proxy on `proxy`'s port and
/// host names unresolvable; `extra` adds `--screenshot=…` or `--dump-dom`. Its stdout.
fn chromium(url: &str, proxy: &TcpListener, extra: &[&str], height: u32) -> String {
    let port = proxy.local_addr().unwrap().port();
    let profile = tempfile::tempdir().unwrap();
    let out = Command::new("chromium")
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--hide-scrollbars",
            "--host-resolver-rules=MAP * ~NOTFOUND",
            &format!("--proxy-server=http://127.0.0.1:{port}"),
            "--proxy-bypass-list=<-loopback>",
            &format!("--user-data-dir={}", profile.path().display()),
            &format!("--window-size=1300,{height}"),
        ])
        .args(extra)
        .arg(url)
        .output()
        .expect("chromium runs (CASCADE_CHROMIUM_TEST=1: scripts/setup_chromium.sh installs it)");
    assert!(
        out.status.success(),
        "chromium failed on {url}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Whether anything connected to the proxy.
fn contacted(proxy: &TcpListener) -> bool {
    match proxy.accept() {
        Ok(_) => true,
        Err(e) if e.kind() == ErrorKind::WouldBlock => false,
        Err(e) => panic!("proxy: {e}"),
    }
}

/// RGBA pixels of a PNG screenshot.
fn pixels(path: &Path) -> (u32, u32, Vec<[u8; 3]>) {
    let decoder = png::Decoder::new(fs::File::open(path).unwrap());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let channels = info.color_type.samples();
    assert!(channels >= 3, "a colour screenshot");
    let px = buf[..info.buffer_size()]
        .chunks(channels)
        .map(|p| [p[0], p[1], p[2]])
        .collect();
    (info.width, info.height, px)
}

#[test]
fn report_html_renders_offline_in_headless_chromium() {
    if std::env::var_os("CASCADE_CHROMIUM_TEST").is_none() {
        eprintln!("skipped: set CASCADE_CHROMIUM_TEST=1 (scripts/test.sh does)");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let dir = copy_result(tmp.path(), "fig5_5_halfcheetah_reduced");
    let page = PathBuf::from(ok(&["report", dir.to_str().unwrap(), "--format", "html"]).trim());
    let html = fs::read_to_string(&page).unwrap();
    for bad in [
        "http:", "https:", "src=", "href=", "url(", "<link", "<script", "@import",
    ] {
        assert!(
            !html.contains(bad),
            "report.html refers to something outside: {bad}"
        );
    }
    let report = json(&dir.join("report.json"));
    let tables = report["tables"].as_array().unwrap().len();
    let figures = ["eval_by_gravity.svg", "returns.svg"];
    let url = format!("file://{}", page.display());
    let proxy = TcpListener::bind("127.0.0.1:0").unwrap();
    proxy.set_nonblocking(true).unwrap();

    // The check can fail: a page with a remote image contacts the proxy.
    let probe = write(
        tmp.path(),
        "probe.html",
        "<html><body><img src=\"http://example.com/x.png\"></body></html>",
    );
    chromium(
        &format!("file://{}", probe.display()),
        &proxy,
        &["--dump-dom"],
        600,
    );
    assert!(contacted(&proxy), "the network probe saw no request");
    while contacted(&proxy) {}

    // The DOM holds every table and figure.
    let dom = chromium(&url, &proxy, &["--dump-dom"], 2400);
    assert_eq!(dom.matches("<table>").count(), tables, "tables in the DOM");
    assert_eq!(
        dom.matches("<svg ").count(),
        figures.len(),
        "figures in the DOM"
    );
    for f in figures {
        assert!(dom.contains(&format!("<figcaption>{f}</figcaption>")));
    }

    // Each table and figure, scrolled to by its anchor, is drawn: the screenshot is not
    // blank, and a figure's screenshot has its first series' colour (Tableau blue).
    let shot = tmp.path().join("shot.png");
    let anchors = (1..=tables)
        .map(|i| format!("table-{i}"))
        .chain((1..=figures.len()).map(|i| format!("figure-{i}")));
    for anchor in anchors {
        let arg = format!("--screenshot={}", shot.display());
        let _ = fs::remove_file(&shot);
        chromium(&format!("{url}#{anchor}"), &proxy, &[&arg], 2400);
        let (w, h, px) = pixels(&shot);
        assert_eq!((w, h), (1300, 2400));
        let ink = px.iter().filter(|p| p.iter().any(|&c| c < 200)).count();
        let frac = ink as f64 / px.len() as f64;
        assert!(frac > 0.002, "{anchor}: the screenshot is blank ({frac})");
        if anchor.starts_with("figure") {
            let blue = px
                .iter()
                .filter(|p| {
                    p[0].abs_diff(31) < 30 && p[1].abs_diff(119) < 30 && p[2].abs_diff(180) < 30
                })
                .count();
            assert!(
                blue > 200,
                "{anchor}: no plotted line visible ({blue} blue pixels)"
            );
        }
        println!("{anchor}: {:.1} % ink", 100.0 * frac);
    }
    assert!(!contacted(&proxy), "report.html made a network request");
}
