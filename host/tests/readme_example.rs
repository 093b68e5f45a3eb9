//! The README's worked example for a user's own fuselage, run as it stands (issue 25: it
//! worked only after steps it never stated: making the folder, writing `my_pairs.csv`, building
//! the example, putting `sapo` on the path). Every `$ ` line of the block runs in one shell
//! from the repository's root, in order; the lines under a command are its output, compared
//! line by line (`...` skips lines; timings are not compared). The block's first line, `cargo
//! build`, is the one step replaced: the test runs the binaries `cargo test` built (a cargo
//! inside a test would wait on the build directory's lock).
#![allow(clippy::unwrap_used)]

mod common;

use std::path::PathBuf;

/// The worked example's code block: `(command, expected output lines)`.
fn example() -> Vec<(String, Vec<String>)> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let start = readme.find("Worked example:").expect("the worked example");
    let block = &readme[start..];
    let open = block.find("```\n").unwrap() + 4;
    let close = open + block[open..].find("```").unwrap();
    let mut steps: Vec<(String, Vec<String>)> = Vec::new();
    for line in block[open..close].lines() {
        match line.strip_prefix("$ ") {
            Some(cmd) => steps.push((cmd.to_string(), Vec::new())),
            None => steps.last_mut().unwrap().1.push(line.to_string()),
        }
    }
    steps
}

/// `line` without a trailing timing (`, 0.013 s)`), which no run repeats.
fn untimed(line: &str) -> String {
    match line.rfind(", ") {
        Some(i) if line.ends_with(" s)") => format!("{})", &line[..i]),
        _ => line.to_string(),
    }
}

#[test]
fn the_worked_example_runs_verbatim() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    if common::data_dir().is_none() || !root.join("../shared/data/lutz2024/pairs.csv").is_file() {
        // The README's `D=../shared/data/lutz2024` (CI has the data there).
        return;
    }
    let steps = example();
    assert!(steps[0].0.starts_with("cargo build"), "{:?}", steps[0]);
    let bin_dir = common::sapo_bin().parent().unwrap().to_path_buf();
    let example = bin_dir.join("examples/perturb_shape");
    assert!(
        example.is_file(),
        "{} (built by cargo test)",
        example.display()
    );
    let _ = std::fs::remove_dir_all("/tmp/my_fuselage");
    // One shell: a marker line before each command splits the output.
    let mut script = format!(
        "set -e\ncd '{}'\nexport PATH='{}':\"$PATH\"\n",
        root.display(),
        bin_dir.display()
    );
    for (i, (cmd, _)) in steps.iter().enumerate().skip(1) {
        script.push_str(&format!("echo '@@step {i}'\n"));
        let cmd = cmd.replace(
            "target/release/examples/perturb_shape",
            &example.display().to_string(),
        );
        if cmd.starts_with("export PATH=") {
            continue;
        }
        script.push_str(&cmd);
        script.push_str(" 2>&1\n");
    }
    let out = std::process::Command::new("bash")
        .arg("-c")
        .arg(&script)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut got: Vec<Vec<String>> = vec![Vec::new(); steps.len()];
    let mut at = 0;
    for line in text.lines() {
        match line.strip_prefix("@@step ") {
            Some(i) => at = i.parse().unwrap(),
            None => got[at].push(line.to_string()),
        }
    }
    for (i, (cmd, want)) in steps.iter().enumerate().skip(1) {
        let have = &got[i];
        let mut h = 0;
        for w in want {
            if w == "..." {
                // Skip to the line that matches the next expected one.
                continue;
            }
            let pos = have[h..]
                .iter()
                .position(|l| untimed(l) == untimed(w))
                .unwrap_or_else(|| {
                    panic!("`{cmd}`: `{w}` not in its output:\n{}", have.join("\n"))
                });
            assert!(
                pos == 0 || want.iter().any(|x| x == "..."),
                "`{cmd}`: unexpected lines before `{w}`:\n{}",
                have.join("\n")
            );
            h += pos + 1;
        }
    }
}
