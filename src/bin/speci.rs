//! The `speci` command line: one subcommand per job (README.md lists them).

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use speci::config::{default_configs_dir, Ablation, CKk, ResolvedConfig};
use std::path::PathBuf;

/// mimalloc, so that the tensors' large buffers are reused instead of mapped, faulted in and
/// zeroed anew each time (see [`keep_freed_memory`]).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// mimalloc v3's `mi_option_purge_delay` (its `mi_option_e`, 16th entry) and default (ms).
const MI_OPTION_PURGE_DELAY: std::ffi::c_int = 15;
const MI_DEFAULT_PURGE_DELAY: std::ffi::c_long = 1000;

/// Never hand freed memory back to the OS (purge delay -1): a training step frees and
/// re-allocates the same large buffers, and each purge made the next step fault them in again
/// (quick-size train step 1,145 -> 1,100 ms, page faults 33,000 -> 1,800 over a bench run). The
/// process keeps its peak memory, as PyTorch's caching allocators do. Skipped when the option
/// is not at mimalloc's default (set through `MIMALLOC_PURGE_DELAY`, or another mimalloc).
fn keep_freed_memory() {
    // SAFETY: plain calls into mimalloc's option table, made before any other thread starts.
    unsafe {
        if libmimalloc_sys::mi_option_get(MI_OPTION_PURGE_DELAY) == MI_DEFAULT_PURGE_DELAY {
            libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1);
        }
    }
}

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
    /// Speed benchmarks (Rust against the PyTorch reference in the same process).
    #[command(subcommand)]
    Bench(BenchCommand),
    /// List the benchmark's suites and tasks: instruction, bddl language, goal (LIBERO's BDDL files).
    Tasks {
        /// Only this suite (libero_object, libero_goal, libero_spatial, libero_10).
        #[arg(long)]
        suite: Option<String>,
    },
    /// Open a LeRobot v3.0 dataset (ours or a hub LIBERO conversion), check it and list its episodes.
    Dataset {
        /// The dataset folder (holding meta/ and data/).
        root: PathBuf,
        /// Feature-name mapping: speci, huggingface-vla, physical-intelligence.
        #[arg(long, default_value = "speci")]
        names: String,
        /// Also decode every frame (images included) to check the data files.
        #[arg(long)]
        verify: bool,
    },
    /// Embed texts with the frozen text encoder (all-MiniLM-L6-v2): token ids, first dims, norm;
    /// or rebuild the instruction-embedding cache (`--write-cache`).
    Embed(EmbedArgs),
    /// Live parity with the PyTorch reference through pyo3 (feature `python`): every module, the
    /// whole tiny SPECI (both variants, 0-2 expansions), the baselines, 20 AdamW steps; prints the
    /// per-layer table and writes it to a Markdown report.
    Parity(ParityArgs),
    /// Draw a task's initial layout from both cameras (agentview.png, eye_in_hand.png), or with
    /// --contact-sheet every task's agentview frame in one labelled grid.
    Render(RenderArgs),
    /// Record scripted-expert demonstrations of a suite as a LeRobot v3.0 dataset.
    Demo(DemoArgs),
    /// Run the scripted experts on every task over seeds and report their success table.
    Experts(ExpertsArgs),
    /// Train a policy on a suite's tasks in order with a lifelong algorithm, evaluating it in the
    /// simulator; resumable (`--resume`), results into the run directory (and `--results`).
    Train(TrainArgs),
    /// Roll out a run's latest checkpoint on one of its tasks; prints the success rate with its
    /// 95% Wilson interval.
    Eval(EvalArgs),
}

/// The benchmark's suites on the command line.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
#[value(rename_all = "snake_case")]
enum SuiteChoice {
    LiberoObject,
    LiberoGoal,
    LiberoSpatial,
    Libero10,
}

impl SuiteChoice {
    fn id(self) -> &'static str {
        match self {
            SuiteChoice::LiberoObject => "libero_object",
            SuiteChoice::LiberoGoal => "libero_goal",
            SuiteChoice::LiberoSpatial => "libero_spatial",
            SuiteChoice::Libero10 => "libero_10",
        }
    }
}

/// The policies on the command line.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
#[value(rename_all = "snake_case")]
enum PolicyChoice {
    Speci,
    ResnetT,
    ResnetRnn,
    VitT,
}

impl PolicyChoice {
    fn id(self) -> &'static str {
        match self {
            PolicyChoice::Speci => "speci",
            PolicyChoice::ResnetT => "resnet_t",
            PolicyChoice::ResnetRnn => "resnet_rnn",
            PolicyChoice::VitT => "vit_t",
        }
    }
}

/// Table III's ablations: SPECI with one module removed.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum AblationChoice {
    /// Every module (the full SPECI).
    Full,
    /// Without mode approximation.
    NoModeApprox,
    /// Without the skill codebook.
    NoCodebook,
    /// Without the hierarchy (one decoder).
    NoHier,
}

impl AblationChoice {
    fn ablation(self) -> Ablation {
        let mut a = Ablation::default();
        match self {
            AblationChoice::Full => {}
            AblationChoice::NoModeApprox => a.mode_approx = false,
            AblationChoice::NoCodebook => a.codebook = false,
            AblationChoice::NoHier => a.hier = false,
        }
        a
    }
}

#[derive(clap::Args)]
struct TrainArgs {
    #[arg(long, value_enum)]
    suite: SuiteChoice,
    #[arg(long, value_enum, default_value_t = PolicyChoice::Speci)]
    policy: PolicyChoice,
    #[arg(long, value_enum, default_value_t = speci::lifelong::algorithms::AlgoKind::Er)]
    algo: speci::lifelong::algorithms::AlgoKind,
    /// The model variant (configs/variants/): `paper` or `official`.
    #[arg(long, default_value = "paper", value_parser = ["paper", "official"])]
    variant: String,
    /// SPECI with one Table III module removed.
    #[arg(long, value_enum, default_value_t = AblationChoice::Full)]
    ablation: AblationChoice,
    /// The protocol: paper, cpu or smoke (configs/protocols/), or the path of a protocol file.
    #[arg(long, default_value = "cpu")]
    protocol: String,
    /// The run's seed (default: the variant's first seed, 5407).
    #[arg(long)]
    seed: Option<u64>,
    /// Train only these task positions of the suite, in this order (e.g. `3` for single-task
    /// behaviour cloning; default all ten).
    #[arg(long, value_delimiter = ',')]
    tasks: Option<Vec<usize>>,
    /// The run directory (default: <cache>/runs/<run id>, cache = $SPECI_CACHE or ~/.cache/speci-rs).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in --out from its last checkpoint (a fresh start if there is none).
    #[arg(long)]
    resume: bool,
    /// Also append the run's results to this results table.
    #[arg(long)]
    results: Option<PathBuf>,
    /// Worker threads (training and the simulators; default: every core).
    #[arg(long)]
    threads: Option<usize>,
    /// Directory holding model/, variants/ and protocols/ (default: the repository's configs/).
    #[arg(long)]
    configs: Option<PathBuf>,
    /// No progress bars.
    #[arg(long)]
    quiet: bool,
}

#[derive(clap::Args)]
struct EvalArgs {
    /// A run directory (run.json and checkpoint.safetensors), as `speci train --out` made it.
    run: PathBuf,
    /// The task's position in the run's task order.
    #[arg(long)]
    task: usize,
    #[arg(long, default_value_t = 20)]
    episodes: usize,
    /// Seed of the action sampler.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Instead of rollouts: feed this many of the task's training demonstrations through the
    /// control steps and print the error of the actions against the recorded ones.
    #[arg(long)]
    open_loop: Option<usize>,
}

#[derive(clap::Args)]
struct EmbedArgs {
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
struct ParityArgs {
    /// The Markdown report (written atomically; default reports/parity.md, with --golden
    /// reports/parity_golden_<device>.md).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Compare with the stored tensors of golden/ instead of the live reference (no Python
    /// needed): the check of another device (`--device cuda`).
    #[arg(long)]
    golden: bool,
    /// The device of the Rust side with --golden: flex, or cuda / cuda:N in a `--features cuda` build.
    #[arg(long, default_value = "flex")]
    device: String,
    /// The layers' implementation on flex: `ours` (speci-kernels) or `burn` (burn's own ops only,
    /// the code path of the CUDA backend, checked on the CPU; reports get a `_burn_ops` suffix).
    #[arg(long, value_enum, default_value_t = Kernels::Ours)]
    kernels: Kernels,
    /// Seed of every case's weights and inputs.
    #[arg(long, default_value_t = 20261214)]
    seed: u64,
    /// Run the full live set at each of these seeds instead (`1-20,312315`) and write a sweep
    /// report (default reports/parity_seeds.md): per seed the records out of tolerance, and how
    /// often each f32 run left the float64 one in the training cases.
    #[arg(long, value_parser = |t: &str| speci::verify::parity::live::parse_seeds(t).map(SeedList), conflicts_with_all = ["seed", "golden"])]
    seeds: Option<SeedList>,
    /// Layers are module paths cut to this many components.
    #[arg(long, default_value_t = 3)]
    depth: usize,
}

/// The seeds of `speci parity --seeds` (one argument, so clap keeps it whole).
#[derive(Clone)]
struct SeedList(Vec<u64>);

#[derive(Subcommand)]
enum BenchCommand {
    /// Forward, train step and batch-1 inference of SPECI, Rust vs PyTorch; writes reports/bench.md.
    Model(BenchModelArgs),
    /// Simulator control steps/s (first task of every suite; Rapier and MuJoCo; with and
    /// without both cameras); writes reports/bench_sim.md.
    Sim(BenchSimArgs),
}

#[derive(clap::Args)]
struct DemoArgs {
    /// The suite (libero_object, libero_goal, libero_spatial, libero_10).
    #[arg(long)]
    suite: String,
    /// Successful demonstrations per task.
    #[arg(long, default_value_t = 50)]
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
    #[arg(long, default_value_t = speci::data::demo::MAX_SEEDS_PER_DEMO)]
    max_seeds_per_demo: usize,
    /// The task text stored with each episode, the one the model embeds (switch
    /// `instruction_text`, §7.29): `filename` (the code's, derived from the BDDL file name) or
    /// `bddl` (the file's `(:language ...)` string).
    #[arg(long, value_enum, default_value_t = InstructionTextChoice::Filename)]
    instruction_text: InstructionTextChoice,
    /// The new dataset's folder (must not exist).
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args)]
struct BenchSimArgs {
    /// Timed control steps per measurement.
    #[arg(long, default_value_t = 300)]
    steps: usize,
    /// Camera height and width (pixels).
    #[arg(long, default_value_t = 128)]
    size: usize,
    /// Layout and action seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Measurements of each configuration (taken in turn); the report keeps the best.
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// The report (written atomically).
    #[arg(long, default_value = "reports/bench_sim.md")]
    out: PathBuf,
}

#[derive(clap::Args)]
struct BenchModelArgs {
    /// Model sizes to measure, in order (tiny, quick, paper); one report section each.
    #[arg(long, value_delimiter = ',', default_value = "tiny,quick")]
    size: Vec<String>,
    #[arg(long, default_value = "paper")]
    variant: String,
    /// Training batch of the forward and train-step cases (default: per size, see BenchConfig::for_size).
    #[arg(long)]
    batch: Option<usize>,
    /// Timed repetitions per case and side (default: per size).
    #[arg(long)]
    reps: Option<usize>,
    /// Untimed warm-up runs per case and side.
    #[arg(long, default_value_t = 1)]
    warmup: usize,
    /// Timed inference steps per repetition (default: per size).
    #[arg(long)]
    infer_steps: Option<usize>,
    /// Cases to measure: forward, train, inference.
    #[arg(long, value_delimiter = ',', default_value = "forward,train,inference")]
    cases: Vec<String>,
    /// The Rust side's device: flex (CPU), or cuda / cuda:N in a build with `--features cuda`.
    #[arg(long, default_value = "flex")]
    device: String,
    /// The layers' implementation on flex: `ours` (speci-kernels) or `burn` (burn's own ops
    /// only: what our kernels gain, against the same PyTorch run).
    #[arg(long, value_enum, default_value_t = Kernels::Ours)]
    kernels: Kernels,
    /// Threads on each side (rayon pool for burn, torch.set_num_threads for PyTorch).
    #[arg(long, default_value_t = 2)]
    threads: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Measure only the Rust side (no embedded Python).
    #[arg(long)]
    no_torch: bool,
    /// The report (written atomically; default reports/bench.md, with --kernels burn
    /// reports/bench_burn_ops.md).
    #[arg(long)]
    out: Option<PathBuf>,
    /// A note printed under the report's header (e.g. what else ran on the machine).
    #[arg(long)]
    note: Vec<String>,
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
    /// Tie grasped objects to the palm (the env's attach-on-grasp switch; Rapier only).
    #[arg(long)]
    attach: bool,
    /// How the Rapier palm follows the actions: `servoed` (force-limited, as the MuJoCo
    /// backend's palm always is) or `kinematic` (exact, unbounded force). See `sim::robot::PalmModel`.
    #[arg(long, value_enum, default_value_t = PalmChoice::from(speci::sim::robot::GripperConfig::default().palm))]
    palm: PalmChoice,
    /// Solver iterations added for the islands holding a drawer, door or knob (Rapier only;
    /// `sim::physics::PhysicsConfig::articulation_extra_iterations`).
    #[arg(long, default_value_t = speci::sim::physics::PhysicsConfig::default().articulation_extra_iterations)]
    articulation_extra_iterations: usize,
    /// Times an expert may plan again for the goal atoms still unmet once its plan is done
    /// (0: first plans only; the table's `replanned` column counts the successes that needed it).
    #[arg(long, default_value_t = speci::sim::expert::ExpertConfig::default().max_replans)]
    max_replans: usize,
    /// The physics the experts run in (mujoco needs the `mujoco` feature, on in scripts/cargo.sh).
    #[arg(long, value_enum, default_value_t = SimBackend::Rapier)]
    backend: SimBackend,
    /// Print a trace of each episode instead of the table: every primitive change with the hand,
    /// each goal atom, the goal bodies (in their goal region's frame) and the goal's joints.
    /// Needs one task (`--task`); runs the seeds one after another.
    #[arg(long)]
    trace: bool,
    /// Where experts.csv and experts.md go (default reports/experts, or reports/experts_mujoco
    /// for --backend mujoco, so one backend's table never overwrites the other's).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// The layers' implementation on Flex (`--kernels`): ours, or burn's own ops only
/// (`speci::model::device::set_burn_ops_only`, the CUDA backend's code path).
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Kernels {
    Ours,
    Burn,
}

impl Kernels {
    fn burn_ops_only(self) -> bool {
        self == Kernels::Burn
    }

    /// Default report names of a burn-ops run end in this, so they never replace ours.
    fn report_suffix(self) -> &'static str {
        if self.burn_ops_only() {
            "_burn_ops"
        } else {
            ""
        }
    }
}

/// Switch `instruction_text` (§7.29) on the command line.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum InstructionTextChoice {
    Filename,
    Bddl,
}

impl From<InstructionTextChoice> for speci::config::InstructionText {
    fn from(c: InstructionTextChoice) -> Self {
        match c {
            InstructionTextChoice::Filename => speci::config::InstructionText::Filename,
            InstructionTextChoice::Bddl => speci::config::InstructionText::Bddl,
        }
    }
}

/// `sim::robot::PalmModel` on the command line.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum PalmChoice {
    Kinematic,
    Servoed,
}

impl From<speci::sim::robot::PalmModel> for PalmChoice {
    fn from(p: speci::sim::robot::PalmModel) -> Self {
        match p {
            speci::sim::robot::PalmModel::Kinematic => PalmChoice::Kinematic,
            speci::sim::robot::PalmModel::Servoed => PalmChoice::Servoed,
        }
    }
}

impl From<PalmChoice> for speci::sim::robot::PalmModel {
    fn from(p: PalmChoice) -> Self {
        match p {
            PalmChoice::Kinematic => speci::sim::robot::PalmModel::Kinematic,
            PalmChoice::Servoed => speci::sim::robot::PalmModel::Servoed,
        }
    }
}

/// Which simulator runs an environment.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum SimBackend {
    Rapier,
    Mujoco,
}

impl From<SimBackend> for speci::sim::expert::survey::Backend {
    fn from(b: SimBackend) -> Self {
        match b {
            SimBackend::Rapier => speci::sim::expert::survey::Backend::Rapier,
            SimBackend::Mujoco => speci::sim::expert::survey::Backend::Mujoco,
        }
    }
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
    keep_freed_memory();
    let cli = Cli::parse();
    match cli.command {
        Command::Config { policy, size, variant, configs, hier, codebook, mode_approx } => {
            let dir = configs.unwrap_or_else(default_configs_dir);
            let cfg = ResolvedConfig::resolve(&dir, &policy, &size, &variant, Ablation { hier, codebook, mode_approx })
                .with_context(|| format!("resolving {policy} / {size} / {variant} from {}", dir.display()))?;
            println!("{}", cfg.to_json());
        }
        Command::Report(args) => report(args)?,
        Command::Bench(BenchCommand::Model(args)) => bench_model(args)?,
        Command::Bench(BenchCommand::Sim(args)) => bench_sim(args)?,
        Command::Tasks { suite } => tasks(suite.as_deref())?,
        Command::Dataset { root, names, verify } => dataset(&root, &names, verify)?,
        Command::Embed(args) => embed(args)?,
        Command::Parity(args) => parity(args)?,
        Command::Render(args) => render_frames(args)?,
        Command::Demo(args) => demo(args)?,
        Command::Experts(args) => experts(args)?,
        Command::Train(args) => train(args)?,
        Command::Eval(args) => eval(args)?,
    }
    Ok(())
}

fn report(args: ReportArgs) -> Result<()> {
    use speci::report::{paper_report, table::ResultsTable};
    let table = ResultsTable::read(&args.results)
        .with_context(|| format!("reading the results table {}", args.results.display()))?;
    let opts = paper_report::ReportOptions {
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
    let files = paper_report::write_report(&table, &opts)
        .with_context(|| format!("rendering the report into {}", opts.out_dir.display()))?;
    println!("{}", files.markdown.display());
    println!("{}", files.html.display());
    for path in files.latex.iter().chain(&files.figures) {
        println!("{}", path.display());
    }
    Ok(())
}

/// Print the per-layer table of `records`, write `report` to `out`, fail when any is out of tolerance.
fn finish_parity(
    records: &[speci::verify::parity::Record],
    cases: usize,
    depth: usize,
    report: &str,
    out: &std::path::Path,
) -> Result<()> {
    use speci::verify::parity::report;
    let rows = report::layer_rows(records, depth);
    println!("{:<26} {:<52} {:>4} {:>10} {:>10} {:>9}  pass", "case", "layer", "n", "max abs", "max rel", "tolerance");
    for r in &rows {
        println!(
            "{:<26} {:<52} {:>4} {:>10.2e} {:>10.2e} {:>9.0e}  {}",
            r.case,
            r.layer,
            r.tensors,
            r.max_abs,
            r.max_rel,
            r.tolerance,
            r.verdict()
        );
    }
    speci::util::fs::write_atomic(out, report).with_context(|| format!("writing {}", out.display()))?;
    let failed = records.iter().filter(|r| !r.pass).count();
    println!("{} tensors in {cases} cases, {failed} out of tolerance; report: {}", records.len(), out.display());
    anyhow::ensure!(failed == 0, "{failed} tensors out of tolerance (see {})", out.display());
    Ok(())
}

/// `speci parity --golden`: every golden case on `--device`, against the stored tensors.
fn parity_golden(args: &ParityArgs) -> Result<()> {
    use speci::verify::parity::{golden, report};
    let device = speci::model::device::parse(&args.device).map_err(anyhow::Error::msg)?;
    speci::model::device::set_burn_ops_only(args.kernels.burn_ops_only());
    let dir = golden::default_golden_dir();
    let names = golden::golden_case_names(&dir)?;
    let bar = indicatif::ProgressBar::new(names.len() as u64)
        .with_style(indicatif::ProgressStyle::with_template("golden parity {bar:30} {pos}/{len} {msg}")?);
    let mut records = Vec::new();
    for name in &names {
        bar.set_message(name.clone());
        records.extend(
            golden::run_golden(&dir, name, &device)
                .with_context(|| format!("golden case `{name}` on {}", args.device))?,
        );
        bar.inc(1);
    }
    bar.finish_and_clear();
    let suffix = args.kernels.report_suffix();
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from(format!("reports/parity_golden_{}{suffix}.md", args.device.replace(':', "_")))
    });
    let device = if args.kernels.burn_ops_only() {
        format!("{} with burn's own ops only", args.device)
    } else {
        args.device.clone()
    };
    let report = report::golden_report(&command_line(), &device, &records, args.depth);
    finish_parity(&records, names.len(), args.depth, &report, &out)
}

/// `speci parity`: the full live set, one progress bar, the per-layer table, the report.
#[cfg(feature = "python")]
fn parity(args: ParityArgs) -> Result<()> {
    use speci::verify::parity::{live, report};
    if args.golden {
        return parity_golden(&args);
    }
    anyhow::ensure!(args.device == "flex", "the live comparison runs on flex; another device needs --golden");
    speci::model::device::set_burn_ops_only(args.kernels.burn_ops_only());
    if let Some(SeedList(seeds)) = &args.seeds {
        return parity_seeds(seeds, &args);
    }
    let suite = live::live_suite(args.seed, false);
    let bar = indicatif::ProgressBar::new(suite.len() as u64)
        .with_style(indicatif::ProgressStyle::with_template("parity {bar:30} {pos}/{len} {msg}")?);
    let records = run_suite(&suite, &bar, "")?;
    bar.finish_and_clear();
    let torch = speci::verify::python::torch_version()?;
    let report = report::markdown_report(&command_line(), &torch, &records, args.depth);
    let out =
        args.out.clone().unwrap_or_else(|| PathBuf::from(format!("reports/parity{}.md", args.kernels.report_suffix())));
    finish_parity(&records, suite.len(), args.depth, &report, &out)
}

/// Every case of `suite` through the embedded reference, `bar` advancing per case (its message
/// `label` and the case's name).
#[cfg(feature = "python")]
fn run_suite(
    suite: &[speci::verify::parity::live::LiveSpec],
    bar: &indicatif::ProgressBar,
    label: &str,
) -> Result<Vec<speci::verify::parity::Record>> {
    let mut records = Vec::new();
    for spec in suite {
        bar.set_message(format!("{label}{}", spec.name));
        let at = if label.is_empty() { String::new() } else { format!(" at {}", label.trim_end()) };
        records.extend(
            speci::verify::parity::live::run_live(spec)
                .with_context(|| format!("live parity case `{}`{at}", spec.name))?,
        );
        bar.inc(1);
    }
    Ok(records)
}

/// `speci parity --seeds`: the live set at every seed, one progress bar, the sweep report.
#[cfg(feature = "python")]
fn parity_seeds(seeds: &[u64], args: &ParityArgs) -> Result<()> {
    use speci::verify::parity::{live, report};
    let cases = live::live_suite(0, true).len();
    let bar = indicatif::ProgressBar::new((seeds.len() * cases) as u64)
        .with_style(indicatif::ProgressStyle::with_template("parity sweep {bar:30} {pos}/{len} {msg}")?);
    let mut runs = Vec::new();
    for &seed in seeds {
        let records = run_suite(&live::live_suite(seed, true), &bar, &format!("seed {seed} "))?;
        runs.push(report::SeedRun { seed, records });
    }
    bar.finish_and_clear();
    let torch = speci::verify::python::torch_version()?;
    let report = report::seeds_report(&command_line(), &torch, &runs);
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("reports/parity_seeds{}.md", args.kernels.report_suffix())));
    speci::util::fs::write_atomic(&out, &report).with_context(|| format!("writing {}", out.display()))?;
    let failing: Vec<u64> = runs.iter().filter(|r| r.records.iter().any(|x| !x.pass)).map(|r| r.seed).collect();
    println!(
        "{} seeds x {cases} cases, {} seeds with a record out of tolerance {failing:?}; report: {}",
        runs.len(),
        failing.len(),
        out.display()
    );
    anyhow::ensure!(failing.is_empty(), "seeds {failing:?} have records out of tolerance (see {})", out.display());
    Ok(())
}

#[cfg(not(feature = "python"))]
fn parity(args: ParityArgs) -> Result<()> {
    anyhow::ensure!(args.golden, "the live `speci parity` needs the embedded reference: build with `--features python` (bash scripts/cargo.sh run -- parity), or compare with golden/ (--golden)");
    parity_golden(&args)
}

/// `speci bench model`: measure each size, print each section as it finishes, write the report.
fn bench_model(args: BenchModelArgs) -> Result<()> {
    // burn's Flex backend (and its gemm) run on rayon. The whole measurement runs on one of the
    // pool's threads, so a parallel loop starts there instead of being handed over from the main
    // thread and waited for (at batch 1 the hand-overs were ~10% of a step on one thread).
    let pool =
        rayon::ThreadPoolBuilder::new().num_threads(args.threads).build().context("building the rayon thread pool")?;
    pool.install(|| bench_model_on_pool(args))
}

fn bench_model_on_pool(args: BenchModelArgs) -> Result<()> {
    use speci::verify::model_bench as bench;
    let command = command_line();
    let mut results = Vec::new();
    for size in &args.size {
        let mut config = bench::BenchConfig::for_size(size);
        config.variant = args.variant.clone();
        config.batch = args.batch.unwrap_or(config.batch);
        config.reps = args.reps.unwrap_or(config.reps);
        config.infer_steps = args.infer_steps.unwrap_or(config.infer_steps);
        config.warmup = args.warmup;
        config.threads = args.threads;
        config.seed = args.seed;
        config.cases = args.cases.iter().map(|c| bench::BenchCase::parse(c)).collect::<Result<_, _>>()?;
        config.device = args.device.clone();
        config.burn_ops_only = args.kernels.burn_ops_only();
        let cfg = ResolvedConfig::resolve(&default_configs_dir(), "speci", size, &args.variant, Ablation::default())
            .with_context(|| format!("resolving speci / {size} / {}", args.variant))?;
        let bar = indicatif::ProgressBar::new_spinner().with_prefix(size.clone());
        bar.set_style(
            indicatif::ProgressStyle::with_template("{spinner} {prefix}: {msg} [{elapsed}]").expect("a valid template"),
        );
        bar.enable_steady_tick(std::time::Duration::from_millis(200));
        let no_torch = args.no_torch;
        let result = bench::run(
            &config,
            &cfg,
            |b, cfg, state, inputs| bench_torch_side(no_torch, b, cfg, state, inputs),
            |m| bar.set_message(m.to_owned()),
        )
        .with_context(|| format!("benchmarking size {size}"))?;
        bar.finish_and_clear();
        print!("{}", result.section());
        results.push(result);
    }
    let out =
        args.out.clone().unwrap_or_else(|| PathBuf::from(format!("reports/bench{}.md", args.kernels.report_suffix())));
    speci::util::fs::write_atomic(&out, bench::render_report(&results, &command, &args.note))
        .with_context(|| format!("writing {}", out.display()))?;
    println!("{}", out.display());
    Ok(())
}

#[cfg(feature = "python")]
fn bench_torch_side(
    no_torch: bool,
    bench: &speci::verify::model_bench::BenchConfig,
    cfg: &ResolvedConfig,
    state: &speci::model::StateDict,
    inputs: &speci::verify::model_bench::BenchInputs,
) -> std::result::Result<(Box<dyn speci::verify::model_bench::Contender>, String), String> {
    if no_torch {
        return Err("`--no-torch`".into());
    }
    let side = speci::verify::model_bench::TorchContender::new(bench, cfg, state, inputs).map_err(|e| e.to_string())?;
    let version = side.version.clone();
    Ok((Box::new(side), version))
}

#[cfg(not(feature = "python"))]
fn bench_torch_side(
    _: bool,
    _: &speci::verify::model_bench::BenchConfig,
    _: &ResolvedConfig,
    _: &speci::model::StateDict,
    _: &speci::verify::model_bench::BenchInputs,
) -> std::result::Result<(Box<dyn speci::verify::model_bench::Contender>, String), String> {
    Err("built without the `python` feature (build through scripts/cargo.sh)".into())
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
        let tasks =
            files.load_suite(id).with_context(|| format!("loading suite {id} from {}", files.root.display()))?;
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

/// `speci dataset`: the dataset's totals, tasks and episodes (and, with `--verify`, every frame read).
fn dataset(root: &std::path::Path, names: &str, verify: bool) -> Result<()> {
    use speci::data::lerobot::{DatasetReader, FeatureNames};
    let mapping = FeatureNames::preset(names)
        .with_context(|| format!("--names {names:?}: expected speci, huggingface-vla or physical-intelligence"))?;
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
    if verify {
        let episodes = reader.read_all()?;
        let frames: usize = episodes.iter().map(|e| e.len()).sum();
        println!("verified: {} episodes, {frames} frames decoded", episodes.len());
    }
    Ok(())
}

/// `speci render`: both camera frames of one task's initial layout, or the contact sheet.
fn render_frames(args: RenderArgs) -> Result<()> {
    use speci::sim::cameras::initial_prims;
    use speci::sim::cameras::{agentview, eye_in_hand};
    use speci::sim::initial_view::render_initial;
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
    let frames = render_initial(&task, args.seed, args.size, &mut renderer)
        .with_context(|| format!("{suite} task {index}, seed {}", args.seed))?;
    for (name, image) in [("agentview.png", &frames.agentview), ("eye_in_hand.png", &frames.eye_in_hand)] {
        let path = out.join(name);
        write_png(image, &path)?;
        println!("{}", path.display());
    }
    if let Some(rounds) = args.bench {
        let scene = Scene::for_task(&task)?;
        let prims = initial_prims(&scene, args.seed)?;
        let cameras =
            [agentview(task.problem_class, args.size), eye_in_hand(&home_ee_pose(&scene.workspace), args.size)];
        let b = bench(&mut renderer, &prims, &cameras, rounds)?;
        let per_cpu = b.frames_per_cpu_s().map_or("n/a".into(), |f| format!("{f:.0}"));
        println!(
            "{} frames ({} primitives, {}x{}): {:.0} frames/s wall, {per_cpu} frames per CPU-second",
            b.frames,
            prims.len(),
            args.size,
            args.size,
            b.frames_per_s()
        );
    }
    Ok(())
}

/// `speci embed`: print each text's tokens and embedding summary; optionally rebuild the cache.
fn embed(args: EmbedArgs) -> Result<()> {
    use speci::model::text::{self, TextEncoder};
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
        let files = speci::sim::suites::LiberoFiles::locate()?;
        let texts = speci::data::task_embeddings::cache_texts(&files)
            .with_context(|| format!("reading the instructions from {}", files.root.display()))?;
        let start = std::time::Instant::now();
        let cache = text::write_embedding_cache(&encoder, &texts, &path)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {} ({} texts, {:.2} s)", path.display(), cache.embeddings.len(), start.elapsed().as_secs_f64());
    }
    Ok(())
}

/// The contact sheet: every task's first agentview frame, one row per suite.
fn write_contact_sheet(
    files: &speci::sim::suites::LiberoFiles,
    renderer: &mut speci::sim::render::Renderer,
    seed: u64,
    size: usize,
    font: &std::path::Path,
    out: &std::path::Path,
) -> Result<()> {
    use speci::report::contact_sheet::compose_sheet;
    use speci::sim::initial_view::render_initial;
    use speci::sim::suites::SuiteId;
    let bar = indicatif::ProgressBar::new(SuiteId::ALL.len() as u64 * 10).with_style(
        indicatif::ProgressStyle::with_template("{msg:>18} [{bar:40}] {pos}/{len} tasks")
            .expect("static template")
            .progress_chars("=> "),
    );
    let mut rows = Vec::new();
    for suite in SuiteId::ALL {
        let mut frames = Vec::new();
        for task in files.load_suite(suite)? {
            bar.set_message(format!("{suite} {}", task.index));
            let f = render_initial(&task, seed, size, renderer)
                .with_context(|| format!("{suite} task {}, seed {seed}", task.index))?;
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

/// `speci experts`: the survey of every (task, seed) episode (`sim::expert::survey`), then
/// the per-task table.
fn experts(args: ExpertsArgs) -> Result<()> {
    use speci::report::experts::{table_csv, table_markdown};
    use speci::sim::env::EnvConfig;
    use speci::sim::expert::survey::{self, SurveyConfig};
    use speci::sim::expert::ExpertConfig;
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
    let mut env = EnvConfig::default();
    env.gripper.attach_on_grasp = args.attach;
    env.gripper.palm = args.palm.into();
    env.physics.articulation_extra_iterations = args.articulation_extra_iterations;
    anyhow::ensure!(
        !(args.attach && args.backend == SimBackend::Mujoco),
        "--attach: the attach-on-grasp rule exists only in the Rapier backend"
    );
    let config = SurveyConfig {
        backend: args.backend.into(),
        env,
        expert: ExpertConfig { max_replans: args.max_replans, ..Default::default() },
    };
    if args.trace {
        anyhow::ensure!(tasks.len() == 1, "--trace: expected one task (--suite S --task N), got {}", tasks.len());
        for &seed in &seeds {
            println!("== {} task {} seed {seed}: {}", tasks[0].suite, tasks[0].index, tasks[0].instruction);
            let demo = survey::episode(&config, &tasks[0], seed, Some(&mut std::io::stdout().lock()))?;
            println!(
                "== {} after {} steps, {} replans{}",
                if demo.success { "success" } else { "failure" },
                demo.steps,
                demo.replans,
                demo.failure.map(|f| format!(": {f}")).unwrap_or_default()
            );
        }
        return Ok(());
    }
    let rows = survey::run(&tasks, &seeds, &config)?;
    let md = table_markdown(&rows, &command_line());
    print!("{md}");
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from(if args.backend == SimBackend::Mujoco { "reports/experts_mujoco" } else { "reports/experts" })
    });
    let (csv_path, md_path) = (out.join("experts.csv"), out.join("experts.md"));
    speci::util::fs::write_atomic(&csv_path, &table_csv(&rows))
        .with_context(|| format!("writing {}", csv_path.display()))?;
    speci::util::fs::write_atomic(&md_path, &md).with_context(|| format!("writing {}", md_path.display()))?;
    println!("{}\n{}", csv_path.display(), md_path.display());
    Ok(())
}

/// `speci demo`: expert demonstrations into a new dataset; prints the seeds used.
fn demo(args: DemoArgs) -> Result<()> {
    use speci::sim::suites::{LiberoFiles, SuiteId};
    let suite: SuiteId = args.suite.parse()?;
    let files = LiberoFiles::locate()?;
    let tasks = match args.task {
        Some(i) => vec![files.load_task(suite, i)?],
        None => files.load_suite(suite)?,
    };
    let summary = speci::data::demo::record_demos(
        &args.out,
        &tasks,
        args.episodes,
        args.first_seed,
        args.size,
        args.max_seeds_per_demo,
        args.instruction_text.into(),
    )?;
    for (task, seeds) in &summary.recorded {
        println!("{task}: {} demonstrations, seeds {seeds:?}", seeds.len());
    }
    for (task, seed) in &summary.failed {
        println!("skipped (expert failed): {task} seed {seed}");
    }
    println!("{}", summary.root.display());
    Ok(())
}

/// `speci train`: resolve the run, then hand it to the lifelong engine.
fn train(args: TrainArgs) -> Result<()> {
    use speci::lifelong::{protocol::Protocol, run};
    init_logging();
    if let Some(n) = args.threads {
        rayon::ThreadPoolBuilder::new().num_threads(n).build_global().context("--threads")?;
    }
    let dir = args.configs.unwrap_or_else(default_configs_dir);
    let protocol = if args.protocol.ends_with(".toml") {
        Protocol::from_file(std::path::Path::new(&args.protocol))?
    } else {
        Protocol::load(&dir, &args.protocol)?
    };
    let ablation = args.ablation.ablation();
    anyhow::ensure!(
        args.policy == PolicyChoice::Speci || args.ablation == AblationChoice::Full,
        "--ablation applies to --policy speci only"
    );
    let config = ResolvedConfig::resolve(&dir, args.policy.id(), &protocol.size, &args.variant, ablation)
        .with_context(|| {
            format!("resolving {} / {} / {} from {}", args.policy.id(), protocol.size, args.variant, dir.display())
        })?;
    let seed = args.seed.unwrap_or(config.lifelong.seeds[0]);
    let tasks = args.tasks.unwrap_or_else(|| (0..10).collect());
    anyhow::ensure!(!tasks.is_empty(), "--tasks: expected at least one task position");
    let spec = run::RunSpec { suite: args.suite.id().into(), algo: args.algo, ablation, tasks, seed, protocol, config };
    let out = args.out.unwrap_or_else(|| speci::lifelong::demos::cache_dir().join("runs").join(spec.run_id()));
    let opts = run::TrainOptions {
        resume: args.resume,
        results: args.results,
        max_boundaries: None,
        command: command_line(),
        quiet: args.quiet,
    };
    let summary = run::train(spec, &out, &opts)?.expect("runs to the end");
    print_summary(&summary);
    Ok(())
}

fn print_summary(summary: &speci::lifelong::run::RunSummary) {
    println!("run {} in {}", summary.run_id, summary.dir.display());
    for r in &summary.results.rates {
        if r.measured == speci::report::table::Measured::EndOfTask {
            let (p, lo, hi) = speci::lifelong::eval::wilson_interval(r.successes as usize, r.episodes as usize);
            println!(
                "  after stage {} task {}: {}/{} = {p:.2} [{lo:.2}, {hi:.2}]",
                r.stage, r.task, r.successes, r.episodes
            );
        }
    }
    if let Ok(metrics) = summary.results.derived_metrics() {
        for m in metrics {
            println!("  {} ({}): {:.3}", m.metric, m.definition, m.value);
        }
    }
    let t = &summary.log.timing;
    println!("  time: data {:.0} s, training {:.0} s ({} windows), evaluation {:.0} s policy + {:.0} s simulator ({} env steps)",
        t.data_s, t.train_s, t.train_windows, t.eval_policy_s, t.eval_env_s, t.env_steps);
    println!("  {}", summary.dir.join("results.parquet").display());
}

/// `speci eval`: one task of a run's checkpoint, with the 95% Wilson interval.
fn eval(args: EvalArgs) -> Result<()> {
    init_logging();
    if let Some(n) = args.open_loop {
        let rows = speci::lifelong::run::open_loop_check(&args.run, args.task, n, args.seed)?;
        println!("demo  mean |a - a_demo| per dimension (dx dy dz droll dpitch dyaw gripper)   gripper sign agrees");
        for (i, (err, agree)) in rows.iter().enumerate() {
            println!("{i:>4}  {}   {agree:.3}", err.iter().map(|e| format!("{e:.3}")).collect::<Vec<_>>().join(" "));
        }
        return Ok(());
    }
    let s = speci::lifelong::run::evaluate_checkpoint(&args.run, args.task, args.episodes, args.seed)?;
    let k = s.episodes.iter().filter(|e| e.success).count();
    let (p, lo, hi) = speci::lifelong::eval::wilson_interval(k, s.episodes.len());
    println!(
        "{} task {} ({}): {k}/{} = {p:.3}, 95% Wilson interval [{lo:.3}, {hi:.3}]",
        s.run_id,
        args.task,
        s.task.instruction,
        s.episodes.len()
    );
    Ok(())
}

/// tracing to stderr at the level `SPECI_LOG` names (error, warn, info, debug, trace; default info).
fn init_logging() {
    let level =
        std::env::var("SPECI_LOG").ok().and_then(|l| l.parse::<tracing::Level>().ok()).unwrap_or(tracing::Level::INFO);
    let _ = tracing_subscriber::fmt().with_max_level(level).with_writer(std::io::stderr).try_init();
}

/// `speci bench sim`: the simulator speed survey.
fn bench_sim(args: BenchSimArgs) -> Result<()> {
    use speci::sim::suites::{LiberoFiles, SuiteId};
    rayon::ThreadPoolBuilder::new().num_threads(1).build_global().ok();
    let files = LiberoFiles::locate()?;
    let tasks = SuiteId::ALL.iter().map(|&s| files.load_task(s, 0)).collect::<Result<Vec<_>, _>>()?;
    let rows = speci::verify::sim_bench::survey(&tasks, args.seed, args.steps, args.size, args.repeats)?;
    let md = speci::verify::sim_bench::markdown(&rows, args.size, &command_line());
    print!("{md}");
    speci::util::fs::write_atomic(&args.out, &md).with_context(|| format!("writing {}", args.out.display()))?;
    println!("{}", args.out.display());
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
