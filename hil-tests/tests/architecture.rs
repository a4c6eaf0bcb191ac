//! ARCHITECTURE.md's crate graph against `cargo metadata`: every workspace crate has a
//! line, and each line names exactly the workspace crates the manifest depends on
//! (normal and build dependencies before `· dev:`, dev-dependencies after it). A
//! dependency added or removed in a `Cargo.toml` without the map fails here. And no
//! crate's modules import each other in a circle.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a panic is the failure report

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::process::Command;

type Graph = BTreeMap<String, (BTreeSet<String>, BTreeSet<String>)>;

fn workspace_root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("hil-tests sits in the workspace root")
}

/// The graph `cargo metadata` reports, keyed and valued by crate directory.
fn from_metadata() -> Graph {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(workspace_root())
        .output()
        .expect("run cargo metadata");
    assert!(
        out.status.success(),
        "cargo metadata: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).expect("metadata JSON");
    let packages = meta["packages"].as_array().expect("packages");
    let dir_of = |manifest: &str| {
        let dir = Path::new(manifest).parent().expect("manifest dir");
        dir.strip_prefix(workspace_root())
            .expect("member inside the workspace")
            .display()
            .to_string()
    };
    let dirs: BTreeMap<&str, String> = packages
        .iter()
        .map(|p| {
            (
                p["name"].as_str().unwrap(),
                dir_of(p["manifest_path"].as_str().unwrap()),
            )
        })
        .collect();
    let mut graph = Graph::new();
    for p in packages {
        let entry = graph
            .entry(dirs[p["name"].as_str().unwrap()].clone())
            .or_default();
        for d in p["dependencies"].as_array().unwrap() {
            let Some(dir) = dirs.get(d["name"].as_str().unwrap()) else {
                continue;
            };
            if d["kind"].as_str() == Some("dev") {
                entry.1.insert(dir.clone());
            } else {
                entry.0.insert(dir.clone());
            }
        }
    }
    // A crate listed as both (a dev-dependency with more features) counts as normal.
    for (normal, dev) in graph.values_mut() {
        dev.retain(|d| !normal.contains(d));
    }
    graph
}

/// The graph the code block under "## Crates and their dependencies" draws.
fn from_architecture_md() -> Graph {
    let text = std::fs::read_to_string(workspace_root().join("ARCHITECTURE.md"))
        .expect("read ARCHITECTURE.md");
    let section = text
        .split("## Crates and their dependencies")
        .nth(1)
        .expect("the crates section");
    let block = section
        .split("```")
        .nth(1)
        .expect("a code block in the crates section");
    let names = |s: &str| -> BTreeSet<String> {
        s.split(',')
            .map(str::trim)
            .filter(|n| !n.is_empty())
            .map(String::from)
            .collect()
    };
    let mut graph = Graph::new();
    for line in block
        .lines()
        .map(|l| l.split('[').next().unwrap().trim())
        .filter(|l| !l.is_empty())
    {
        let (name, deps) = line.split_once("─▶").unwrap_or((line, ""));
        let (normal, dev) = deps.split_once("· dev:").unwrap_or((deps, ""));
        let old = graph.insert(name.trim().to_string(), (names(normal), names(dev)));
        assert!(old.is_none(), "ARCHITECTURE.md lists {} twice", name.trim());
    }
    graph
}

#[test]
fn the_crate_graph_in_architecture_md_is_the_one_cargo_metadata_reports() {
    let (cargo, doc) = (from_metadata(), from_architecture_md());
    let mut wrong = Vec::new();
    for name in cargo.keys().chain(doc.keys()).collect::<BTreeSet<_>>() {
        match (cargo.get(name), doc.get(name)) {
            (Some(c), Some(d)) if c == d => {}
            (Some(c), Some(d)) => wrong.push(format!(
                "{name}: Cargo.toml says {c:?}, ARCHITECTURE.md {d:?}"
            )),
            (Some(_), None) => wrong.push(format!(
                "{name}: a workspace crate ARCHITECTURE.md does not list"
            )),
            (None, Some(_)) => wrong.push(format!(
                "{name}: listed in ARCHITECTURE.md but not a workspace crate"
            )),
            (None, None) => unreachable!(),
        }
    }
    assert!(
        wrong.is_empty(),
        "ARCHITECTURE.md's crate graph is out of date:\n{}",
        wrong.join("\n")
    );
}

#[test]
fn the_parser_sees_a_changed_line() {
    // The check above can fail: a graph that differs in one edge is not equal.
    let mut doc = from_architecture_md();
    assert!(doc.len() >= 10, "parsed {} crates", doc.len());
    doc.get_mut("core").unwrap().0.insert("bus".into());
    assert_ne!(doc, from_metadata());
}

/// The modules of one crate (`src/<top>.rs` or `src/<top>/…`) and the other top-level
/// modules each one names through `crate::` outside its unit tests.
fn module_imports(src: &Path) -> BTreeMap<String, BTreeSet<String>> {
    fn files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap().map(Result::unwrap) {
            let p = e.path();
            if p.is_dir() {
                files(&p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }
    let mut all = Vec::new();
    files(src, &mut all);
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for f in all {
        let rel = f.strip_prefix(src).unwrap();
        let top = rel
            .iter()
            .next()
            .unwrap()
            .to_string_lossy()
            .trim_end_matches(".rs")
            .to_string();
        if top == "lib" || top == "main" || top == "bin" {
            continue;
        }
        let text = std::fs::read_to_string(&f).unwrap();
        let code = text.split("#[cfg(test)]\nmod tests").next().unwrap();
        let code: String = code
            .lines()
            .map(|l| l.split("//").next().unwrap())
            .collect::<Vec<_>>()
            .join("\n");
        let mut names = BTreeSet::new();
        for (i, _) in code.match_indices("crate::") {
            let rest = &code[i + "crate::".len()..];
            if let Some(group) = rest.strip_prefix('{') {
                // `use crate::{a, b::c, d::{e, f}}`: the first segment of each item
                let (mut depth, mut item_start) = (0, true);
                for (j, ch) in group.char_indices() {
                    match ch {
                        '{' => depth += 1,
                        '}' if depth == 0 => break,
                        '}' => depth -= 1,
                        ',' if depth == 0 => item_start = true,
                        c if item_start && (c.is_alphanumeric() || c == '_') => {
                            let name: String = group[j..]
                                .chars()
                                .take_while(|c| c.is_alphanumeric() || *c == '_')
                                .collect();
                            names.insert(name);
                            item_start = false;
                        }
                        _ => {}
                    }
                }
            } else {
                names.insert(
                    rest.chars()
                        .take_while(|c| c.is_alphanumeric() || *c == '_')
                        .collect(),
                );
            }
        }
        names.remove(&top);
        graph.entry(top).or_default().extend(names);
    }
    // Only edges between the crate's own modules (not items re-exported at its root).
    let modules: BTreeSet<String> = graph.keys().cloned().collect();
    for deps in graph.values_mut() {
        deps.retain(|d| modules.contains(d));
    }
    graph
}

/// One import circle of `graph`, if it has any.
fn a_cycle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        m: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<String, u8>,
        path: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        state.insert(m.to_string(), 1);
        path.push(m.to_string());
        for d in &graph[m] {
            match state.get(d.as_str()) {
                Some(1) => {
                    let at = path.iter().position(|p| p == d).unwrap();
                    let mut c = path[at..].to_vec();
                    c.push(d.clone());
                    return Some(c);
                }
                Some(_) => {}
                None => {
                    if let Some(c) = visit(d, graph, state, path) {
                        return Some(c);
                    }
                }
            }
        }
        path.pop();
        state.insert(m.to_string(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for m in graph.keys() {
        if !state.contains_key(m.as_str())
            && let Some(c) = visit(m, graph, &mut state, &mut Vec::new())
        {
            return Some(c);
        }
    }
    None
}

#[test]
fn no_crate_has_an_import_circle_between_its_modules() {
    let mut circles = Vec::new();
    for dir in from_metadata().keys() {
        let src = workspace_root().join(dir).join("src");
        let graph = module_imports(&src);
        if let Some(c) = a_cycle(&graph) {
            circles.push(format!("{dir}: {}", c.join(" → ")));
        }
    }
    assert!(
        circles.is_empty(),
        "import circles (modules that use each other):\n{}",
        circles.join("\n")
    );
}

#[test]
fn the_circle_finder_finds_a_circle() {
    let g: BTreeMap<String, BTreeSet<String>> = [
        ("run", vec!["camera"]),
        ("camera", vec!["runner"]),
        ("runner", vec!["run"]),
        ("tf", vec![]),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.into_iter().map(String::from).collect()))
    .collect();
    assert_eq!(a_cycle(&g).unwrap(), ["camera", "runner", "run", "camera"]);
    let daemon = module_imports(&workspace_root().join("daemon/src"));
    assert!(
        daemon["run"].contains("runner") && daemon["run"].contains("supervisor"),
        "{daemon:?}"
    );
}
