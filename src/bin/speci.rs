//! The `speci` command line: one subcommand per job (README.md lists them).

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use speci::config::{default_configs_dir, Ablation, CKk, ResolvedConfig};
use std::path::PathBuf;

#[derive(Parser)]
#[command(name = "speci", version, about = "SPECI continual imitation learning, in Rust")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the fully resolved model configuration (what a run records) as JSON.
    Config {
        #[arg(long, default_value = "speci")]
        policy: String,
        #[arg(long, default_value = "quick")]
        size: String,
        #[arg(long, default_value = "paper")]
        variant: String,
        /// Directory holding model/ and variants/ (default: the repository's configs/).
        #[arg(long)]
        configs: Option<PathBuf>,
        #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
        hier: bool,
        #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
        codebook: bool,
        #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
        mode_approx: bool,
    },
    /// Render the paper's Tables I-III and Figures 3-5 from a results table: Markdown, HTML, LaTeX, PNG/SVG.
    Report(ReportArgs),
    /// List the benchmark's suites and tasks: instruction, bddl language, goal (LIBERO's BDDL files).
    Tasks {
        /// Only this suite (libero_object, libero_goal, libero_spatial, libero_10).
        #[arg(long)]
        suite: Option<String>,
    },
    /// Run the scripted experts on every task over seeds and report their success table.
    Experts(ExpertsArgs),
}

#[derive(clap::Args)]
struct ExpertsArgs {
    /// A suite (libero_object, libero_goal, libero_spatial, libero_10) or `all`.
    #[arg(long, default_value = "all")]
    suite: String,
    /// Only this task index (0-9) of the suite(s).
    #[arg(long)]
    task: Option<usize>,
    /// Episodes per task (seeds first_seed .. first_seed + seeds).
    #[arg(long, default_value_t = 50)]
    seeds: u64,
    #[arg(long, default_value_t = 0)]
    first_seed: u64,
    /// Tie grasped objects to the palm (the env's attach-on-grasp switch).
    #[arg(long)]
    attach: bool,
    /// Where experts.csv and experts.md go.
    #[arg(long, default_value = "reports/experts")]
    out: PathBuf,
}

/// reference_spec.md §6.2: c_kk of NBT as the paper defines it or as the authors' code computes it.
#[derive(Clone, Copy, clap::ValueEnum)]
enum NbtDefinition {
    Paper,
    Code,
}

#[derive(clap::Args)]
struct ReportArgs {
    /// The results table (parquet) written by the runs.
    #[arg(long, default_value = speci::report::table::DEFAULT_RESULTS_PATH)]
    results: PathBuf,
    /// Output directory (report.md, report.html, table_*.tex, figures/).
    #[arg(long, default_value = "reports/latest")]
    out: PathBuf,
    /// Skill-selection log (JSON lines, see src/report/skill_usage.rs) for Fig. 4.
    #[arg(long)]
    skill_log: Option<PathBuf>,
    /// TrueType font for the figures' text.
    #[arg(long, default_value = speci::report::plots::DEFAULT_FONT)]
    font: PathBuf,
    /// Which c_kk the tables' NBT columns use: `paper` (curve maximum) or `code` (re-evaluated).
    #[arg(long, value_enum, default_value_t = NbtDefinition::Paper)]
    nbt: NbtDefinition,
    /// A generation time to print in the header (omitted by default, so reports are reproducible).
    #[arg(long)]
    generated_at: Option<String>,
    /// A note printed under the header.
    #[arg(long)]
    note: Option<String>,
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Config { policy, size, variant, configs, hier, codebook, mode_approx } => {
            let dir = configs.unwrap_or_else(default_configs_dir);
            let cfg = ResolvedConfig::resolve(&dir, &policy, &size, &variant, Ablation { hier, codebook, mode_approx })
                .with_context(|| format!("resolving {policy} / {size} / {variant} from {}", dir.display()))?;
            println!("{}", cfg.to_json());
        }
        Command::Report(args) => report(args)?,
        Command::Tasks { suite } => tasks(suite.as_deref())?,
        Command::Experts(args) => experts(args)?,
    }
    Ok(())
}

fn report(args: ReportArgs) -> Result<()> {
    use speci::report::{render, table::ResultsTable};
    let table = ResultsTable::read(&args.results).with_context(|| format!("reading the results table {}", args.results.display()))?;
    let opts = render::ReportOptions {
        results: args.results,
        out_dir: args.out,
        skill_log: args.skill_log,
        font: args.font,
        nbt: match args.nbt {
            NbtDefinition::Paper => CKk::CurveMax,
            NbtDefinition::Code => CKk::Reevaluated,
        },
        command: command_line(),
        generated_at: args.generated_at,
        note: args.note,
    };
    let files = render::write_report(&table, &opts).with_context(|| format!("rendering the report into {}", opts.out_dir.display()))?;
    println!("{}", files.markdown.display());
    println!("{}", files.html.display());
    for path in files.latex.iter().chain(&files.figures) {
        println!("{}", path.display());
    }
    Ok(())
}

/// `speci tasks`: every task of the chosen suites in training order.
fn tasks(suite: Option<&str>) -> Result<()> {
    use speci::sim::suites::{LiberoFiles, SuiteId};
    let suites = match suite {
        Some(name) => vec![name.parse::<SuiteId>()?],
        None => SuiteId::ALL.to_vec(),
    };
    let files = LiberoFiles::locate()?;
    for id in suites {
        let tasks = files.load_suite(id).with_context(|| format!("loading suite {id} from {}", files.root.display()))?;
        println!("{id}");
        for t in tasks {
            let goal: Vec<String> = t.goal.iter().map(ToString::to_string).collect();
            println!("  {:>2}  {}", t.index, t.instruction);
            println!("      bddl:    {} ({})", t.language, t.problem_class.problem_name());
            println!("      goal:    {}", goal.join(" & "));
        }
    }
    Ok(())
}

/// `speci experts`: every (task, seed) episode in parallel, then the per-task table.
fn experts(args: ExpertsArgs) -> Result<()> {
    use rayon::prelude::*;
    use speci::sim::env::{EnvConfig, RapierEnv};
    use speci::sim::expert::{run_episode, table_csv, table_markdown, write_atomic, ExpertConfig, TaskSuccess};
    use speci::sim::suites::{LiberoFiles, SuiteId};
    let suites = if args.suite == "all" { SuiteId::ALL.to_vec() } else { vec![args.suite.parse::<SuiteId>()?] };
    let files = LiberoFiles::locate()?;
    let mut tasks = Vec::new();
    for id in suites {
        let all = files.load_suite(id).with_context(|| format!("loading suite {id} from {}", files.root.display()))?;
        tasks.extend(all.into_iter().filter(|t| args.task.is_none_or(|i| i == t.index)));
    }
    anyhow::ensure!(!tasks.is_empty(), "--task {:?}: no such task (expected 0-9)", args.task);
    let seeds: Vec<u64> = (args.first_seed..args.first_seed + args.seeds).collect();
    let jobs: Vec<(usize, u64)> = (0..tasks.len()).flat_map(|t| seeds.iter().map(move |&s| (t, s))).collect();
    let bar = indicatif::ProgressBar::new(jobs.len() as u64);
    bar.set_style(indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} episodes [{elapsed_precise} < {eta_precise}] {msg}")?);
    let mut config = EnvConfig::default();
    config.gripper.attach_on_grasp = args.attach;
    let outcomes: Vec<Result<(usize, u64, speci::sim::expert::Demo)>> = jobs
        .par_iter()
        .map(|&(t, seed)| {
            let mut env = RapierEnv::new(config, None);
            let task = &tasks[t];
            let demo = run_episode(&mut env, task, seed, ExpertConfig::default(), |_, _, _| {})
                .with_context(|| format!("{} task {} seed {seed}", task.suite, task.index))?;
            bar.inc(1);
            Ok((t, seed, demo))
        })
        .collect();
    bar.finish();
    let mut rows: Vec<TaskSuccess> = tasks
        .iter()
        .map(|t| TaskSuccess { suite: t.suite.to_string(), index: t.index, task: t.instruction.clone(), episodes: 0, successes: 0, mean_steps: 0.0, failures: vec![] })
        .collect();
    for outcome in outcomes {
        let (t, seed, demo) = outcome?;
        let row = &mut rows[t];
        row.episodes += 1;
        row.successes += demo.success as usize;
        row.mean_steps += demo.steps as f64;
        if let Some(why) = demo.failure {
            row.failures.push(format!("seed {seed}: {why}"));
        }
    }
    for row in &mut rows {
        row.mean_steps /= row.episodes.max(1) as f64;
    }
    let md = table_markdown(&rows, &command_line());
    print!("{md}");
    let (csv_path, md_path) = (args.out.join("experts.csv"), args.out.join("experts.md"));
    write_atomic(&csv_path, &table_csv(&rows)).with_context(|| format!("writing {}", csv_path.display()))?;
    write_atomic(&md_path, &md).with_context(|| format!("writing {}", md_path.display()))?;
    println!("{}\n{}", csv_path.display(), md_path.display());
    Ok(())
}

/// This invocation as a shell command (program name `speci`, so the text does not depend on where
/// the binary lives), for the report header.
fn command_line() -> String {
    let quote = |a: String| {
        if !a.is_empty() && a.chars().all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@".contains(c)) {
            a
        } else {
            format!("'{}'", a.replace('\'', "'\\''"))
        }
    };
    std::iter::once("speci".to_owned()).chain(std::env::args().skip(1).map(quote)).collect::<Vec<_>>().join(" ")
}
