"""Every TALON setting as one tree of frozen dataclasses, with the paper's values as defaults.

Merge order (DESIGN section 4): defaults <- preset YAML <- search-space sample <- command-line overrides
(`key.sub=value`). Unknown keys and wrong types raise `ConfigError` naming the dotted key and its source.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar

import yaml

PRESET_DIR = Path(__file__).parent / "presets"
BUILTIN_DIR = Path(__file__).parent / "backbones"  # stand-in backbones made by `talon pretrain` (`builtin:NAME`)


class ConfigError(ValueError):
    """A configuration value that is unknown, mistyped or out of range; the message names key and source."""


@dataclass(frozen=True)
class BackboneConfig:
    """Frozen DINOv3 ViT. Defaults: ViT-B/16 (D=768, 12 heads, 12 blocks). `weights=None` builds a randomly
    initialised backbone (tests), otherwise a local official `.pth`, a Hugging Face folder, or `builtin:NAME`
    (a stand-in shipped in `talon/backbones/`). `trainable=True` is the full fine-tune baseline: every backbone
    weight gets a gradient (the paper argues against it: catastrophic forgetting on scarce data)."""

    name: str = "vitb16"
    embed_dim: int = 768
    depth: int = 12
    num_heads: int = 12
    mlp_ratio: float = 4.0
    patch_size: int = 16
    n_storage_tokens: int = 4
    rope_base: float = 100.0
    layerscale_init: float = 1e-5
    layernorm_eps: float = 1e-5
    weights: str | None = None
    trainable: bool = False


@dataclass(frozen=True)
class AdapterConfig:
    """Spatiotemporal adapter (paper eq. 2-3) in the last `depth` blocks; `placement='none'` is the frozen
    baseline. `depth <= 0` or `depth >= backbone.depth` means every block."""

    placement: Literal["pre_mhsa", "post_mhsa", "none"] = "pre_mhsa"
    depth: int = 8
    bottleneck: int = 128
    dropout: float = 0.1
    alpha_init: float = 1e-3
    temporal_kernel: int = 3


@dataclass(frozen=True)
class DecoderConfig:
    """Temporal heatmap decoder (paper section 3.4). The paper does not state `C_m`; 180 reproduces its
    trainable-parameter counts (tab:spades) within 1 %."""

    channels: int = 180
    temporal_kernel: int = 3
    # The refinement gate `sigmoid(gamma)`: the paper's "gamma initialised to zero" opens it half (0.5) at the
    # start; "mirroring alpha" reads as near identity, gamma = logit(alpha_init) = -6.9068 for alpha 1e-3.
    gamma_init: float = 0.0


@dataclass(frozen=True)
class ModelConfig:
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    adapter: AdapterConfig = field(default_factory=AdapterConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)


@dataclass(frozen=True)
class TokenLossConfig:
    """Patch-token alignment loss (paper eq. 4-8); weight 0 during warm-up, then `weight_start` decaying
    (cosine) to `weight_end` at the last epoch. `source`: the last adapter's tokens or all adapters averaged."""

    enabled: bool = True
    sigma: float = 0.35
    tau: float = 0.1
    w_div: float = 0.05
    weight_start: float = 0.3
    weight_end: float = 0.1
    source: Literal["last", "mean"] = "last"
    detach_prototype: bool = False  # eq. (5)'s mu as a fixed target (no gradient through it) or not


@dataclass(frozen=True)
class LossConfig:
    kp_weight: float = 1.0
    kp_beta: float = 0.02
    hm_weight: float = 1.0
    hm_sigma: float = 2.0
    hm_sharpen: float = 1.5
    smooth_weight: float = 0.3
    # L_smooth on the second differences of the predicted keypoints (`prediction`, the paper's words) or of
    # the prediction's error (`error`: predicted minus ground-truth), which leaves true motion unpenalised:
    # clip strides of up to 16 frames and per-frame crops give real acceleration in crop coordinates.
    smooth_on: Literal["prediction", "error"] = "error"
    token: TokenLossConfig = field(default_factory=TokenLossConfig)


@dataclass(frozen=True)
class DataConfig:
    """How frames become model inputs: crop, size, clip length, training strides and jitter. Which dataset is
    read is a property of the run (`--data`, `--format`, a search space's `dataset`), not of the model."""

    image_size: int = 512
    clip_len: int = 8
    train_strides: tuple[int, ...] = (4, 8, 12, 16)
    crop: Literal["bbox", "full"] = "bbox"
    crop_margin: float = 0.15
    jitter_scale: float = 0.1
    jitter_shift: float = 0.05


@dataclass(frozen=True)
class OptimConfig:
    lr: float = 3e-4
    weight_decay: float = 0.05
    warmup_epochs: int = 5
    epochs: int = 150
    grad_clip: float | None = None
    lr_step: Literal["epoch", "step"] = "step"  # schedule stepped per epoch or per iteration (talon.train.optim)
    decay: Literal["all", "matrices"] = "matrices"  # matrices: no weight decay on biases, norms, alpha, gamma
    precision: Literal["auto", "bf16", "fp32"] = "auto"  # auto: bf16 where native (talon.precision), else fp32


@dataclass(frozen=True)
class TrainConfig:
    batch_size: int = 4
    num_workers: int = 4
    use_gpu: bool = True
    patience: int = 15
    seed: int = 0


@dataclass(frozen=True)
class TalonConfig:
    """The root of every setting."""

    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


C = TypeVar("C")


def _coerce(value: Any, hint: Any, key: str, source: str) -> Any:
    """Check `value` against the type hint `hint`; returns it (tuples from lists, floats from ints)."""
    origin = typing.get_origin(hint)
    if origin is typing.Literal:
        if value not in typing.get_args(hint):
            raise ConfigError(f"{source}: {key}: {value!r} is not one of {list(typing.get_args(hint))}")
        return value
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in (a for a in args if a is not type(None)):
            try:
                return _coerce(value, arg, key, source)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(errors[0])
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{source}: {key}: expected a list, got {type(value).__name__} {value!r}")
        (item, _ellipsis) = typing.get_args(hint)
        return tuple(_coerce(v, item, f"{key}[{i}]", source) for i, v in enumerate(value))
    if hint is float:
        if isinstance(value, str):
            value = _float_literal(value, key, source)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{source}: {key}: expected a number, got {type(value).__name__} {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{source}: {key}: expected an integer, got {type(value).__name__} {value!r}")
        return value
    if hint in (bool, str):
        if not isinstance(value, hint):
            raise ConfigError(f"{source}: {key}: expected {hint.__name__}, got {type(value).__name__} {value!r}")
        return value
    raise ConfigError(f"{source}: {key}: unsupported type {hint}")


def _float_literal(text: str, key: str, source: str) -> float:
    """PyYAML reads `1e-3` (no dot) as a string; accept such numeric literals for float fields."""
    try:
        return float(text)
    except ValueError as err:
        raise ConfigError(f"{source}: {key}: expected a number, got str {text!r}") from err


def _merge(obj: C, updates: Mapping[str, Any], source: str, prefix: str = "") -> C:
    """A copy of dataclass `obj` with the nested mapping `updates` applied."""
    if not isinstance(updates, Mapping):
        raise ConfigError(f"{source}: {prefix.rstrip('.') or '<root>'}: expected a mapping, got {updates!r}")
    hints = typing.get_type_hints(type(obj))
    names = {f.name for f in dataclasses.fields(obj)}
    changes: dict[str, Any] = {}
    for name, value in updates.items():
        key = f"{prefix}{name}"
        if name not in names:
            raise ConfigError(f"{source}: unknown key {key!r} (known: {sorted(names)})")
        current = getattr(obj, name)
        if dataclasses.is_dataclass(current):
            changes[name] = _merge(current, value, source, f"{key}.")
        else:
            changes[name] = _coerce(value, hints[name], key, source)
    return dataclasses.replace(obj, **changes)


def _unflatten(dotted: Mapping[str, Any]) -> dict[str, Any]:
    nested: dict[str, Any] = {}
    for key, value in dotted.items():
        node = nested
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"key {key!r} conflicts with a value set for {part!r}")
        node[leaf] = value
    return nested


def merge(cfg: C, updates: Mapping[str, Any], source: str = "<overrides>") -> C:
    """Apply nested or dotted (`{'adapter.depth': 4}`) updates to a config; unknown keys raise."""
    nested = _unflatten({k: v for k, v in updates.items() if "." in k})
    plain = {k: v for k, v in updates.items() if "." not in k}
    return _merge(_merge(cfg, plain, source), nested, source)


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """`['model.adapter.depth=4', 'loss.token.enabled=false']` -> dotted dict, values parsed as YAML scalars."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"override {item!r}: expected key.sub=value")
        out[key.strip()] = yaml.safe_load(raw) if raw.strip() else None
    return out


def resolve_preset(name_or_path: str) -> Path:
    """A preset name (`tiny_cpu`) from `talon/presets/`, or a path to a YAML file."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") and path.exists():
        return path
    candidate = PRESET_DIR / f"{name_or_path}.yaml"
    if candidate.exists():
        return candidate
    known = sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))
    raise ConfigError(f"preset {name_or_path!r}: no such file and not one of {known}")


def load_yaml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except FileNotFoundError as err:
        raise ConfigError(f"{path}: file not found") from err
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}") from err
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def load_config(preset: str | None = None, overrides: Mapping[str, Any] | Sequence[str] = ()) -> TalonConfig:
    """Defaults <- preset (name or YAML path) <- overrides (dotted dict or `key=value` strings)."""
    cfg = TalonConfig()
    if preset:
        path = resolve_preset(preset)
        cfg = merge(cfg, load_yaml(path), source=str(path))
    if not isinstance(overrides, Mapping):
        overrides = parse_overrides(overrides)
    cfg = merge(cfg, overrides, source="<overrides>")
    validate(cfg)
    return cfg


def validate(cfg: TalonConfig) -> None:
    """Range checks that types alone cannot express."""
    b, a = cfg.model.backbone, cfg.model.adapter
    if b.embed_dim % b.num_heads or (b.embed_dim // b.num_heads) % 4:
        raise ConfigError(f"model.backbone: embed_dim {b.embed_dim} must split into heads of a multiple of 4")
    if cfg.data.image_size % b.patch_size:
        raise ConfigError(f"data.image_size: {cfg.data.image_size} is not a multiple of {b.patch_size}")
    if cfg.data.clip_len < 1:
        raise ConfigError(f"data.clip_len: {cfg.data.clip_len} must be >= 1")
    if a.temporal_kernel % 2 == 0 or cfg.model.decoder.temporal_kernel % 2 == 0:
        raise ConfigError("temporal_kernel must be odd so frames stay aligned")
    if not 0 <= a.dropout < 1:
        raise ConfigError(f"model.adapter.dropout: {a.dropout} must be in [0, 1)")


def to_dict(cfg: Any) -> dict[str, Any]:
    """Nested plain dict (tuples as lists) for YAML."""
    def plain(v: Any) -> Any:
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return plain(dataclasses.asdict(cfg))


def flatten(cfg: Any, prefix: str = "") -> dict[str, Any]:
    """Dotted params (`model.adapter.depth`) as logged to MLflow."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            out.update(flatten(value, f"{key}."))
        else:
            out[key] = list(value) if isinstance(value, tuple) else value
    return out


def dump_yaml(cfg: TalonConfig) -> str:
    return yaml.safe_dump(to_dict(cfg), sort_keys=False)


def from_yaml_text(text: str, source: str) -> TalonConfig:
    """The inverse of `dump_yaml` (a resolved config stored beside a checkpoint)."""
    data = yaml.safe_load(text) or {}
    cfg = merge(TalonConfig(), data, source=source)
    validate(cfg)
    return cfg
