//! The READMEs' shell blocks: the walkthrough ("From nothing to Table 1") is run as it stands,
//! on a port of its own, and must print Tables 1 and 2; with a wrong token it must stop at
//! once, saying why. Every other `sh` block must parse (`bash -n`), and every `ttt` command in
//! it must name subcommands and flags the binary has.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use crate::common::ttt;

const READMES: [&str; 3] = [
    "README.md",
    "clients/python/README.md",
    "examples/README.md",
];

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// The `sh` blocks of a Markdown file, each with the heading it stands under.
fn sh_blocks(markdown: &str) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut heading = String::new();
    let mut block: Option<String> = None;
    for line in markdown.lines() {
        match &mut block {
            Some(b) if line.trim_start().starts_with("```") => {
                out.push((heading.clone(), std::mem::take(b)));
                block = None;
            }
            Some(b) => {
                b.push_str(line);
                b.push('\n');
            }
            None if line.trim_start() == "```sh" => block = Some(String::new()),
            None if line.starts_with('#') => heading = line.trim_start_matches('#').trim().into(),
            None => {}
        }
    }
    out
}

/// Every `ttt …` invocation of a block, as its words after `ttt` (comments dropped,
/// continuation lines joined, cut at `;`, `|`, `&`, parentheses and backquotes).
fn ttt_invocations(block: &str) -> Vec<Vec<String>> {
    let joined = block.replace("\\\n", " ");
    let mut out = Vec::new();
    for line in joined.lines() {
        let code = match line.find(" #") {
            Some(i) => &line[..i],
            None if line.trim_start().starts_with('#') => "",
            None => line,
        };
        for segment in code.split([';', '|', '&', '(', ')', '`']) {
            let words: Vec<&str> = segment.split_whitespace().collect();
            if let Some(at) = words.iter().position(|w| *w == "ttt") {
                out.push(words[at + 1..].iter().map(|w| (*w).to_string()).collect());
            }
        }
    }
    out
}

/// `ttt <path> --help`, cached.
fn help<'a>(cache: &'a mut HashMap<Vec<String>, String>, path: &[String]) -> &'a str {
    cache.entry(path.to_vec()).or_insert_with(|| {
        let out = ttt().args(path).arg("--help").output().unwrap();
        assert!(
            out.status.success(),
            "ttt {} --help: {}",
            path.join(" "),
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout).unwrap()
    })
}

/// The subcommand names a help text lists.
fn subcommands(help: &str) -> Vec<String> {
    help.split("Commands:")
        .nth(1)
        .map(|rest| {
            rest.lines()
                .skip(1)
                .take_while(|l| l.starts_with("  "))
                .filter_map(|l| l.split_whitespace().next().map(str::to_string))
                .collect()
        })
        .unwrap_or_default()
}

fn assert_known(words: &[String], cache: &mut HashMap<Vec<String>, String>, whence: &str) {
    let mut path: Vec<String> = Vec::new();
    let mut helps = vec![help(cache, &path).to_string()];
    let mut flags = Vec::new();
    for w in words {
        if w.starts_with("--") {
            flags.push(w.split('=').next().unwrap_or(w).to_string());
        } else if !w.starts_with('-') && subcommands(helps.last().unwrap()).contains(w) {
            path.push(w.clone());
            helps.push(help(cache, &path).to_string());
        }
    }
    assert!(
        !path.is_empty() || words.is_empty() || words[0].starts_with('-'),
        "{whence}: `ttt {}` names no subcommand ttt has",
        words.join(" ")
    );
    for flag in flags {
        let known = helps.iter().any(|h| {
            [" ", "\n", "=", ",", "["]
                .iter()
                .any(|end| h.contains(&format!("{flag}{end}")))
        });
        assert!(
            known,
            "{whence}: `ttt {}`: ttt {} has no {flag}",
            words.join(" "),
            path.join(" ")
        );
    }
}

#[test]
fn every_readme_shell_block_parses_and_names_real_ttt_commands_and_flags() {
    let mut cache = HashMap::new();
    let mut checked = 0;
    for readme in READMES {
        let text = std::fs::read_to_string(repo(readme)).unwrap();
        for (heading, block) in sh_blocks(&text) {
            let whence = format!("{readme}, \"{heading}\"");
            let out = Command::new("bash")
                .arg("-n")
                .arg("-c")
                .arg(&block)
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "{whence}: bash -n: {}\n{block}",
                String::from_utf8_lossy(&out.stderr)
            );
            for words in ttt_invocations(&block) {
                assert_known(&words, &mut cache, &whence);
                checked += 1;
            }
        }
    }
    assert!(checked > 30, "only {checked} ttt commands found");
}

#[test]
fn a_misspelt_flag_in_a_block_would_be_caught() {
    let mut cache = HashMap::new();
    let words: Vec<String> = ["remote", "tables", "1"].map(String::from).to_vec();
    assert_known(&words, &mut cache, "test");
    let bad: Vec<String> = ["analyze", "--tabels"].map(String::from).to_vec();
    let caught = std::panic::catch_unwind(move || assert_known(&bad, &mut HashMap::new(), "t"));
    assert!(caught.is_err());
}

/// The walkthrough block, its port replaced by one free now.
fn walkthrough() -> String {
    let text = std::fs::read_to_string(repo("README.md")).unwrap();
    let (_, block) = sh_blocks(&text)
        .into_iter()
        .find(|(h, _)| h == "From nothing to Table 1")
        .expect("the README's walkthrough");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    assert!(block.contains("8080"));
    block.replace("8080", &port.to_string())
}

fn run_script(dir: &Path, script: &str, limit: Duration) -> (bool, String) {
    std::fs::write(dir.join("walkthrough.sh"), script).unwrap();
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_ttt"));
    let path = format!(
        "{}:{}",
        bin.parent().unwrap().display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let mut child = Command::new("bash")
        .arg("walkthrough.sh")
        .current_dir(dir)
        .env("PATH", path)
        .env_remove("TTT_URL")
        .env_remove("TTT_TOKEN")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let started = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if started.elapsed() > limit {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!(
                "the walkthrough ran past {limit:?}:\n{}{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = child.wait_with_output().unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

#[test]
fn the_readme_walkthrough_runs_to_table_1_and_stops_on_a_refusal() {
    let dir = tempfile::tempdir().unwrap();
    let script = walkthrough();
    let (ok, out) = run_script(dir.path(), &script, Duration::from_secs(600));
    assert!(ok, "the walkthrough failed:\n{out}");
    for wanted in [
        "Table 1: spin amplitude ratios",
        "Table 2: angles between spins",
    ] {
        assert!(out.contains(wanted), "{wanted}:\n{out}");
    }
    // With a token the server does not know, it stops at the first request, with the reason,
    // instead of polling for ever; the demo universe is kept from the first run.
    let second = dir.path().join("second");
    std::fs::create_dir(&second).unwrap();
    let wrong = walkthrough()
        .replace(
            "ttt synth --dir demo-universe",
            "ln -s ../demo-universe demo-universe",
        )
        .replace("Bearer $TTT_TOKEN", "Bearer ttt_wrong");
    let started = Instant::now();
    let (ok, out) = run_script(&second, &wrong, Duration::from_secs(60));
    assert!(!ok, "a wrong token went through:\n{out}");
    assert!(out.contains("401") || out.contains("nauthorized"), "{out}");
    assert!(
        started.elapsed() < Duration::from_secs(30),
        "{:?}",
        started.elapsed()
    );
}
