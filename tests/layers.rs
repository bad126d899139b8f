//! The layering rule of docs/architecture.md, checked on the source so that it cannot drift:
//! every `src/**/*.rs` is read, the `crate::` / `super::` / `self::` paths it names (in `use`
//! declarations and inline, comments and strings left out) are resolved to the file they point
//! at, and the test fails, naming file, line and rule, on
//!
//! 1. an import of a top-level module that is not in a layer below the importing file's own
//!    (a module may use its own files and the layers below it, never its own layer or above);
//! 2. a cycle among the files inside one top-level folder (file A uses B, ..., which uses A).
//!
//! A re-export (`pub use`) is an import for rule 1, and transparent for rule 2: a path through
//! a facade (`crate::model::layers::dropout`, re-exported from `layers/linear.rs`) counts as a
//! use of the file that defines the item, and the facade does not use what it only re-exports.
//!
//! [`LAYERS`] is the one copy of the layer table; docs/architecture.md shows the same table.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The layers, bottom (0) to top: a module may import only modules of a lower number (and its
/// own files). Keep in step with the table in docs/architecture.md.
const LAYERS: &[(&str, usize)] = &[
    ("util", 0),
    ("config", 1),
    ("model", 2),
    ("sim", 2),
    ("metrics", 2),
    ("data", 3),
    ("report", 3),
    ("lifelong", 4),
    ("verify", 5),
    ("bin", 6),
];

fn layer(module: &str) -> Option<usize> {
    LAYERS.iter().find(|(m, _)| *m == module).map(|(_, l)| *l)
}

// ---------------------------------------------------------------------------------------------
// Source text: comments, strings and character literals blanked, lines kept.

/// `text` with comments, string and char literals replaced by spaces (newlines kept), so that
/// braces and paths are only those of code.
fn strip(text: &str) -> String {
    let c: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let blank = |out: &mut String, ch: char| out.push(if ch == '\n' { '\n' } else { ' ' });
    let mut i = 0;
    while i < c.len() {
        let at = |k: usize| c.get(k).copied().unwrap_or('\0');
        if c[i] == '/' && at(i + 1) == '/' {
            while i < c.len() && c[i] != '\n' {
                blank(&mut out, c[i]);
                i += 1;
            }
        } else if c[i] == '/' && at(i + 1) == '*' {
            let mut depth = 0;
            loop {
                if i >= c.len() {
                    break;
                }
                if c[i] == '/' && at(i + 1) == '*' {
                    depth += 1;
                    out.push_str("  ");
                    i += 2;
                } else if c[i] == '*' && at(i + 1) == '/' {
                    depth -= 1;
                    out.push_str("  ");
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    blank(&mut out, c[i]);
                    i += 1;
                }
            }
        } else if (c[i] == 'r' || (c[i] == 'b' && at(i + 1) == 'r'))
            && !is_ident(at(i.wrapping_sub(1)))
            && raw_string_start(&c, i).is_some()
        {
            let (hashes, body) = raw_string_start(&c, i).expect("checked");
            for &ch in &c[i..body] {
                blank(&mut out, ch);
            }
            i = body;
            let close: Vec<char> = std::iter::once('"').chain(std::iter::repeat_n('#', hashes)).collect();
            while i < c.len() && !c[i..].starts_with(&close) {
                blank(&mut out, c[i]);
                i += 1;
            }
            for _ in 0..close.len().min(c.len() - i) {
                out.push(' ');
                i += 1;
            }
        } else if c[i] == '"' {
            out.push(' ');
            i += 1;
            while i < c.len() && c[i] != '"' {
                if c[i] == '\\' {
                    blank(&mut out, c[i]);
                    i += 1;
                }
                if i < c.len() {
                    blank(&mut out, c[i]);
                    i += 1;
                }
            }
            out.push(' ');
            i += 1;
        } else if c[i] == '\'' && !is_ident(at(i.wrapping_sub(1))) && (at(i + 1) == '\\' || at(i + 2) == '\'') {
            // A char literal ('x', '\n', '\u{..}'); a lifetime ('a) has no closing quote here.
            out.push(' ');
            i += 1;
            if at(i) == '\\' {
                out.push_str("  ");
                i += 2; // the escaped character, a quote included
            }
            while i < c.len() && c[i] != '\'' {
                blank(&mut out, c[i]);
                i += 1;
            }
            out.push(' ');
            i += 1;
        } else {
            out.push(c[i]);
            i += 1;
        }
    }
    out
}

/// A raw string starting at `i` (`r"`, `r#"`, `br#"`, ...): the number of `#` and where its body starts.
fn raw_string_start(c: &[char], i: usize) -> Option<(usize, usize)> {
    let mut k = i + if c[i] == 'b' { 2 } else { 1 };
    let mut hashes = 0;
    while c.get(k) == Some(&'#') {
        hashes += 1;
        k += 1;
    }
    (c.get(k) == Some(&'"')).then_some((hashes, k + 1))
}

fn is_ident(ch: char) -> bool {
    ch.is_alphanumeric() || ch == '_'
}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Ident(String),
    Path, // `::`
    Punct(char),
}

/// Tokens of stripped code with their 1-based line.
fn tokens(code: &str) -> Vec<(Tok, usize)> {
    let c: Vec<char> = code.chars().collect();
    let (mut out, mut line, mut i) = (Vec::new(), 1, 0);
    while i < c.len() {
        let ch = c[i];
        if ch == '\n' {
            line += 1;
            i += 1;
        } else if ch.is_whitespace() {
            i += 1;
        } else if is_ident(ch) {
            let start = i;
            while i < c.len() && is_ident(c[i]) {
                i += 1;
            }
            out.push((Tok::Ident(c[start..i].iter().collect()), line));
        } else if ch == ':' && c.get(i + 1) == Some(&':') {
            out.push((Tok::Path, line));
            i += 2;
        } else {
            out.push((Tok::Punct(ch), line));
            i += 1;
        }
    }
    out
}

// ---------------------------------------------------------------------------------------------
// Files, modules and the paths they name.

/// One source file: its crate (`lib`, or `bin:NAME`), its module path in that crate and its text.
struct SourceFile {
    path: String,
    krate: String,
    module: Vec<String>,
    text: String,
}

impl SourceFile {
    /// `src/sim/scene.rs` -> (lib, [sim, scene]); `src/sim/mod.rs` -> (lib, [sim]);
    /// `src/bin/speci.rs` -> (bin:speci, []); `src/bin/speci/run.rs` -> (bin:speci, [run]).
    fn new(path: &str, text: String) -> Option<SourceFile> {
        let rel = path.strip_prefix("src/")?.strip_suffix(".rs")?;
        let mut parts: Vec<String> = rel.split('/').map(str::to_owned).collect();
        let krate = if parts[0] == "bin" {
            parts.remove(0);
            let name = parts.remove(0);
            if parts.last().is_some_and(|p| p == "main") {
                parts.pop();
            }
            format!("bin:{name}")
        } else {
            if parts == ["lib"] {
                parts.clear();
            }
            "lib".to_owned()
        };
        if parts.last().is_some_and(|p| p == "mod") {
            parts.pop();
        }
        Some(SourceFile { path: path.to_owned(), krate, module: parts, text })
    }

    /// The top-level module the file belongs to (`bin` for the binaries; none for lib.rs).
    fn top(&self) -> Option<&str> {
        if self.krate.starts_with("bin:") {
            Some("bin")
        } else {
            self.module.first().map(String::as_str)
        }
    }
}

/// A path the file names: its crate, its absolute module path there, its line, and the name it
/// is re-exported under when it comes from a `pub use`.
#[derive(Debug, Clone)]
struct Named {
    krate: String,
    segments: Vec<String>,
    line: usize,
    reexport: Option<String>,
}

/// Every path `file` names through `crate::`, `speci::` (the library, from a binary), `super::`,
/// `self::` or a child module of its own, resolved against the file's module (inline modules
/// such as `mod tests` included).
fn named_paths(file: &SourceFile, children: &BTreeSet<Vec<String>>) -> Vec<Named> {
    let toks = tokens(&strip(&file.text));
    let mut out = Vec::new();
    let mut inline: Vec<(String, usize)> = Vec::new(); // (module, brace depth inside it)
    let mut depth = 0usize;
    let mut i = 0;
    while i < toks.len() {
        match &toks[i].0 {
            Tok::Punct('{') => depth += 1,
            Tok::Punct('}') => {
                depth = depth.saturating_sub(1);
                if inline.last().is_some_and(|(_, d)| *d > depth) {
                    inline.pop();
                }
            }
            Tok::Ident(w) if w == "mod" => {
                if let (Some((Tok::Ident(name), _)), Some((Tok::Punct('{'), _))) = (toks.get(i + 1), toks.get(i + 2)) {
                    inline.push((name.clone(), depth + 1));
                }
            }
            Tok::Ident(w) if w == "use" => {
                let end = (i..toks.len()).find(|&k| toks[k].0 == Tok::Punct(';')).unwrap_or(toks.len());
                let here = current(file, &inline);
                let public = is_public(&toks[..i]);
                for (tree, line, alias) in use_tree_paths(&toks[i + 1..end]) {
                    if let Some(mut named) = resolve(file, &here, &tree, line, children) {
                        named.reexport =
                            public.then(|| alias.unwrap_or_else(|| tree.last().cloned().unwrap_or_default()));
                        out.push(named);
                    }
                }
                i = end;
                continue;
            }
            Tok::Ident(first) if i == 0 || toks[i - 1].0 != Tok::Path => {
                let mut segments = vec![first.clone()];
                let mut k = i + 1;
                while let (Some((Tok::Path, _)), Some((Tok::Ident(next), _))) = (toks.get(k), toks.get(k + 1)) {
                    segments.push(next.clone());
                    k += 2;
                }
                if segments.len() > 1 {
                    let here = current(file, &inline);
                    if let Some(named) = resolve(file, &here, &segments, toks[i].1, children) {
                        out.push(named);
                    }
                }
                i = k.max(i + 1);
                continue;
            }
            _ => {}
        }
        i += 1;
    }
    out
}

/// Whether the `use` after `before` is `pub` (`pub use`, `pub(crate) use`, ...).
fn is_public(before: &[(Tok, usize)]) -> bool {
    let mut k = before.len();
    if k > 0 && before[k - 1].0 == Tok::Punct(')') {
        while k > 0 && before[k - 1].0 != Tok::Punct('(') {
            k -= 1;
        }
        k = k.saturating_sub(1);
    }
    k > 0 && before[k - 1].0 == Tok::Ident("pub".into())
}

fn current(file: &SourceFile, inline: &[(String, usize)]) -> Vec<String> {
    file.module.iter().cloned().chain(inline.iter().map(|(m, _)| m.clone())).collect()
}

/// The paths of a use tree (the tokens after `use`, up to `;`), each with the line of its last
/// segment and its `as` rename; `self` inside braces names the prefix itself; a glob's path is
/// its module's.
type UsePath = (Vec<String>, usize, Option<String>);

fn use_tree_paths(toks: &[(Tok, usize)]) -> Vec<UsePath> {
    fn tree(toks: &[(Tok, usize)], at: &mut usize, prefix: &[String], out: &mut Vec<UsePath>) {
        let mut path = prefix.to_vec();
        let mut line = toks.get(*at).map_or(0, |t| t.1);
        let mut alias = None;
        let mut glob = false;
        while *at < toks.len() {
            match &toks[*at].0 {
                Tok::Ident(w) if w == "as" => {
                    alias = match toks.get(*at + 1) {
                        Some((Tok::Ident(a), _)) => Some(a.clone()),
                        _ => None,
                    };
                    *at += 2;
                }
                Tok::Ident(w) if w == "self" && !path.is_empty() && path.len() == prefix.len() => {
                    line = toks[*at].1;
                    *at += 1;
                }
                Tok::Ident(w) => {
                    path.push(w.clone());
                    line = toks[*at].1;
                    *at += 1;
                }
                Tok::Path => *at += 1,
                Tok::Punct('{') => {
                    *at += 1;
                    while *at < toks.len() && toks[*at].0 != Tok::Punct('}') {
                        tree(toks, at, &path, out);
                        if toks.get(*at).map(|t| &t.0) == Some(&Tok::Punct(',')) {
                            *at += 1;
                        }
                    }
                    *at += 1;
                    return;
                }
                Tok::Punct('*') => {
                    glob = true;
                    *at += 1;
                }
                _ => break,
            }
        }
        if !path.is_empty() {
            // A glob re-exports names this check does not know: it keeps the module's own name.
            out.push((path, line, if glob { Some("*".into()) } else { alias }));
        }
    }
    let mut out = Vec::new();
    let mut at = toks.iter().position(|t| !matches!(&t.0, Tok::Punct(_))).unwrap_or(0);
    // `pub use`, `pub(crate) use`: the visibility came before `use`, nothing to skip here.
    tree(toks, &mut at, &[], &mut out);
    out
}

/// `segments` as named in `file` (inside module `here`) -> an absolute path, when it is one of
/// the crate's own (or, from a binary, the library's).
fn resolve(
    file: &SourceFile,
    here: &[String],
    segments: &[String],
    line: usize,
    children: &BTreeSet<Vec<String>>,
) -> Option<Named> {
    let (krate, base, rest) = match segments[0].as_str() {
        "crate" => (file.krate.clone(), Vec::new(), &segments[1..]),
        "speci" if file.krate != "lib" => ("lib".to_owned(), Vec::new(), &segments[1..]),
        "self" => (file.krate.clone(), here.to_vec(), &segments[1..]),
        "super" => {
            let ups = segments.iter().take_while(|s| *s == "super").count();
            let base = here[..here.len().checked_sub(ups)?].to_vec();
            (file.krate.clone(), base, &segments[ups..])
        }
        child if children.contains(&[here, &[child.to_owned()]].concat()) => {
            (file.krate.clone(), here.to_vec(), segments)
        }
        _ => return None,
    };
    Some(Named { krate, segments: base.into_iter().chain(rest.iter().cloned()).collect(), line, reexport: None })
}

// ---------------------------------------------------------------------------------------------
// The check.

/// What the check found, one line each: `file:line: rule: ...`.
#[derive(Debug, Default)]
struct Findings {
    upward: Vec<String>,
    cycles: Vec<String>,
}

/// Check `sources` (path relative to the repository, text).
fn check(sources: &[(String, String)]) -> Findings {
    let files: Vec<SourceFile> = sources.iter().filter_map(|(p, t)| SourceFile::new(p, t.clone())).collect();
    let by_module: BTreeMap<(String, Vec<String>), usize> =
        files.iter().enumerate().map(|(i, f)| ((f.krate.clone(), f.module.clone()), i)).collect();
    let named: Vec<Vec<Named>> = files
        .iter()
        .map(|file| {
            let children: BTreeSet<Vec<String>> =
                by_module.keys().filter(|(k, _)| *k == file.krate).map(|(_, m)| m.clone()).collect();
            named_paths(file, &children)
        })
        .collect();
    // (file, name) -> the path that file re-exports under that name.
    let reexports: BTreeMap<(usize, String), &Named> = named
        .iter()
        .enumerate()
        .flat_map(|(i, paths)| paths.iter().filter_map(move |n| n.reexport.clone().map(|name| ((i, name), n))))
        .collect();
    let modules = Modules { by_module: &by_module, reexports: &reexports };
    let mut findings = Findings::default();
    // edges[i]: target file -> line, for the files of i's own top-level folder that i uses.
    let mut edges: Vec<BTreeMap<usize, usize>> = vec![BTreeMap::new(); files.len()];
    for (i, file) in files.iter().enumerate() {
        let Some(top) = file.top() else { continue };
        let mut reported = BTreeSet::new();
        for n in &named[i] {
            let target_top = if n.krate == "lib" { n.segments.first().map(String::as_str) } else { Some("bin") };
            let Some(target_top) = target_top else { continue };
            if top != target_top && reported.insert((n.line, target_top.to_owned())) {
                if let Some(finding) = layer_finding(&file.path, n.line, top, target_top) {
                    findings.upward.push(finding);
                }
            }
            if n.reexport.is_some() {
                continue;
            }
            if let Some(t) = modules.defining_file(&n.krate, &n.segments, 0) {
                if t != i && files[t].top() == Some(top) && files[t].krate == file.krate {
                    edges[i].entry(t).or_insert(n.line);
                }
            }
        }
    }
    for cycle in cycles(&edges) {
        let steps: Vec<String> =
            cycle.windows(2).map(|w| format!("{}:{}", files[w[0]].path, edges[w[0]][&w[1]])).collect();
        findings.cycles.push(format!(
            "cycle rule (each step: a file and the line of its import of the next): {} -> {}",
            steps.join(" -> "),
            files[cycle[0]].path
        ));
    }
    findings
}

/// The finding for `top` (in `path`, at `line`) naming `target` (another top-level module), if
/// the layer rule forbids it.
fn layer_finding(path: &str, line: usize, top: &str, target: &str) -> Option<String> {
    match (layer(top), layer(target)) {
        (Some(a), Some(b)) if b < a => None,
        (Some(a), Some(b)) => Some(format!("{path}:{line}: layer rule: `{top}` (layer {a}) imports `{target}` (layer {b}); a module may import only layers below its own")),
        _ => Some(format!("{path}:{line}: layer rule: `{top}` -> `{target}`: a top-level module missing from the layer table (tests/layers.rs LAYERS)")),
    }
}

/// The crate's files by module path, and the names each file re-exports.
struct Modules<'a> {
    by_module: &'a BTreeMap<(String, Vec<String>), usize>,
    reexports: &'a BTreeMap<(usize, String), &'a Named>,
}

impl Modules<'_> {
    /// The file that defines what `segments` names: the file of its longest module prefix, or,
    /// when that file re-exports the next segment, the file the re-export points at.
    fn defining_file(&self, krate: &str, segments: &[String], depth: usize) -> Option<usize> {
        let (n, &file) = (0..=segments.len())
            .rev()
            .find_map(|n| self.by_module.get(&(krate.to_owned(), segments[..n].to_vec())).map(|f| (n, f)))?;
        match segments.get(n).and_then(|next| self.reexports.get(&(file, next.clone()))) {
            Some(target) if depth < 8 => {
                let through: Vec<String> = target.segments.iter().chain(&segments[n + 1..]).cloned().collect();
                self.defining_file(&target.krate, &through, depth + 1).or(Some(file))
            }
            _ => Some(file),
        }
    }
}

/// One cycle (first node repeated at the end) per strongly connected component of more than one file.
fn cycles(edges: &[BTreeMap<usize, usize>]) -> Vec<Vec<usize>> {
    let n = edges.len();
    let reach = |from: usize| -> BTreeSet<usize> {
        let (mut seen, mut stack) = (BTreeSet::new(), vec![from]);
        while let Some(v) = stack.pop() {
            for &w in edges[v].keys() {
                if seen.insert(w) {
                    stack.push(w);
                }
            }
        }
        seen
    };
    let reachable: Vec<BTreeSet<usize>> = (0..n).map(reach).collect();
    let mut done = BTreeSet::new();
    let mut out = Vec::new();
    for v in 0..n {
        if done.contains(&v) || !reachable[v].contains(&v) {
            continue;
        }
        let component: BTreeSet<usize> =
            (0..n).filter(|&w| reachable[v].contains(&w) && reachable[w].contains(&v)).collect();
        done.extend(component.iter().copied());
        out.push(shortest_cycle(edges, v, &component));
    }
    out
}

/// The shortest path v -> ... -> v inside `component` (breadth first).
fn shortest_cycle(edges: &[BTreeMap<usize, usize>], v: usize, component: &BTreeSet<usize>) -> Vec<usize> {
    let mut parent: BTreeMap<usize, usize> = BTreeMap::new();
    let mut queue = std::collections::VecDeque::from([v]);
    while let Some(u) = queue.pop_front() {
        for &w in edges[u].keys().filter(|w| component.contains(w)) {
            if w == v {
                let mut path = vec![v, u];
                let mut at = u;
                while at != v {
                    at = parent[&at];
                    path.push(at);
                }
                path.reverse();
                return path;
            }
            if let std::collections::btree_map::Entry::Vacant(e) = parent.entry(w) {
                e.insert(u);
                queue.push_back(w);
            }
        }
    }
    vec![v, v]
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

#[test]
fn no_module_imports_its_own_layer_or_above_and_no_folder_has_a_cycle() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut paths = Vec::new();
    rust_files(&root.join("src"), &mut paths);
    paths.sort();
    let sources: Vec<(String, String)> = paths
        .iter()
        .map(|p| (p.strip_prefix(root).unwrap().to_string_lossy().into_owned(), std::fs::read_to_string(p).unwrap()))
        .collect();
    assert!(sources.len() > 50, "read {} files", sources.len());
    let findings = check(&sources);
    println!("{} files: {} upward imports, {} cycles", sources.len(), findings.upward.len(), findings.cycles.len());
    let all: Vec<&String> = findings.upward.iter().chain(&findings.cycles).collect();
    assert!(
        all.is_empty(),
        "the layers of docs/architecture.md do not hold:\n{}",
        all.iter().map(|s| s.as_str()).collect::<Vec<_>>().join("\n")
    );
}

/// The check can fail: a model file using sim (the same layer), a sim file using report (above),
/// and three sim files that use each other in a ring are all reported; what a comment or a
/// string names, a test module's `super::*` and a downward import are not.
#[test]
fn an_upward_import_and_a_cycle_are_reported() {
    let source = |path: &str, text: &str| (path.to_owned(), text.to_owned());
    let sources = vec![
        source("src/lib.rs", "pub mod model;\npub mod sim;\npub mod util;\n"),
        source("src/util/mod.rs", "pub fn helper() { crate::gadget::go() }\n"),
        source("src/model/mod.rs", "pub mod policy;\n"),
        source("src/model/policy.rs", "use crate::util::helper;\n// crate::sim::a is only a comment\nfn f() {\n    let s = \"crate::report::x\";\n    crate::sim::a::step();\n}\n"),
        source("src/sim/mod.rs", "pub mod a;\npub mod b;\npub mod c;\n"),
        source("src/sim/a.rs", "use super::{b::g, c};\npub fn step() {}\n#[cfg(test)]\nmod tests {\n    use super::*;\n}\n"),
        source("src/sim/b.rs", "pub fn g() { super::c::h() }\n"),
        source("src/sim/c.rs", "pub fn h() {}\nfn back() { crate::sim::a::step(); let _ = '{'; }\nfn up() { crate::report::draw(); }\n"),
    ];
    let findings = check(&sources);
    assert_eq!(findings.upward, vec![
        "src/util/mod.rs:1: layer rule: `util` -> `gadget`: a top-level module missing from the layer table (tests/layers.rs LAYERS)".to_string(),
        "src/model/policy.rs:5: layer rule: `model` (layer 2) imports `sim` (layer 2); a module may import only layers below its own".to_string(),
        "src/sim/c.rs:3: layer rule: `sim` (layer 2) imports `report` (layer 3); a module may import only layers below its own".to_string(),
    ]);
    assert_eq!(findings.cycles.len(), 1, "{:?}", findings.cycles);
    let cycle = &findings.cycles[0];
    assert!(
        cycle.contains("src/sim/a.rs:1") && cycle.contains("src/sim/c.rs:2") && cycle.ends_with("-> src/sim/a.rs"),
        "{cycle}"
    );
    // Without the way back from c to a, the ring is gone.
    let mut acyclic = sources.clone();
    acyclic[7].1 = "pub fn h() {}\n".into();
    assert!(check(&acyclic).cycles.is_empty());
}

#[test]
fn comments_strings_and_chars_are_blanked_and_lines_kept() {
    let code = strip("a /* b /* c */ d */ e // f\n\"g { h\" 'i' '\\'' r#\"j \" k\"# 'l: { x }\n");
    assert_eq!(code.lines().count(), 2);
    assert!(!code.contains(['b', 'c', 'd', 'f', 'g', 'h', 'i', 'j', 'k']), "{code:?}");
    assert!(code.contains('a') && code.contains('e') && code.contains("'l") && code.contains('{'), "{code:?}");
    let paths = use_tree_paths(&tokens("crate::sim::{self, a::{B, C as D}, e::*};"));
    let names: Vec<String> = paths
        .iter()
        .map(|(p, _, alias)| {
            format!("{}{}", p.join("::"), alias.as_ref().map_or(String::new(), |a| format!(" as {a}")))
        })
        .collect();
    assert_eq!(names, vec!["crate::sim", "crate::sim::a::B", "crate::sim::a::C as D", "crate::sim::e as *"]);
    let toks = tokens("pub(crate) use x; use y; pub use z;");
    let at: Vec<usize> =
        toks.iter().enumerate().filter(|(_, t)| t.0 == Tok::Ident("use".into())).map(|(i, _)| i).collect();
    assert_eq!(at.iter().map(|&i| is_public(&toks[..i])).collect::<Vec<_>>(), vec![true, false, true]);
}
