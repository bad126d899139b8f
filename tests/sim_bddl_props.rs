//! Fuzz-style properties of the BDDL parser: on random and mutated inputs (byte flips,
//! truncations, deleted or inserted parentheses, spliced sections) it returns `Ok` or `Err`,
//! never panics, and every error points at a line and column that exist in the input.
//! The seed corpus is LIBERO's 40 suite files (fetched by `make setup`).

use proptest::prelude::*;
use speci::sim::bddl::{BddlError, Problem};
use speci::sim::suites::{LiberoFiles, SuiteId, Task};
use std::path::PathBuf;
use std::sync::OnceLock;

fn corpus() -> &'static [String] {
    static CORPUS: OnceLock<Vec<String>> = OnceLock::new();
    CORPUS.get_or_init(|| {
        let files = LiberoFiles::locate().unwrap_or_else(|e| panic!("{e}\n(run `make setup`)"));
        SuiteId::ALL
            .into_iter()
            .flat_map(|s| s.task_names().iter().map(move |n| (s, *n)))
            .map(|(s, n)| std::fs::read_to_string(files.bddl_path(s, n)).expect("readable BDDL file"))
            .collect()
    })
}

/// Parses, and when that succeeds also builds a task; checks any error's position is real.
fn check(text: &str) -> Result<(), TestCaseError> {
    match Problem::parse(text, "fuzz.bddl") {
        Ok(problem) => {
            // Reference checking must not panic either, whatever the parse produced.
            let _ = Task::from_problem(SuiteId::LiberoGoal, 0, "fuzz", problem, PathBuf::from("fuzz.bddl"));
        }
        Err(BddlError::Syntax { pos, .. }) => {
            let lines: Vec<&str> = text.split('\n').collect();
            prop_assert!(pos.line >= 1 && pos.line <= lines.len().max(1), "line {} of {}", pos.line, lines.len());
            let width = lines.get(pos.line - 1).map_or(0, |l| l.chars().count());
            prop_assert!(pos.column >= 1 && pos.column <= width.max(1), "column {} of {width}", pos.column);
        }
        Err(e @ BddlError::Io { .. }) => prop_assert!(false, "parse from text gave an I/O error: {e}"),
    }
    Ok(())
}

#[derive(Debug, Clone)]
enum Mutation {
    FlipByte { at: usize, byte: u8 },
    Truncate { at: usize },
    DeleteParen { nth: usize },
    InsertParen { at: usize, open: bool },
    Splice { from: usize, len: usize, to: usize },
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(at, byte)| Mutation::FlipByte { at, byte }),
        any::<usize>().prop_map(|at| Mutation::Truncate { at }),
        any::<usize>().prop_map(|nth| Mutation::DeleteParen { nth }),
        (any::<usize>(), any::<bool>()).prop_map(|(at, open)| Mutation::InsertParen { at, open }),
        (any::<usize>(), 0usize..400, any::<usize>()).prop_map(|(from, len, to)| Mutation::Splice { from, len, to }),
    ]
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    let n = bytes.len().max(1);
    match *m {
        Mutation::FlipByte { at, byte } => {
            if let Some(b) = bytes.get_mut(at % n) {
                *b ^= byte | 1;
            }
        }
        Mutation::Truncate { at } => bytes.truncate(at % n),
        Mutation::DeleteParen { nth } => {
            let parens: Vec<usize> =
                bytes.iter().enumerate().filter(|(_, b)| **b == b'(' || **b == b')').map(|(i, _)| i).collect();
            if !parens.is_empty() {
                bytes.remove(parens[nth % parens.len()]);
            }
        }
        Mutation::InsertParen { at, open } => bytes.insert(at % (bytes.len() + 1), if open { b'(' } else { b')' }),
        Mutation::Splice { from, len, to } => {
            let from = from % n;
            let end = (from + len).min(bytes.len());
            let piece = bytes.get(from..end).unwrap_or(&[]).to_vec();
            let to = to % (bytes.len() + 1);
            bytes.splice(to..to, piece);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn mutated_libero_files_never_panic(file in any::<prop::sample::Index>(), mutations in prop::collection::vec(mutation(), 1..6)) {
        let corpus = corpus();
        let mut bytes = corpus[file.index(corpus.len())].clone().into_bytes();
        for m in &mutations {
            apply(&mut bytes, m);
        }
        check(&String::from_utf8_lossy(&bytes))?;
    }

    #[test]
    fn random_bddl_like_text_never_panics(text in "[()a-zA-Z_:\\- 0-9.;\n\t]{0,400}") {
        check(&text)?;
    }

    #[test]
    fn random_unicode_never_panics(text in any::<String>()) {
        check(&text)?;
    }
}

#[test]
fn unmutated_corpus_parses() {
    for text in corpus() {
        Problem::parse(text, "corpus.bddl").unwrap();
    }
}
