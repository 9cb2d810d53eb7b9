//! The module layers of `curate`: every `crate::…` and `super::…` path in `curate/src` is
//! an import edge between modules, and the edges must follow the layer table in
//! ARCHITECTURE.md ("Layers of `curate`"): a module imports only from its own layer and
//! the layers below, and no set of modules imports each other in a circle. The test reads
//! the table from ARCHITECTURE.md, so the document and the rule cannot drift apart.
//!
//! A node is a top-level module of the crate (`store`, `pack`, `app`…), except that each
//! stage (`stages::verify`) is a node of its own beside `stages` (the stage kernel). Code
//! under `#[cfg(test)]` is left out: unit tests may reach wherever they need to.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use crate::util::root;

/// Where an import was found, for the message.
#[derive(Debug, Clone)]
struct At {
    file: String,
    line: usize,
}

/// Every `.rs` file under `dir`, sorted.
fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().map(|e| e.unwrap().path()) {
            if e.is_dir() {
                stack.push(e);
            } else if e.extension().is_some_and(|x| x == "rs") {
                out.push(e);
            }
        }
    }
    out.sort();
    out
}

/// The module path of a file: `stages/sam3/mod.rs` → `[stages, sam3]`.
fn module_path(rel: &Path) -> Vec<String> {
    let mut p: Vec<String> = rel.iter().map(|c| c.to_string_lossy().into_owned()).collect();
    let last = p.pop().unwrap();
    let stem = last.trim_end_matches(".rs");
    if stem != "mod" {
        p.push(stem.to_string());
    }
    p
}

/// The source with comments, string and character literals blanked (newlines kept, so
/// offsets keep their line numbers).
fn code_only(src: &str) -> Vec<char> {
    let s: Vec<char> = src.chars().collect();
    let mut out = s.clone();
    let blank = |out: &mut Vec<char>, from: usize, to: usize| {
        for c in &mut out[from..to.min(s.len())] {
            if *c != '\n' {
                *c = ' ';
            }
        }
    };
    let mut i = 0;
    while i < s.len() {
        let c = s[i];
        let next = s.get(i + 1).copied();
        let prev_ident = i > 0 && (s[i - 1].is_alphanumeric() || s[i - 1] == '_');
        if c == '/' && next == Some('/') {
            let end = s[i..].iter().position(|&c| c == '\n').map_or(s.len(), |p| i + p);
            blank(&mut out, i, end);
            i = end;
        } else if c == '/' && next == Some('*') {
            let (mut depth, mut j) = (1, i + 2);
            while j < s.len() && depth > 0 {
                if s[j] == '/' && s.get(j + 1) == Some(&'*') {
                    depth += 1;
                    j += 2;
                } else if s[j] == '*' && s.get(j + 1) == Some(&'/') {
                    depth -= 1;
                    j += 2;
                } else {
                    j += 1;
                }
            }
            blank(&mut out, i, j);
            i = j;
        } else if !prev_ident && (c == 'r' || (c == 'b' && next == Some('r'))) && {
            let k = if c == 'b' { i + 2 } else { i + 1 };
            let hashes = s[k..].iter().take_while(|&&c| c == '#').count();
            s.get(k + hashes) == Some(&'"')
        } {
            // A raw string: r"…", r#"…"#, br"…".
            let k = if c == 'b' { i + 2 } else { i + 1 };
            let hashes = s[k..].iter().take_while(|&&c| c == '#').count();
            let mut j = k + hashes + 1;
            while j < s.len() && !(s[j] == '"' && s[j + 1..].iter().take(hashes).all(|&c| c == '#'))
            {
                j += 1;
            }
            let end = j + 1 + hashes;
            blank(&mut out, i, end);
            i = end;
        } else if c == '"' {
            let mut j = i + 1;
            while j < s.len() && s[j] != '"' {
                j += if s[j] == '\\' { 2 } else { 1 };
            }
            blank(&mut out, i, j + 1);
            i = j + 1;
        } else if c == '\'' {
            // A character literal ('x', '\n', '\u{7f}', '{') or a lifetime ('a).
            let end = if next == Some('\\') {
                s[i + 3..].iter().position(|&c| c == '\'').map(|p| i + 3 + p + 1)
            } else if s.get(i + 2) == Some(&'\'') {
                Some(i + 3)
            } else {
                None
            };
            match end {
                Some(end) => {
                    blank(&mut out, i, end);
                    i = end;
                }
                None => i += 1,
            }
        } else {
            i += 1;
        }
    }
    out
}

/// `code` without the items under `#[cfg(test)]` (a `mod tests;` or a braced item).
fn without_tests(mut code: Vec<char>) -> Vec<char> {
    let pat: Vec<char> = "#[cfg(test)]".chars().collect();
    let mut i = 0;
    while i + pat.len() <= code.len() {
        if code[i..i + pat.len()] != pat[..] {
            i += 1;
            continue;
        }
        let mut j = i + pat.len();
        while j < code.len() && code[j] != '{' && code[j] != ';' {
            j += 1;
        }
        if j < code.len() && code[j] == '{' {
            let mut depth = 0;
            while j < code.len() {
                match code[j] {
                    '{' => depth += 1,
                    '}' => {
                        depth -= 1;
                        if depth == 0 {
                            break;
                        }
                    }
                    _ => {}
                }
                j += 1;
            }
        }
        let end = (j + 1).min(code.len());
        for c in &mut code[i..end] {
            if *c != '\n' {
                *c = ' ';
            }
        }
        i = j;
    }
    code
}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Ident(String),
    Path,
    Open,
    Close,
    Comma,
    Bang,
    Other,
}

/// Identifiers, `::`, braces, commas and `!`, each with its line.
fn tokens(code: &[char]) -> Vec<(Tok, usize)> {
    let (mut out, mut line, mut i) = (Vec::new(), 1, 0);
    while i < code.len() {
        let c = code[i];
        if c == '\n' {
            line += 1;
            i += 1;
        } else if c.is_whitespace() {
            i += 1;
        } else if c.is_alphabetic() || c == '_' {
            let start = i;
            while i < code.len() && (code[i].is_alphanumeric() || code[i] == '_') {
                i += 1;
            }
            out.push((Tok::Ident(code[start..i].iter().collect()), line));
        } else if c == ':' && code.get(i + 1) == Some(&':') {
            out.push((Tok::Path, line));
            i += 2;
        } else {
            out.push((
                match c {
                    '{' => Tok::Open,
                    '}' => Tok::Close,
                    ',' => Tok::Comma,
                    '!' => Tok::Bang,
                    _ => Tok::Other,
                },
                line,
            ));
            i += 1;
        }
    }
    out
}

/// The first two segments of every path element starting at `toks[i]` (after a `::`):
/// `a::b::C` gives `[a, b]`; `{a::b, c}` gives `[a, b]` and `[c]`. Macro names are left out.
fn path_heads(toks: &[(Tok, usize)], i: usize) -> Vec<Vec<String>> {
    let ident = |k: usize| match toks.get(k) {
        Some((Tok::Ident(s), _)) => Some(s.clone()),
        _ => None,
    };
    let simple = |k: usize| -> Option<Vec<String>> {
        let first = ident(k)?;
        if toks.get(k + 1).map(|t| &t.0) == Some(&Tok::Bang) {
            return None;
        }
        let mut v = vec![first];
        if toks.get(k + 1).map(|t| &t.0) == Some(&Tok::Path)
            && let Some(second) = ident(k + 2)
        {
            v.push(second);
        }
        Some(v)
    };
    match toks.get(i).map(|t| &t.0) {
        Some(Tok::Ident(_)) => simple(i).into_iter().collect(),
        Some(Tok::Open) => {
            let (mut out, mut depth, mut k, mut at_start) = (Vec::new(), 0, i, true);
            while k < toks.len() {
                match &toks[k].0 {
                    Tok::Open => {
                        depth += 1;
                        at_start = depth == 1;
                    }
                    Tok::Close => {
                        depth -= 1;
                        if depth == 0 {
                            break;
                        }
                    }
                    Tok::Comma => at_start = depth == 1,
                    Tok::Ident(_) if at_start => {
                        out.extend(simple(k));
                        at_start = false;
                    }
                    _ => at_start = false,
                }
                k += 1;
            }
            out
        }
        _ => Vec::new(),
    }
}

/// The graph's node for a module path.
fn node(path: &[String], stages: &BTreeSet<String>) -> String {
    match path {
        [s, sub, ..] if s == "stages" && stages.contains(sub) => format!("stages::{sub}"),
        [first, ..] => first.clone(),
        [] => String::new(),
    }
}

/// The import edges `from → to` of the crate at `src`, each with where it was first seen.
fn import_graph(src: &Path) -> BTreeMap<(String, String), At> {
    let files: Vec<PathBuf> = rust_files(src)
        .into_iter()
        .filter(|f| {
            let rel = f.strip_prefix(src).unwrap();
            // The crate root declares modules; main.rs is the binary (it uses `curate::`);
            // tests.rs files are unit tests.
            rel != Path::new("lib.rs")
                && rel != Path::new("main.rs")
                && f.file_name().is_some_and(|n| n != "tests.rs")
        })
        .collect();
    let modules: BTreeSet<String> =
        files.iter().map(|f| module_path(f.strip_prefix(src).unwrap())[0].clone()).collect();
    let stages: BTreeSet<String> = files
        .iter()
        .map(|f| module_path(f.strip_prefix(src).unwrap()))
        .filter(|p| p.len() > 1 && p[0] == "stages")
        .map(|p| p[1].clone())
        .collect();
    let mut edges = BTreeMap::new();
    for f in &files {
        let rel = f.strip_prefix(src).unwrap();
        let here = module_path(rel);
        let from = node(&here, &stages);
        let toks = tokens(&without_tests(code_only(&std::fs::read_to_string(f).unwrap())));
        for i in 0..toks.len() {
            let Tok::Ident(word) = &toks[i].0 else { continue };
            if (word != "crate" && word != "super")
                || (i > 0 && toks[i - 1].0 == Tok::Path)
                || toks.get(i + 1).map(|t| &t.0) != Some(&Tok::Path)
            {
                continue;
            }
            let mut base: Vec<String> = Vec::new();
            let mut k = i;
            if word == "super" {
                base = here.clone();
                while matches!(&toks[k].0, Tok::Ident(w) if w == "super")
                    && toks.get(k + 1).map(|t| &t.0) == Some(&Tok::Path)
                {
                    base.pop();
                    k += 2;
                }
            } else {
                k += 2;
            }
            for head in path_heads(&toks, k) {
                let target: Vec<String> = base.iter().cloned().chain(head).collect();
                if !modules.contains(&target[0]) {
                    continue;
                }
                let to = node(&target, &stages);
                if to != from {
                    edges.entry((from.clone(), to)).or_insert_with(|| At {
                        file: format!("curate/src/{}", rel.display()),
                        line: toks[i].1,
                    });
                }
            }
        }
    }
    edges
}

/// The modules that name `clap`, each with where it first does.
fn clap_users(src: &Path) -> BTreeMap<String, At> {
    let mut out = BTreeMap::new();
    for f in rust_files(src) {
        let rel = f.strip_prefix(src).unwrap();
        if rel == Path::new("main.rs") {
            continue;
        }
        let code = without_tests(code_only(&std::fs::read_to_string(&f).unwrap()));
        if let Some((_, line)) =
            tokens(&code).into_iter().find(|(t, _)| *t == Tok::Ident("clap".into()))
        {
            out.entry(module_path(rel)[0].clone())
                .or_insert(At { file: format!("curate/src/{}", rel.display()), line });
        }
    }
    out
}

/// The layer table of ARCHITECTURE.md: module (or `stages::*`) → (layer number, name).
fn layer_table() -> BTreeMap<String, (u32, String)> {
    let text = std::fs::read_to_string(root().join("ARCHITECTURE.md")).unwrap();
    let section = text
        .split("\n## ")
        .find(|s| s.starts_with("Layers of `curate`"))
        .expect("ARCHITECTURE.md has a section \"## Layers of `curate`\"");
    let mut table = BTreeMap::new();
    for row in section.lines().filter(|l| l.starts_with('|')) {
        let cells: Vec<&str> = row.trim_matches('|').split('|').map(str::trim).collect();
        let Some((n, name)) = cells[0].split_once(' ') else { continue };
        let Ok(n) = n.parse::<u32>() else { continue };
        for m in cells[1].split('`').skip(1).step_by(2) {
            let old = table.insert(m.to_string(), (n, name.to_string()));
            assert!(old.is_none(), "`{m}` is in two layers of ARCHITECTURE.md");
        }
    }
    table
}

/// The cycles of the graph: its strongly connected components of more than one node.
fn cycles(edges: &BTreeMap<(String, String), At>) -> Vec<Vec<String>> {
    let nodes: BTreeSet<&String> = edges.keys().flat_map(|(a, b)| [a, b]).collect();
    let reach = |from: &String| {
        let mut seen = BTreeSet::new();
        let mut stack = vec![from.clone()];
        while let Some(n) = stack.pop() {
            for (_, b) in edges.keys().filter(|(a, _)| *a == n) {
                if seen.insert(b.clone()) {
                    stack.push(b.clone());
                }
            }
        }
        seen
    };
    let reaches: BTreeMap<&String, BTreeSet<String>> =
        nodes.iter().map(|n| (*n, reach(n))).collect();
    let mut out: Vec<Vec<String>> = Vec::new();
    for n in &nodes {
        let scc: Vec<String> = nodes
            .iter()
            .filter(|m| reaches[*n].contains(**m) && reaches[**m].contains(*n))
            .map(|m| (*m).clone())
            .collect();
        if scc.len() > 1 && !out.contains(&scc) {
            out.push(scc);
        }
    }
    out
}

/// The shortest circle through the first node of `scc`, as its edges.
fn shortest_circle(
    edges: &BTreeMap<(String, String), At>,
    scc: &[String],
) -> Vec<(String, String)> {
    let start = &scc[0];
    let mut came_from: BTreeMap<String, String> = BTreeMap::new();
    let mut queue = std::collections::VecDeque::from([start.clone()]);
    while let Some(n) = queue.pop_front() {
        for (_, b) in edges.keys().filter(|(a, b)| *a == n && scc.contains(b)) {
            if b == start {
                let mut path = vec![(n.clone(), b.clone())];
                let mut cur = n.clone();
                while cur != *start {
                    let prev = came_from[&cur].clone();
                    path.push((prev.clone(), cur));
                    cur = prev;
                }
                path.reverse();
                return path;
            }
            if !came_from.contains_key(b) {
                came_from.insert(b.clone(), n.clone());
                queue.push_back(b.clone());
            }
        }
    }
    Vec::new()
}

#[test]
fn modules_import_only_from_their_own_layer_or_below_and_never_in_a_circle() {
    let edges = import_graph(&root().join("curate/src"));
    // The scan must see the crate's imports, or this test could not fail.
    assert!(edges.len() > 80, "only {} import edges found in curate/src", edges.len());
    let table = layer_table();
    let layer = |m: &str| {
        let key = if m.starts_with("stages::") { "stages::*" } else { m };
        table.get(key).cloned()
    };
    let mut problems = Vec::new();
    let nodes: BTreeSet<&String> = edges.keys().flat_map(|(a, b)| [a, b]).collect();
    for m in &nodes {
        if layer(m).is_none() {
            problems
                .push(format!("`{m}` is in no layer of ARCHITECTURE.md (\"Layers of `curate`\")"));
        }
    }
    for m in table.keys() {
        if m != "stages::*" && !nodes.contains(m) {
            problems.push(format!("ARCHITECTURE.md's layers list `{m}`, which is no module"));
        }
    }
    for ((a, b), at) in &edges {
        if let (Some((la, na)), Some((lb, nb))) = (layer(a), layer(b))
            && lb > la
        {
            problems.push(format!(
                "{}:{}: `{a}` (layer {la}, {na}) imports `{b}` (layer {lb}, {nb}), a layer above",
                at.file, at.line
            ));
        }
    }
    for (m, at) in clap_users(&root().join("curate/src")) {
        if layer(&m).is_none_or(|(_, name)| name != "interface") {
            problems.push(format!(
                "{}:{}: `{m}` uses clap outside the interface layer",
                at.file, at.line
            ));
        }
    }
    for c in cycles(&edges) {
        let lines: Vec<String> = shortest_circle(&edges, &c)
            .iter()
            .map(|(a, b)| {
                format!(
                    "  {a} → {b} ({}:{})",
                    edges[&(a.clone(), b.clone())].file,
                    edges[&(a.clone(), b.clone())].line
                )
            })
            .collect();
        problems.push(format!("import circle among {}, e.g.:\n{}", c.join(", "), lines.join("\n")));
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

#[test]
fn the_scan_sees_use_groups_super_paths_and_skips_comments_strings_and_tests() {
    let t = crate::util::tmp();
    let src = t.path();
    std::fs::create_dir_all(src.join("stages/verify")).unwrap();
    std::fs::create_dir_all(src.join("store")).unwrap();
    std::fs::write(src.join("store/mod.rs"), "").unwrap();
    std::fs::write(src.join("config.rs"), "").unwrap();
    std::fs::write(src.join("audit.rs"), "").unwrap();
    std::fs::write(src.join("stages/mod.rs"), "pub struct StageId;").unwrap();
    std::fs::write(
        src.join("stages/verify/mod.rs"),
        "//! uses crate::audit in a comment\n\
         use super::{StageId, export::X};\n\
         use crate::{config::{self, Config}, store};\n\
         const S: &str = \"crate::audit\"; const C: char = '{';\n\
         fn f() { crate::say!(\"x\"); }\n\
         #[cfg(test)]\nmod tests { use crate::audit; }\n",
    )
    .unwrap();
    std::fs::write(src.join("stages/export.rs"), "fn g() { super::super::audit::h(); }").unwrap();
    let edges: Vec<(String, String)> = import_graph(src).into_keys().collect();
    let e = |a: &str, b: &str| (a.to_string(), b.to_string());
    assert_eq!(
        edges,
        vec![
            e("stages::export", "audit"),
            e("stages::verify", "config"),
            e("stages::verify", "stages"),
            e("stages::verify", "stages::export"),
            e("stages::verify", "store"),
        ]
    );
    let mut circle = BTreeMap::new();
    for (a, b) in [("a", "b"), ("b", "c"), ("c", "a"), ("c", "d")] {
        circle.insert(e(a, b), At { file: String::new(), line: 0 });
    }
    assert_eq!(cycles(&circle), vec![vec!["a".to_string(), "b".into(), "c".into()]]);
}
