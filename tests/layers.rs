//! The layers of `tests/layers.toml`, held against the code.
//!
//! Every crate is one layer of the workspace (`crates`, lowest first), and
//! inside a crate every file has a layer (`files.<crate>`, lowest first). A
//! file may name a file of its own layer or of a lower one, never a higher
//! one, and no two files may name each other in a circle, within a layer
//! or across.
//!
//! Every path form counts: `use` (nested braces, `self`, `as`, globs),
//! inline `crate::…`, `super::…`, `self::…`, and a bare path through a
//! child module (`monitor::Monitor`). A path through a name that a module
//! imports or re-exports (`pub use` in a `mod.rs`) is followed to the file
//! that defines it, so a facade `mod.rs` is not an edge of its own: what
//! counts is the file whose code is used. `#[cfg(test)]` modules are left
//! out (tests may reach anywhere), and so are comments and strings.
//!
//! `tests/layers/fixture/` is a crate with a deliberately wrong import and
//! a circle; the checker must fail it, naming both.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Source text with comments, strings and char literals blanked (their
/// bytes replaced by spaces, lines kept).
fn strip(src: &str) -> String {
    let b = src.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    let blank = |out: &mut Vec<u8>, s: &[u8]| {
        out.extend(s.iter().map(|&c| if c == b'\n' { b'\n' } else { b' ' }))
    };
    while i < b.len() {
        let rest = &b[i..];
        if rest.starts_with(b"//") {
            let end = rest.iter().position(|&c| c == b'\n').unwrap_or(rest.len());
            blank(&mut out, &rest[..end]);
            i += end;
        } else if rest.starts_with(b"/*") {
            let (mut depth, mut j) = (0usize, 0);
            while j < rest.len() {
                if rest[j..].starts_with(b"/*") {
                    depth += 1;
                    j += 2;
                } else if rest[j..].starts_with(b"*/") {
                    depth -= 1;
                    j += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    j += 1;
                }
            }
            blank(&mut out, &rest[..j]);
            i += j;
        } else if rest[0] == b'r'
            && (rest.get(1) == Some(&b'"') || rest.get(1) == Some(&b'#'))
            && (i == 0 || !(b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_'))
        {
            let hashes = rest[1..].iter().take_while(|&&c| c == b'#').count();
            if rest.get(1 + hashes) != Some(&b'"') {
                out.push(rest[0]);
                i += 1;
                continue;
            }
            let close: Vec<u8> = std::iter::once(b'"')
                .chain(std::iter::repeat_n(b'#', hashes))
                .collect();
            let body = 2 + hashes;
            let end = rest[body..]
                .windows(close.len())
                .position(|w| w == close.as_slice())
                .map_or(rest.len(), |p| body + p + close.len());
            blank(&mut out, &rest[..end]);
            i += end;
        } else if rest[0] == b'"' {
            let mut j = 1;
            while j < rest.len() && rest[j] != b'"' {
                j += if rest[j] == b'\\' { 2 } else { 1 };
            }
            let end = (j + 1).min(rest.len());
            blank(&mut out, &rest[..end]);
            i += end;
        } else if rest[0] == b'\'' {
            // a char literal ('x', '\n', '\u{..}'), or a lifetime ('a)
            let len = if rest.get(1) == Some(&b'\\') {
                rest[2..].iter().position(|&c| c == b'\'').map(|p| p + 3)
            } else {
                // `'` is ASCII, so the next byte starts a char
                src[i + 1..].chars().next().and_then(|c| {
                    let n = c.len_utf8();
                    (rest.get(1 + n) == Some(&b'\'')).then_some(n + 2)
                })
            };
            match len {
                Some(n) => {
                    blank(&mut out, &rest[..n]);
                    i += n;
                }
                None => {
                    out.push(b'\'');
                    i += 1;
                }
            }
        } else {
            out.push(rest[0]);
            i += 1;
        }
    }
    String::from_utf8(out).expect("ASCII blanks keep UTF-8")
}

/// The text with `#[cfg(test)] mod name { … }` and `#[cfg(test)] mod name;` removed.
fn drop_test_modules(s: &str) -> String {
    let mut out = String::new();
    let mut rest = s;
    while let Some(at) = rest.find("#[cfg(test)]") {
        out.push_str(&rest[..at]);
        let after = &rest[at + "#[cfg(test)]".len()..];
        let t = after.trim_start();
        let item = t.strip_prefix("pub(crate) ").unwrap_or(t);
        if !item.starts_with("mod ") {
            out.push_str("#[cfg(test)]");
            rest = after;
            continue;
        }
        let skip = after.len() - item.len();
        let semi = item.find(';');
        let brace = item.find('{');
        match (semi, brace) {
            (Some(s), b) if b.is_none_or(|b| s < b) => rest = &after[skip + s + 1..],
            (_, Some(b)) => {
                let end = matching_brace(item, b).map_or(item.len(), |c| c + 1);
                rest = &after[skip + end..];
            }
            _ => rest = "",
        }
    }
    out.push_str(rest);
    out
}

/// The byte of the `}` that closes the `{` at byte `open` of `s`.
fn matching_brace(s: &str, open: usize) -> Option<usize> {
    let mut depth = 0;
    for (k, c) in s[open..].char_indices() {
        match c {
            '{' => depth += 1,
            '}' => {
                depth -= 1;
                if depth == 0 {
                    return Some(open + k);
                }
            }
            _ => {}
        }
    }
    None
}

fn is_ident(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// A `use` tree expanded to (path, the name it binds).
fn expand_use(tree: &str) -> Vec<(Vec<String>, Option<String>)> {
    fn rec(prefix: &[String], t: &str, out: &mut Vec<(Vec<String>, Option<String>)>) {
        let mut parts = Vec::new();
        let (mut depth, mut cur) = (0, String::new());
        for c in t.chars() {
            match c {
                '{' => depth += 1,
                '}' => depth -= 1,
                _ => {}
            }
            if c == ',' && depth == 0 {
                parts.push(std::mem::take(&mut cur));
            } else {
                cur.push(c);
            }
        }
        parts.push(cur);
        for p in parts.iter().map(|p| p.trim()).filter(|p| !p.is_empty()) {
            if let Some(open) = p.find('{') {
                let mut pre: Vec<String> = prefix.to_vec();
                pre.extend(
                    p[..open]
                        .split("::")
                        .map(str::trim)
                        .filter(|s| !s.is_empty())
                        .map(String::from),
                );
                let close = p.rfind('}').unwrap_or(p.len());
                rec(&pre, &p[open + 1..close], out);
            } else {
                let (path, alias) = match p.split_once(" as ") {
                    Some((a, b)) => (a.trim(), Some(b.trim().to_string())),
                    None => (p, None),
                };
                let mut v: Vec<String> = prefix.to_vec();
                v.extend(
                    path.split("::")
                        .map(str::trim)
                        .filter(|s| !s.is_empty())
                        .map(String::from),
                );
                let name = match (alias, v.last().map(String::as_str)) {
                    (Some(a), _) => Some(a),
                    (None, Some("*")) => None,
                    (None, Some("self")) => {
                        v.pop();
                        v.last().cloned()
                    }
                    (None, last) => last.map(String::from),
                };
                out.push((v, name));
            }
        }
    }
    let flat: String = tree.split_whitespace().collect::<Vec<_>>().join(" ");
    let flat = flat
        .replace(" ::", "::")
        .replace(":: ", "::")
        .replace("{ ", "{")
        .replace(" }", "}");
    let mut out = Vec::new();
    rec(&[], &flat, &mut out);
    out
}

/// One source file of a crate.
struct File {
    rel: String,
    module: Vec<String>,
    children: BTreeSet<String>,
    /// `use` items: their paths (as written), the names they bind, and
    /// the inline modules (`mod x { … }`) they are written in.
    uses: Vec<(Vec<String>, Option<String>, Vec<String>)>,
    /// Inline paths as written: `crate::…`, `super::…`, `self::…`,
    /// `child::…`, with the inline modules they are written in.
    inline: Vec<(Vec<String>, Vec<String>)>,
    /// The code, stripped, its test modules left out.
    code: String,
}

/// (start, end, name) of each inline `mod name { … }` in stripped code.
fn inline_modules(code: &str) -> Vec<(usize, usize, String)> {
    let mut out = Vec::new();
    let mut from = 0;
    while let Some(at) = find_keyword(&code[from..], "mod").map(|p| from + p) {
        let after = &code[at + 3..];
        let name: String = after
            .trim_start()
            .chars()
            .take_while(|&c| is_ident(c))
            .collect();
        let rest = after.trim_start()[name.len()..].trim_start();
        from = at + 3;
        if name.is_empty() || !rest.starts_with('{') {
            continue;
        }
        let open = code.len() - rest.len();
        if let Some(close) = matching_brace(code, open) {
            out.push((open, close, name.clone()));
        }
    }
    out
}

/// The inline modules around byte `at`, outermost first.
fn inline_at(mods: &[(usize, usize, String)], at: usize) -> Vec<String> {
    mods.iter()
        .filter(|(a, b, _)| *a < at && at < *b)
        .map(|(_, _, n)| n.clone())
        .collect()
}

fn module_of(rel: &str) -> Vec<String> {
    let mut parts: Vec<String> = rel
        .trim_end_matches(".rs")
        .split('/')
        .map(String::from)
        .collect();
    if matches!(
        parts.last().map(String::as_str),
        Some("mod" | "lib" | "main")
    ) {
        parts.pop();
    }
    parts
}

/// The files of the modules that `rel` declares under `#[cfg(test)]`
/// (`name.rs` or `name/mod.rs` beside or under it).
fn test_children(rel: &str, code: &str) -> Vec<String> {
    let dir = match rel.rsplit_once('/') {
        Some((d, "mod.rs" | "lib.rs" | "main.rs")) => format!("{d}/"),
        None if matches!(rel, "mod.rs" | "lib.rs" | "main.rs") => String::new(),
        _ => format!("{}/", rel.trim_end_matches(".rs")),
    };
    let mut out = Vec::new();
    let mut rest = code;
    while let Some(at) = rest.find("#[cfg(test)]") {
        let t = rest[at + "#[cfg(test)]".len()..].trim_start();
        let t = t.strip_prefix("pub(crate) ").unwrap_or(t);
        if let Some(name) = t.strip_prefix("mod ").and_then(|m| m.split_once(';')) {
            let name = name.0.trim();
            if !name.contains('{') {
                out.push(format!("{dir}{name}.rs"));
                out.push(format!("{dir}{name}/mod.rs"));
            }
        }
        rest = &rest[at + 1..];
    }
    out
}

fn read_crate(src: &Path) -> Vec<File> {
    let mut rels = Vec::new();
    let mut stack = vec![src.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap_or_else(|e| panic!("{}: {e}", d.display())) {
            let p = e.unwrap().path();
            let rel = p
                .strip_prefix(src)
                .unwrap()
                .to_string_lossy()
                .replace('\\', "/");
            if p.is_dir() {
                if rel != "bin" {
                    stack.push(p);
                }
            } else if rel.ends_with(".rs") {
                rels.push(rel);
            }
        }
    }
    rels.sort();
    // a file declared under `#[cfg(test)] mod name;` is a test module too
    let tests: BTreeSet<String> = rels
        .iter()
        .flat_map(|rel| {
            test_children(
                rel,
                &strip(&std::fs::read_to_string(src.join(rel)).unwrap()),
            )
        })
        .collect();
    rels.retain(|r| !tests.contains(r));
    rels.iter()
        .map(|rel| {
            let text = std::fs::read_to_string(src.join(rel)).unwrap();
            let code = drop_test_modules(&strip(&text));
            let children: BTreeSet<String> = code
                .lines()
                .filter_map(|l| {
                    let l = l.trim();
                    let l = l
                        .strip_prefix("pub ")
                        .or_else(|| l.strip_prefix("pub(crate) "))
                        .unwrap_or(l);
                    let name = l.strip_prefix("mod ")?.strip_suffix(';')?;
                    Some(name.trim().to_string())
                })
                .collect();
            let mods = inline_modules(&code);
            let mut uses = Vec::new();
            let mut from = 0;
            while let Some(at) = find_keyword(&code[from..], "use").map(|p| from + p) {
                let after = &code[at + 3..];
                let end = after.find(';').unwrap_or(after.len());
                let inside = inline_at(&mods, at);
                uses.extend(
                    expand_use(&after[..end])
                        .into_iter()
                        .map(|(p, n)| (p, n, inside.clone())),
                );
                from = at + 3 + end;
            }
            let mut inline = Vec::new();
            let bytes: Vec<char> = code.chars().collect();
            let offsets: Vec<usize> = code.char_indices().map(|(o, _)| o).collect();
            let mut i = 0;
            while i < bytes.len() {
                let c = bytes[i];
                if is_ident(c) && (i == 0 || !(is_ident(bytes[i - 1]) || bytes[i - 1] == ':')) {
                    let mut j = i;
                    let mut segs = Vec::new();
                    loop {
                        let s = j;
                        while j < bytes.len() && is_ident(bytes[j]) {
                            j += 1;
                        }
                        segs.push(bytes[s..j].iter().collect::<String>());
                        if j + 2 < bytes.len()
                            && bytes[j] == ':'
                            && bytes[j + 1] == ':'
                            && is_ident(bytes[j + 2])
                        {
                            j += 2;
                        } else {
                            break;
                        }
                    }
                    let first = segs[0].as_str();
                    if segs.len() > 1
                        && (matches!(first, "crate" | "super" | "self") || children.contains(first))
                    {
                        inline.push((segs, inline_at(&mods, offsets[i])));
                    }
                    i = j.max(i + 1);
                } else {
                    i += 1;
                }
            }
            File {
                rel: rel.clone(),
                module: module_of(rel),
                children,
                uses,
                inline,
                code,
            }
        })
        .collect()
}

fn find_keyword(s: &str, kw: &str) -> Option<usize> {
    let mut from = 0;
    while let Some(p) = s[from..].find(kw) {
        let at = from + p;
        let before = s[..at].chars().next_back();
        let after = s[at + kw.len()..].chars().next();
        if before.is_none_or(|c| !is_ident(c)) && after.is_some_and(char::is_whitespace) {
            return Some(at);
        }
        from = at + kw.len();
    }
    None
}

/// The crate's files and, per module, the names its `use` items bind.
struct Crate {
    files: Vec<File>,
    by_module: BTreeMap<Vec<String>, usize>,
}

impl Crate {
    fn new(files: Vec<File>) -> Self {
        let by_module = files
            .iter()
            .enumerate()
            .map(|(i, f)| (f.module.clone(), i))
            .collect();
        Self { files, by_module }
    }

    /// A path as written in `from` made absolute; None for another crate's.
    fn absolute(&self, from: usize, inside: &[String], path: &[String]) -> Option<Vec<String>> {
        let f = &self.files[from];
        let mut base = f.module.clone();
        base.extend(inside.iter().cloned());
        let mut segs = path;
        match segs.first().map(String::as_str) {
            Some("crate") => {
                base.clear();
                segs = &segs[1..];
            }
            Some("super" | "self") => {
                while let Some(s) = segs.first() {
                    match s.as_str() {
                        "super" => {
                            base.pop();
                        }
                        "self" => {}
                        _ => break,
                    }
                    segs = &segs[1..];
                }
            }
            Some(first) if inside.is_empty() && f.children.contains(first) => {}
            _ => return None,
        }
        base.extend(segs.iter().cloned());
        Some(base)
    }

    /// The file that defines what `path` (absolute) names, following the
    /// `use` items it goes through.
    fn resolve(&self, path: &[String], depth: usize) -> Option<usize> {
        let k = (0..=path.len())
            .rev()
            .find(|&k| self.by_module.contains_key(&path[..k]))?;
        let file = self.by_module[&path[..k]];
        let (Some(next), true) = (path.get(k), depth < 8) else {
            return Some(file);
        };
        // a name the module imports: follow it
        for (p, name, _) in self.files[file].uses.iter().filter(|u| u.2.is_empty()) {
            if name.as_deref() == Some(next.as_str()) {
                if let Some(mut abs) = self.absolute(file, &[], p) {
                    abs.extend(path[k + 1..].iter().cloned());
                    return self.resolve(&abs, depth + 1).or(Some(file));
                }
                return Some(file);
            }
        }
        Some(file)
    }

    /// (from, to, the path as written) of every file-to-file edge.
    fn edges(&self) -> Vec<(usize, usize, String)> {
        let mut out = BTreeSet::new();
        for (i, f) in self.files.iter().enumerate() {
            let paths = f
                .uses
                .iter()
                .map(|(p, _, inside)| (p.clone(), inside.clone()))
                .chain(f.inline.iter().cloned());
            for (p, inside) in paths {
                let Some(abs) = self.absolute(i, &inside, &p) else {
                    continue;
                };
                let abs: Vec<String> = abs.into_iter().filter(|s| s != "*").collect();
                if let Some(t) = self.resolve(&abs, 0) {
                    if t != i {
                        out.insert((i, t, p.join("::")));
                    }
                }
            }
        }
        out.into_iter().collect()
    }
}

/// Files in a circle: the strongly connected components with two or more.
fn circles(n: usize, edges: &[(usize, usize, String)]) -> Vec<Vec<usize>> {
    let mut adj = vec![Vec::new(); n];
    for (a, b, _) in edges {
        adj[*a].push(*b);
    }
    // Tarjan, iterative
    let (mut index, mut low, mut on) = (vec![usize::MAX; n], vec![0; n], vec![false; n]);
    let (mut stack, mut out, mut next) = (Vec::new(), Vec::new(), 0);
    for root in 0..n {
        if index[root] != usize::MAX {
            continue;
        }
        let mut work = vec![(root, 0usize)];
        while let Some(&mut (v, ref mut k)) = work.last_mut() {
            if *k == 0 && index[v] == usize::MAX {
                index[v] = next;
                low[v] = next;
                next += 1;
                stack.push(v);
                on[v] = true;
            }
            if let Some(&w) = adj[v].get(*k) {
                *k += 1;
                if index[w] == usize::MAX {
                    work.push((w, 0));
                } else if on[w] {
                    low[v] = low[v].min(index[w]);
                }
                continue;
            }
            work.pop();
            if let Some(&(u, _)) = work.last() {
                low[u] = low[u].min(low[v]);
            }
            if low[v] == index[v] {
                let mut comp = Vec::new();
                while let Some(w) = stack.pop() {
                    on[w] = false;
                    comp.push(w);
                    if w == v {
                        break;
                    }
                }
                if comp.len() > 1 {
                    comp.sort();
                    out.push(comp);
                }
            }
        }
    }
    out
}

/// Every way `crate_dir`'s files break `layers` (lowest first; an entry is
/// a file, or `dir/*` for every file under `dir/` not named elsewhere).
fn check_crate(crate_dir: &Path, layers: &[Vec<String>]) -> Vec<String> {
    let c = Crate::new(read_crate(&crate_dir.join("src")));
    let mut problems = Vec::new();
    let mut layer_of: BTreeMap<usize, usize> = BTreeMap::new();
    for (l, entries) in layers.iter().enumerate() {
        for e in entries {
            let hits: Vec<usize> = (0..c.files.len())
                .filter(|&i| &c.files[i].rel == e)
                .collect();
            if e.ends_with('*') {
                continue;
            }
            if hits.is_empty() {
                problems.push(format!(
                    "{}: `{e}` is in the table but not in src/",
                    crate_dir.display()
                ));
            }
            for i in hits {
                layer_of.insert(i, l);
            }
        }
    }
    for (l, entries) in layers.iter().enumerate() {
        for e in entries.iter().filter_map(|e| e.strip_suffix('*')) {
            for (i, f) in c.files.iter().enumerate() {
                if f.rel.starts_with(e) && !layer_of.contains_key(&i) {
                    layer_of.insert(i, l);
                }
            }
        }
    }
    for (i, f) in c.files.iter().enumerate() {
        if !layer_of.contains_key(&i) {
            problems.push(format!(
                "{}: src/{} has no layer in tests/layers.toml",
                crate_dir.display(),
                f.rel
            ));
        }
    }
    let edges = c.edges();
    if std::env::var_os("HOVERGUARD_LAYERS_EDGES").is_some() {
        for (a, b, path) in &edges {
            eprintln!(
                "edge {} {} -> {} ({path})",
                crate_dir.display(),
                c.files[*a].rel,
                c.files[*b].rel
            );
        }
    }
    for (a, b, path) in &edges {
        if let (Some(la), Some(lb)) = (layer_of.get(a), layer_of.get(b)) {
            if lb > la {
                problems.push(format!(
                    "{}: src/{} (layer {la}) imports src/{} (layer {lb}, above it) through `{path}`",
                    crate_dir.display(),
                    c.files[*a].rel,
                    c.files[*b].rel
                ));
            }
        }
    }
    for comp in circles(c.files.len(), &edges) {
        let names: Vec<String> = comp
            .iter()
            .map(|&i| format!("src/{}", c.files[i].rel))
            .collect();
        let inside: Vec<String> = edges
            .iter()
            .filter(|(a, b, _)| comp.contains(a) && comp.contains(b))
            .map(|(a, b, p)| format!("{} → {} (`{p}`)", c.files[*a].rel, c.files[*b].rel))
            .collect();
        problems.push(format!(
            "{}: a circle of {} files: {}; its edges: {}",
            crate_dir.display(),
            comp.len(),
            names.join(", "),
            inside.join(", ")
        ));
    }
    problems
}

/// Crates may name only the crates below them, in source and in Cargo.toml.
fn check_crate_order(root: &Path, crates: &[(String, String)]) -> Vec<String> {
    let mut problems = Vec::new();
    for (i, (dir, _)) in crates.iter().enumerate() {
        let manifest = std::fs::read_to_string(root.join(dir).join("Cargo.toml")).unwrap();
        let src = root.join(dir).join("src");
        let files = read_crate(&src);
        for (above, package) in crates[i + 1..].iter().map(|(_, p)| p).enumerate() {
            let ident = package.replace('-', "_");
            let dep = format!("\n{package}");
            if manifest.contains(&dep) {
                problems.push(format!(
                    "{dir}/Cargo.toml depends on `{package}`, a crate above it"
                ));
            }
            for f in &files {
                let text =
                    drop_test_modules(&strip(&std::fs::read_to_string(src.join(&f.rel)).unwrap()));
                if text.contains(&format!("{ident}::")) {
                    problems.push(format!(
                        "{dir}/src/{} names `{ident}` (layer {}), a crate above it",
                        f.rel,
                        i + 1 + above
                    ));
                }
            }
        }
    }
    problems
}

fn table(path: &Path) -> toml::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.parse()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn layers_of(t: &toml::Value, key: &str) -> Vec<Vec<String>> {
    t["files"][key]
        .as_array()
        .unwrap_or_else(|| panic!("tests/layers.toml: no files.\"{key}\""))
        .iter()
        .map(|l| {
            l.as_array()
                .unwrap()
                .iter()
                .map(|e| e.as_str().unwrap().to_string())
                .collect()
        })
        .collect()
}

#[test]
fn every_crate_keeps_its_layers_and_no_files_import_each_other_in_a_circle() {
    let root = repo();
    let t = table(&root.join("tests/layers.toml"));
    let crates: Vec<(String, String)> = t["crates"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            (
                c["dir"].as_str().unwrap().to_string(),
                c["package"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    let mut problems = check_crate_order(&root, &crates);
    for (dir, _) in &crates {
        problems.extend(check_crate(&root.join(dir), &layers_of(&t, dir)));
    }
    assert!(
        problems.is_empty(),
        "{} problems:\n{}",
        problems.len(),
        problems.join("\n")
    );
}

#[test]
fn the_fixture_s_wrong_import_and_its_circle_are_caught() {
    let dir = repo().join("tests/layers/fixture");
    let t = table(&dir.join("layers.toml"));
    let problems = check_crate(&dir, &layers_of(&t, "fixture"));
    let text = problems.join("\n");
    assert!(
        text.contains("src/low.rs (layer 0) imports src/high.rs (layer 1, above it) through `crate::high::Top`"),
        "{text}"
    );
    assert!(
        text.contains("a circle of 2 files: src/high.rs, src/peer.rs"),
        "{text}"
    );
    assert_eq!(
        problems.len(),
        2,
        "the upward import and the circle:\n{text}"
    );
}

#[test]
fn every_path_form_is_read() {
    let src = r#"
        use crate::a::{b::{C, D as E}, f};
        use super::g::*;
        pub use self::h::I;
        fn x() { crate::j::k(); super::super::l::M::new(); let s = "crate::not::this"; }
        // crate::nor::this
        /* crate::nor::that */
        fn y<'a>(c: char) -> bool { c == '{' && child::N::f() }
        #[cfg(test)]
        mod tests { use crate::test_only::X; }
    "#;
    let code = drop_test_modules(&strip(src));
    assert!(
        !code.contains("not::this") && !code.contains("nor::th") && !code.contains("test_only")
    );
    let mut uses = Vec::new();
    let mut rest = code.as_str();
    while let Some(at) = find_keyword(rest, "use") {
        let after = &rest[at + 3..];
        let end = after.find(';').unwrap();
        uses.extend(
            expand_use(&after[..end])
                .into_iter()
                .map(|(p, n)| (p.join("::"), n)),
        );
        rest = &after[end..];
    }
    let want = [
        ("crate::a::b::C", Some("C")),
        ("crate::a::b::D", Some("E")),
        ("crate::a::f", Some("f")),
        ("super::g::*", None),
        ("self::h::I", Some("I")),
    ];
    let got: Vec<(&str, Option<&str>)> = uses
        .iter()
        .map(|(p, n)| (p.as_str(), n.as_deref()))
        .collect();
    assert_eq!(got, want);
    for inline in ["crate::j::k", "super::super::l::M::new", "child::N::f"] {
        assert!(code.contains(inline), "{inline}");
    }
}

/// Every `.rs` file of the workspace's code (targets and builds left out).
fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    for e in rd.flatten() {
        let p = e.path();
        let name = e.file_name();
        if p.is_dir() {
            if name != "target" && !name.to_string_lossy().starts_with('.') {
                rust_files(&p, out);
            }
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

#[test]
fn libc_is_called_from_one_audited_module_alone() {
    let root = repo().canonicalize().unwrap();
    let audited = root.join("runtime/src/sys.rs");
    let mut files = Vec::new();
    for d in ["shm_schemas", "runtime", "services", "tests", "benches"] {
        rust_files(&root.join(d), &mut files);
    }
    assert!(files.contains(&audited), "{} is read", audited.display());
    let mut found = Vec::new();
    for f in &files {
        let code = strip(&std::fs::read_to_string(f).unwrap());
        let n = code.matches("libc::").count();
        if n > 0 && *f != audited {
            found.push(format!("{}: {n} libc:: paths", f.display()));
        }
    }
    assert!(
        found.is_empty(),
        "libc belongs in runtime/src/sys.rs; rustix or std elsewhere:\n{}",
        found.join("\n")
    );
    // and only the runtime's manifest names it
    for m in ["shm_schemas", "services", "runtime/cli"] {
        let t = std::fs::read_to_string(root.join(m).join("Cargo.toml")).unwrap();
        assert!(!t.contains("libc"), "{m}/Cargo.toml depends on libc");
    }
}

/// (lines from `fn` to its closing brace, name) of every function with a
/// body in stripped `code`.
fn function_lengths(code: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut from = 0;
    while let Some(at) = find_keyword(&code[from..], "fn").map(|p| from + p) {
        from = at + 2;
        let rest = &code[from..];
        let name: String = rest
            .trim_start()
            .chars()
            .take_while(|c| is_ident(*c))
            .collect();
        // the body's `{`: the first at no bracket depth; `<{ N }>` in a
        // signature is a const generic, not a body
        let (mut depth, mut body) = (0i32, None);
        let b = rest.as_bytes();
        for (k, &c) in b.iter().enumerate() {
            match c {
                b'(' | b'[' => depth += 1,
                b')' | b']' => depth -= 1,
                b';' if depth == 0 => break,
                b'{' if depth == 0 => {
                    let prev = rest[..k].trim_end().chars().next_back();
                    if matches!(prev, Some('<' | ',')) {
                        depth += 1;
                        continue;
                    }
                    body = Some(k);
                    break;
                }
                b'}' if depth > 0 => depth -= 1,
                _ => {}
            }
        }
        let Some(open) = body else { continue };
        let close = matching_brace(rest, open).unwrap_or(rest.len() - 1);
        let lines = code[at..from + close + 1].lines().count();
        out.push((lines, name));
    }
    out
}

#[test]
fn no_file_over_800_lines_and_no_function_over_120() {
    let root = repo();
    let t = table(&root.join("tests/layers.toml"));
    let mut big = Vec::new();
    for c in t["crates"].as_array().unwrap() {
        let dir = c["dir"].as_str().unwrap();
        for f in read_crate(&root.join(dir).join("src")) {
            let n = f.code.lines().count();
            if n > 800 {
                big.push(format!("{dir}/src/{}: {n} lines", f.rel));
            }
            for (n, name) in function_lengths(&f.code) {
                if n > 120 {
                    big.push(format!("{dir}/src/{}: fn {name}, {n} lines", f.rel));
                }
            }
        }
    }
    assert!(
        big.is_empty(),
        "too long (test modules aside):\n{}",
        big.join("\n")
    );
}

#[test]
fn a_function_s_length_is_read_from_fn_to_its_brace() {
    let code = "fn a() {\n    x;\n}\ntrait T {\n    fn d(&self);\n}\nfn b<const N: usize>(v: [u8; 2]) -> P<{ N }> {\n    if x { y }\n    z\n}\n";
    assert_eq!(
        function_lengths(code),
        [(3, "a".to_string()), (4, "b".to_string())]
    );
}
