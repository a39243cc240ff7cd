//! The docs hold together: every relative link in README.md and docs/*.md points at a file
//! that exists (and at a heading that exists, for `#anchor` links), the README stays lean,
//! and nothing in the repository points outside it to notes a user does not have.

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

fn pages() -> Vec<PathBuf> {
    let r = root();
    let mut v = vec![r.join("README.md")];
    let mut docs: Vec<_> = std::fs::read_dir(r.join("docs"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "md"))
        .collect();
    docs.sort();
    v.extend(docs);
    v
}

/// GitHub's anchor for a heading: lower case, spaces to '-', punctuation dropped.
fn anchor(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

fn anchors(text: &str) -> Vec<String> {
    let mut in_code = false;
    let mut out = Vec::new();
    for l in text.lines() {
        if l.trim_start().starts_with("```") {
            in_code = !in_code;
        }
        if !in_code && l.starts_with('#') {
            out.push(anchor(l.trim_start_matches('#')));
        }
    }
    out
}

/// `(target)` of every `[text](target)` outside code blocks and code spans.
fn links(text: &str) -> Vec<String> {
    let mut in_code = false;
    let mut out = Vec::new();
    for l in text.lines() {
        if l.trim_start().starts_with("```") {
            in_code = !in_code;
            continue;
        }
        if in_code {
            continue;
        }
        let mut rest = l;
        while let Some(i) = rest.find("](") {
            let tail = &rest[i + 2..];
            let Some(j) = tail.find(')') else { break };
            // a link inside a code span is not a link
            if rest[..i].matches('`').count() % 2 == 0 {
                out.push(tail[..j].to_string());
            }
            rest = &tail[j..];
        }
    }
    out
}

#[test]
fn every_relative_link_in_the_docs_resolves() {
    let mut bad = Vec::new();
    let mut n = 0;
    for page in pages() {
        let text = std::fs::read_to_string(&page).unwrap();
        for link in links(&text) {
            if link.starts_with("http://") || link.starts_with("https://") || link.starts_with("mailto:") {
                continue;
            }
            n += 1;
            let (file, frag) = link.split_once('#').unwrap_or((link.as_str(), ""));
            let target = if file.is_empty() { page.clone() } else { page.parent().unwrap().join(file) };
            if !target.exists() {
                bad.push(format!("{}: {link}: no such file", page.display()));
                continue;
            }
            if !frag.is_empty() && target.extension().is_some_and(|x| x == "md") {
                let t = std::fs::read_to_string(&target).unwrap();
                if !anchors(&t).iter().any(|a| a == frag) {
                    bad.push(format!("{}: {link}: no heading #{frag} in {}", page.display(), target.display()));
                }
            }
        }
    }
    assert!(n >= 20, "only {n} relative links found: is the link reader broken?");
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

#[test]
fn the_link_reader_sees_links_and_skips_code() {
    let t = "see [a](x.md#b) and `[c](y.md)`\n```\n[d](z.md)\n```\n[e](w.md)";
    assert_eq!(links(t), ["x.md#b", "w.md"]);
    assert_eq!(anchor(" 4. The control law"), "4-the-control-law");
    assert_eq!(anchor("Known limits"), "known-limits");
}

#[test]
fn the_readme_is_at_most_250_lines() {
    let n = std::fs::read_to_string(root().join("README.md")).unwrap().lines().count();
    assert!(n <= 250, "README.md has {n} lines");
}

/// What a citation of the reference notes kept beside the repository would contain: the
/// folder's path relative to the repository, and (where the folder is there, as on a
/// developer's machine and in CI) the names of its notes. Built from the file system, so
/// this test names none of them itself.
fn outside_notes() -> Vec<String> {
    let folder = root().parent().map(|p| p.join("shared")).filter(|p| p.is_dir());
    let sibling = |tail: &str| format!("{}/{}", "..", tail);
    let mut v = vec![sibling("shared")];
    if let Some(docs) = folder.map(|p| p.join("docs")) {
        for e in std::fs::read_dir(&docs).into_iter().flatten().flatten() {
            let n = e.file_name().to_string_lossy().into_owned();
            // a note whose name the repo's own docs/ also uses (design.md) is cited as the
            // path to it, which the sibling folder catches
            if !root().join("docs").join(&n).exists() {
                v.push(n);
            }
        }
    }
    v
}

#[test]
fn nothing_in_the_repository_cites_notes_outside_it() {
    let mut hits = String::new();
    for needle in outside_notes() {
        let out = std::process::Command::new("git")
            .args(["grep", "-n", "-I", "-F", &needle, "--", "."])
            .current_dir(root())
            .output()
            .expect("git");
        hits.push_str(&String::from_utf8_lossy(&out.stdout));
    }
    assert!(hits.trim().is_empty(), "citations of notes that are not in the repository:\n{hits}");
}

#[test]
fn the_readme_configuration_example_is_a_valid_config() {
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let start = readme.find("```toml\n").expect("a TOML example in the README") + 8;
    let end = start + readme[start..].find("```").unwrap();
    let cfg = sma_settings::Config::parse(&readme[start..end], "README.md", &root()).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(cfg.run.channels, 4);
    assert_eq!(cfg.controller.mode, sma_settings::config::ControllerMode::Default);
}
