"""The per-worker training loop: plain PyTorch plus `ray.train` calls (DESIGN section 7).

Every rank trains on its fixed share of this epoch's clips (`talon.data.clips`), validates its share of the
validation clips, and the per-frame results are gathered so every rank computes and reports the same metrics.
With `loss.symmetric` (the pretraining's boxes) the pose metrics are taken up to the keypoint model's
symmetries, as the loss is (`talon.geometry.metrics`).
Rank 0 writes the checkpoint; every rank calls `ray.train.report` once per epoch (it is a barrier). Metrics
reach MLflow from the driver side (`MlflowReportCallback`), once per committed report, so an epoch redone
after a worker failure is never logged twice.
"""

from __future__ import annotations

import math
import os
import queue
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import numpy as np
import ray.train
import ray.train.torch
import torch
import torch.distributed as dist

from talon.config.schema import TalonConfig, from_yaml_text
from talon.data.clips import (
    Augment,
    ClipLoader,
    clip_dataset,
    epochs_of,
    eval_clips,
    pad_to_batches,
    partition,
    train_clips,
)
from talon.data.shards import keypoint_model, read_manifest
from talon.geometry.metrics import frame_metrics, summarize
from talon.geometry.symmetry import keypoint_symmetries, symmetry_rotations
from talon.model.checkpoint import TrainState, load_training_state, read_state, save_checkpoint
from talon.model.losses import LossTerms, talon_loss, token_weight
from talon.model.precision import autocast, describe, resolve_precision
from talon.model.talon import TalonModel, build_model
from talon.train.batch import batch_poses, dense_labels, to_tensors
from talon.train.optim import NonFiniteSteps, build_optimizer, build_scheduler
from talon.train.report_keys import RESOLVED_PRECISION_KEY
from talon.train.step import optimizer_step

PROGRESS_LINES = 10  # progress lines per training epoch (rank 0), besides the epoch's own line, ...
PROGRESS_EPOCH_S = 120.0  # ... in epochs expected to take longer than this
NONFINITE_LIMIT = 25  # skipped steps in a row that stop the run (`talon.train.optim.NonFiniteSteps`)
REPORTED = ("val/E_t_norm", "val/E_R_deg", "val/E_P", "val/E_P_speedplus", "val/ADD_0.1d", "val/failures")


def say(line: str) -> None:
    """One line of progress, once. In a Ray Train V2 worker `print` is patched to go to Train's logger and,
    because Ray wraps `sys.stdout`, also to the stream: every line reached the driver twice. The process's
    real stdout is what Ray streams to the driver, so write there."""
    print(line, file=sys.__stdout__, flush=True)


def _mean_across_ranks(values: dict[str, float], device: torch.device) -> dict[str, float]:
    keys = sorted(values)
    t = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=device)
    if dist.is_available() and dist.is_initialized():
        dist.all_reduce(t)
        t /= dist.get_world_size()
    return dict(zip(keys, t.tolist(), strict=True))


class Prefetched(Iterator):
    """`items` produced by a thread up to `depth` items ahead of the caller, from now on: a Ray Data stream's
    pipeline starts on its first `next`, and validation batches load while the model runs on the previous one
    (decoding and Arrow reads release the GIL). An exception raised while producing them is raised in the
    caller, in its place in the order."""

    def __init__(self, items: Iterator, depth: int = 2) -> None:
        self.queue: queue.Queue = queue.Queue(maxsize=depth)  # (item, None) or (None, the exception)
        threading.Thread(target=self._produce, args=(items,), daemon=True).start()

    def _produce(self, items: Iterator) -> None:
        try:
            for item in items:
                self.queue.put((item, None))
        except BaseException as err:  # re-raised in the caller's thread
            self.queue.put((None, err))
            return
        self.queue.put((None, StopIteration()))

    def __next__(self) -> Any:
        item, err = self.queue.get()
        if err is not None:
            self.queue.put((None, err))  # every later `next` raises it too
            raise err
        return item


def _gather(obj: Any) -> list[Any]:
    if dist.is_available() and dist.is_initialized():
        out: list[Any] = [None] * dist.get_world_size()
        dist.all_gather_object(out, obj)
        return out
    return [obj]


class Worker:
    """One rank's training state and the epoch it runs."""

    def __init__(self, config: dict[str, Any], started_at: float) -> None:
        self.started_at = started_at  # unix time this rank's Ray Train function began (`time/`)
        self.cfg: TalonConfig = from_yaml_text(config["config_yaml"], source="train_loop_config")
        torch.set_num_threads(int(config.get("torch_threads", 1)))  # the cores this worker owns (`TrainJob`)
        self.train_dir, self.val_dir = config["train_shards"], config["val_shards"]  # folders or URIs
        self.fault = config.get("fault") or {}
        self.stop_after = config.get("stop_after_epoch")
        ctx = ray.train.get_context()
        self.rank, self.world = ctx.get_world_rank(), ctx.get_world_size()
        self.device = ray.train.torch.get_device()
        self.precision = resolve_precision(self.cfg.optim.precision, self.device)
        if self.rank == 0:
            say(describe(self.cfg.optim.precision, self.device))
        manifest = read_manifest(self.train_dir)
        self.keypoints = keypoint_model(manifest)
        self.symmetries = (torch.from_numpy(keypoint_symmetries(self.keypoints.points)).to(self.device)
                           if self.cfg.loss.symmetric else None)  # (G, K): the loss's relabellings
        self.pose_symmetries = (symmetry_rotations(self.keypoints.points)
                                if self.cfg.loss.symmetric else None)  # (G, 3, 3): the val metrics' equivalent poses
        self.size = manifest["size"]
        checkpoint = ray.train.get_checkpoint()
        with checkpoint.as_directory() if checkpoint is not None else nullcontext() as folder:
            restored = read_state(Path(folder))[0] if folder else TrainState()
            # The first training stream's pipeline (its loader actors) starts now, in a thread, while the model
            # is built and restored: a second of a fit's start-up on 2 cores.
            self.stream, self.chunk_end = self._stream(restored.epoch + 1)
            torch.manual_seed(self.cfg.train.seed)  # same adapter/decoder init on every rank
            model = build_model(self.cfg.model, len(self.keypoints.names), seed=self.cfg.train.seed)
            self.model: TalonModel = model
            self.ddp = ray.train.torch.prepare_model(model) if self.world > 1 else model.to(self.device)
            self.optimizer = build_optimizer(model, self.cfg.optim)
            # Counted once: every epoch draws the same number of clips (`train_clips`), and validation the same.
            self.clips_per_epoch, self.val_clips = len(self._train_clips(0)), self._val_clips()
            self.val_loader = ClipLoader(self.val_dir)
            self.scheduler = build_scheduler(self.optimizer, self.cfg.optim,
                                             self.clips_per_epoch // self.cfg.train.batch_size)
            torch.manual_seed(self.cfg.train.seed + 1000 * (self.rank + 1))  # per-rank dropout streams, ...
            self.state = (load_training_state(Path(folder), model, self.optimizer, self.scheduler, self.rank)
                          if folder else restored)  # ... or the ones the checkpoint saved
        self.nonfinite = NonFiniteSteps(NONFINITE_LIMIT)
        self.first_step_at: float | None = None  # unix time the first step of this process ended (`time/`)
        self.report_s = math.nan  # seconds the last epoch's checkpoint and report took

    def _train_clips(self, epoch: int) -> list[dict]:
        d = self.cfg.data
        return partition(train_clips(self.train_dir, d.clip_len, d.train_strides, self.cfg.train.seed, epoch),
                         self.rank, self.world, self.cfg.train.batch_size)

    def _val_clips(self) -> list[dict]:
        clips = partition(eval_clips(self.val_dir, self.cfg.data.clip_len), self.rank, self.world)
        return pad_to_batches(clips, self.cfg.train.batch_size)

    def _stream(self, first_epoch: int) -> tuple[Iterator, int]:
        """Training batches of the next `train.epochs_per_stream` epochs from one Ray Data stream (its start-up
        is paid once per chunk, not per epoch; the chunk bounds the clip list in memory), fetched from now on
        in a thread (`Prefetched`). Returns the iterator and the first epoch after the chunk (no stream, and
        `first_epoch`, when the run has no epoch left)."""
        end = min(first_epoch + self.cfg.train.epochs_per_stream, self.cfg.optim.epochs)
        if end <= first_epoch:
            return iter(()), first_epoch
        epochs = range(first_epoch, end)
        d, t = self.cfg.data, self.cfg.train
        augment = Augment.of(d)
        clips = epochs_of({e: self._train_clips(e) for e in epochs})
        if d.source == "render":  # every clip a new sequence rendered at crop size (`talon.data.render_source`)
            # Imported here: the renderer's modules cost a shard-trained worker's start-up about 0.5 s
            # (`python -X importtime`, wall, on 2 cores at a load average near 8).
            from talon.data.render_source import render_config, render_dataset

            train = render_dataset(self.train_dir, clips, render_config(self.train_dir, t.seed), augment=augment,
                                   seed=t.seed, concurrency=t.loader_actors)
        else:
            train = clip_dataset(self.train_dir, clips, augment=augment, seed=t.seed, concurrency=t.loader_actors)
        batches = train.iter_batches(batch_size=t.batch_size, batch_format="numpy", prefetch_batches=t.prefetch_batches)
        return Prefetched(iter(batches), depth=1), end

    def _val_batches(self) -> Iterator[dict[str, np.ndarray]]:
        """This rank's validation clips in batches, unaugmented, read in this process by the `ClipLoader` that
        Ray Data's actors run for training. They are the same clips every epoch: a Ray Data stream would add
        an actor pool's start-up and a process to every fit, for no parallelism the `Prefetched` thread lacks."""
        b = self.cfg.train.batch_size
        for i in range(0, len(self.val_clips), b):
            yield self.val_loader.load(self.val_clips[i:i + b])

    def _maybe_fail(self, epoch: int, step: int) -> None:
        """Fault injection for tests: die once, mid-epoch, on the configured rank and epoch."""
        marker = self.fault.get("marker")
        if (marker and epoch == self.fault.get("epoch") and self.rank == self.fault.get("rank", 0) and step == 1
                and not Path(marker).exists()):
            Path(marker).touch()
            os._exit(1)

    def train_epoch(self, epoch: int, stream: Iterator) -> dict[str, float]:
        lam_tok = token_weight(epoch, self.cfg.optim.warmup_epochs, self.cfg.optim.epochs, self.cfg.loss.token)
        self.ddp.train()
        # Summed on the device in float64 (as Python floats would be), read once at the end: no sync per step.
        sums = torch.zeros(len(LossTerms.NAMES), dtype=torch.float64, device=self.device)
        waited, started, applied_steps = 0.0, time.perf_counter(), 0
        steps = self.clips_per_epoch // self.cfg.train.batch_size
        for step in range(1, steps + 1):
            before = time.perf_counter()
            batch = next(stream)
            waited += time.perf_counter() - before
            self._maybe_fail(epoch, step)
            terms, applied = optimizer_step(self.model, self.ddp, self.optimizer, batch, self.cfg, lam_tok,
                                            self.symmetries, self.precision, self.device)
            if self.first_step_at is None:
                self.first_step_at = time.time()
            self.nonfinite.record(applied, f"epoch {epoch}, step {step}", self.precision)
            if self.cfg.optim.lr_step == "step":
                self.scheduler.step()
            if applied:
                self.state.step += 1
                applied_steps += 1
                sums += terms.stacked()
            seconds = time.perf_counter() - started
            if (self.rank == 0 and step % max(1, steps // PROGRESS_LINES) == 0 and step < steps
                    and seconds * steps / step > PROGRESS_EPOCH_S):
                loss = sums[0].item() / applied_steps if applied_steps else math.nan  # NAMES[0]: the total
                say(f"epoch {epoch}: step {step}/{steps}, train/loss={loss:.4g}, {step - applied_steps} non-finite "
                    f"steps skipped, {seconds / step:.3f} s/step, {seconds * (steps - step) / step / 60:.1f} min left "
                    "in the epoch")
        elapsed = time.perf_counter() - started
        lr = self.optimizer.param_groups[0]["lr"]  # the last step's
        if self.cfg.optim.lr_step == "epoch":
            self.scheduler.step()
        # An epoch with every step skipped still reports every key (NaN), as Tune and the other ranks expect.
        means = {f"train/{k}": v / applied_steps if applied_steps else math.nan
                 for k, v in zip(LossTerms.NAMES, sums.tolist(), strict=True)}
        means["train/nonfinite_steps"] = float(steps - applied_steps)
        # Throughput of this rank (summed over ranks below) and the share of the epoch spent waiting for data.
        means.update({"train/clips_per_s": self.clips_per_epoch / elapsed, "train/data_wait_frac": waited / elapsed})
        means = _mean_across_ranks(means, self.device)
        means["train/clips_per_s"] *= self.world
        # Frames trained on by every rank since the run's start, at this epoch's end: each epoch has the same
        # steps, each step a batch of clips of `clip_len` frames per rank (skipped steps count: their frames
        # were seen). A resume with other workers, batch or T counts the earlier epochs at the new rate. The x axis
        # of the sweeps' learning curves (`talon.train.report`).
        frames_seen = (epoch + 1) * steps * self.cfg.train.batch_size * self.world * self.cfg.data.clip_len
        return {**means, "train/lambda_tok": lam_tok, "train/lr": lr, "train/frames_seen": float(frames_seen)}

    @torch.no_grad()
    def validate(self, epoch: int) -> dict[str, float]:
        n_batches = len(self.val_clips) // self.cfg.train.batch_size
        stream = Prefetched(self._val_batches())
        lam_tok = token_weight(epoch, self.cfg.optim.warmup_epochs, self.cfg.optim.epochs, self.cfg.loss.token)
        self.model.eval()
        frames: list[dict] = []
        sums: dict[str, float] = {}
        for _ in range(n_batches):
            batch = next(stream)
            clip, keypoints, visibility = to_tensors(batch, self.device)
            with autocast(self.precision, self.device):
                out = self.model(clip)
            # Padding clips and the overlap of a sequence's last window are not counted, in losses either.
            counted = torch.from_numpy(batch["counted"].copy()).to(self.device)
            owned = visibility & counted[..., None]
            dense = dense_labels(batch, self.device, self.cfg.loss.dense_frame)
            terms = talon_loss(out, keypoints, owned, self.cfg.loss, lam_tok, self.symmetries, dense, counted)
            for k, v in terms.as_dict().items():
                sums[k] = sums.get(k, 0.0) + v
            poses = batch_poses(out.keypoints.float().cpu().numpy(), out.confidence.float().cpu().numpy(), batch,
                                self.keypoints.points, self.size)
            for b, t in zip(*np.nonzero(batch["counted"]), strict=True):
                pose = poses[b][t]
                frames.append({"sequence": str(batch["sequence"][b, t]), "frame": int(batch["frame"][b, t]),
                               "q_gt": batch["q"][b, t], "t_gt": batch["t"][b, t], "q": pose.q, "t": pose.t,
                               "ok": pose.ok})
        totals = _gather((sums, n_batches))
        losses = {f"val/{k}": sum(s.get(k, 0.0) for s, _ in totals) / max(1, sum(n for _, n in totals))
                  for k in sums or totals[0][0]}
        rows = sorted((r for part in _gather(frames) for r in part), key=lambda r: (r["sequence"], r["frame"]))
        if not rows:
            return losses
        stack = {k: np.stack([r[k] for r in rows]) for k in ("q_gt", "t_gt", "q", "t", "ok")}
        per = frame_metrics(self.keypoints.points, stack["q_gt"], stack["t_gt"], stack["q"], stack["t"], stack["ok"],
                            self.pose_symmetries)
        s = summarize(per, stack["ok"], self.keypoints.diameter, stack["t_gt"][:, 2])
        metrics = {f"val/{k}": s[k] for k in ("E_t_norm", "E_R_deg", "E_P", "E_P_speedplus", "ADD_0.1d", "failures")}
        return {**losses, **metrics, "val/frames": len(rows)}

    def checkpoint_and_report(self, epoch: int, metrics: dict[str, float]) -> None:
        rng = _gather(rng_state())
        with tempfile.TemporaryDirectory() as tmp:
            checkpoint = None
            if self.rank == 0:
                folder = save_checkpoint(Path(tmp) / "checkpoint", self.model, self.optimizer, self.scheduler,
                                         self.state, self.cfg, self.keypoints, rng)
                checkpoint = ray.train.Checkpoint.from_directory(str(folder))
            # The precision `auto` resolved to on the workers' hardware travels as a string; the driver logs it
            # as the MLflow param `RESOLVED_PRECISION_KEY`.
            ray.train.report({**metrics, RESOLVED_PRECISION_KEY: self.precision}, checkpoint=checkpoint,
                             checkpoint_dir_name=f"epoch_{epoch:04d}")

    def run(self) -> None:
        train_stream, chunk_end = self.stream, self.chunk_end
        for epoch in range(self.state.epoch + 1, self.cfg.optim.epochs):
            if epoch == chunk_end:
                train_stream, chunk_end = self._stream(epoch)
            started = time.perf_counter()
            metrics = {"epoch": epoch, **self.train_epoch(epoch, train_stream)}
            trained = time.perf_counter()
            metrics.update(self.validate(epoch))
            # Where the epoch's time went (the previous epoch's report: this one's is not over yet), and when this
            # process's function began and its first step ended (start-up: `benchmarks/train_step.py`).
            metrics.update({"time/train_s": trained - started, "time/val_s": time.perf_counter() - trained,
                            "time/report_s": self.report_s, "time/worker_start_at": self.started_at,
                            "time/first_step_at": self.first_step_at})
            metrics["val/best_loss_hm"] = early_stopping(self.state, metrics.get("val/loss_hm", math.inf),
                                                         self.cfg.train.patience)
            self.state.epoch = epoch
            self.state.history.append({k: float(v) for k, v in metrics.items()})
            if self.rank == 0:
                say(f"epoch {epoch}: " + ", ".join(f"{k}={v:.4g}" for k, v in metrics.items()
                                                     if k in (*REPORTED, "train/loss", "val/loss_hm")))
            reporting = time.perf_counter()
            self.checkpoint_and_report(epoch, metrics)
            self.report_s = time.perf_counter() - reporting
            if self.state.stopped_early or (self.stop_after is not None and epoch >= self.stop_after):
                break


def early_stopping(state: TrainState, loss: float, patience: int) -> float:
    """Patience on the epoch's validation heatmap loss `loss` (identical on every rank, so every rank stops at
    the same epoch): `state`'s best loss and count of epochs without improvement updated in place, and
    `state.stopped_early` once `patience` epochs in a row did not improve on the best. Returns the best loss."""
    if loss < state.best_val_loss_hm:
        state.best_val_loss_hm, state.bad_epochs = loss, 0
    else:
        state.bad_epochs += 1
    state.stopped_early = state.bad_epochs >= patience
    return state.best_val_loss_hm


def rng_state() -> dict[str, torch.Tensor]:
    """This process's torch RNG streams (dropout draws from the CUDA one on a GPU)."""
    state = {"cpu": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state()
    return state

