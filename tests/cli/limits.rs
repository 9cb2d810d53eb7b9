//! Size limits of the workspace's source (ARCHITECTURE.md, "Size limits"): no non-test
//! source file over 500 lines and no function over 120 lines, so that each concern stays
//! small enough to read whole. Test code is left out: a `tests.rs` file, a `tests/`
//! directory, and everything from a trailing `#[cfg(test)]` module on.

use std::path::{Path, PathBuf};

use crate::util::root;

/// Lines a non-test source file may have.
const FILE_LINES: usize = 500;
/// Lines a function may have, from its `fn` line to its closing brace.
const FN_LINES: usize = 120;

/// The source directories of the workspace.
const DIRS: [&str; 6] = [
    "projection/src",
    "projection/benches",
    "vlm/src",
    "curate/src",
    "curate/benches",
    "testkit/src",
];

fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else { continue };
        for e in entries.map(|e| e.unwrap().path()) {
            let name = e.file_name().unwrap_or_default().to_string_lossy().into_owned();
            if e.is_dir() {
                if name != "tests" {
                    stack.push(e);
                }
            } else if name.ends_with(".rs") && name != "tests.rs" {
                out.push(e);
            }
        }
    }
    out.sort();
    out
}

/// The file up to its test module: the lines before a `#[cfg(test)]` that opens a module.
fn non_test(src: &str) -> Vec<&str> {
    let lines: Vec<&str> = src.lines().collect();
    for (i, l) in lines.iter().enumerate() {
        if l.trim() == "#[cfg(test)]"
            && lines[i + 1..]
                .iter()
                .find(|n| !n.trim().starts_with("#["))
                .is_some_and(|n| n.trim_start().starts_with("mod "))
        {
            return lines[..i].to_vec();
        }
    }
    lines
}

/// The code with comments, strings and character literals blanked, newlines kept.
fn code_only(src: &str) -> Vec<char> {
    let s: Vec<char> = src.chars().collect();
    let mut out = s.clone();
    let mut blank = |from: usize, to: usize| {
        for c in &mut out[from..to.min(s.len())] {
            if *c != '\n' {
                *c = ' ';
            }
        }
    };
    let mut i = 0;
    while i < s.len() {
        let next = s.get(i + 1).copied();
        if s[i] == '/' && next == Some('/') {
            let end = (i..s.len()).find(|&k| s[k] == '\n').unwrap_or(s.len());
            blank(i, end);
            i = end;
        } else if s[i] == '/' && next == Some('*') {
            let (mut depth, mut k) = (1, i + 2);
            while k < s.len() && depth > 0 {
                if s[k] == '/' && s.get(k + 1) == Some(&'*') {
                    depth += 1;
                    k += 1;
                } else if s[k] == '*' && s.get(k + 1) == Some(&'/') {
                    depth -= 1;
                    k += 1;
                }
                k += 1;
            }
            blank(i, k);
            i = k;
        } else if s[i] == 'r'
            && (next == Some('"') || next == Some('#'))
            && (i == 0 || !(s[i - 1].is_alphanumeric() || s[i - 1] == '_'))
        {
            let hashes = (i + 1..s.len()).take_while(|&k| s[k] == '#').count();
            if s.get(i + 1 + hashes) != Some(&'"') {
                i += 1;
                continue;
            }
            let mut k = i + 2 + hashes;
            while k < s.len() && !(s[k] == '"' && (1..=hashes).all(|h| s.get(k + h) == Some(&'#')))
            {
                k += 1;
            }
            blank(i, k + 1 + hashes);
            i = k + 1 + hashes;
        } else if s[i] == '"' {
            let mut k = i + 1;
            while k < s.len() && s[k] != '"' {
                k += if s[k] == '\\' { 2 } else { 1 };
            }
            blank(i, k + 1);
            i = k + 1;
        } else if s[i] == '\'' {
            // A character literal ('x', '\n', '\u{..}'), not a lifetime ('a).
            let end = if next == Some('\\') {
                (i + 2..s.len()).find(|&k| s[k] == '\'')
            } else if s.get(i + 2) == Some(&'\'') {
                Some(i + 2)
            } else {
                None
            };
            match end {
                Some(e) => {
                    blank(i, e + 1);
                    i = e + 1;
                }
                None => i += 1,
            }
        } else {
            i += 1;
        }
    }
    out
}

/// `(line, name, lines)` of every function with a body.
fn functions(code: &[char]) -> Vec<(usize, String, usize)> {
    let is_ident = |c: char| c.is_alphanumeric() || c == '_';
    let line_of = |at: usize| code[..at].iter().filter(|&&c| c == '\n').count() + 1;
    let mut out = Vec::new();
    let mut i = 0;
    while i + 3 < code.len() {
        let starts = code[i] == 'f'
            && code[i + 1] == 'n'
            && code[i + 2].is_whitespace()
            && (i == 0 || !is_ident(code[i - 1]));
        if !starts {
            i += 1;
            continue;
        }
        let name_at = (i + 2..code.len()).find(|&k| !code[k].is_whitespace()).unwrap_or(i + 2);
        let name: String = code[name_at..].iter().take_while(|&&c| is_ident(c)).collect();
        // The body opens at the first `{` outside the signature's parentheses and generics;
        // a `;` first means a declaration without a body.
        let mut paren = 0i32;
        let mut k = name_at;
        let mut open = None;
        while k < code.len() {
            match code[k] {
                '(' | '[' => paren += 1,
                ')' | ']' => paren -= 1,
                '{' if paren == 0 => {
                    open = Some(k);
                    break;
                }
                ';' if paren == 0 => break,
                _ => {}
            }
            k += 1;
        }
        let Some(open) = open else {
            i = k.max(i + 1);
            continue;
        };
        let mut depth = 0i32;
        let mut close = open;
        for (j, &c) in code.iter().enumerate().skip(open) {
            match c {
                '{' => depth += 1,
                '}' => {
                    depth -= 1;
                    if depth == 0 {
                        close = j;
                        break;
                    }
                }
                _ => {}
            }
        }
        let first = line_of(i);
        out.push((first, name, line_of(close) - first + 1));
        // Nested functions are measured too: continue inside the body.
        i = open + 1;
    }
    out
}

#[test]
fn no_source_file_or_function_is_over_its_limit() {
    let root = root();
    let mut over = Vec::new();
    let mut files = 0;
    for dir in DIRS {
        for path in rust_files(&root.join(dir)) {
            files += 1;
            let rel = path.strip_prefix(&root).unwrap().display().to_string();
            let src = std::fs::read_to_string(&path).unwrap();
            let kept = non_test(&src);
            if kept.len() > FILE_LINES {
                over.push(format!(
                    "{rel}: {} lines of non-test source (limit {FILE_LINES})",
                    kept.len()
                ));
            }
            let code = code_only(&kept.join("\n"));
            for (line, name, n) in functions(&code) {
                if n > FN_LINES {
                    over.push(format!("{rel}:{line}: fn {name} is {n} lines (limit {FN_LINES})"));
                }
            }
        }
    }
    assert!(files > 100, "only {files} source files found under {DIRS:?}");
    assert!(
        over.is_empty(),
        "over the size limits (split them by concern; ARCHITECTURE.md, \"Size limits\"):\n  {}",
        over.join("\n  ")
    );
}

#[test]
fn the_measure_finds_long_functions_and_ignores_braces_in_strings() {
    let body: String = (0..130).map(|i| format!("    let x{i} = \"{{\";\n")).collect();
    let src = format!(
        "fn short() {{ let c = '{{'; }}\n/* fn not_code() {{ */\nfn long() {{\n{body}}}\nfn decl();\n"
    );
    let found = functions(&code_only(&src));
    let names: Vec<(&str, usize)> = found.iter().map(|(_, n, l)| (n.as_str(), *l)).collect();
    assert_eq!(names, [("short", 1), ("long", 132)]);
    let with_tests = "fn a() {}\n#[cfg(test)]\nmod tests {\n fn b() {}\n}\n";
    assert_eq!(non_test(with_tests), ["fn a() {}"]);
}
