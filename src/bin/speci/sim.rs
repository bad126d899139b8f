//! `speci tasks | render | experts`: the benchmark's tasks (`speci::sim::suites`), their initial
//! layouts drawn (`speci::sim::initial_view`, `speci::report::contact_sheet`) and the scripted
//! experts' success survey (`speci::sim::expert::survey`, `speci::report::experts`).

use crate::choices::Suites;
use crate::invocation::command_line;
use anyhow::{Context, Result};
use speci::report::contact_sheet::write_contact_sheet;
use speci::report::experts::write_tables;
use speci::sim::expert::survey::{self, Backend, SurveyConfig, SurveySwitches};
use speci::sim::expert::ExpertConfig;
use speci::sim::initial_view::{bench_initial, render_initial};
use speci::sim::physics::PhysicsConfig;
use speci::sim::render::{RenderOptions, Renderer, MAX_IMAGE_SIDE};
use speci::sim::robot::{GripperConfig, PalmModel};
use speci::sim::suites::{LiberoFiles, SuiteId};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct TasksArgs {
    /// Only this suite.
    #[arg(long, value_enum, ignore_case = true)]
    suite: Option<SuiteId>,
}

#[derive(clap::Args)]
pub struct RenderArgs {
    /// Suite of the task.
    #[arg(long, value_enum, ignore_case = true, required_unless_present = "contact_sheet")]
    suite: Option<SuiteId>,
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

#[derive(clap::Args)]
pub struct ExpertsArgs {
    /// A suite or `all`.
    #[arg(long, value_enum, ignore_case = true, default_value_t = Suites::All)]
    suite: Suites,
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
    #[arg(long, value_enum, default_value_t = GripperConfig::default().palm)]
    palm: PalmModel,
    /// Solver iterations added for the islands holding a drawer, door or knob (Rapier only;
    /// `sim::physics::PhysicsConfig::articulation_extra_iterations`).
    #[arg(long, default_value_t = PhysicsConfig::default().articulation_extra_iterations)]
    articulation_extra_iterations: usize,
    /// Times an expert may plan again for the goal atoms still unmet once its plan is done
    /// (0: first plans only; the table's `replanned` column counts the successes that needed it).
    #[arg(long, default_value_t = ExpertConfig::default().max_replans)]
    max_replans: usize,
    /// The physics the experts run in (mujoco needs the `mujoco` feature, on in scripts/cargo.sh).
    #[arg(long, value_enum, default_value_t = Backend::Rapier)]
    backend: Backend,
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

/// `speci tasks`: every task of the chosen suites in training order.
pub fn tasks(args: TasksArgs) -> Result<()> {
    let suites = args.suite.map_or_else(|| SuiteId::ALL.to_vec(), |id| vec![id]);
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

/// `speci render`: both camera frames of one task's initial layout, or the contact sheet.
pub fn render(args: RenderArgs) -> Result<()> {
    if args.size == 0 || args.size > MAX_IMAGE_SIDE {
        anyhow::bail!("--size {}: expected 1 to {MAX_IMAGE_SIDE} pixels", args.size);
    }
    let mut renderer = Renderer::new(RenderOptions { shadows: args.shadows, ..RenderOptions::default() })?;
    let files = LiberoFiles::locate()?;
    if args.contact_sheet {
        let out = args.out.unwrap_or_else(|| PathBuf::from("reports/contact_sheet.png"));
        write_contact_sheet(&files, &mut renderer, args.seed, args.size, &args.font, &out)?;
        println!("{}", out.display());
        return Ok(());
    }
    let (Some(suite), Some(index), Some(out)) = (args.suite, args.task, args.out) else {
        anyhow::bail!("--suite, --task and --out are required without --contact-sheet");
    };
    let task = files.load_task(suite, index)?;
    let frames = render_initial(&task, args.seed, args.size, &mut renderer)
        .with_context(|| format!("{suite} task {index}, seed {}", args.seed))?;
    for path in frames.write_pngs(&out)? {
        println!("{}", path.display());
    }
    if let Some(rounds) = args.bench {
        let (b, prims) = bench_initial(&task, args.seed, args.size, &mut renderer, rounds)?;
        let per_cpu = b.frames_per_cpu_s().map_or("n/a".into(), |f| format!("{f:.0}"));
        println!(
            "{} frames ({prims} primitives, {}x{}): {:.0} frames/s wall, {per_cpu} frames per CPU-second",
            b.frames,
            args.size,
            args.size,
            b.frames_per_s()
        );
    }
    Ok(())
}

/// `speci experts`: the survey of every (task, seed) episode, then the per-task table; or with
/// `--trace` one task's episodes traced.
pub fn experts(args: ExpertsArgs) -> Result<()> {
    let files = LiberoFiles::locate()?;
    let tasks = files
        .load_tasks(&args.suite.ids(), args.task)
        .with_context(|| format!("loading the tasks from {}", files.root.display()))?;
    let seeds: Vec<u64> = (args.first_seed..args.first_seed + args.seeds).collect();
    let config = SurveyConfig::new(SurveySwitches {
        backend: args.backend,
        attach_on_grasp: args.attach,
        palm: args.palm,
        articulation_extra_iterations: args.articulation_extra_iterations,
        max_replans: args.max_replans,
    })
    .context("--attach")?;
    if args.trace {
        anyhow::ensure!(tasks.len() == 1, "--trace: expected one task (--suite S --task N), got {}", tasks.len());
        survey::trace(&config, &tasks[0], &seeds, &mut std::io::stdout().lock())?;
        return Ok(());
    }
    let rows = survey::run(&tasks, &seeds, &config)?;
    let out = args.out.unwrap_or_else(|| {
        PathBuf::from(if args.backend == Backend::Mujoco { "reports/experts_mujoco" } else { "reports/experts" })
    });
    let written = write_tables(&rows, &command_line(), &out)?;
    print!("{}", written.markdown);
    println!("{}\n{}", written.csv_path.display(), written.markdown_path.display());
    Ok(())
}
