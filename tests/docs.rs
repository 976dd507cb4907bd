//! The docs stay true: in README.md and every `docs/*.md`,
//!
//! - every `mimic ...` command line inside a fenced code block parses with the CLI's own clap
//!   definition (`mimic_cli::Cli::try_parse_from`): a leading `$ ` is dropped, `\` continuation
//!   lines are joined, a `# ...` comment and anything after a pipe, `;`, `&&` or an output
//!   redirection are cut, leading `VAR=value` assignments are skipped, and `mpirun`/`srun`/
//!   `mpiexec ... mimic ...` and `cargo run -p mimic-cli -- ...` are checked as the `mimic`
//!   command they launch;
//! - every repository path the text names (a token starting with `scripts/`, `configs/`,
//!   `crates/`, `docs/`, `tests/`, `python/`, `results/` or `fuzz/`) exists, and every relative
//!   markdown link resolves. A path with a placeholder (`<row>`, `*`, `{a,b}`) must have its
//!   folder exist; paths that only a run produces are listed in [`MADE_AT_RUN_TIME`];
//! - README.md stays a front page of at most 250 lines and keeps the block that
//!   `scripts/reproduce_table.py --readme` rewrites.
//!
//! No command is skipped: a doc line that is meant to be a `mimic` command must be one.

use std::path::{Component, Path, PathBuf};

use clap::Parser;
use mimic_cli::Cli;

/// Paths under the checked folders that a run makes (git-ignored), so the docs may name them
/// without the repository holding them. Each entry matches itself and anything below it.
const MADE_AT_RUN_TIME: &[&str] = &[
    "fuzz/report.json",    // scripts/check/fuzz.sh's report
    "fuzz/corpus",         // the fuzz corpora it seeds
    "fuzz/artifacts",      // crashing inputs before they are kept
    "fuzz/target",         // cargo fuzz's build
    "python/mimic/_third_party", // MuJoCo and the scenes, copied in by scripts/bootstrap.sh
];

const PATH_PREFIXES: &[&str] = &["scripts/", "configs/", "crates/", "docs/", "tests/", "python/", "results/", "fuzz/"];

/// The block `scripts/reproduce_table.py` finds and replaces in README.md.
const RESULTS_BEGIN: &str = "<!-- reproduce.sh results -->";
const RESULTS_END: &str = "<!-- end of reproduce.sh results -->";

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// README.md and every markdown file under docs/, as paths relative to the root.
fn doc_files(root: &Path) -> Vec<PathBuf> {
    fn walk(root: &Path, rel: &Path, out: &mut Vec<PathBuf>) {
        let entries = std::fs::read_dir(root.join(rel)).unwrap_or_else(|e| panic!("{}: {e}", rel.display()));
        for entry in entries {
            let entry = entry.expect("a folder entry");
            let rel = rel.join(entry.file_name());
            if entry.file_type().expect("a file type").is_dir() {
                walk(root, &rel, out);
            } else if rel.extension().is_some_and(|e| e == "md") {
                out.push(rel);
            }
        }
    }
    let mut files = Vec::new();
    walk(root, Path::new("docs"), &mut files);
    files.sort();
    files.insert(0, PathBuf::from("README.md"));
    files
}

/// The logical lines inside fenced code blocks (continuations joined), with their first line's
/// number (1-based).
fn code_lines(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut fence: Option<String> = None;
    let mut pending: Option<(usize, String)> = None;
    for (i, line) in text.lines().enumerate() {
        let trimmed = line.trim_start();
        if let Some(f) = &fence {
            if trimmed.starts_with(f.as_str()) && trimmed[f.len()..].trim_matches(f.chars().next().unwrap_or('`')).trim().is_empty() {
                fence = None;
                if let Some(p) = pending.take() {
                    out.push(p);
                }
                continue;
            }
        } else {
            for marker in ["```", "~~~"] {
                if trimmed.starts_with(marker) {
                    let c = marker.chars().next().unwrap_or('`');
                    fence = Some(trimmed.chars().take_while(|&x| x == c).collect());
                }
            }
            continue;
        }
        let body = line.trim_end();
        let (continues, body) = match body.strip_suffix('\\') {
            Some(b) => (true, b),
            None => (false, body),
        };
        let (n, mut joined) = pending.take().unwrap_or((i + 1, String::new()));
        if !joined.is_empty() {
            joined.push(' ');
        }
        joined.push_str(body);
        if continues {
            pending = Some((n, joined));
        } else {
            out.push((n, joined));
        }
    }
    out.extend(pending);
    out
}

/// The words of the first command of a shell line: quotes removed, a `#` comment and anything
/// after `|`, `;`, `&&`, `&` or a redirection cut off.
fn shell_words(line: &str) -> Vec<String> {
    let mut words = Vec::new();
    let mut word = String::new();
    let mut in_word = false;
    let mut quoted = false;
    let mut chars = line.chars().peekable();
    let end_word = |words: &mut Vec<String>, word: &mut String, in_word: &mut bool, quoted: &mut bool| -> bool {
        let stop = !*quoted && (matches!(word.as_str(), "|" | "||" | ";" | "&&" | "&" | "<") || is_redirection(word));
        if *in_word && !stop {
            words.push(std::mem::take(word));
        }
        word.clear();
        *in_word = false;
        *quoted = false;
        stop
    };
    while let Some(c) = chars.next() {
        match c {
            '\'' => {
                in_word = true;
                quoted = true;
                for c in chars.by_ref() {
                    if c == '\'' {
                        break;
                    }
                    word.push(c);
                }
            }
            '"' => {
                in_word = true;
                quoted = true;
                while let Some(c) = chars.next() {
                    match c {
                        '"' => break,
                        '\\' if matches!(chars.peek(), Some('"' | '\\' | '$' | '`')) => word.extend(chars.next()),
                        c => word.push(c),
                    }
                }
            }
            '\\' => {
                in_word = true;
                word.extend(chars.next());
            }
            '#' if !in_word => break,
            c if c.is_whitespace() => {
                if end_word(&mut words, &mut word, &mut in_word, &mut quoted) {
                    return words;
                }
            }
            c => {
                in_word = true;
                word.push(c);
            }
        }
    }
    end_word(&mut words, &mut word, &mut in_word, &mut quoted);
    words
}

/// `>file`, `>>file`, `2>&1`, `&>file`: an output redirection.
fn is_redirection(word: &str) -> bool {
    let rest = word.trim_start_matches(|c: char| c.is_ascii_digit());
    rest.starts_with('>') || word.starts_with("&>")
}

fn is_mimic(word: &str) -> bool {
    word == "mimic" || word.ends_with("/mimic")
}

/// The arguments of the `mimic` command a code line runs, or None when it runs something else.
fn mimic_args(line: &str) -> Option<Vec<String>> {
    let line = line.trim_start();
    let line = line.strip_prefix("$ ").unwrap_or(line);
    let words = shell_words(line);
    let mut words = words.as_slice();
    while let Some(w) = words.first() {
        let is_assignment = w.split_once('=').is_some_and(|(name, _)| {
            !name.is_empty() && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') && !name.starts_with(|c: char| c.is_ascii_digit())
        });
        if !is_assignment {
            break;
        }
        words = &words[1..];
    }
    let first = words.first()?;
    if is_mimic(first) {
        return Some(words[1..].to_vec());
    }
    match first.as_str() {
        "mpirun" | "mpiexec" | "srun" => words.iter().position(|w| is_mimic(w)).map(|i| words[i + 1..].to_vec()),
        "cargo" => {
            let runs_cli = words.get(1).is_some_and(|w| w == "run") && words.windows(2).any(|p| matches!(p[0].as_str(), "-p" | "--package") && p[1] == "mimic-cli");
            let dashes = words.iter().position(|w| w == "--");
            match (runs_cli, dashes) {
                (true, Some(i)) => Some(words[i + 1..].to_vec()),
                (true, None) => Some(Vec::new()),
                _ => None,
            }
        }
        _ => None,
    }
}

/// Whether clap accepts `mimic ARGS`; the error's first line when it does not.
fn parses(args: &[String]) -> Result<(), String> {
    match Cli::try_parse_from(std::iter::once("mimic".to_string()).chain(args.iter().cloned())) {
        Ok(_) => Ok(()),
        Err(e) if matches!(e.kind(), clap::error::ErrorKind::DisplayHelp | clap::error::ErrorKind::DisplayVersion) => Ok(()),
        Err(e) => Err(e.render().to_string().lines().next().unwrap_or("").to_string()),
    }
}

/// The tokens of `text` that name a repository path, with their line numbers.
fn path_tokens(text: &str) -> Vec<(usize, String)> {
    let is_path_char = |c: char| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.' | '/' | '<' | '>' | '*' | '{' | '}');
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let chars: Vec<(usize, char)> = line.char_indices().collect();
        for (k, &(at, _)) in chars.iter().enumerate() {
            let boundary = k == 0 || !{
                let p = chars[k - 1].1;
                p.is_ascii_alphanumeric() || matches!(p, '_' | '-' | '.' | '/' | '~' | '$')
            };
            if !boundary || !PATH_PREFIXES.iter().any(|p| line[at..].starts_with(p)) {
                continue;
            }
            let len: usize = line[at..].chars().take_while(|&c| is_path_char(c)).map(char::len_utf8).sum();
            // A sentence's full stop is not part of the path, nor a `>` that closes no placeholder.
            let mut token = line[at..at + len].trim_end_matches('.');
            while token.ends_with('>') && token.matches('>').count() > token.matches('<').count() {
                token = token[..token.len() - 1].trim_end_matches('.');
            }
            out.push((n + 1, token.to_string()));
        }
    }
    out
}

/// The targets of the relative markdown links of `text` (`[..](target)`), with line numbers.
fn link_targets(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let mut rest = line;
        while let Some(i) = rest.find("](") {
            rest = &rest[i + 2..];
            let end = rest.find([')', ' ']).unwrap_or(rest.len());
            let target = &rest[..end];
            let target = target.split('#').next().unwrap_or("");
            let external = ["http://", "https://", "mailto:"].iter().any(|s| target.starts_with(s));
            if !target.is_empty() && !external {
                out.push((n + 1, target.to_string()));
            }
        }
    }
    out
}

/// `a/b/../c/./d` as `a/c/d`, or None when it climbs out of the repository.
fn normalize(path: &Path) -> Option<PathBuf> {
    let mut out = PathBuf::new();
    for part in path.components() {
        match part {
            Component::CurDir => {}
            Component::ParentDir => {
                if !out.pop() {
                    return None;
                }
            }
            Component::Normal(p) => out.push(p),
            Component::RootDir | Component::Prefix(_) => return None,
        }
    }
    Some(out)
}

/// Whether the repository has `rel` (a path relative to its root), counting a placeholder
/// path's folder, and the paths a run makes.
fn exists_in_repo(root: &Path, rel: &str) -> bool {
    let rel = rel.trim_end_matches('/');
    if let Some(i) = rel.find(['<', '*', '{']) {
        let folder = rel[..i].rsplit_once('/').map_or("", |(dir, _)| dir);
        return exists_in_repo(root, folder);
    }
    if MADE_AT_RUN_TIME.iter().any(|p| rel == *p || rel.starts_with(&format!("{p}/"))) {
        return true;
    }
    if root.join(rel).exists() {
        return true;
    }
    false
}

/// Every problem of one doc (`rel` relative to the root): commands clap refuses, paths and links
/// that lead nowhere. Also returns how many `mimic` commands it checked.
fn check_doc(root: &Path, rel: &Path, text: &str) -> (Vec<String>, usize) {
    let name = rel.display();
    let mut problems = Vec::new();
    let mut commands = 0;
    for (n, line) in code_lines(text) {
        if let Some(args) = mimic_args(&line) {
            commands += 1;
            if let Err(why) = parses(&args) {
                problems.push(format!("{name}:{n}: `mimic {}` does not parse: {why}", args.join(" ")));
            }
        }
    }
    for (n, token) in path_tokens(text) {
        if !exists_in_repo(root, &token) {
            problems.push(format!("{name}:{n}: names `{token}`, which the repository does not have"));
        }
    }
    let dir = rel.parent().unwrap_or(Path::new(""));
    for (n, target) in link_targets(text) {
        match normalize(&dir.join(&target)) {
            Some(p) if exists_in_repo(root, &p.to_string_lossy()) => {}
            _ => problems.push(format!("{name}:{n}: links to `{target}`, which leads nowhere")),
        }
    }
    (problems, commands)
}

#[test]
fn docs_commands_parse_and_paths_exist() {
    let root = repo_root();
    let mut problems = Vec::new();
    let mut commands = 0;
    let files = doc_files(&root);
    for rel in &files {
        let text = std::fs::read_to_string(root.join(rel)).unwrap_or_else(|e| panic!("{}: {e}", rel.display()));
        let (p, n) = check_doc(&root, rel, &text);
        problems.extend(p);
        commands += n;
    }
    assert!(files.len() > 10, "README.md and docs/: only {} files found", files.len());
    assert!(commands > 50, "only {commands} `mimic` command lines found in the docs' code blocks: is the extraction broken?");
    assert!(problems.is_empty(), "{} problems in the docs:\n{}", problems.len(), problems.join("\n"));
}

#[test]
fn readme_is_a_front_page_with_the_results_block() {
    let text = std::fs::read_to_string(repo_root().join("README.md")).expect("README.md");
    let lines = text.lines().count();
    assert!(lines <= 250, "README.md has {lines} lines; the front page keeps to 250 (move the rest into docs/)");
    let begin = text.matches(RESULTS_BEGIN).count();
    let end = text.matches(RESULTS_END).count();
    assert_eq!((begin, end), (1, 1), "README.md needs exactly one `{RESULTS_BEGIN}` ... `{RESULTS_END}` block (scripts/reproduce_table.py --readme rewrites it)");
    assert!(text.find(RESULTS_BEGIN) < text.find(RESULTS_END), "the results block's markers are out of order");
    let script = std::fs::read_to_string(repo_root().join("scripts/reproduce_table.py")).expect("scripts/reproduce_table.py");
    assert!(script.contains(RESULTS_BEGIN) && script.contains(RESULTS_END), "scripts/reproduce_table.py no longer looks for these markers");
}

#[test]
fn the_checks_catch_a_broken_command_and_a_missing_path() {
    let root = repo_root();
    let doc = "\
Run `scripts/no_such_script.sh` first, then see [the index](README.md) and [nothing](gone.md).

```sh
$ mimic train configs/bc_transfer_cube.toml --set train.steps=10   # fine
mimic train --no-such-flag configs/bc_transfer_cube.toml
mimic eval sim --task transfer_cube \\
  --episodes many
MIMIC_KERNELS=burn mpirun -n 2 mimic record --task insertion --out datasets/x | tee log
cargo run -p mimic-cli -- doctor --json
```
";
    let (problems, commands) = check_doc(&root, Path::new("docs/selftest.md"), doc);
    assert_eq!(commands, 5, "{problems:?}");
    let has = |s: &str| problems.iter().any(|p| p.contains(s));
    assert!(has("--no-such-flag"), "{problems:?}");
    assert!(has("--episodes many"), "{problems:?}");
    assert!(has("scripts/no_such_script.sh"), "{problems:?}");
    assert!(has("gone.md"), "{problems:?}");
    assert_eq!(problems.len(), 4, "{problems:#?}");
    // A path that exists passes, one that does not fails; a placeholder checks its folder.
    assert!(exists_in_repo(&root, "scripts/reproduce.sh") && exists_in_repo(&root, "scripts/bench/act.sh"));
    assert!(!exists_in_repo(&root, "scripts/bench/no_such_bench.sh"));
    assert!(exists_in_repo(&root, "results/reproduce/<row>_s<seed>.json"));
    assert!(!exists_in_repo(&root, "results/nowhere/<row>.json"));
}
