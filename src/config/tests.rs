use super::*;

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("configs")
}

#[test]
fn every_size_and_variant_resolves() {
    for size in SIZES {
        for variant in VARIANTS {
            let cfg = ResolvedConfig::resolve(&dir(), "speci", size, variant, Ablation::default())
                .unwrap_or_else(|e| panic!("{size}/{variant}: {e}"));
            assert_eq!(cfg.size.size, size);
            assert_eq!(cfg.variant, variant);
            let round: ResolvedConfig = serde_json::from_str(&cfg.to_json()).unwrap();
            assert_eq!(round, cfg);
        }
    }
}

#[test]
fn variants_differ_where_the_spec_says() {
    let p = ResolvedConfig::resolve(&dir(), "speci", "paper", "paper", Ablation::default()).unwrap();
    let o = ResolvedConfig::resolve(&dir(), "speci", "paper", "official", Ablation::default()).unwrap();
    assert_eq!((p.switches.ma_rank, o.switches.ma_rank), (64, 16));
    assert_eq!(p.switches.prompt_task_count, PromptTaskCount::Actual);
    assert_eq!(o.switches.prompt_task_count, PromptTaskCount::Hardcoded);
    assert_eq!((p.switches.ma_form, o.switches.ma_form), (MaForm::Cp, MaForm::Tucker));
    assert_eq!(o.switches.prompt_mask, PromptMask::Misaligned);
    assert_eq!(p.pool_size(), 100);
}

#[test]
fn tiny_overrides_rank() {
    let t = ResolvedConfig::resolve(&dir(), "speci", "tiny", "official", Ablation::default()).unwrap();
    assert_eq!(t.switches.ma_rank, 4);
}

#[test]
fn unknown_field_names_file_and_field() {
    let tmp = std::env::temp_dir().join(format!("speci-cfg-{}", std::process::id()));
    std::fs::create_dir_all(tmp.join("model")).unwrap();
    std::fs::create_dir_all(tmp.join("variants")).unwrap();
    let tiny = std::fs::read_to_string(dir().join("model/tiny.toml")).unwrap();
    std::fs::write(tmp.join("model/tiny.toml"), format!("{tiny}\nembed_sise = 3\n")).unwrap();
    std::fs::copy(dir().join("variants/paper.toml"), tmp.join("variants/paper.toml")).unwrap();
    let err = ResolvedConfig::resolve(&tmp, "speci", "tiny", "paper", Ablation::default()).unwrap_err().to_string();
    assert!(err.contains("tiny.toml") && err.contains("embed_sise"), "{err}");

    std::fs::write(tmp.join("model/tiny.toml"), tiny.replace("head_output_size = 16", "head_output_size = 15"))
        .unwrap();
    let err = ResolvedConfig::resolve(&tmp, "speci", "tiny", "paper", Ablation::default()).unwrap_err().to_string();
    assert!(err.contains("head_output_size") && err.contains("must equal embed_size"), "{err}");
    std::fs::remove_dir_all(&tmp).ok();
}

#[test]
fn unknown_names_are_listed() {
    let err = ResolvedConfig::resolve(&dir(), "speci", "huge", "paper", Ablation::default()).unwrap_err().to_string();
    assert!(err.contains("huge") && err.contains(&SIZES.join(", ")), "{err}");
}

/// The code's misaligned prompt mask only makes sense with one prefix per token: a pooled prefix
/// with it is refused at load time, naming the field, not when the first forward builds the mask.
#[test]
fn a_pooled_prefix_with_the_misaligned_mask_is_refused() {
    let tmp = std::env::temp_dir().join(format!("speci-cfg-pooled-{}", std::process::id()));
    std::fs::create_dir_all(tmp.join("model")).unwrap();
    std::fs::create_dir_all(tmp.join("variants")).unwrap();
    std::fs::copy(dir().join("model/tiny.toml"), tmp.join("model/tiny.toml")).unwrap();
    let official = std::fs::read_to_string(dir().join("variants/official.toml")).unwrap();
    assert!(official.contains("prefix = \"per_token\""), "the preset's spelling changed");
    std::fs::write(
        tmp.join("variants/official.toml"),
        official.replace("prefix = \"per_token\"", "prefix = \"pooled\""),
    )
    .unwrap();
    let err = ResolvedConfig::resolve(&tmp, "speci", "tiny", "official", Ablation::default()).unwrap_err().to_string();
    assert!(err.contains("official.toml") && err.contains("`prefix`") && err.contains("aligned"), "{err}");
    std::fs::remove_dir_all(&tmp).ok();
}

/// The codebook keeps n_tasks x skills_per_task orthonormal rows in embed_size dimensions.
#[test]
fn a_codebook_larger_than_its_dimensions_is_refused() {
    let tmp = std::env::temp_dir().join(format!("speci-config-codebook-{}", std::process::id()));
    std::fs::create_dir_all(tmp.join("model")).unwrap();
    std::fs::create_dir_all(tmp.join("variants")).unwrap();
    let tiny = std::fs::read_to_string(dir().join("model/tiny.toml")).unwrap();
    let wide = tiny.replace("n_tasks = 3 ", "n_tasks = 17 ");
    assert_ne!(wide, tiny);
    std::fs::write(tmp.join("model/tiny.toml"), wide).unwrap();
    std::fs::copy(dir().join("variants/paper.toml"), tmp.join("variants/paper.toml")).unwrap();
    let err = ResolvedConfig::resolve(&tmp, "speci", "tiny", "paper", Ablation::default()).unwrap_err().to_string();
    assert!(err.contains("embed_size") && err.contains("n_tasks (17) x skills_per_task (2)"), "{err}");
    std::fs::remove_dir_all(&tmp).ok();
}
