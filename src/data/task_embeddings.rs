//! The texts of the task-embedding cache (`data/task_embeddings.safetensors`, written by
//! [`crate::model::text::write_embedding_cache`]): every instruction of the 40 tasks, read from
//! LIBERO's BDDL files. Here, above both the simulator's task registry and the model's text
//! encoder, because it joins the two.

use crate::sim::suites::{LiberoFiles, SuiteId, TaskError};
use std::collections::BTreeSet;

/// The texts the cache holds, in the reference's order: the 40 file-name instructions in suite
/// order, then every BDDL `(:language ...)` text that differs from them, sorted
/// (`speci_ref.text.write_cache`).
pub fn cache_texts(files: &LiberoFiles) -> Result<Vec<String>, TaskError> {
    let mut instructions = Vec::new();
    let mut languages = BTreeSet::new();
    for suite in SuiteId::ALL {
        for task in files.load_suite(suite)? {
            instructions.push(task.instruction);
            languages.insert(task.language);
        }
    }
    let extra: Vec<String> = languages.into_iter().filter(|l| !instructions.contains(l)).collect();
    instructions.extend(extra);
    Ok(instructions)
}
