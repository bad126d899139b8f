//! `speci config`: the fully resolved model configuration of a policy, size and variant (what a
//! run records), as JSON.

use crate::choices::{PolicyChoice, SizeChoice, VariantChoice};
use anyhow::{Context, Result};
use speci::config::{default_configs_dir, Ablation, ResolvedConfig};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct ConfigArgs {
    #[arg(long, value_enum, default_value_t = PolicyChoice::Speci)]
    policy: PolicyChoice,
    #[arg(long, value_enum, default_value_t = SizeChoice::Quick)]
    size: SizeChoice,
    #[arg(long, value_enum, default_value_t = VariantChoice::Paper)]
    variant: VariantChoice,
    /// Directory holding model/ and variants/ (default: the repository's configs/).
    #[arg(long)]
    configs: Option<PathBuf>,
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    hier: bool,
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    codebook: bool,
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    mode_approx: bool,
}

/// `speci config`: resolve and print.
pub fn config(args: ConfigArgs) -> Result<()> {
    let dir = args.configs.unwrap_or_else(default_configs_dir);
    let (policy, size, variant) = (args.policy.id(), args.size.id(), args.variant.id());
    let ablation = Ablation { hier: args.hier, codebook: args.codebook, mode_approx: args.mode_approx };
    let cfg = ResolvedConfig::resolve(&dir, policy, size, variant, ablation)
        .with_context(|| format!("resolving {policy} / {size} / {variant} from {}", dir.display()))?;
    println!("{}", cfg.to_json());
    Ok(())
}
