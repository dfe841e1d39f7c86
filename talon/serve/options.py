"""Settings of the pose service: the application builder's `args` (Serve config YAML) and `talon serve` flags."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from talon.inference import BACKENDS, MODEL_HELP


class ServeOptions(BaseModel):
    """Where the model comes from, request limits, batching and capacity. Unknown keys are rejected."""

    model_config = ConfigDict(extra="forbid")

    # Required here, so that a Serve config or RayService without a model is an error; `talon serve` alone
    # defaults to the shipped model (talon.serve.cli).
    model: str = Field(description=MODEL_HELP)
    backend: Literal[BACKENDS] = Field(
        default="torch", description="torch: the checkpoint; onnx / onnx-int8: its export (`talon export`), found "
        "as the training run's `onnx` artifact for a registry URI")
    tracking_uri: str | None = Field(default=None, description="MLflow tracking URI (default MLFLOW_TRACKING_URI)")
    backbone_weights: str | None = Field(default=None, description="override the checkpoint's "
                                         "model.backbone.weights (the checksum must still match)")
    cache_dir: str | None = Field(default=None, description="download cache (default ~/.cache/talon/models)")
    max_frames: int = Field(default=64, ge=1, description="frames per request")
    max_payload_mb: float = Field(default=50.0, gt=0, description="request body limit in MB (10^6 bytes)")
    max_batch_clips: int = Field(default=16, ge=1, description="model windows of T frames per forward pass, "
                                 "across concurrent requests and streams")
    max_ongoing_requests: int = Field(default=16, ge=1, description="concurrent requests per replica")
    replicas: int = Field(default=1, ge=1)
    cpus_per_replica: float = Field(default=1.0, gt=0)
    gpus_per_replica: float = Field(default=0.0, ge=0, description="GPUs per replica (Ray's num_gpus); above 0 the "
                                    "model and its inputs live on the replica's CUDA device, bf16 where native")
    torch_threads: int | None = Field(default=None, ge=1, description="default: cpus_per_replica, at least 1")
    health_check_period_s: float = Field(default=10.0, gt=0)
    stream_max_frame_mb: float = Field(default=5.0, gt=0, description="bytes per stream frame, in MB (10^6)")
    stream_max_frames: int = Field(default=100_000, ge=1, description="frames per stream session")
    stream_idle_s: float = Field(default=30.0, gt=0, description="a stream with no message for this long is "
                                 "closed")
    stream_max_sessions: int = Field(default=8, ge=1, description="stream sessions per replica")

    @model_validator(mode="after")
    def _capacity(self) -> ServeOptions:
        if self.max_ongoing_requests < self.max_batch_clips:
            raise ValueError(f"max_ongoing_requests ({self.max_ongoing_requests}) must be at least max_batch_clips "
                             f"({self.max_batch_clips}), or a replica can never fill a batch")
        return self

    @property
    def threads(self) -> int:
        return self.torch_threads or max(1, int(self.cpus_per_replica))
