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
    /// Draw a task's initial layout from both cameras (agentview.png, eye_in_hand.png), or with
    /// --contact-sheet every task's agentview frame in one labelled grid.
    Render(RenderArgs),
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

#[derive(clap::Args)]
struct RenderArgs {
    /// Suite of the task (libero_object, libero_goal, libero_spatial, libero_10).
    #[arg(long, required_unless_present = "contact_sheet")]
    suite: Option<String>,
    /// Task index in the suite (0-9).
    #[arg(long, required_unless_present = "contact_sheet")]
    task: Option<usize>,
    /// Layout seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Image side in pixels.
    #[arg(long, default_value_t = speci::sim::interface::DEFAULT_IMAGE_SIZE)]
    size: usize,
    /// Output directory (one task) or PNG file (contact sheet, default reports/contact_sheet.png).
    #[arg(long, required_unless_present = "contact_sheet")]
    out: Option<PathBuf>,
    /// Draw all 40 tasks' agentview frames into one labelled grid instead.
    #[arg(long, conflicts_with_all = ["suite", "task"])]
    contact_sheet: bool,
    /// Hard shadows (off by default, as in the observations).
    #[arg(long)]
    shadows: bool,
    /// Also time this many renders of both cameras and print frames/s (one task only).
    #[arg(long, conflicts_with = "contact_sheet")]
    bench: Option<usize>,
    /// TrueType font for the contact sheet's labels.
    #[arg(long, default_value = speci::report::plots::DEFAULT_FONT)]
    font: PathBuf,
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
        Command::Render(args) => render_frames(args)?,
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

/// `speci render`: both camera frames of one task's initial layout, or the contact sheet.
fn render_frames(args: RenderArgs) -> Result<()> {
    use speci::sim::cameras::{agentview, eye_in_hand};
    use speci::sim::contact_sheet::{initial_prims, render_initial};
    use speci::sim::interface::home_ee_pose;
    use speci::sim::render::{bench, write_png, RenderOptions, Renderer, MAX_IMAGE_SIDE};
    use speci::sim::scene::Scene;
    use speci::sim::suites::{LiberoFiles, SuiteId};
    if args.size == 0 || args.size > MAX_IMAGE_SIDE {
        anyhow::bail!("--size {}: expected 1 to {MAX_IMAGE_SIDE} pixels", args.size);
    }
    let mut renderer = Renderer::new(RenderOptions { shadows: args.shadows, ..RenderOptions::default() })?;
    let files = LiberoFiles::locate()?;
    if args.contact_sheet {
        let out = args.out.unwrap_or_else(|| PathBuf::from("reports/contact_sheet.png"));
        return write_contact_sheet(&files, &mut renderer, args.seed, args.size, &args.font, &out);
    }
    let (Some(suite), Some(index), Some(out)) = (args.suite, args.task, args.out) else {
        anyhow::bail!("--suite, --task and --out are required without --contact-sheet");
    };
    let suite: SuiteId = suite.parse()?;
    let task = files.load_task(suite, index)?;
    let frames = render_initial(&task, args.seed, args.size, &mut renderer).with_context(|| format!("{suite} task {index}, seed {}", args.seed))?;
    for (name, image) in [("agentview.png", &frames.agentview), ("eye_in_hand.png", &frames.eye_in_hand)] {
        let path = out.join(name);
        write_png(image, &path)?;
        println!("{}", path.display());
    }
    if let Some(rounds) = args.bench {
        let scene = Scene::for_task(&task)?;
        let prims = initial_prims(&scene, args.seed)?;
        let cameras = [agentview(task.problem_class, args.size), eye_in_hand(&home_ee_pose(&scene.workspace), args.size)];
        let b = bench(&mut renderer, &prims, &cameras, rounds)?;
        let per_cpu = b.frames_per_cpu_s().map_or("n/a".into(), |f| format!("{f:.0}"));
        println!("{} frames ({} primitives, {}x{}): {:.0} frames/s wall, {per_cpu} frames per CPU-second", b.frames, prims.len(), args.size, args.size, b.frames_per_s());
    }
    Ok(())
}

/// The contact sheet: every task's first agentview frame, one row per suite.
fn write_contact_sheet(files: &speci::sim::suites::LiberoFiles, renderer: &mut speci::sim::render::Renderer, seed: u64, size: usize, font: &std::path::Path, out: &std::path::Path) -> Result<()> {
    use speci::sim::contact_sheet::{compose_sheet, render_initial};
    use speci::sim::suites::SuiteId;
    let bar = indicatif::ProgressBar::new(SuiteId::ALL.len() as u64 * 10).with_style(
        indicatif::ProgressStyle::with_template("{msg:>18} [{bar:40}] {pos}/{len} tasks").expect("static template").progress_chars("=> "),
    );
    let mut rows = Vec::new();
    for suite in SuiteId::ALL {
        let mut frames = Vec::new();
        for task in files.load_suite(suite)? {
            bar.set_message(format!("{suite} {}", task.index));
            let f = render_initial(&task, seed, size, renderer).with_context(|| format!("{suite} task {}, seed {seed}", task.index))?;
            frames.push(f.agentview);
            bar.inc(1);
        }
        rows.push((suite.to_string(), frames));
    }
    bar.finish_and_clear();
    let sheet = compose_sheet(&rows, size, font)?;
    speci::sim::render::write_png(&sheet, out)?;
    println!("{}", out.display());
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
