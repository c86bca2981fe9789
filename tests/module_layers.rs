//! No import circle inside any crate of the workspace: each module (one `.rs` file) may use
//! modules that do not use it back, directly or through others. Crates cannot form circles
//! (cargo refuses them); this checks the modules within each crate, from their source text.
//!
//! Run it alone with `cargo test --test module_layers`: it reads the sources, builds nothing.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The crates of the workspace, by their folder: the `members` of the top `Cargo.toml`, so that
/// a new crate is checked as soon as it joins the workspace.
fn workspace_crates(root: &Path) -> Vec<String> {
    let manifest = std::fs::read_to_string(root.join("Cargo.toml")).expect("Cargo.toml");
    let members = manifest
        .split("\nmembers = [")
        .nth(1)
        .and_then(|rest| rest.split(']').next())
        .expect("the workspace's members");
    let crates: Vec<String> = members
        .lines()
        .map(|line| line.split('#').next().unwrap_or(""))
        .flat_map(|line| line.split(','))
        .map(|item| item.trim().trim_matches('"').to_string())
        .filter(|item| !item.is_empty())
        .collect();
    assert!(
        crates.len() >= 8,
        "members read from Cargo.toml: {crates:?}"
    );
    crates
}

/// A module's path inside its crate (`fleet::children`; the crate root is empty).
type Module = String;

fn rust_files(dir: &Path, found: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        if path.is_dir() {
            rust_files(&path, found);
        } else if path.extension().is_some_and(|e| e == "rs") {
            found.push(path);
        }
    }
}

/// The module a file is: `fleet/mod.rs` is `fleet`, `lib.rs` and `main.rs` the root. A
/// binary's root (`main.rs`) is its own crate: `bin` marks its modules apart from the library's.
fn module_of(src: &Path, file: &Path) -> Module {
    let relative = file.strip_prefix(src).expect("under src");
    let mut parts: Vec<String> = relative
        .with_extension("")
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    if matches!(
        parts.last().map(String::as_str),
        Some("mod" | "lib" | "main")
    ) {
        parts.pop();
    }
    parts.join("::")
}

/// The source without its unit tests and comments: what the module itself uses.
fn code_of(text: &str) -> String {
    let text = text.split("#[cfg(test)]\nmod tests").next().unwrap_or("");
    text.lines()
        .map(|line| line.split("//").next().unwrap_or(""))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The longest prefix of `path` (segments) that is a module of `modules`.
fn resolve(modules: &BTreeSet<Module>, segments: &[&str]) -> Option<Module> {
    (0..=segments.len())
        .rev()
        .map(|n| segments[..n].join("::"))
        .find(|candidate| modules.contains(candidate))
}

fn identifier_chars(c: char) -> bool {
    c.is_alphanumeric() || c == '_' || c == ':'
}

/// Every path that follows `prefix` in `code` (`crate::`, `super::`), as segments; a brace
/// group (`crate::{a, b::c}`) gives one path per item.
fn paths_after(code: &str, prefix: &str) -> Vec<Vec<String>> {
    let mut paths = Vec::new();
    for (at, _) in code.match_indices(prefix) {
        let before = code[..at].chars().next_back();
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
            continue;
        }
        let rest = &code[at + prefix.len()..];
        let items: Vec<&str> = if let Some(group) = rest.strip_prefix('{') {
            let group = group.split('}').next().unwrap_or("");
            group.split(',').map(str::trim).collect()
        } else {
            vec![rest.split(|c| !identifier_chars(c)).next().unwrap_or("")]
        };
        for item in items {
            let item = item
                .split(|c: char| !identifier_chars(c))
                .next()
                .unwrap_or("");
            let segments: Vec<String> = item
                .split("::")
                .filter(|s| !s.is_empty())
                .map(str::to_string)
                .collect();
            paths.push(segments);
        }
    }
    paths
}

/// Which modules each module of one crate uses.
fn crate_graph(files: &[(Module, String)]) -> BTreeMap<Module, BTreeSet<Module>> {
    let modules: BTreeSet<Module> = files.iter().map(|(m, _)| m.clone()).collect();
    let mut graph: BTreeMap<Module, BTreeSet<Module>> = BTreeMap::new();
    for (module, text) in files {
        let code = code_of(text);
        let mut uses = BTreeSet::new();
        for segments in paths_after(&code, "crate::") {
            let segments: Vec<&str> = segments.iter().map(String::as_str).collect();
            uses.extend(resolve(&modules, &segments));
        }
        let own: Vec<&str> = module.split("::").filter(|s| !s.is_empty()).collect();
        for depth in (1..=own.len()).rev() {
            let prefix = "super::".repeat(depth);
            for segments in paths_after(&code, &prefix) {
                let mut target: Vec<&str> = own[..own.len() - depth].to_vec();
                target.extend(segments.iter().map(String::as_str).filter(|s| *s != "*"));
                uses.extend(resolve(&modules, &target));
            }
        }
        // A parent naming its child (`child::item`, `use child::*`).
        for child in &modules {
            let Some(name) = child.strip_prefix(&format!("{module}::")).or_else(|| {
                (module.is_empty() && !child.is_empty() && !child.contains("::"))
                    .then_some(child.as_str())
            }) else {
                continue;
            };
            if name.contains("::") {
                continue;
            }
            let named = code.match_indices(&format!("{name}::")).any(|(at, _)| {
                !code[..at]
                    .chars()
                    .next_back()
                    .is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':')
            });
            if named {
                uses.insert(child.clone());
            }
        }
        uses.remove(module);
        graph.insert(module.clone(), uses);
    }
    graph
}

/// The circles of `graph`: its strongly connected parts of more than one module (Tarjan).
fn circles(graph: &BTreeMap<Module, BTreeSet<Module>>) -> Vec<Vec<Module>> {
    struct Walk<'a> {
        graph: &'a BTreeMap<Module, BTreeSet<Module>>,
        index: BTreeMap<&'a str, usize>,
        low: BTreeMap<&'a str, usize>,
        stack: Vec<&'a str>,
        found: Vec<Vec<Module>>,
    }
    fn visit<'a>(walk: &mut Walk<'a>, module: &'a str) {
        let next = walk.index.len();
        walk.index.insert(module, next);
        walk.low.insert(module, next);
        walk.stack.push(module);
        for used in walk.graph.get(module).into_iter().flatten() {
            if !walk.index.contains_key(used.as_str()) {
                visit(walk, used);
                let low = walk.low[used.as_str()].min(walk.low[module]);
                walk.low.insert(module, low);
            } else if walk.stack.contains(&used.as_str()) {
                let low = walk.index[used.as_str()].min(walk.low[module]);
                walk.low.insert(module, low);
            }
        }
        if walk.low[module] == walk.index[module] {
            let mut part = Vec::new();
            while let Some(top) = walk.stack.pop() {
                part.push(top.to_string());
                if top == module {
                    break;
                }
            }
            if part.len() > 1 {
                part.sort();
                walk.found.push(part);
            }
        }
    }
    let mut walk = Walk {
        graph,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        found: Vec::new(),
    };
    for module in graph.keys() {
        if !walk.index.contains_key(module.as_str()) {
            visit(&mut walk, module);
        }
    }
    walk.found
}

#[test]
fn no_module_uses_a_module_that_uses_it_back() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut found = Vec::new();
    for name in workspace_crates(root) {
        let src = root.join(&name).join("src");
        let mut files = Vec::new();
        rust_files(&src, &mut files);
        assert!(!files.is_empty(), "{} has no sources", src.display());
        // A binary (`main.rs` with its modules, `src/bin/*`) is a crate of its own.
        let (library, binary): (Vec<_>, Vec<_>) = files
            .iter()
            .map(|file| (module_of(&src, file), file))
            .partition(|(module, file)| {
                let binary_root = module.is_empty() && file.ends_with("main.rs");
                // The coordinator binary's modules hang off its main.rs.
                let binary_module = module.starts_with("cli");
                !(file.starts_with(src.join("bin")) || binary_root || binary_module)
            });
        for part in [library, binary] {
            let files: Vec<(Module, String)> = part
                .into_iter()
                .map(|(module, file)| (module, std::fs::read_to_string(file).expect("source")))
                .collect();
            for circle in circles(&crate_graph(&files)) {
                let named: Vec<String> = circle
                    .iter()
                    .map(|m| {
                        if m.is_empty() {
                            "(root)".into()
                        } else {
                            m.clone()
                        }
                    })
                    .collect();
                found.push(format!("{name}: {}", named.join(" <-> ")));
            }
        }
    }
    assert!(found.is_empty(), "import circles:\n{}", found.join("\n"));
}

#[test]
fn the_check_sees_a_circle_through_a_parent_and_its_child() {
    let files = vec![
        (String::new(), "mod a;\nuse a::Thing;\n".to_string()),
        ("a".to_string(), "use crate::Other;\n".to_string()),
        ("b".to_string(), "use crate::a::Thing;\n".to_string()),
        ("c".to_string(), "use super::*;\n".to_string()),
    ];
    let found = circles(&crate_graph(&files));
    assert_eq!(found, vec![vec![String::new(), "a".to_string()]]);
    let layered = vec![
        ("a".to_string(), "use crate::b::{self, X};\n".to_string()),
        ("b".to_string(), "pub struct X;\n".to_string()),
    ];
    assert!(circles(&crate_graph(&layered)).is_empty());
}
