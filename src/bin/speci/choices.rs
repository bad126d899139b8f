//! The values of the command line's options that name things (policies, model sizes, variants,
//! ablations, kernels, ...), as clap value enums, each mapped to what the library takes: its
//! string names (`speci::config::{POLICIES, SIZES, VARIANTS}`) or its own types. Enums that the
//! library defines itself (`SuiteId`, `AlgoKind`, `BenchCase`, `InstructionText`, `PalmModel`,
//! `survey::Backend`) are value enums there.

use speci::config::{Ablation, CKk};
use speci::sim::suites::SuiteId;

/// The policies (`speci::config::POLICIES`).
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
#[value(rename_all = "snake_case")]
pub enum PolicyChoice {
    Speci,
    ResnetT,
    ResnetRnn,
    VitT,
}

impl PolicyChoice {
    pub fn id(self) -> &'static str {
        match self {
            PolicyChoice::Speci => "speci",
            PolicyChoice::ResnetT => "resnet_t",
            PolicyChoice::ResnetRnn => "resnet_rnn",
            PolicyChoice::VitT => "vit_t",
        }
    }
}

/// The model sizes of configs/model/ (`speci::config::SIZES`).
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SizeChoice {
    Tiny,
    Quick,
    Cpu,
    Paper,
}

impl SizeChoice {
    pub fn id(self) -> &'static str {
        match self {
            SizeChoice::Tiny => "tiny",
            SizeChoice::Quick => "quick",
            SizeChoice::Cpu => "cpu",
            SizeChoice::Paper => "paper",
        }
    }
}

/// The model variants of configs/variants/ (`speci::config::VARIANTS`).
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum VariantChoice {
    /// As the paper describes the model.
    Paper,
    /// As the authors' code builds it.
    Official,
}

impl VariantChoice {
    pub fn id(self) -> &'static str {
        match self {
            VariantChoice::Paper => "paper",
            VariantChoice::Official => "official",
        }
    }
}

/// Table III's ablations: SPECI with one module removed.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum AblationChoice {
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
    pub fn ablation(self) -> Ablation {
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

/// The layers' implementation on Flex (`--kernels`): ours, or burn's own ops only
/// (`speci::model::device::set_burn_ops_only`, the CUDA backend's code path).
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Kernels {
    Ours,
    Burn,
}

impl Kernels {
    pub fn burn_ops_only(self) -> bool {
        self == Kernels::Burn
    }

    /// Default report names of a burn-ops run end in this, so they never replace ours.
    pub fn report_suffix(self) -> &'static str {
        if self.burn_ops_only() {
            "_burn_ops"
        } else {
            ""
        }
    }
}

/// reference_spec.md §6.2: c_kk of NBT as the paper defines it or as the authors' code computes it.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum NbtDefinition {
    Paper,
    Code,
}

impl From<NbtDefinition> for CKk {
    fn from(d: NbtDefinition) -> Self {
        match d {
            NbtDefinition::Paper => CKk::CurveMax,
            NbtDefinition::Code => CKk::Reevaluated,
        }
    }
}

/// The feature-name mappings of `speci::data::lerobot::FeatureNames::preset`.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FeatureNamesChoice {
    /// Ours (what `speci demo` writes).
    Speci,
    /// The Hugging Face VLA LIBERO conversions.
    HuggingfaceVla,
    /// Physical Intelligence's LIBERO conversion.
    PhysicalIntelligence,
}

impl FeatureNamesChoice {
    pub fn id(self) -> &'static str {
        match self {
            FeatureNamesChoice::Speci => "speci",
            FeatureNamesChoice::HuggingfaceVla => "huggingface-vla",
            FeatureNamesChoice::PhysicalIntelligence => "physical-intelligence",
        }
    }
}

/// One suite or all of them (`speci experts --suite`): a suite's name or `all`.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Suites {
    All,
    One(SuiteId),
}

impl Suites {
    const VARIANTS: [Suites; 5] = [
        Suites::One(SuiteId::ALL[0]),
        Suites::One(SuiteId::ALL[1]),
        Suites::One(SuiteId::ALL[2]),
        Suites::One(SuiteId::ALL[3]),
        Suites::All,
    ];

    pub fn ids(self) -> Vec<SuiteId> {
        match self {
            Suites::All => SuiteId::ALL.to_vec(),
            Suites::One(id) => vec![id],
        }
    }
}

impl clap::ValueEnum for Suites {
    fn value_variants<'a>() -> &'a [Self] {
        &Self::VARIANTS
    }

    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(match self {
            Suites::All => "all",
            Suites::One(id) => id.name(),
        }))
    }
}

/// A count that must be at least 1 (`--episodes 0` would run the experts before failing).
pub fn at_least_one(text: &str) -> Result<usize, String> {
    match text.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(_) => Err(format!("expected a whole number >= 1, got {text:?}")),
    }
}
