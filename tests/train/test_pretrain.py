"""`talon pretrain` and the shipped stand-in backbone: real Ray Train, a real MLflow store, the strict loader."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
import torch
from mlflow.tracking import MlflowClient

from talon.cli.main import main
from talon.config.schema import from_yaml_text, load_config
from talon.model.backbone import build_backbone
from talon.model.weights import BUILTIN_DIR, load_backbone_weights, resolve_weights
from talon.train.pretrain import SMOKE_OVERRIDES


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_smoke_pretraining_writes_a_strictly_loadable_backbone_that_moved_from_its_init(ray_head, tmp_path) -> None:
    # With the dense objective of object coordinates on top of the box corners: its data is rendered with dense
    # labels of that kind and with crafts that show their frame, to match, and the loop turns each batch's
    # camera-frame offsets into the craft's frame.
    out = tmp_path / "standin-smoke.pth"
    objective = ["model.dense_head=true", "loss.dense_frame=body", "loss.dense_kind=coords"]
    assert main(["pretrain", "--smoke-test", "--workdir", str(tmp_path / "work"), "--out", str(out), *objective]) == 0
    cfg = load_config("pretrain_cpu", [*SMOKE_OVERRIDES, *objective])
    loaded = build_backbone(cfg.model.backbone)
    load_backbone_weights(loaded, out, cfg.model.backbone)  # strict: raises on any missing or extra key
    init = build_backbone(cfg.model.backbone, seed=cfg.train.seed).state_dict()  # the worker's initialisation
    moved = [k for k, v in loaded.state_dict().items() if not torch.equal(v, init[k])]
    assert {f"blocks.{i}.attn.qkv.weight" for i in range(2)} | {"patch_embed.proj.weight"} <= set(moved)
    recipe = json.loads(out.with_suffix(".json").read_text())
    assert recipe["sha256"] == _sha256(out) and recipe["epochs"] == 2 and recipe["steps"] > 0
    client = MlflowClient(recipe["mlflow"]["tracking_uri"])
    logged = {a.path for a in client.list_artifacts(recipe["mlflow"]["run_id"], "backbone")}
    assert logged == {"backbone/standin-smoke.pth", "backbone/standin-smoke.json"}
    run = client.get_run(recipe["mlflow"]["run_id"]).data
    assert "optim.precision_resolved" in run.params
    assert run.metrics["train/loss_dense"] > 0 and run.metrics["val/loss_dense"] > 0
    assert recipe["data"]["dense"] and recipe["data"]["synth"]["dense"] and recipe["best"]["val/loss_dense"] > 0
    assert recipe["data"]["frame_cues"] and recipe["data"]["synth"]["frame_cues"]
    assert recipe["data"]["dense_kind"] == recipe["data"]["synth"]["dense_kind"] == "coords"
    assert (tmp_path / "work" / "data" / "random-craft-seed1000-12x2-128px-dense-coords-framed").is_dir()
    assert recipe["regenerate"].startswith(f"talon pretrain --out {out} --sequences 12 ")
    assert recipe["regenerate"].endswith("model.dense_head=true loss.dense_frame=body loss.dense_kind=coords")


@pytest.mark.parametrize("name", ["standin", "standin-body2"])
def test_each_shipped_stand_in_matches_its_checksum_and_recipe(name: str) -> None:
    shipped = BUILTIN_DIR / f"{name}.pth"
    recipe = json.loads(shipped.with_suffix(".json").read_text())
    assert recipe["file"] == shipped.name and recipe["sha256"] == _sha256(shipped)
    assert shipped.stat().st_size <= 10 * 2**20
    cfg = load_config(recipe["preset"], recipe["overrides"])
    # the recorded config reads back (settings added since take their defaults) as the preset and overrides give
    assert from_yaml_text(recipe["config_yaml"], shipped.with_suffix(".json").name) == cfg
    assert recipe["data"]["synth"]["craft"] == "random" and recipe["steps"] > 0
    # regenerable here: the line writes this file, and the weights it starts from are shipped too
    assert f"--out talon/backbones/{shipped.name}" in recipe["regenerate"] or name == "standin"
    start = cfg.model.backbone.weights
    assert start is None or resolve_weights(start).parent == BUILTIN_DIR
    load_backbone_weights(build_backbone(cfg.model.backbone), shipped, cfg.model.backbone)  # strict


def test_the_cpu_presets_freeze_the_body_frame_stand_in() -> None:
    tiny = load_config("tiny_cpu")
    assert tiny.model.backbone.weights == "builtin:standin-body2" and not tiny.model.backbone.trainable
    recipe = json.loads((BUILTIN_DIR / "standin-body2.json").read_text())
    cfg = load_config(recipe["preset"], recipe["overrides"])
    arch = ("embed_dim", "depth", "num_heads", "patch_size", "mlp_ratio", "n_storage_tokens")
    assert all(getattr(tiny.model.backbone, a) == getattr(cfg.model.backbone, a) for a in arch)
    load_backbone_weights(build_backbone(tiny.model.backbone), "builtin:standin-body2", tiny.model.backbone)
