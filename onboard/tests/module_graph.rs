//! No import cycle among the library's modules (issue 15): every `crate::<module>` path in
//! `src/` (in `use` lines and inline, test modules included; comments skipped) is an edge
//! from the file's top-level module to `<module>`, and the graph must have no cycle. Cores
//! depend on nothing above them; `config` only aggregates; `shell` and `flight_log` are leaves
//! nothing in the library imports back.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Module → the modules it names, from `src/*.rs` and `src/<dir>/**.rs` (`<dir>` is one
/// module). `lib.rs`, `main.rs` and `bin/` are the roots, not modules.
fn module_graph(src: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut files = Vec::new();
    for e in std::fs::read_dir(src).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_stem().unwrap().to_string_lossy().into_owned();
        if p.is_dir() {
            if name == "bin" {
                continue;
            }
            let mut stack = vec![p.clone()];
            while let Some(d) = stack.pop() {
                for f in std::fs::read_dir(&d).unwrap() {
                    let f = f.unwrap().path();
                    if f.is_dir() {
                        stack.push(f);
                    } else if f.extension().is_some_and(|x| x == "rs") {
                        files.push((name.clone(), f));
                    }
                }
            }
        } else if p.extension().is_some_and(|x| x == "rs") && name != "lib" && name != "main" {
            files.push((name, p));
        }
    }
    for (module, path) in files {
        let deps = graph.entry(module.clone()).or_default();
        for line in std::fs::read_to_string(&path).unwrap().lines() {
            let code = line.split("//").next().unwrap_or("");
            for d in crate_paths(code) {
                if d != module {
                    deps.insert(d);
                }
            }
        }
    }
    graph
}

/// The first segment after each `crate::` in a line of code, `crate::{a, b::c}` included.
fn crate_paths(code: &str) -> Vec<String> {
    let ident = |s: &str| -> String {
        s.chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect()
    };
    let mut out = Vec::new();
    for (i, _) in code.match_indices("crate::") {
        let rest = &code[i + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            let group = group.split('}').next().unwrap_or("");
            out.extend(
                group
                    .split(',')
                    .map(|p| ident(p.trim()))
                    .filter(|p| !p.is_empty()),
            );
        } else {
            let m = ident(rest);
            if !m.is_empty() {
                out.push(m);
            }
        }
    }
    out
}

/// A cycle, as the path of modules from one back to itself, if there is one.
fn find_cycle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    #[derive(Clone, Copy, PartialEq)]
    enum Mark {
        Open,
        Done,
    }
    fn visit(
        n: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        marks: &mut BTreeMap<String, Mark>,
        path: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        match marks.get(n) {
            Some(Mark::Done) => return None,
            Some(Mark::Open) => {
                let start = path.iter().position(|p| p == n).unwrap_or(0);
                let mut cycle = path[start..].to_vec();
                cycle.push(n.to_owned());
                return Some(cycle);
            }
            None => {}
        }
        marks.insert(n.to_owned(), Mark::Open);
        path.push(n.to_owned());
        for d in graph.get(n).into_iter().flatten() {
            if let Some(c) = visit(d, graph, marks, path) {
                return Some(c);
            }
        }
        path.pop();
        marks.insert(n.to_owned(), Mark::Done);
        None
    }
    let mut marks = BTreeMap::new();
    for n in graph.keys() {
        if let Some(c) = visit(n, graph, &mut marks, &mut Vec::new()) {
            return Some(c);
        }
    }
    None
}

#[test]
fn the_library_has_no_import_cycle() {
    let graph = module_graph(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"));
    // The parser sees the edges it should (so an empty graph cannot pass).
    for (from, to) in [
        ("agent", "autopilot"),
        ("agent", "safety"),
        ("shell", "agent"),
        ("config", "agent"),
        ("autopilot", "vehicle_state"),
    ] {
        assert!(
            graph[from].contains(to),
            "{from} -> {to} missing: {graph:#?}"
        );
    }
    if let Some(cycle) = find_cycle(&graph) {
        panic!("import cycle: {}\n{graph:#?}", cycle.join(" -> "));
    }
    // The cores never see the file's aggregate or the shells.
    for core in [
        "agent",
        "autopilot",
        "mission",
        "safety",
        "gcs_link",
        "planner",
        "vehicle_state",
    ] {
        for shell in ["config", "shell", "flight_log"] {
            assert!(
                !graph[core].contains(shell),
                "core `{core}` imports `{shell}`"
            );
        }
    }
}

#[test]
fn the_cycle_finder_finds_a_cycle() {
    let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let edge = |g: &mut BTreeMap<String, BTreeSet<String>>, a: &str, b: &str| {
        g.entry(a.into()).or_default().insert(b.into());
    };
    edge(&mut g, "config", "agent");
    edge(&mut g, "agent", "autopilot");
    edge(&mut g, "autopilot", "safety");
    assert_eq!(find_cycle(&g), None);
    edge(&mut g, "autopilot", "config");
    let c = find_cycle(&g).unwrap();
    assert_eq!(c.first(), c.last());
    assert!(c.contains(&"config".to_string()) && c.contains(&"autopilot".to_string()));
    assert_eq!(
        crate_paths("use crate::{agent::X, safety}; let a = crate::shell::f();"),
        ["agent", "safety", "shell"]
    );
}
