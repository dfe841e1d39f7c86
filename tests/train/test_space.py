"""Search-space files: the shipped ones load, and every kind of mistake names the file and the key."""

from pathlib import Path

import pytest

from talon.config.schema import load_config
from talon.config.settings import ConfigError, flatten
from talon.train.space import ROW_KEY, load_space
from talon.train.tune import trial_count

SPACES = Path(__file__).resolve().parents[2] / "search_spaces"


@pytest.mark.parametrize("path", sorted(SPACES.glob("*.yaml")), ids=lambda p: p.stem)
def test_shipped_spaces_load(path):
    space = load_space(path)
    assert space.name == path.stem and trial_count(space) >= 2


def test_paper_ablation_has_the_eight_rows_of_the_table():
    space = load_space(SPACES / "paper_ablation.yaml")
    assert trial_count(space) == 8
    rows = {(r["model.adapter.placement"], r.get("model.adapter.depth", 8), r["loss.token.enabled"], r["data.crop"])
            for r in space.configs}
    assert ("none", 8, False, "bbox") in rows and ("post_mhsa", 8, True, "bbox") in rows
    assert ("pre_mhsa", 8, True, "full") in rows and len(rows) == 8
    assert space.trial_overrides({ROW_KEY: 1})["model.adapter.depth"] == 8


def test_cpu_ablation_holds_the_cpu_rows_on_the_stand_in():
    space = load_space(SPACES / "cpu_ablation.yaml")
    assert space.base == "tiny_cpu" and space.scheduler.type == "fifo"
    # every row but the random one keeps the preset's weights (the stand-in)
    rows = {(r["model.adapter.placement"], r["loss.token.enabled"], r.get("model.backbone.trainable", False),
             r.get("model.backbone.weights", "preset")) for r in space.configs}
    assert rows == {("none", False, False, "preset"), ("pre_mhsa", False, False, "preset"),
                    ("post_mhsa", True, False, "preset"), ("pre_mhsa", True, False, "preset"),
                    ("none", False, True, "preset"), ("none", False, False, None)}


def test_fidelity_space_flips_each_fidelity_switch_alone_against_the_cpu_talon_row():
    space = load_space(SPACES / "fidelity.yaml")
    ablation = load_space(SPACES / "cpu_ablation.yaml")
    assert space.base == ablation.base == "tiny_cpu" and space.overrides == ablation.overrides
    assert space.dataset == ablation.dataset and space.scheduler.type == "fifo"
    # The other reading of each switch, as the README's fidelity table names it.
    others = [{"loss.smooth_on": "prediction"}, {"model.decoder.gamma_init": -6.9068}, {"optim.lr_step": "epoch"},
              {"optim.decay": "all"}, {"loss.token.detach_prototype": True}, {"loss.token.source": "mean"}]
    assert list(space.configs) == [{}, *others]
    reference = flatten(load_config("tiny_cpu", space.overrides))
    assert reference["model.adapter.placement"] == "pre_mhsa" and reference["loss.token.enabled"] is True
    for row in others:
        flipped = flatten(load_config("tiny_cpu", {**space.overrides, **row}))
        assert {k for k in reference if reference[k] != flipped[k]} == set(row)


def test_trial_overrides_layer_rows_and_samples(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("base: tiny_cpu\noverrides: {optim.epochs: 2, model.adapter.depth: 1}\n"
                 "param_space:\n  model.adapter.depth: {grid: [1, 2]}\n  loss.token.sigma: {uniform: [0.2, 0.5]}\n"
                 "configs:\n  - {data.crop: full}\n  - {data.crop: bbox}\n")
    space = load_space(f)
    assert trial_count(space) == 4
    assert space.trial_overrides({ROW_KEY: 0, "model.adapter.depth": 2}) == {
        "optim.epochs": 2, "model.adapter.depth": 2, "data.crop": "full"}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("base: tiny_cpu\nparam_space:\n  model.adapter.dpth: {grid: [1, 2]}\n",
         r"s\.yaml: param_space/configs key 'model\.adapter\.dpth': .*unknown key"),
        ("base: tiny_cpu\nparam_space:\n  model.adapter.depth: {gaussian: [1, 2]}\n",
         r"s\.yaml: param_space\.model\.adapter\.depth: unknown distribution 'gaussian'"),
        ("base: tiny_cpu\nparam_space:\n  model.adapter.depth: {grid: [two]}\n",
         r"s\.yaml: param_space/configs key 'model\.adapter\.depth': .*expected an integer"),
        ("base: tiny_cpu\nparam_space:\n  loss.token.tau: {uniform: [0.3, 0.1]}\n",
         r"s\.yaml: param_space\.loss\.token\.tau\.uniform: expected \[low, high\]"),
        ("base: tiny_cpu\nscheduler: {type: asha, max_t: ten}\n", r"s\.yaml: scheduler\.max_t: expected an integer"),
        ("base: tiny_cpu\nresources: {gpu: 1}\n", r"s\.yaml: unknown key 'resources\.gpu'"),
        ("base: tiny_cpu\nconfigs:\n  - {data.crop: tight}\n", r"s\.yaml: configs\[0\]: .*data\.crop: 'tight'"),
        ("base: tiny_cpu\nmetrc: val/E_P\n", r"s\.yaml: unknown key 'metrc' \(known: \[.*'metric'"),
        ("param_space: {}\n", r"s\.yaml: missing key 'base'"),
        ("base: tiny_cpu\nmode: maximum\n", r"s\.yaml: mode: 'maximum' is not one of 'min' or 'max'"),
        ("base: tiny_cpu\nscheduler: {reduction_factor: 1}\n",
         r"s\.yaml: scheduler\.reduction_factor: input should be greater than or equal to 2, got int 1"),
        ("base: tiny_cpu\nscheduler: {type: pbt}\n", r"s\.yaml: scheduler\.type: 'pbt' is not one of"),
        ("base: tiny_cpu\nresources: {cpus_per_worker: 0}\n", r"s\.yaml: resources\.cpus_per_worker: .*greater than 0"),
        ("base: tiny_cpu\ndataset: {synthetic: huge}\n", r"s\.yaml: dataset\.synthetic: 'huge' is not one of"),
        ("base: tiny_cpu\nmetric: loss\n", r"s\.yaml: metric: string should match pattern"),
        ("base: tiny_cpu\nnum_samples: 0\n", r"s\.yaml: num_samples: input should be greater than or equal to 1"),
    ],
)
def test_mistakes_name_the_file_and_the_key(tmp_path, text, message):
    f = tmp_path / "s.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_space(f)
