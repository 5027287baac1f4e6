//! The repository's documentation checks itself.
//!
//! 1. Every citation `docs/model.md §N` or `docs/model.md §N.M` in a tracked file names a
//!    section `## N.` of docs/model.md, and item M of that section's numbered list. Code,
//!    tests and help texts lean on these numbers, so a renumbered section must fail here
//!    rather than leave readers at the wrong paragraph.
//! 2. No tracked text file speaks of how the work on the project was organised (which
//!    round of work, which ticket, which hand-over): the repository states what the project
//!    is and why it is built so, and history lives in `git log`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

/// Extensions whose files are checked.
const CHECKED: [&str; 5] = ["md", "rs", "toml", "sh", "py"];

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the workspace root")
        .to_path_buf()
}

/// Tracked files with a checked extension (outside target/), with their text.
fn tracked_texts() -> Vec<(String, String)> {
    let root = root();
    let out = Command::new("git")
        .arg("-C")
        .arg(&root)
        .args(["ls-files", "-z"])
        .output()
        .expect("git must be installed to list the tracked files");
    assert!(
        out.status.success(),
        "git ls-files failed in {}: {}",
        root.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let listing = String::from_utf8(out.stdout).expect("file names are UTF-8");
    listing
        .split('\0')
        .filter(|f| !f.is_empty() && !f.starts_with("target/"))
        .filter(|f| {
            Path::new(f)
                .extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| CHECKED.contains(&e))
        })
        .filter_map(|f| {
            // A file deleted in the work tree but still in the index is not read.
            let text = std::fs::read_to_string(root.join(f)).ok()?;
            Some((f.to_string(), text))
        })
        .collect()
}

/// Sections of docs/model.md (`## N. Title`) and the numbers of each one's top-level list
/// items (`M. text` at the start of a line).
fn model_sections(text: &str) -> BTreeMap<u32, BTreeSet<u32>> {
    let mut sections = BTreeMap::new();
    let mut current: Option<u32> = None;
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("## ") {
            current = leading_number(rest)
                .filter(|(_, tail)| tail.starts_with('.'))
                .map(|(n, _)| n);
            if let Some(n) = current {
                sections.entry(n).or_insert_with(BTreeSet::new);
            }
        } else if line.starts_with('#') {
            // A subsection (`### ...`) keeps its section's list numbering.
        } else if let (Some(n), Some((m, tail))) = (current, leading_number(line)) {
            if tail.starts_with(". ") {
                sections.get_mut(&n).expect("section entered").insert(m);
            }
        }
    }
    sections
}

/// The decimal number at the start of `s` and what follows it.
fn leading_number(s: &str) -> Option<(u32, &str)> {
    let end = s.find(|c: char| !c.is_ascii_digit()).unwrap_or(s.len());
    s[..end].parse().ok().map(|n| (n, &s[end..]))
}

/// Every `docs/model.md §…` citation in `text`: (line number, section, optional item).
fn citations(text: &str) -> Vec<(usize, u32, Option<u32>)> {
    const MARK: &str = "docs/model.md §";
    let mut found = Vec::new();
    for (no, line) in text.lines().enumerate() {
        let mut rest = line;
        while let Some(at) = rest.find(MARK) {
            rest = &rest[at + MARK.len()..];
            let Some((n, tail)) = leading_number(rest) else {
                continue; // `§N` as a placeholder in prose.
            };
            let item = tail
                .strip_prefix('.')
                .and_then(leading_number)
                .map(|(m, _)| m);
            found.push((no + 1, n, item));
        }
    }
    found
}

#[test]
fn every_model_citation_resolves() {
    let root = root();
    let model = std::fs::read_to_string(root.join("docs/model.md"))
        .expect("docs/model.md must exist: code and help texts cite it");
    let sections = model_sections(&model);
    for n in 1..=8 {
        assert!(
            sections.contains_key(&n),
            "docs/model.md lost its section {n}"
        );
    }
    let mut broken = Vec::new();
    let mut count = 0;
    for (file, text) in tracked_texts() {
        for (line, n, item) in citations(&text) {
            count += 1;
            let ok = match (sections.get(&n), item) {
                (None, _) => false,
                (Some(_), None) => true,
                (Some(items), Some(m)) => items.contains(&m),
            };
            if !ok {
                let cited = item.map_or(format!("§{n}"), |m| format!("§{n}.{m}"));
                broken.push(format!("{file}:{line}: docs/model.md {cited}"));
            }
        }
        // The old spec outside the repository is no longer what the project cites.
        for (no, l) in text.lines().enumerate() {
            if l.contains(concat!("MODEL", ".md §")) {
                broken.push(format!(
                    "{file}:{}: cites MODEL.md; cite docs/model.md instead",
                    no + 1
                ));
            }
        }
    }
    assert!(
        count > 20,
        "only {count} citations found: is the scan reading the files?"
    );
    assert!(
        broken.is_empty(),
        "citations that do not resolve in docs/model.md (fix the citation or the section):\n{}",
        broken.join("\n")
    );
}

/// Words of the work log: an ordinal (or this/last/next/previous) followed by the word for a
/// round of work, the word for a working period, a ticket number, a hand-over note. Spelled
/// in pieces so that this file does not trip its own check.
struct WorkLog {
    ordinals: [&'static str; 16],
    round: &'static str,
    period: &'static str,
    ticket: &'static str,
    handover: &'static str,
}

const WORK_LOG: WorkLog = WorkLog {
    ordinals: [
        "first", "second", "third", "fourth", "fifth", "sixth", "seventh", "eighth", "ninth",
        "tenth", "eleventh", "twelfth", "this", "last", "next", "previous",
    ],
    round: concat!("st", "op"),
    period: concat!("sess", "ion"),
    ticket: concat!("iss", "ue"),
    handover: concat!("closing", " ", "note"),
};

fn is_word_char(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// Words of `line` (lowercase) with their byte ranges.
fn words(line: &str) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut start = None;
    for (i, c) in line.char_indices() {
        match (is_word_char(c), start) {
            (true, None) => start = Some(i),
            (false, Some(s)) => {
                out.push((s, i));
                start = None;
            }
            _ => {}
        }
    }
    if let Some(s) = start {
        out.push((s, line.len()));
    }
    out
}

/// The first work-log phrase in `line`, as the case-insensitive regex
/// `\b(ordinal) ROUND\b|\bPERIODs?\b|\bTICKET [0-9]+|HANDOVER` would find it.
fn work_log_phrase(line: &str) -> Option<String> {
    let lower = line.to_lowercase();
    if let Some(at) = lower.find(WORK_LOG.handover) {
        return Some(lower[at..at + WORK_LOG.handover.len()].to_string());
    }
    let ws = words(&lower);
    for (k, &(s, e)) in ws.iter().enumerate() {
        let w = &lower[s..e];
        let plural = format!("{}s", WORK_LOG.period);
        if w == WORK_LOG.period || w == plural {
            return Some(w.to_string());
        }
        let after = &lower[e..];
        if w == WORK_LOG.ticket
            && after.starts_with(' ')
            && after[1..].starts_with(|c: char| c.is_ascii_digit())
        {
            return Some(lower[s..e + 2].to_string());
        }
        if WORK_LOG.ordinals.contains(&w) {
            if let Some(&(s2, e2)) = ws.get(k + 1) {
                if s2 == e + 1 && &lower[e..s2] == " " && &lower[s2..e2] == WORK_LOG.round {
                    return Some(lower[s..e2].to_string());
                }
            }
        }
    }
    None
}

#[test]
fn no_tracked_file_speaks_of_how_the_work_was_organised() {
    let mut found = Vec::new();
    for (file, text) in tracked_texts() {
        for (no, line) in text.lines().enumerate() {
            if let Some(phrase) = work_log_phrase(line) {
                found.push(format!("{file}:{}: \"{phrase}\"", no + 1));
            }
        }
    }
    assert!(
        found.is_empty(),
        "{} lines speak of how the work was organised; state the reason instead \
         (history belongs in git log):\n{}",
        found.len(),
        found.join("\n")
    );
}

#[test]
fn the_work_log_check_finds_what_it_should() {
    let r = WORK_LOG.round;
    let p = WORK_LOG.period;
    let t = WORK_LOG.ticket;
    for hit in [
        format!("the Twelfth {r} measured it"),
        format!("as in this {r}."),
        format!("two {p}s"),
        format!("({t} 5)"),
        format!("see the {}", WORK_LOG.handover.to_uppercase()),
    ] {
        assert!(work_log_phrase(&hit).is_some(), "missed: {hit}");
    }
    for miss in [
        format!("the run {r}s at the first sample"),
        format!("{p}_id and non{p}"),
        format!("an {t} with it"),
        format!("the first {r}per"),
        "a stop request".to_string(),
    ] {
        assert!(work_log_phrase(&miss).is_none(), "false hit: {miss}");
    }
}

#[test]
fn model_sections_parse_items_and_citations() {
    let text = "## 1. A\n1. one\n2. two\n## 7. B\n### Sub\n3. three\n  4. nested\n";
    let s = model_sections(text);
    assert_eq!(s[&1], BTreeSet::from([1, 2]));
    assert_eq!(s[&7], BTreeSet::from([3]));
    let c = citations("see docs/model.md §7.3 and docs/model.md §4. Also docs/model.md §N");
    assert_eq!(c, vec![(1, 7, Some(3)), (1, 4, None)]);
}
