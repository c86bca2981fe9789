//! No function of the workspace's crates is longer than 100 lines, tests apart: a function that
//! does not fit on a screen or two does more than one thing. Counted from `fn` to its closing
//! brace, on rustfmt's layout (a body closes with `}` at the indentation of its `fn`).
//!
//! Run it alone with `cargo test --test function_length`: it reads the sources, builds nothing.

use std::path::{Path, PathBuf};

/// The longest a function may be, in lines.
const MAX_LINES: usize = 100;

fn rust_files(dir: &Path, found: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if path.is_dir() {
            // Tests, benches and build output are not the product's functions.
            if !matches!(name, "tests" | "benches" | "target" | ".git") {
                rust_files(&path, found);
            }
        } else if name.ends_with(".rs") {
            found.push(path);
        }
    }
}

/// The functions of `text` longer than `MAX_LINES`: (first line, name, length).
fn long_functions(text: &str) -> Vec<(usize, String, usize)> {
    // A file's unit tests follow `#[cfg(test)]`; they are not checked.
    let lines: Vec<&str> = text
        .lines()
        .take_while(|line| !line.starts_with("#[cfg(test)]"))
        .collect();
    let mut found = Vec::new();
    for (start, line) in lines.iter().enumerate() {
        let code = line.trim_start();
        let indent = &line[..line.len() - code.len()];
        let Some(name) = function_name(code) else {
            continue;
        };
        // A declaration without a body (a trait's) ends on its own line.
        if code.trim_end().ends_with(';') {
            continue;
        }
        let close = format!("{indent}}}");
        let end = lines[start..]
            .iter()
            .position(|l| l.trim_end() == close)
            .map_or(lines.len(), |offset| start + offset);
        let length = end - start + 1;
        if length > MAX_LINES {
            found.push((start + 1, name, length));
        }
    }
    found
}

/// The files that are test modules of their parent (`#[cfg(test)] mod name;`): a
/// `name.rs` beside the file that declares it, or under its folder.
fn test_module_files(files: &[PathBuf]) -> Vec<PathBuf> {
    let mut tests = Vec::new();
    for file in files {
        let text = std::fs::read_to_string(file).expect("source");
        let dir = file.parent().unwrap_or(Path::new("."));
        let stem = file.file_stem().and_then(|s| s.to_str()).unwrap_or("");
        // A `lib.rs`, `main.rs` or `mod.rs` holds its children beside it; `a.rs` under `a/`.
        let home = if matches!(stem, "lib" | "main" | "mod") {
            dir.to_path_buf()
        } else {
            dir.join(stem)
        };
        for declared in text.split("#[cfg(test)]\nmod ").skip(1) {
            if let Some(name) = declared.split(';').next().filter(|n| !n.contains(' ')) {
                tests.push(home.join(format!("{name}.rs")));
            }
        }
    }
    tests
}

/// The name of the function a line declares (`pub(crate) async unsafe fn name<...>(`).
fn function_name(code: &str) -> Option<String> {
    let mut words = code.split_whitespace();
    let mut word = words.next()?;
    while matches!(
        word,
        "pub" | "async" | "unsafe" | "const" | "extern" | "\"C\""
    ) || word.starts_with("pub(")
    {
        word = words.next()?;
    }
    if word != "fn" {
        return None;
    }
    let name: String = words
        .next()?
        .chars()
        .take_while(|c| c.is_alphanumeric() || *c == '_')
        .collect();
    (!name.is_empty()).then_some(name)
}

#[test]
fn no_function_outside_tests_is_longer_than_100_lines() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    rust_files(root, &mut files);
    files.sort();
    assert!(files.len() > 50, "sources found: {}", files.len());
    let test_modules = test_module_files(&files);
    let mut found = Vec::new();
    for file in files.iter().filter(|f| !test_modules.contains(f)) {
        let text = std::fs::read_to_string(file).expect("source");
        for (line, name, length) in long_functions(&text) {
            let shown = file.strip_prefix(root).unwrap_or(file);
            found.push(format!(
                "{}:{line}: {name} has {length} lines",
                shown.display()
            ));
        }
    }
    assert!(
        found.is_empty(),
        "functions over {MAX_LINES} lines:\n{}",
        found.join("\n")
    );
}

#[test]
fn the_check_measures_a_function_to_its_closing_brace() {
    let body: String = (0..MAX_LINES).map(|_| "        step();\n").collect();
    let long = format!("impl A {{\n    pub(crate) fn long(&self) {{\n{body}    }}\n}}\n");
    assert_eq!(
        long_functions(&long),
        vec![(2, "long".to_string(), MAX_LINES + 2)]
    );
    let short = "fn short() {\n    if a {\n    }\n}\ntrait T {\n    fn declared(&self);\n}\n";
    assert!(long_functions(short).is_empty());
    let tested = format!("#[cfg(test)]\nmod tests {{\n    fn long() {{\n{body}    }}\n}}\n");
    assert!(long_functions(&tested).is_empty());
}
