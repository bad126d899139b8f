import dataclasses

import pytest

from speci_ref.config import ConfigError, SIZES, VARIANTS, POLICIES, resolve, CONFIGS_DIR


@pytest.mark.parametrize("size", SIZES)
@pytest.mark.parametrize("variant", VARIANTS)
def test_every_preset_resolves(size, variant):
    cfg = resolve("speci", size, variant)
    assert cfg.size.size == size and cfg.variant == variant
    assert cfg.size.num_heads * cfg.size.head_output_size == cfg.size.embed_size


def test_variants_differ_as_spec_section_7_says():
    p, o = resolve("speci", "paper", "paper"), resolve("speci", "paper", "official")
    assert (p.switches.ma_rank, o.switches.ma_rank) == (64, 16)
    assert (p.switches.prompt_task_count, o.switches.prompt_task_count) == ("actual", "hardcoded")
    assert (p.switches.ma_form, o.switches.ma_form) == ("cp", "tucker")
    assert (p.switches.prompt_mask, o.switches.prompt_mask) == ("aligned", "misaligned")
    assert (p.switches.ortho_mu, o.switches.ortho_mu) == (0.0, 0.1)
    assert (p.switches.ma_on_mlp, o.switches.ma_on_mlp) == (False, True)
    assert p.pool_size == 100


def _copy_configs(tmp_path):
    for sub in ("model", "variants"):
        (tmp_path / sub).mkdir()
        for f in (CONFIGS_DIR / sub).glob("*.toml"):
            (tmp_path / sub / f.name).write_text(f.read_text())
    return tmp_path


def test_unknown_field_is_named(tmp_path):
    root = _copy_configs(tmp_path)
    p = root / "model" / "tiny.toml"
    p.write_text(p.read_text() + "\nembed_sise = 3\n")
    with pytest.raises(ConfigError, match=r"tiny\.toml.*embed_sise"):
        resolve("speci", "tiny", "paper", configs_dir=root)


def test_bad_values_name_file_and_field(tmp_path):
    root = _copy_configs(tmp_path)
    p = root / "variants" / "paper.toml"
    p.write_text(p.read_text().replace('ma_form = "cp"', 'ma_form = "tensor_train"'))
    with pytest.raises(ConfigError, match=r"paper\.toml.*switches\.ma_form.*cp, tucker"):
        resolve("speci", "tiny", "paper", configs_dir=root)
    p = root / "model" / "tiny.toml"
    p.write_text(p.read_text().replace("head_output_size = 16", "head_output_size = 15"))
    with pytest.raises(ConfigError, match=r"tiny\.toml.*head_output_size.*must equal embed_size"):
        resolve("speci", "tiny", "official", configs_dir=root)


def test_wrong_type_and_missing_file(tmp_path):
    root = _copy_configs(tmp_path)
    p = root / "model" / "tiny.toml"
    p.write_text(p.read_text().replace("num_layers = 1", 'num_layers = "one"'))
    with pytest.raises(ConfigError, match=r"num_layers.*expected int"):
        resolve("speci", "tiny", "paper", configs_dir=root)
    with pytest.raises(ConfigError, match="unknown size `huge`"):
        resolve("speci", "huge", "paper")
    (root / "variants" / "official.toml").unlink()
    with pytest.raises(ConfigError, match="official.toml: cannot read"):
        resolve("speci", "quick", "official", configs_dir=root)


def test_pretrained_is_refused_with_reason():
    cfg = resolve("speci", "tiny", "paper")
    with pytest.raises(ConfigError, match="pretrained.*offline"):
        cfg.with_switches(pretrained=True)


def test_a_pooled_prefix_needs_the_aligned_mask():
    cfg = resolve("speci", "tiny", "official")
    with pytest.raises(ConfigError, match="switches.prefix.*aligned"):
        cfg.with_switches(prefix="pooled")
    assert cfg.with_switches(prefix="pooled", prompt_mask="aligned").switches.prefix == "pooled"


def test_round_trip_json():
    for policy in POLICIES:
        cfg = resolve(policy, "quick", "official")
        again = type(cfg).from_dict(cfg.to_dict())
        assert again == cfg and dataclasses.asdict(again) == cfg.to_dict()
