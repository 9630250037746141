//! `cascade report` end to end: the tables every kind writes at the end of a run (tiny grid
//! world, deep Q, continual SAC and policy consolidation runs), their numbers recomputed here
//! from `summary.json`, several directories in one report, forward transfer against a
//! reference, byte-identical reruns, and `report.html` rendered in headless Chromium
//! (`CASCADE_CHROMIUM_TEST=1`, which scripts/test.sh sets after scripts/setup_chromium.sh:
//! then an unusable Chromium fails the test).

mod common;

use std::fs;
use std::io::{BufRead, BufReader};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex};

use common::{TINY_DEEP_Q, TINY_GRIDWORLD, TINY_PC, TINY_SAC, cell, ok, run_quiet, table, write};
use serde_json::Value;

fn json(path: &Path) -> Value {
    serde_json::from_str(&fs::read_to_string(path).unwrap()).unwrap()
}

fn run(dir: &Path, name: &str, text: &str) -> PathBuf {
    let cfg = write(dir, &format!("{name}.toml"), text);
    let out = dir.join("out");
    run_quiet(&cfg, &out);
    let toml: toml::Table = text.parse().unwrap();
    out.join(toml["name"].as_str().unwrap())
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
    let c = cell(t, a["name"].as_str().unwrap(), &format!("g = {}", f(g)));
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

    // The config's `reference` key names a sibling run: a copy of the deep run's results
    // that names the original gets its forward transfer without --reference.
    let copy = deep.parent().unwrap().join("deep_copy");
    fs::create_dir(&copy).unwrap();
    fs::copy(deep.join("summary.json"), copy.join("summary.json")).unwrap();
    let cfg = fs::read_to_string(deep.join("config.toml")).unwrap();
    fs::write(
        copy.join("config.toml"),
        format!("reference = \"tiny_deep\"\n{cfg}"),
    )
    .unwrap();
    let text = ok(&["report", copy.to_str().unwrap()]);
    assert!(
        text.contains("Forward-transfer reference: `tiny_deep`"),
        "{text}"
    );
    assert!(text.contains("## Forward transfer against the reference"));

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

/// A local HTTP proxy that answers nothing: it records the host of every request it gets
/// (`GET http://host/…`, `CONNECT host:443`) and closes the connection.
struct Proxy {
    port: u16,
    hosts: Arc<Mutex<Vec<String>>>,
}

impl Proxy {
    fn start() -> Self {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        let hosts = Arc::new(Mutex::new(Vec::new()));
        let seen = Arc::clone(&hosts);
        std::thread::spawn(move || {
            for stream in listener.incoming() {
                let Ok(stream) = stream else { continue };
                let mut line = String::new();
                let _ = BufReader::new(stream).read_line(&mut line);
                let target = line.split_whitespace().nth(1).unwrap_or("").to_string();
                let host = target
                    .trim_start_matches("http://")
                    .trim_start_matches("https://")
                    .split(['/', ':'])
                    .next()
                    .unwrap_or("")
                    .to_string();
                seen.lock().unwrap().push(host);
            }
        });
        Proxy { port, hosts }
    }

    /// The hosts requested since the last call, except Chromium's own services (its
    /// component updater, clock and account checks, which no flag turns off entirely).
    fn page_requests(&self) -> Vec<String> {
        let browser = ["google.com", "googleapis.com", "gvt1.com", "gstatic.com"];
        std::thread::sleep(std::time::Duration::from_millis(300));
        let mut hosts = self.hosts.lock().unwrap();
        let page = hosts
            .iter()
            .filter(|h| {
                !browser
                    .iter()
                    .any(|b| *h == b || h.ends_with(&format!(".{b}")))
            })
            .cloned()
            .collect();
        hosts.clear();
        page
    }
}

/// Chromium, headless, on `url`, with every request sent to `proxy` and host names
/// unresolvable; `extra` adds `--screenshot=…` or `--dump-dom`. Its stdout.
fn chromium(url: &str, proxy: &Proxy, extra: &[&str], height: u32) -> String {
    let port = proxy.port;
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
            "--disable-extensions",
            "--no-pings",
            "--hide-scrollbars",
            "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
            &format!("--proxy-server=http://127.0.0.1:{port}"),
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
    let proxy = Proxy::start();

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
    assert_eq!(proxy.page_requests(), ["example.com"], "the network probe");

    // The DOM holds every table and figure.
    let dom = chromium(&url, &proxy, &["--dump-dom"], 2400);
    assert_eq!(
        proxy.page_requests(),
        Vec::<String>::new(),
        "report.html's requests"
    );
    assert_eq!(dom.matches("<table>").count(), tables, "tables in the DOM");
    assert_eq!(
        dom.matches("<svg ").count(),
        figures.len(),
        "figures in the DOM"
    );
    for f in figures {
        assert!(dom.contains(&format!("<figcaption>{f}</figcaption>")));
    }

    // Where each table and figure lies on the page: from an instrumented copy of the page
    // (a script appended at the end, after every element it measures, so the layout is the
    // same), laid out at the same width.
    let probe_js = "<script>const r=[...document.querySelectorAll('table,figure svg')]\
        .map(e=>{const b=e.getBoundingClientRect();return e.tagName+' '+Math.round(b.top)+' '\
        +Math.round(b.bottom)+' '+Math.round(b.left)+' '+Math.round(b.right)});\
        document.body.insertAdjacentHTML('beforeend','<pre id=\"lay'+'out\">'\
        +document.documentElement.scrollHeight+';'+r.join(';')+'</pre>');</script></body>";
    let measured = write(
        tmp.path(),
        "measured.html",
        &html.replacen("</body>", probe_js, 1),
    );
    let dom = chromium(
        &format!("file://{}", measured.display()),
        &proxy,
        &["--dump-dom"],
        2400,
    );
    let layout = dom
        .split("<pre id=\"layout\">")
        .nth(1)
        .and_then(|s| s.split("</pre>").next())
        .expect("the layout probe ran");
    let mut parts = layout.split(';');
    let height: u32 = parts.next().unwrap().parse().unwrap();
    let boxes: Vec<(String, [usize; 4])> = parts
        .map(|p| {
            let f: Vec<&str> = p.split(' ').collect();
            let n = |i: usize| f[i].parse::<f64>().unwrap().max(0.0) as usize;
            (f[0].to_lowercase(), [n(1), n(2), n(3), n(4)])
        })
        .collect();
    assert_eq!(boxes.iter().filter(|b| b.0 == "table").count(), tables);
    assert_eq!(boxes.iter().filter(|b| b.0 == "svg").count(), figures.len());

    // The whole page in one screenshot of the original page: not blank, every table has ink
    // (text and borders) in its box, and every figure has its first series' colour
    // (Tableau blue) in its box.
    assert!(height <= 16_000, "page height {height}");
    let shot = tmp.path().join("report.png");
    let arg = format!("--screenshot={}", shot.display());
    chromium(&url, &proxy, &[&arg], height);
    assert!(proxy.page_requests().is_empty(), "report.html's requests");
    if let Some(keep) = std::env::var_os("CASCADE_CHROMIUM_KEEP") {
        fs::copy(&shot, Path::new(&keep).join("report.png")).unwrap();
    }
    let (w, h, px) = pixels(&shot);
    assert_eq!((w, h), (1300, height));
    let ink = |p: &[u8; 3]| p.iter().any(|&c| c < 200);
    let blue =
        |p: &[u8; 3]| p[0].abs_diff(31) < 30 && p[1].abs_diff(119) < 30 && p[2].abs_diff(180) < 30;
    let count = |b: &[usize; 4], pred: &dyn Fn(&[u8; 3]) -> bool| {
        let [top, bottom, left, right] = *b;
        (top..bottom.min(h as usize))
            .flat_map(|y| (left..right.min(w as usize)).map(move |x| (x, y)))
            .filter(|&(x, y)| pred(&px[y * w as usize + x]))
            .count()
    };
    let all = px.iter().filter(|p| ink(p)).count() as f64 / px.len() as f64;
    assert!(all > 0.01, "the screenshot is blank ({all})");
    for (i, (tag, b)) in boxes.iter().enumerate() {
        let area = ((b[1] - b[0]) * (b[3] - b[2])).max(1);
        let inked = count(b, &ink);
        let frac = inked as f64 / area as f64;
        println!("{tag} {i} at {b:?}: {:.1} % ink", 100.0 * frac);
        assert!(frac > 0.01, "{tag} {i} at {b:?} is blank ({frac})");
        if tag == "svg" {
            let n = count(b, &blue);
            assert!(
                n > 200,
                "{tag} {i} at {b:?}: no plotted line ({n} blue pixels)"
            );
        }
    }
}
