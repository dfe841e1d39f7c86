"""Checkpoint folders: one format for resume, evaluation and Serve (DESIGN section 7).

    model.pt        trainable weights only (adapters + decoder); the frozen backbone is named in state.json
    optimizer.pt    optimizer and LR-scheduler state
    rng.pt          every rank's torch RNG state (dropout), so a resumed run draws what it would have drawn
    state.json      epoch, step, early-stopping state, metric history, backbone weights file and checksum
    config.yaml     the resolved config
    keypoints.json  the 3D keypoint model the heads were trained for (pose recovery needs it; a different
                    one at evaluation time is an error)
    tracking.json   the MLflow run that trained it (`tracking_uri`, `run_id`), written by the driver into the
                    checkpoints it logs, so an evaluation of the folder links back to its training run

A folder is written under a temporary name and renamed, so a crash never leaves a half checkpoint.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from talon.cli.errors import InputError
from talon.config.schema import TalonConfig, dump_yaml, from_yaml_text
from talon.config.settings import merge
from talon.data.formats.base import KeypointModel
from talon.model.talon import TalonModel, build_model
from talon.storage.files import atomic_write_json, atomic_write_text, staged_dir

TRACKING_FILE = "tracking.json"


class CheckpointError(InputError):
    """A checkpoint folder that is missing files or does not fit the model asked for."""


@dataclass
class TrainState:
    """What a resumed run needs besides weights: where it stopped and the early-stopping bookkeeping."""

    epoch: int = -1  # last finished epoch
    step: int = 0
    best_val_loss_hm: float = float("inf")
    bad_epochs: int = 0
    stopped_early: bool = False
    history: list[dict[str, float]] = field(default_factory=list)


def save_checkpoint(folder: Path, model: TalonModel, optimizer: torch.optim.Optimizer,
                    scheduler: torch.optim.lr_scheduler.LRScheduler, state: TrainState, cfg: TalonConfig,
                    keypoints: KeypointModel, rng_states: list[dict[str, torch.Tensor]]) -> Path:
    """Write a complete checkpoint folder at `folder` (atomically)."""
    with staged_dir(folder) as tmp:
        torch.save(model.trainable_state_dict(), tmp / "model.pt")
        torch.save({"optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict()}, tmp / "optimizer.pt")
        torch.save({"ranks": rng_states}, tmp / "rng.pt")
        atomic_write_json(tmp / "state.json", {**state.__dict__, "backbone": model.backbone_identity()})
        atomic_write_text(tmp / "config.yaml", dump_yaml(cfg))
        atomic_write_json(tmp / "keypoints.json", keypoints.to_json())
    return Path(folder)


def _require(folder: Path, name: str) -> Path:
    path = Path(folder) / name
    if not path.is_file():
        raise CheckpointError(f"{folder}: not a TALON checkpoint ({name} missing)")
    return path


def read_config(folder: Path, overrides: dict[str, Any] | None = None) -> TalonConfig:
    path = _require(folder, "config.yaml")
    cfg = from_yaml_text(path.read_text(), source=str(path))
    return merge(cfg, overrides or {}, source="<checkpoint overrides>")


def read_keypoints(folder: Path) -> KeypointModel:
    return KeypointModel.from_json(_require(folder, "keypoints.json"))


def write_tracking(folder: Path, tracking_uri: str, run_id: str) -> None:
    """Record in `folder` the MLflow run that trained it (`tracking.json`)."""
    atomic_write_json(Path(folder) / TRACKING_FILE, {"tracking_uri": tracking_uri, "run_id": run_id})


def read_tracking(folder: Path) -> dict | None:
    """`{tracking_uri, run_id}` of the training run, or None for a folder no driver logged."""
    path = Path(folder) / TRACKING_FILE
    return json.loads(path.read_text()) if path.is_file() else None


def read_state(folder: Path) -> tuple[TrainState, dict]:
    data = json.loads(_require(folder, "state.json").read_text())
    backbone = data.pop("backbone")
    return TrainState(**data), backbone


def load_model(folder: Path, overrides: dict[str, Any] | None = None, device: str | torch.device = "cpu"
               ) -> tuple[TalonModel, TalonConfig, KeypointModel]:
    """The trained model of a checkpoint folder, in eval mode, with its config and keypoint model.

    `overrides` (dotted keys) may point `model.backbone.weights` elsewhere; the backbone checksum recorded at
    training time must then still match, so a different backbone cannot be paired with trained heads."""
    cfg = read_config(folder, overrides)
    keypoints = read_keypoints(folder)
    _, backbone = read_state(folder)
    model = build_model(cfg.model, len(keypoints.names), seed=backbone.get("random_seed") or 0)
    identity = model.backbone_identity()
    if backbone.get("sha256") != identity.get("sha256"):
        raise CheckpointError(f"{folder}: backbone {identity} differs from the one trained with {backbone}")
    weights = _require(folder, "model.pt")
    model.load_trainable_state_dict(torch.load(weights, map_location="cpu", weights_only=True), str(weights))
    return model.to(device).eval(), cfg, keypoints


def load_training_state(folder: Path, model: TalonModel, optimizer: torch.optim.Optimizer,
                        scheduler: torch.optim.lr_scheduler.LRScheduler, rank: int) -> TrainState:
    """Restore weights, optimizer, scheduler and this rank's RNG from `folder`; returns the train state."""
    weights = _require(folder, "model.pt")
    model.load_trainable_state_dict(torch.load(weights, map_location="cpu", weights_only=True), str(weights))
    opt = torch.load(_require(folder, "optimizer.pt"), map_location="cpu", weights_only=True)
    optimizer.load_state_dict(opt["optimizer"])
    scheduler.load_state_dict(opt["scheduler"])
    ranks = torch.load(_require(folder, "rng.pt"), weights_only=True)["ranks"]
    if rank < len(ranks):
        torch.set_rng_state(ranks[rank]["cpu"])
        if "cuda" in ranks[rank] and torch.cuda.is_available():
            torch.cuda.set_rng_state(ranks[rank]["cuda"])
    state, _ = read_state(folder)
    return state

