//! `speci demo | dataset | embed`: the data side: scripted-expert demonstrations recorded as a
//! LeRobot v3.0 dataset (`speci::data::demo`), such a dataset opened and checked
//! (`speci::data::lerobot`), and texts embedded with the frozen text encoder
//! (`speci::model::text`).

use crate::choices::FeatureNamesChoice;
use anyhow::{Context, Result};
use speci::config::InstructionText;
use speci::data::lerobot::{DatasetReader, FeatureNames};
use speci::model::text::{self, TextEncoder};
use speci::sim::suites::{LiberoFiles, SuiteId};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct DatasetArgs {
    /// The dataset folder (holding meta/ and data/).
    root: PathBuf,
    /// Feature-name mapping.
    #[arg(long, value_enum, default_value_t = FeatureNamesChoice::Speci)]
    names: FeatureNamesChoice,
    /// Also decode every frame (images included) to check the data files.
    #[arg(long)]
    verify: bool,
}

#[derive(clap::Args)]
pub struct EmbedArgs {
    /// Texts to embed.
    texts: Vec<String>,
    /// A BERT-family model directory (config.json, model.safetensors, vocab.txt) instead of the
    /// pinned all-MiniLM-L6-v2 found in the venv (whose sha256 is checked).
    #[arg(long)]
    model: Option<PathBuf>,
    /// How many leading dimensions to print.
    #[arg(long, default_value_t = 5)]
    dims: usize,
    /// Rebuild the cache of the 40 instructions and their BDDL (:language) texts, as
    /// `python -m speci_ref.text --write` does.
    #[arg(long)]
    write_cache: bool,
    /// Where the cache lives (default: the repository's data/task_embeddings.safetensors).
    #[arg(long)]
    cache: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct DemoArgs {
    /// The suite.
    #[arg(long, value_enum, ignore_case = true)]
    suite: SuiteId,
    /// Successful demonstrations per task (at least 1).
    #[arg(long, default_value_t = 50, value_parser = crate::choices::at_least_one)]
    episodes: usize,
    /// Only this task of the suite.
    #[arg(long)]
    task: Option<usize>,
    /// The first layout seed; failed expert episodes move on to the next seed.
    #[arg(long, default_value_t = 0)]
    first_seed: u64,
    /// Camera height and width (pixels).
    #[arg(long, default_value_t = 128)]
    size: usize,
    /// Seeds tried per requested demonstration before a task is given up (with an error).
    #[arg(long, default_value_t = speci::data::demo::MAX_SEEDS_PER_DEMO,
          value_parser = crate::choices::at_least_one)]
    max_seeds_per_demo: usize,
    /// The task text stored with each episode, the one the model embeds (switch
    /// `instruction_text`, §7.29): `filename` (the code's, derived from the BDDL file name) or
    /// `bddl` (the file's `(:language ...)` string).
    #[arg(long, value_enum, default_value_t = InstructionText::Filename)]
    instruction_text: InstructionText,
    /// DART-style recovery data: the standard deviation of the perturbation added to the
    /// executed translation and rotation (action units) while the expert's own action is
    /// recorded; 0 (the default) records the executed actions.
    #[arg(long, default_value_t = 0.0)]
    dart_std: f64,
    /// The new dataset's folder (must not exist).
    #[arg(long)]
    out: PathBuf,
}

/// `speci dataset`: the dataset's totals, tasks and episodes (and, with `--verify`, every frame read).
pub fn dataset(args: DatasetArgs) -> Result<()> {
    let (root, names) = (&args.root, args.names.id());
    let mapping = FeatureNames::preset(names).with_context(|| format!("--names {names:?}: no such mapping"))?;
    let reader = DatasetReader::open(root, mapping)?;
    println!(
        "{}: {} episodes, {} frames, {} fps",
        root.display(),
        reader.num_episodes(),
        reader.total_frames(),
        reader.fps()
    );
    for (i, task) in reader.tasks().iter().enumerate() {
        println!("  task {i:>3}  {task}");
    }
    for e in reader.episodes() {
        println!(
            "  episode {:>4}  {:>5} frames  file {:03}/{:03}  {}",
            e.episode_index,
            e.length,
            e.chunk_index,
            e.file_index,
            e.tasks.join(" | ")
        );
    }
    if args.verify {
        let episodes = reader.read_all()?;
        let frames: usize = episodes.iter().map(|e| e.len()).sum();
        println!("verified: {} episodes, {frames} frames decoded", episodes.len());
    }
    Ok(())
}

/// `speci embed`: print each text's tokens and embedding summary; optionally rebuild the cache.
pub fn embed(args: EmbedArgs) -> Result<()> {
    let device = burn::tensor::Device::flex();
    let start = std::time::Instant::now();
    let encoder = match &args.model {
        Some(dir) => TextEncoder::open(dir, None, &device),
        None => TextEncoder::minilm(&device),
    }
    .context("loading the text encoder")?;
    eprintln!(
        "{} ({}), dim {}, sha256 {}, loaded in {:.2} s",
        encoder.name,
        encoder.model_dir.display(),
        encoder.dim(),
        encoder.sha256,
        start.elapsed().as_secs_f64()
    );
    for t in &args.texts {
        let ids = encoder.tokenize(t);
        let e = encoder.embed(t);
        let norm = e.iter().map(|x| x * x).sum::<f32>().sqrt();
        let head: Vec<String> = e.iter().take(args.dims).map(|x| format!("{x:.6}")).collect();
        println!("{t:?}\n  ids  {ids:?}\n  emb  [{}, ...]  norm {norm:.6}", head.join(", "));
    }
    if args.write_cache {
        let path = args.cache.unwrap_or_else(text::default_cache_path);
        let files = LiberoFiles::locate()?;
        let texts = speci::data::task_embeddings::cache_texts(&files)
            .with_context(|| format!("reading the instructions from {}", files.root.display()))?;
        let start = std::time::Instant::now();
        let cache = text::write_embedding_cache(&encoder, &texts, &path)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {} ({} texts, {:.2} s)", path.display(), cache.embeddings.len(), start.elapsed().as_secs_f64());
    }
    Ok(())
}

/// `speci demo`: expert demonstrations into a new dataset; prints the seeds used.
pub fn demo(args: DemoArgs) -> Result<()> {
    let files = LiberoFiles::locate()?;
    let tasks = files.load_tasks(&[args.suite], args.task)?;
    let mut recording = speci::data::demo::DemoRecording {
        first_seed: args.first_seed,
        max_seeds_per_demo: args.max_seeds_per_demo,
        instruction_text: args.instruction_text,
        ..speci::data::demo::DemoRecording::new(args.episodes, args.size)
    };
    recording.expert.noise.dart_std = args.dart_std;
    let summary = speci::data::demo::record_demos(&args.out, &tasks, recording)?;
    for (task, seeds) in &summary.recorded {
        println!("{task}: {} demonstrations, seeds {seeds:?}", seeds.len());
    }
    for (task, seed) in &summary.failed {
        println!("skipped (expert failed): {task} seed {seed}");
    }
    println!("{}", summary.root.display());
    Ok(())
}
