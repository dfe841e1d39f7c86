"""Every TALON setting as one tree of frozen pydantic models, with the paper's values as defaults.

Merge order (DESIGN section 4): defaults <- preset YAML <- search-space sample <- command-line overrides
(`key.sub=value`). Validation is pydantic's: strict types, `Field` bounds, `Literal` choices and cross-field
rules in model validators; `talon.config.settings` merges the layers and names each bad dotted key and its source in
one `ConfigError`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BeforeValidator, Field, model_validator

from talon.config.settings import (
    ConfigError,
    Count,
    Fraction,
    NonNegative,
    Number,
    OddCount,
    Positive,
    Settings,
    load_yaml,
    merge,
    parse_overrides,
    to_dict,
    yaml_number,
)

PRESET_DIR = Path(__file__).parent / "presets"
BUILTIN_DIR = Path(__file__).parents[1] / "backbones"  # stand-in backbones made by `talon pretrain` (`builtin:NAME`)


class BackboneConfig(Settings):
    """Frozen DINOv3 ViT. Defaults: ViT-B/16 (D=768, 12 heads, 12 blocks). `weights=None` builds a randomly
    initialised backbone (tests), otherwise a local official `.pth`, a Hugging Face folder, or `builtin:NAME`
    (a stand-in shipped in `talon/backbones/`). `trainable=True` is the full fine-tune baseline: every backbone
    weight gets a gradient (the paper argues against it: catastrophic forgetting on scarce data)."""

    name: str = "vitb16"
    embed_dim: Count = 768
    depth: Count = 12
    num_heads: Count = 12
    mlp_ratio: Positive = 4.0
    patch_size: Count = 16
    n_storage_tokens: Annotated[int, Field(ge=0)] = 4
    rope_base: Positive = 100.0
    layerscale_init: NonNegative = 1e-5
    layernorm_eps: Positive = 1e-5
    weights: str | None = None
    trainable: bool = False

    @model_validator(mode="after")
    def _heads(self) -> BackboneConfig:
        if self.embed_dim % self.num_heads or (self.embed_dim // self.num_heads) % 4:
            raise ValueError(f"embed_dim: {self.embed_dim} must split into {self.num_heads} heads of a multiple of "
                             "4 channels (num_heads divides embed_dim; RoPE needs 4 channels per pair of axes)")
        return self


class AdapterConfig(Settings):
    """Spatiotemporal adapter (paper eq. 2-3) in the last `depth` blocks (1 to the backbone's depth);
    `placement='none'` is the frozen baseline."""

    placement: Literal["pre_mhsa", "post_mhsa", "none"] = "pre_mhsa"
    depth: Count = 8
    bottleneck: Count = 128
    dropout: Fraction = 0.1
    alpha_init: Number = 1e-3
    temporal_kernel: OddCount = 3


class DecoderConfig(Settings):
    """Temporal heatmap decoder (paper section 3.4). The paper does not state `C_m`; 180 reproduces its
    trainable-parameter counts (tab:spades) within 1 %."""

    channels: Count = 180
    temporal_kernel: OddCount = 3
    # The refinement gate `sigmoid(gamma)`: the paper's "gamma initialised to zero" opens it half (0.5) at the
    # start; "mirroring alpha" reads as near identity, gamma = logit(alpha_init) = -6.9068 for alpha 1e-3.
    gamma_init: Number = 0.0
    # What PnP reads from each heatmap (training always uses the DSNT expectation, the paper's). `expectation`:
    # the paper's DSNT, also at inference. `peak`: the expectation over the 3-pixel disc around the map's most
    # probable pixel (`talon.model.dsnt.peak_expectation`). A map torn between look-alike places (two bus
    # corners) has its expectation between them (docs/results.md, "Measurements behind defaults").
    readout: Literal["expectation", "peak"] = "peak"


class ModelConfig(Settings):
    backbone: BackboneConfig = BackboneConfig()
    adapter: AdapterConfig = AdapterConfig()
    decoder: DecoderConfig = DecoderConfig()
    # A linear head on the last block's patch tokens predicting each pixel's surface normal and coverage
    # (`talon.model.dense`): the pretraining's view-determined objective. Needs data with dense labels.
    dense_head: bool = False

    @model_validator(mode="after")
    def _adapter_depth(self) -> ModelConfig:
        if self.adapter.placement != "none" and self.adapter.depth > self.backbone.depth:
            raise ValueError(f"adapter.depth: {self.adapter.depth} adapters do not fit in "
                             f"{self.backbone.depth} backbone blocks")
        return self


class TokenLossConfig(Settings):
    """Patch-token alignment loss (paper eq. 4-8); weight 0 during warm-up, then `weight_start` decaying
    (cosine) to `weight_end` at the last epoch. `source`: the last adapter's tokens or all adapters averaged."""

    enabled: bool = True
    sigma: Positive = 0.35
    tau: Positive = 0.1
    w_div: NonNegative = 0.05
    weight_start: NonNegative = 0.3
    weight_end: NonNegative = 0.1
    source: Literal["last", "mean"] = "last"
    detach_prototype: bool = False  # eq. (5)'s mu as a fixed target (no gradient through it) or not


DENSE_KINDS = ("normals", "coords")  # what dense labels' vectors are (`talon.data.dense`)


class LossConfig(Settings):
    kp_weight: NonNegative = 1.0
    kp_beta: Positive = 0.02
    hm_weight: NonNegative = 1.0
    hm_sigma: Positive = 2.0
    hm_sharpen: Positive = 1.5
    smooth_weight: NonNegative = 0.3
    # L_smooth on the second differences of the predicted keypoints (`prediction`, the paper's words) or of
    # the prediction's error (`error`: predicted minus ground-truth), which leaves true motion unpenalised:
    # clip strides of up to 16 frames and per-frame crops give real acceleration in crop coordinates.
    smooth_on: Literal["prediction", "error"] = "error"
    # The minimum over the keypoint model's rotational symmetries (`talon.geometry.symmetry`): for the
    # pretraining's canonical box, whose corners cannot be named from the box alone. Off for a real target.
    symmetric: bool = False
    dense_weight: NonNegative = 1.0  # of the dense-label loss, with `model.dense_head` only
    # The frame of the dense normals (`talon.data.dense`): `camera`, the way each surface faces the camera (fixed
    # by the image), or `body`, the craft's own frame (names the surface, which needs the craft's attitude;
    # `talon pretrain` then renders crafts that show their frame).
    dense_frame: Literal["camera", "body"] = "camera"
    # What the dense labels' vectors are (`talon.data.dense`), and with it how they are compared: `normals` by
    # `1 - cos`, `coords` (object coordinates in the body frame) by their L1 distance. The data must hold the
    # same kind (`SynthConfig.dense_kind`; `talon pretrain` renders it).
    dense_kind: Literal[DENSE_KINDS] = "normals"
    token: TokenLossConfig = TokenLossConfig()

    @model_validator(mode="after")
    def _coords_frame(self) -> LossConfig:
        if self.dense_kind == "coords" and self.dense_frame != "body":
            raise ValueError("dense_kind: coords are object coordinates; they need dense_frame: body")
        return self


class DataConfig(Settings):
    """How frames become model inputs: crop, size, clip length, training strides and jitter. Which dataset is
    read is a property of the run (`--data`, `--format`, a search space's `dataset`), not of the model."""

    # Where training clips come from: `shards`, the dataset's pre-rendered training split; `render`, a new random
    # sequence of the dataset's generator config per clip, rendered at crop size (`talon.data.render_source`).
    # Validation reads the shards either way.
    source: Literal["shards", "render"] = "shards"
    image_size: Count = 512
    clip_len: Count = 8
    train_strides: Annotated[tuple[Count, ...], Field(min_length=1)] = (4, 8, 12, 16)
    crop: Literal["bbox", "full"] = "bbox"
    crop_margin: NonNegative = 0.15
    jitter_scale: Fraction = 0.1
    jitter_shift: Fraction = 0.05
    # Each training clip turned in the image plane by one angle from U(-rotate_deg, rotate_deg) about its crop
    # centre (`talon.data.clips`): a view of the same pose with the camera rolled, which the paper does not
    # name; 0 turns it off.
    rotate_deg: Annotated[float, BeforeValidator(yaml_number), Field(ge=0, le=180)] = 0.0


class OptimConfig(Settings):
    lr: NonNegative = 3e-4  # 0 is a valid no-learning control
    weight_decay: NonNegative = 0.05
    warmup_epochs: Annotated[int, Field(ge=0)] = 5
    epochs: Count = 150
    grad_clip: Positive | None = None
    lr_step: Literal["epoch", "step"] = "step"  # schedule stepped per epoch or per iteration (talon.train.optim)
    decay: Literal["all", "matrices"] = "matrices"  # matrices: no weight decay on biases, norms, alpha, gamma
    precision: Literal["auto", "bf16", "fp32"] = "auto"  # auto: bf16 where native (talon.model.precision), else fp32

    @model_validator(mode="after")
    def _warmup(self) -> OptimConfig:
        if self.warmup_epochs >= self.epochs:
            raise ValueError(f"warmup_epochs: {self.warmup_epochs} must be below epochs ({self.epochs}), or the "
                             "run never leaves the warm-up")
        return self


class TrainConfig(Settings):
    batch_size: Count = 4
    num_workers: Count = 4
    use_gpu: bool = True
    patience: Count = 15
    seed: Annotated[int, Field(ge=0)] = 0
    # Epochs one Ray Data stream covers: its start-up is paid once per chunk, and the chunk bounds the clip list
    # held in memory. The clips are a pure function of (seed, epoch), so the chunking never changes the result.
    epochs_per_stream: Count = 10
    # Ray Data actors reading and augmenting each rank's clips, and the batches a rank keeps in flight. One actor
    # feeds a CPU worker; a GPU consumes clips faster than one actor delivers them (the GPU presets say how many).
    # Clip order is fixed whatever the count (the stream preserves order), so results never depend on it.
    loader_actors: Count = 1
    prefetch_batches: Count = 2


class TalonConfig(Settings):
    """The root of every setting."""

    model: ModelConfig = ModelConfig()
    loss: LossConfig = LossConfig()
    data: DataConfig = DataConfig()
    optim: OptimConfig = OptimConfig()
    train: TrainConfig = TrainConfig()

    @model_validator(mode="after")
    def _image_size(self) -> TalonConfig:
        patch = self.model.backbone.patch_size
        if self.data.image_size % patch:
            raise ValueError(f"data.image_size: {self.data.image_size} is not a multiple of {patch} "
                             "(model.backbone.patch_size)")
        return self


def resolve_preset(name_or_path: str) -> Path:
    """A preset name (`tiny_cpu`) from `talon/config/presets/`, or a path to a YAML file."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") and path.exists():
        return path
    candidate = PRESET_DIR / f"{name_or_path}.yaml"
    if candidate.exists():
        return candidate
    known = sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))
    raise ConfigError(f"preset {name_or_path!r}: no such file and not one of {known}")


def load_config(preset: str | None = None, overrides: Mapping[str, Any] | Sequence[str] = ()) -> TalonConfig:
    """Defaults <- preset (name or YAML path) <- overrides (dotted dict or `key=value` strings)."""
    cfg = TalonConfig()
    if preset:
        path = resolve_preset(preset)
        cfg = merge(cfg, load_yaml(path), source=str(path))
    if not isinstance(overrides, Mapping):
        overrides = parse_overrides(overrides)
    return merge(cfg, overrides, source="<overrides>")


def dump_yaml(cfg: TalonConfig) -> str:
    return yaml.safe_dump(to_dict(cfg), sort_keys=False)


def from_yaml_text(text: str, source: str) -> TalonConfig:
    """The inverse of `dump_yaml` (a resolved config stored beside a checkpoint)."""
    return merge(TalonConfig(), yaml.safe_load(text) or {}, source=source)
