//! The README's demo figures are the demo's: this runs the main job (`sapo demo`, built-in
//! model, the default settings) once, from nothing, and compares the summary it writes
//! (`summary.txt`, everything the run prints except its training time) with the block of
//! README.md between the `demo-summary` markers, character for character. The training is
//! deterministic (one matmul thread, seeded draws), so a difference means the README is stale
//! (or the code changed what the demo does: rerun it and paste the block).
//!
//! The run takes several minutes, so it runs under CI (`CI=1`, as `.ci/run` sets it) or with
//! `SAPO_DEMO_TEST=1`, and is skipped otherwise with a note.

use std::process::Command;

const BEGIN: &str =
    "<!-- demo-summary: begin (host/tests/demo_readme.rs compares it with a run) -->";
const END: &str = "<!-- demo-summary: end -->";

/// The text between the markers, without the code fence.
fn readme_block(readme: &str) -> Option<String> {
    let start = readme.find(BEGIN)? + BEGIN.len();
    let end = readme[start..].find(END)? + start;
    let inner = readme[start..end].trim();
    let inner = inner.strip_prefix("```text")?.strip_suffix("```")?;
    Some(inner.trim_start_matches('\n').to_string())
}

#[test]
fn the_readme_shows_what_the_demo_prints() {
    let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../README.md"))
        .expect("README.md");
    let block = readme_block(&readme).expect("README.md has the demo-summary block");
    assert!(block.contains("sapo-rl"), "{block}");
    let enabled = std::env::var_os("CI").is_some_and(|v| !v.is_empty() && v != "0")
        || std::env::var_os("SAPO_DEMO_TEST").is_some_and(|v| v == "1");
    if !enabled {
        eprintln!("skipped: set CI=1 or SAPO_DEMO_TEST=1 to rerun the demo (several minutes)");
        return;
    }
    let out = std::env::temp_dir().join(format!("sapo-demo-readme-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let o = Command::new(env!("CARGO_BIN_EXE_sapo"))
        .args(["demo", "--quiet", "--out"])
        .arg(&out)
        .env_remove("RAYON_NUM_THREADS")
        .output()
        .expect("the sapo binary runs");
    assert!(
        o.status.success(),
        "sapo demo failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let ran = std::fs::read_to_string(out.join("summary.txt")).expect("summary.txt");
    let _ = std::fs::remove_dir_all(&out);
    if ran != block {
        let diff: Vec<String> = ran
            .lines()
            .zip(block.lines())
            .filter(|(a, b)| a != b)
            .map(|(a, b)| format!("run:    {a}\nREADME: {b}"))
            .collect();
        panic!(
            "README.md's demo block is not what the demo prints ({} lines differ); paste the run's summary.txt between the markers:\n{}\n\nthe run's summary.txt:\n{ran}",
            diff.len(),
            diff.join("\n")
        );
    }
}

#[test]
fn the_block_is_found_between_its_markers() {
    let text = format!("a\n{BEGIN}\n```text\nsummary x\nsapo-rl 1\n```\n{END}\nb");
    assert_eq!(
        readme_block(&text).as_deref(),
        Some("summary x\nsapo-rl 1\n")
    );
    assert_eq!(readme_block("no markers"), None);
}
