//! The `speci` command line: one subcommand per job (README.md lists them).

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use speci::config::{default_configs_dir, Ablation, ResolvedConfig};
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
    /// List the benchmark's suites and tasks: instruction, bddl language, goal (LIBERO's BDDL files).
    Tasks {
        /// Only this suite (libero_object, libero_goal, libero_spatial, libero_10).
        #[arg(long)]
        suite: Option<String>,
    },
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
        Command::Tasks { suite } => tasks(suite.as_deref())?,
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
