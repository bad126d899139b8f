//! The frozen text encoder against the reference (`reference_py/speci_ref/text.py`, HF
//! tokenizers + a hand-written BERT forward that matches sentence-transformers):
//! token ids of the 70 cached texts and of tricky strings, embeddings of the tricky strings, the
//! cache rebuilt from Rust against `data/task_embeddings.safetensors`, and the load errors.
//!
//! Expected values come from `reference_py/tests/data/text_encoder_cases.json`
//! (`python -m speci_ref.text --write-fixture`; a pytest checks it is current). Embedding bound:
//! f32 max-abs <= 1e-6, tighter than the contract's 1e-5 for forwards (architecture.md, "Parity
//! contract") because the embeddings are unit vectors; measured 2.8e-7.

use burn::tensor::Device;
use proptest::prelude::*;
use speci::model::text::{self, TextEncoder, TextError, WordPieceTokenizer, MAX_TOKENS, MINILM_SHA256};
use std::path::PathBuf;
use std::sync::OnceLock;

const EMBEDDING_TOL: f32 = 1e-6;

#[derive(serde::Deserialize)]
struct Fixture {
    sha256: String,
    max_tokens: usize,
    cached: Vec<Case>,
    tricky: Vec<Case>,
}

#[derive(serde::Deserialize)]
struct Case {
    text: String,
    ids: Vec<u32>,
    #[serde(default)]
    embedding: Vec<f32>,
}

fn fixture() -> Fixture {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("reference_py/tests/data/text_encoder_cases.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn model_dir() -> PathBuf {
    text::locate_minilm().unwrap_or_else(|e| panic!("{e}"))
}

fn tokenizer() -> &'static WordPieceTokenizer {
    static TOKENIZER: OnceLock<WordPieceTokenizer> = OnceLock::new();
    TOKENIZER.get_or_init(|| WordPieceTokenizer::from_dir(&model_dir(), MAX_TOKENS).unwrap_or_else(|e| panic!("{e}")))
}

fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn token_ids_equal_the_reference_for_every_cached_and_tricky_text() {
    let fx = fixture();
    assert_eq!((fx.max_tokens, fx.sha256.as_str()), (MAX_TOKENS, MINILM_SHA256));
    assert_eq!(fx.cached.len(), 70);
    let mut wrong = Vec::new();
    for case in fx.cached.iter().chain(&fx.tricky) {
        let ids = tokenizer().tokenize(&case.text);
        if ids != case.ids {
            wrong.push(format!("{:?}\n  rust   {ids:?}\n  python {:?}", case.text, case.ids));
        }
    }
    assert!(
        wrong.is_empty(),
        "{} of {} texts tokenised differently:\n{}",
        wrong.len(),
        fx.cached.len() + fx.tricky.len(),
        wrong.join("\n")
    );
}

/// research/data_scope.md §4, measured independently with transformers and with the `tokenizers` crate.
#[test]
fn token_ids_of_the_scoping_note() {
    assert_eq!(
        tokenizer().tokenize("open the top drawer of the cabinet"),
        [101, 2330, 1996, 2327, 13065, 1997, 1996, 5239, 102]
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    /// Any string (any Unicode, any length) gives [CLS] ... [SEP] of at most MAX_TOKENS valid ids,
    /// and the tokenizer never panics (char boundaries, empty pieces).
    #[test]
    fn any_text_gives_cls_pieces_sep_within_the_limit(s in "(?s).{0,60}|[a-zA-Z ,.!?'-]{0,200}") {
        let ids = tokenizer().tokenize(&s);
        prop_assert!(ids.len() >= 2 && ids.len() <= MAX_TOKENS, "{} ids", ids.len());
        prop_assert_eq!((ids[0], ids[ids.len() - 1]), (101, 102));
        prop_assert!(ids.iter().all(|&i| (i as usize) < tokenizer().vocab_size()));
    }
}

fn encoder() -> &'static TextEncoder {
    static ENCODER: OnceLock<TextEncoder> = OnceLock::new();
    ENCODER.get_or_init(|| TextEncoder::minilm(&Device::flex()).unwrap_or_else(|e| panic!("{e}")))
}

#[test]
fn embeddings_of_the_tricky_texts_equal_the_reference() {
    let fx = fixture();
    let mut worst = (0.0f32, String::new());
    for case in &fx.tricky {
        let e = encoder().embed(&case.text);
        let err = max_abs(&e, &case.embedding);
        if err > worst.0 {
            worst = (err, case.text.clone());
        }
        let norm = e.iter().map(|x| x * x).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-6, "{:?}: norm {norm}", case.text);
    }
    println!("tricky texts: max |rust - python| = {:.3e} ({:?})", worst.0, worst.1);
    assert!(worst.0 <= EMBEDDING_TOL, "max |rust - python| = {} on {:?}", worst.0, worst.1);
}

/// `speci embed --write-cache` rebuilds the committed cache: the same 70 keys (read from LIBERO's
/// BDDL files), the same metadata, values within the bound; embedding is deterministic.
#[test]
fn rebuilt_cache_has_the_reference_keys_metadata_and_values() {
    let committed = text::load_embedding_cache(&text::default_cache_path()).unwrap();
    let files = speci::sim::suites::LiberoFiles::locate().unwrap();
    let texts = speci::data::task_embeddings::cache_texts(&files).unwrap();
    assert_eq!(texts.len(), 70);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("task_embeddings.safetensors");
    let start = std::time::Instant::now();
    let written = text::write_embedding_cache(encoder(), &texts, &path).unwrap();
    println!("embedded {} texts in {:.2} s", texts.len(), start.elapsed().as_secs_f64());
    let rebuilt = text::load_embedding_cache(&path).unwrap();
    assert_eq!(rebuilt, written, "the file holds what was written");
    assert!(rebuilt.embeddings.keys().eq(committed.embeddings.keys()), "same keys as the reference's cache");
    assert_eq!(rebuilt.metadata, committed.metadata);
    let worst = committed
        .embeddings
        .iter()
        .map(|(t, e)| (max_abs(&rebuilt.embeddings[t], e), t.as_str()))
        .fold((0.0f32, ""), |a, b| if b.0 > a.0 { b } else { a });
    println!("cache: max |rust - python| = {:.3e} ({:?})", worst.0, worst.1);
    assert!(worst.0 <= EMBEDDING_TOL, "max |rust - python| = {} on {:?}", worst.0, worst.1);
    let again = encoder().embed(&texts[0]);
    assert_eq!(again, rebuilt.embeddings[&texts[0]], "same text, same bits");
}

#[test]
fn weights_with_another_checksum_are_refused_naming_the_file() {
    match TextEncoder::open(&model_dir(), Some(&"0".repeat(64)), &Device::flex()) {
        Err(TextError::Checksum { path, found, .. }) => {
            assert!(path.ends_with("model.safetensors"), "{}", path.display());
            assert_eq!(found, MINILM_SHA256);
        }
        other => panic!("expected a checksum error, got {:?}", other.map(|_| ())),
    }
}

#[test]
fn a_missing_model_directory_is_an_error_naming_the_path() {
    let err = TextEncoder::open(std::path::Path::new("/nonexistent/minilm"), None, &Device::flex()).unwrap_err();
    assert!(err.to_string().contains("/nonexistent/minilm/model.safetensors"), "{err}");
}

/// Switch `instruction_text` (§7.29): under either value every one of the 40 tasks' model text
/// has its embedding in the committed cache, and the two values name different texts for some
/// tasks (so the switch changes what the model sees).
#[test]
fn either_instruction_text_has_an_embedding_for_every_task() {
    use speci::config::InstructionText;
    use speci::sim::suites::{LiberoFiles, SuiteId};
    let cache = text::load_embedding_cache(&text::default_cache_path()).unwrap();
    let files = LiberoFiles::locate().unwrap();
    let mut differ = 0;
    for suite in SuiteId::ALL {
        for task in files.load_suite(suite).unwrap() {
            for which in [InstructionText::Filename, InstructionText::Bddl] {
                assert!(
                    cache.embeddings.contains_key(task.model_text(which)),
                    "{}: no embedding for {which:?} text {:?}",
                    task.name,
                    task.model_text(which)
                );
            }
            assert_eq!(task.model_text(InstructionText::Filename), task.instruction);
            differ += usize::from(task.model_text(InstructionText::Bddl) != task.instruction);
        }
    }
    assert!(differ > 0, "the BDDL texts equal the file-name instructions everywhere");
}
