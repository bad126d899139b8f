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
    }
    Ok(())
}
