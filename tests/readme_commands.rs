//! Every command README.md shows works as shown: each `speci ...` line of its `sh` blocks runs
//! (with its `/tmp/...` outputs moved into a temporary folder) and succeeds, writing where it
//! says; each `make` line names a target the Makefile has. The commands are read from the
//! README itself, so a command edited there is the command tested here.

use std::path::{Path, PathBuf};
use std::process::Command;

fn readme() -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md")).expect("README.md")
}

/// The command lines of the README's ```sh blocks, comments removed.
fn shown_commands(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut in_sh = false;
    for line in text.lines() {
        let trimmed = line.trim();
        if trimmed.starts_with("```") {
            in_sh = !in_sh && trimmed == "```sh";
            continue;
        }
        if in_sh {
            let command = trimmed.split(" #").next().unwrap_or("").trim();
            if !command.is_empty() && !command.starts_with('#') {
                out.push(command.to_string());
            }
        }
    }
    out
}

#[test]
fn the_readme_shows_both_make_commands_and_the_makefile_has_them() {
    let commands = shown_commands(&readme());
    let makefile = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("Makefile")).unwrap();
    for target in ["reproduce", "test"] {
        assert!(commands.iter().any(|c| c == &format!("make {target}")), "README lacks `make {target}`: {commands:?}");
    }
    for c in commands.iter().filter(|c| c.starts_with("make ")) {
        let target = c.trim_start_matches("make ").trim();
        assert!(makefile.lines().any(|l| l.starts_with(&format!("{target}:"))), "the Makefile has no target {target}");
    }
}

#[test]
fn every_speci_command_in_the_readme_runs_as_shown() {
    let commands: Vec<String> = shown_commands(&readme()).into_iter().filter(|c| c.starts_with("speci ")).collect();
    assert!(commands.len() >= 3, "the quickstart's commands were not found: {commands:?}");
    let scratch = tempfile::tempdir().unwrap();
    for command in &commands {
        let mut outputs: Vec<PathBuf> = Vec::new();
        let args: Vec<String> = command
            .split_whitespace()
            .skip(1)
            .map(|a| match a.strip_prefix("/tmp/") {
                Some(rest) => {
                    let p = scratch.path().join(rest);
                    outputs.push(p.clone());
                    p.to_string_lossy().into_owned()
                }
                None => a.to_string(),
            })
            .collect();
        let out = Command::new(env!("CARGO_BIN_EXE_speci")).args(&args).output().expect("the speci binary runs");
        assert!(out.status.success(), "`{command}` failed: {}", String::from_utf8_lossy(&out.stderr));
        assert!(!out.stdout.is_empty() || !outputs.is_empty(), "`{command}` printed nothing");
        for p in outputs {
            let written = p.is_file() || std::fs::read_dir(&p).map(|mut d| d.next().is_some()).unwrap_or(false);
            assert!(written, "`{command}` wrote nothing at {}", p.display());
        }
    }
}
