import pytest

from talon.config.schema import TalonConfig, dump_yaml, from_yaml_text, load_config
from talon.config.settings import ConfigError, flatten, parse_overrides


def test_defaults_are_the_papers_values():
    cfg = TalonConfig()
    assert cfg.model.adapter.placement == "pre_mhsa" and cfg.model.adapter.depth == 8
    assert cfg.model.adapter.alpha_init == 1e-3 and cfg.model.adapter.bottleneck == 128
    assert (cfg.loss.token.sigma, cfg.loss.token.tau, cfg.loss.token.w_div) == (0.35, 0.1, 0.05)
    assert (cfg.loss.hm_weight, cfg.loss.smooth_weight, cfg.loss.hm_sharpen) == (1.0, 0.3, 1.5)
    assert (cfg.optim.lr, cfg.optim.warmup_epochs, cfg.optim.epochs) == (3e-4, 5, 150)
    assert (cfg.data.image_size, cfg.data.clip_len, cfg.data.train_strides) == (512, 8, (4, 8, 12, 16))
    assert cfg.train.patience == 15 and cfg.train.batch_size == 4


def test_presets_and_overrides_merge_in_order():
    cfg = load_config("vits16_paper", ["model.adapter.depth=4", "loss.token.enabled=false"])
    assert cfg.model.backbone.embed_dim == 384 and cfg.model.backbone.num_heads == 6
    assert cfg.model.adapter.depth == 4 and cfg.loss.token.enabled is False
    assert load_config(None, ["optim.lr=1e-3"]).optim.lr == 1e-3  # YAML reads 1e-3 as a string
    tiny = load_config("tiny_cpu", {"optim.lr": 1})
    assert tiny.optim.lr == 1.0 and isinstance(tiny.optim.lr, float)
    assert tiny.data.train_strides == (1, 2, 3)


def test_unknown_key_names_the_dotted_key_and_the_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("model:\n  adapter:\n    depht: 4\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml.*'model\.adapter\.depht'"):
        load_config(str(bad))


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ({"model.adapter.depth": "four"}, r"model\.adapter\.depth: expected an integer"),
        ({"model.adapter.placement": "middle"}, r"model\.adapter\.placement: 'middle' is not one of"),
        ({"data.train_strides": 4}, r"data\.train_strides: expected a list"),
        ({"optim.lr": True}, r"optim\.lr: expected a number"),
        ({"optim.lr": "fast"}, r"optim\.lr: expected a number, got str .fast."),
        ({"data.image_size": 500}, r"data\.image_size: 500 is not a multiple of 16"),
    ],
)
def test_wrong_types_and_ranges_fail_loudly(override, message):
    with pytest.raises(ConfigError, match=message):
        load_config(None, override)


def test_override_parsing_and_flattening_round_trip():
    assert parse_overrides(["a.b=3", "c=[1, 2]", "d=null"]) == {"a.b": 3, "c": [1, 2], "d": None}
    with pytest.raises(ConfigError, match="expected key.sub=value"):
        parse_overrides(["nonsense"])
    cfg = load_config("tiny_cpu")
    flat = flatten(cfg)
    assert flat["model.adapter.depth"] == 4 and flat["loss.token.sigma"] == 0.35
    assert from_yaml_text(dump_yaml(cfg), "roundtrip") == cfg


def test_missing_preset_lists_the_known_ones():
    with pytest.raises(ConfigError, match="tiny_cpu"):
        load_config("no_such_preset")


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ({"data.image_size": 0}, r"data\.image_size: input should be greater than or equal to 1, got int 0"),
        ({"loss.token.tau": -1}, r"loss\.token\.tau: input should be greater than 0, got int -1"),
        ({"loss.token.sigma": 0.0}, r"loss\.token\.sigma: input should be greater than 0"),
        ({"model.backbone.embed_dim": -64}, r"model\.backbone\.embed_dim: input should be greater than or equal to 1"),
        ({"model.backbone.num_heads": 5}, r"model\.backbone\.embed_dim: 768 must split into 5 heads"),
        ({"model.adapter.dropout": 1.0}, r"model\.adapter\.dropout: input should be less than 1"),
        ({"model.adapter.dropout": -0.1}, r"model\.adapter\.dropout: input should be greater than or equal to 0"),
        ({"data.train_strides": [2, 0]}, r"data\.train_strides\.1: input should be greater than or equal to 1"),
        ({"data.train_strides": []}, r"data\.train_strides: tuple should have at least 1 item"),
        ({"model.adapter.depth": 13}, r"model\.adapter\.depth: 13 adapters do not fit in 12 backbone blocks"),
        ({"optim.warmup_epochs": 150}, r"optim\.warmup_epochs: 150 must be below epochs \(150\)"),
        ({"model.decoder.temporal_kernel": 2}, r"model\.decoder\.temporal_kernel: must be odd .*, got int 2"),
        ({"optim.lr": float("inf")}, r"optim\.lr: input should be a finite number"),
        ({"optim.grad_clip": 0}, r"optim\.grad_clip: input should be greater than 0"),
        ({"data.rotate_deg": 200}, r"data\.rotate_deg: input should be less than or equal to 180, got int 200"),
        ({"model.adapter": 3}, r"model\.adapter: expected a mapping, got int 3"),
    ],
)
def test_out_of_range_settings_name_the_dotted_key_and_the_source(override, message):
    with pytest.raises(ConfigError, match="^<overrides>: " + message):
        load_config(None, override)


def test_a_bad_value_in_a_preset_names_the_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("loss:\n  token:\n    tau: -1\n")
    with pytest.raises(ConfigError, match=r"^.*bad\.yaml: loss\.token\.tau: input should be greater than 0"):
        load_config(str(bad))


def test_settings_are_frozen_and_hashable():
    cfg = load_config("tiny_cpu")
    with pytest.raises(ValueError, match="frozen"):
        cfg.optim.lr = 1.0
    assert hash(cfg) == hash(load_config("tiny_cpu")) and isinstance(cfg.data.train_strides, tuple)
