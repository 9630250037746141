//! The crate's layering, checked from its own source: the module graph that `use`
//! declarations and `crate::` / `super::` / `self::` paths in code make (comments and
//! `#[cfg(test)] mod tests` excluded; a parent's relative re-export of its own child, e.g.
//! `pub use fifo::Fifo`, presents the child and is not a dependency). One node per file.
//!
//! - no import cycle anywhere in `src/`;
//! - nothing under `src/run/` or `src/analysis/` names an experiment kind (a folder under
//!   `src/experiment/`): they know the `Experiment` trait and the config, never a kind;
//! - no kind names another kind (code two kinds share lives in a module both import).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

type Module = Vec<String>;

/// Every `.rs` file under `src/` with its module path (`lib.rs` is the root, `main.rs` the
/// binary, `a/mod.rs` is `a`).
fn modules(src: &Path) -> BTreeMap<Module, PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }
    let mut files = Vec::new();
    walk(src, &mut files);
    files
        .into_iter()
        .map(|p| {
            let rel = p.strip_prefix(src).unwrap().with_extension("");
            let mut m: Module = rel
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            if m.last().is_some_and(|l| l == "mod") {
                m.pop();
            }
            if m == ["lib"] {
                m.clear();
            } else if m == ["main"] {
                m = vec!["<main>".into()];
            }
            (m, p)
        })
        .collect()
}

/// The code of a file: without comments and without its `#[cfg(test)] mod tests` block.
fn code(text: &str) -> String {
    let text = match text.find("#[cfg(test)]\nmod tests") {
        Some(i) => &text[..i],
        None => text,
    };
    text.lines()
        .map(|l| match l.find("//") {
            Some(i) => &l[..i],
            None => l,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// The file's code split at inline modules (`mod imp { … }` up to the next `}` in column 0):
/// (the inline module's name, if any; its text).
fn chunks(code: &str) -> Vec<(Option<String>, String)> {
    let mut out = Vec::new();
    let (mut inline, mut buf): (Option<String>, Vec<&str>) = (None, Vec::new());
    for line in code.lines() {
        let head = line
            .trim_start_matches("pub(crate) ")
            .trim_start_matches("pub ");
        if inline.is_none()
            && let Some(rest) = head.strip_prefix("mod ")
            && let Some(name) = rest.strip_suffix(" {")
        {
            out.push((None, buf.join("\n")));
            buf.clear();
            inline = Some(name.to_string());
            continue;
        }
        if inline.is_some() && line.starts_with('}') {
            out.push((inline.take(), buf.join("\n")));
            buf.clear();
            continue;
        }
        buf.push(line);
    }
    out.push((inline, buf.join("\n")));
    out
}

/// The paths of a `use` tree (`a::{b, c::{d, e}}` → `a::b`, `a::c::d`, `a::c::e`).
fn expand(tree: &str) -> Vec<String> {
    // Renames (`x as y`) dropped, then the whitespace.
    let mut tree = tree.to_string();
    while let Some(i) = tree.find(" as ") {
        let end = tree[i..].find([',', '}']).map_or(tree.len(), |j| i + j);
        tree.replace_range(i..end, "");
    }
    let tree: String = tree.chars().filter(|c| !c.is_whitespace()).collect();
    let Some(open) = tree.find("::{") else {
        return vec![tree];
    };
    let (prefix, body) = (&tree[..open], &tree[open + 3..tree.len() - 1]);
    let mut out = Vec::new();
    let (mut depth, mut cur) = (0, String::new());
    for ch in body.chars().chain(std::iter::once(',')) {
        match ch {
            '{' => depth += 1,
            '}' => depth -= 1,
            _ => {}
        }
        if ch == ',' && depth == 0 {
            if !cur.is_empty() {
                out.extend(expand(&cur).into_iter().map(|p| format!("{prefix}::{p}")));
            }
            cur.clear();
        } else {
            cur.push(ch);
        }
    }
    out
}

/// The file a path names from module `at`: the deepest module file its segments reach.
fn resolve(files: &BTreeMap<Module, PathBuf>, at: &Module, path: &str) -> Option<Module> {
    let segs: Vec<&str> = path
        .split("::")
        .map(|s| s.trim_start_matches('$'))
        .collect();
    let (mut full, rest): (Module, &[&str]) = match segs[0] {
        "crate" | "cascade_rl" => (Vec::new(), &segs[1..]),
        "super" | "self" => {
            let mut base = if at == &["<main>"] {
                Vec::new()
            } else {
                at.clone()
            };
            let mut i = 0;
            while i < segs.len() && (segs[i] == "super" || segs[i] == "self") {
                if segs[i] == "super" {
                    base.pop();
                }
                i += 1;
            }
            (base, &segs[i..])
        }
        _ => return None,
    };
    full.extend(rest.iter().map(|s| s.to_string()));
    (0..=full.len())
        .rev()
        .map(|n| full[..n].to_vec())
        .find(|m| files.contains_key(m))
}

/// Whether `c` may continue a path word (`crate`, `super`).
fn word(c: char) -> bool {
    c.is_alphanumeric() || c == '_' || c == '$'
}

/// Every module path in `text` starting with `crate::`, `super::` or `self::`.
fn paths(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for (i, _) in text.match_indices("::") {
        let start = text[..i].rfind(|c: char| !word(c)).map_or(0, |j| j + 1);
        let head = &text[start..i];
        if !["crate", "super", "self", "$crate"].contains(&head) || text[..start].ends_with("::") {
            continue;
        }
        let end = text[start..]
            .find(|c: char| !(word(c) || c == ':'))
            .map_or(text.len(), |j| start + j);
        out.push(text[start..end].trim_end_matches(':').to_string());
    }
    out
}

/// The module graph of `src/`.
fn graph(src: &Path) -> BTreeMap<Module, BTreeSet<Module>> {
    let files = modules(src);
    let mut edges = BTreeMap::new();
    for (m, path) in &files {
        let mut deps = BTreeSet::new();
        for (inline, chunk) in chunks(&code(&std::fs::read_to_string(path).unwrap())) {
            let mut at = m.clone();
            at.extend(inline);
            let mut found = paths(&chunk);
            for stmt in chunk.split(';') {
                if let Some(i) = stmt.find("use ")
                    && visibility_only(&stmt[..i])
                {
                    found.extend(expand(&stmt[i + 4..]));
                }
            }
            for p in found {
                if let Some(d) = resolve(&files, &at, &p)
                    && &d != m
                {
                    deps.insert(d);
                }
            }
        }
        edges.insert(m.clone(), deps);
    }
    edges
}

/// Whether the last line of `before` (what precedes a `use`) is empty or a visibility.
fn visibility_only(before: &str) -> bool {
    let last = before.lines().last().unwrap_or("").trim();
    ["", "pub", "pub(crate)", "pub(super)"].contains(&last)
}

fn name(m: &Module) -> String {
    if m.is_empty() {
        "lib".into()
    } else {
        m.join("/")
    }
}

/// A cycle of the graph, if there is one, as the modules along it.
fn cycle(edges: &BTreeMap<Module, BTreeSet<Module>>) -> Option<Vec<Module>> {
    // 0 unvisited, 1 on the stack, 2 done.
    fn visit(
        v: &Module,
        edges: &BTreeMap<Module, BTreeSet<Module>>,
        state: &mut BTreeMap<Module, u8>,
        stack: &mut Vec<Module>,
    ) -> Option<Vec<Module>> {
        state.insert(v.clone(), 1);
        stack.push(v.clone());
        for w in edges.get(v).into_iter().flatten() {
            match state.get(w).copied().unwrap_or(0) {
                1 => {
                    let from = stack.iter().position(|m| m == w).unwrap();
                    let mut c = stack[from..].to_vec();
                    c.push(w.clone());
                    return Some(c);
                }
                0 => {
                    if let Some(c) = visit(w, edges, state, stack) {
                        return Some(c);
                    }
                }
                _ => {}
            }
        }
        stack.pop();
        state.insert(v.clone(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for v in edges.keys() {
        if state.get(v).copied().unwrap_or(0) == 0
            && let Some(c) = visit(v, edges, &mut state, &mut Vec::new())
        {
            return Some(c);
        }
    }
    None
}

fn src() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("src")
}

/// The experiment kinds: the folders under `src/experiment/`.
fn kinds() -> BTreeSet<String> {
    std::fs::read_dir(src().join("experiment"))
        .unwrap()
        .flatten()
        .filter(|e| e.path().is_dir())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect()
}

/// The kind a module belongs to, if it is inside one.
fn kind_of(m: &Module, kinds: &BTreeSet<String>) -> Option<String> {
    (m.len() >= 2 && m[0] == "experiment" && kinds.contains(&m[1])).then(|| m[1].clone())
}

#[test]
fn the_checker_finds_paths_and_cycles() {
    assert_eq!(
        expand("crate::a::{b, c::{d, e as f}}"),
        ["crate::a::b", "crate::a::c::d", "crate::a::c::e"]
    );
    assert_eq!(
        paths("let x = crate::run::rundir::write(super::plot::y);"),
        ["crate::run::rundir::write", "super::plot::y"]
    );
    let m = |s: &str| -> Module { s.split('/').map(String::from).collect() };
    let edges: BTreeMap<Module, BTreeSet<Module>> = [
        (m("a"), [m("b")].into()),
        (m("b"), [m("c")].into()),
        (m("c"), [m("a")].into()),
    ]
    .into();
    assert_eq!(cycle(&edges).map(|c| c.len()), Some(4));
    let edges: BTreeMap<Module, BTreeSet<Module>> =
        [(m("a"), [m("b")].into()), (m("b"), BTreeSet::new())].into();
    assert_eq!(cycle(&edges), None);
    // The real graph has the edges the layering is about.
    let g = graph(&src());
    assert!(
        g[&m("run")].contains(&m("experiment/kind")),
        "{:?}",
        g[&m("run")]
    );
    assert!(
        g[&m("experiment")].contains(&m("experiment/deep_q")),
        "the registry"
    );
}

#[test]
fn no_import_cycle_in_src() {
    if let Some(c) = cycle(&graph(&src())) {
        panic!(
            "import cycle: {}",
            c.iter().map(name).collect::<Vec<_>>().join(" -> ")
        );
    }
}

#[test]
fn run_and_analysis_know_no_kind_and_no_kind_knows_another() {
    let kinds = kinds();
    assert!(
        kinds.contains("deep_q") && kinds.contains("self_play"),
        "{kinds:?}"
    );
    let mut wrong = Vec::new();
    for (m, deps) in graph(&src()) {
        let infra = m.first().is_some_and(|t| t == "run" || t == "analysis");
        let own = kind_of(&m, &kinds);
        for d in deps {
            if let Some(k) = kind_of(&d, &kinds)
                && (infra || own.as_ref().is_some_and(|o| *o != k))
            {
                wrong.push(format!("{} -> {}", name(&m), name(&d)));
            }
        }
    }
    assert!(wrong.is_empty(), "{wrong:#?}");
}
