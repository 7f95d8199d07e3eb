//! ARCHITECTURE.md's layering invariant, checked against the code: every `crate::` path in a
//! module's code (comments and `#[cfg(test)]` parts left out: a test may reach up) names a
//! module of its own layer or a lower one. A new top-level module must be given a layer here
//! and in ARCHITECTURE.md, or this test fails.

use std::collections::BTreeSet;
use std::path::Path;

/// The layers, lowest first: a module may use its own layer's modules and those below.
const LAYERS: &[&[&str]] = &[
    &["checks", "fields", "stats", "interrupt", "background", "nn"],
    &["env"],
    &["remote"],
    &["rig"],
    &["world"],
    &["policy"],
    &["planning"],
    &["rollout"],
    &["config"],
    &["algo"],
    &["run"],
    &["experiments"],
    &["cli", "main", "lib"],
];

fn layer(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

/// The code of a file without comments and without what follows its first `#[cfg(test)]`.
fn code(text: &str) -> String {
    let text = text.split("#[cfg(test)]").next().unwrap_or("");
    text.lines()
        .map(|l| match l.find("//") {
            Some(i) => &l[..i],
            None => l,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

fn files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

#[test]
fn no_module_uses_a_layer_above_its_own() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut all = vec![];
    files(&src, &mut all);
    let mut up = BTreeSet::new();
    for path in &all {
        let rel = path.strip_prefix(&src).unwrap();
        let top = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy();
        let module = top.trim_end_matches(".rs").to_string();
        let own = layer(&module).unwrap_or_else(|| {
            panic!("src/{top} has no layer in tests/layers.rs (and ARCHITECTURE.md)")
        });
        let text = code(&std::fs::read_to_string(path).unwrap());
        for (i, _) in text.match_indices("crate::") {
            let rest = &text[i + "crate::".len()..];
            let name = |s: &str| -> String {
                s.trim_start()
                    .chars()
                    .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                    .collect()
            };
            // `crate::{a, b::c}` names several modules.
            let used: Vec<String> = match rest.strip_prefix('{') {
                Some(group) => {
                    // The group's top-level items: after `{` and after each `,` at depth 0.
                    let (mut depth, mut items, mut start) = (0usize, vec![], 0usize);
                    for (j, c) in group.char_indices() {
                        match c {
                            '{' => depth += 1,
                            '}' if depth == 0 => break,
                            '}' => depth -= 1,
                            ',' if depth == 0 => {
                                items.push(name(&group[start..j]));
                                start = j + 1;
                            }
                            _ => {}
                        }
                    }
                    items.push(name(&group[start..]));
                    items
                }
                None => vec![name(rest)],
            };
            for used in used {
                if used.is_empty() || used == module || used == "self" {
                    continue;
                }
                let theirs = layer(&used).unwrap_or_else(|| {
                    panic!("{} uses crate::{used}, which has no layer", rel.display())
                });
                if theirs > own {
                    up.insert(format!("{} -> crate::{used}", rel.display()));
                }
            }
        }
    }
    assert!(up.is_empty(), "imports that run back up: {up:#?}");
}
