"""Loading frozen DINOv3 weights from local files (never the network), with a strict key and shape check.

Two sources: the official `.pth` (a flat state dict with our parameter names) and a Hugging Face folder
(`config.json` + `*.safetensors`, `DINOv3ViTModel` names, with or without the `model.` prefix of
transformers 5 before `layer.`), mapped onto the official names. A backbone is identified by its path and
`weights_sha256`.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Mapping
from pathlib import Path

import torch
from safetensors import safe_open
from torch import Tensor, nn

from talon.cli.errors import InputError
from talon.config.schema import BUILTIN_DIR, BackboneConfig
from talon.storage.files import file_sha256

BUILTIN = "builtin:"
HF_LAYER = re.compile(r"^(?:model\.)?layer\.(\d+)\.(.+)$")
HF_TOP = {
    "embeddings.cls_token": "cls_token",
    "embeddings.register_tokens": "storage_tokens",
    "embeddings.patch_embeddings.weight": "patch_embed.proj.weight",
    "embeddings.patch_embeddings.bias": "patch_embed.proj.bias",
    "norm.weight": "norm.weight",
    "norm.bias": "norm.bias",
}
HF_BLOCK = {
    "norm1.weight": "norm1.weight", "norm1.bias": "norm1.bias",
    "norm2.weight": "norm2.weight", "norm2.bias": "norm2.bias",
    "attention.o_proj.weight": "attn.proj.weight", "attention.o_proj.bias": "attn.proj.bias",
    "layer_scale1.lambda1": "ls1.gamma", "layer_scale2.lambda1": "ls2.gamma",
    "mlp.up_proj.weight": "mlp.fc1.weight", "mlp.up_proj.bias": "mlp.fc1.bias",
    "mlp.down_proj.weight": "mlp.fc2.weight", "mlp.down_proj.bias": "mlp.fc2.bias",
}
QKV = ("q_proj", "k_proj", "v_proj")
HF_QKV = re.compile(r"^attention\.(q_proj|k_proj|v_proj)\.(weight|bias)$")


class WeightsError(InputError):
    """Backbone weights that do not fit the configured architecture; the message lists what is wrong."""


def load_strictly(module: nn.Module, state: Mapping[str, Tensor], source: str) -> None:
    """`module.load_state_dict(state, strict=True)`; torch's list of missing, unexpected and mis-shaped keys
    becomes a `WeightsError` naming `source` (the file)."""
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as err:
        raise WeightsError(f"{source}: weights do not match the architecture: {err}") from None


def read_official(path: Path) -> dict[str, Tensor]:
    """The official DINOv3 `.pth`: a flat state dict, read with `weights_only=True`."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError as err:
        raise WeightsError(f"{path}: weights file not found") from err
    except Exception as err:  # pickle errors, truncated files, non-tensor objects refused by weights_only
        raise WeightsError(f"{path}: not a loadable state dict: {err}") from err
    if not isinstance(state, Mapping) or not all(isinstance(v, Tensor) for v in state.values()):
        raise WeightsError(f"{path}: expected a flat mapping of parameter names to tensors")
    return dict(state)


def _check_hf_config(config: Mapping, cfg: BackboneConfig, path: Path) -> None:
    want = {
        "hidden_size": cfg.embed_dim, "num_hidden_layers": cfg.depth, "num_attention_heads": cfg.num_heads,
        "intermediate_size": int(cfg.embed_dim * cfg.mlp_ratio), "patch_size": cfg.patch_size,
        "num_register_tokens": cfg.n_storage_tokens, "use_gated_mlp": False, "hidden_act": "gelu",
    }
    given = dict(config)
    if isinstance(given.get("patch_size"), (list, tuple)) and len(set(given["patch_size"])) == 1:
        given["patch_size"] = given["patch_size"][0]  # (16, 16) is the square patch 16
    if "layer_norm_eps" in given:
        want["layer_norm_eps"] = cfg.layernorm_eps
    wrong = [f"{k}={given.get(k)!r} (config wants {v!r})" for k, v in want.items() if given.get(k, v) != v]
    if wrong:
        raise WeightsError(f"{path}: Hugging Face config does not match model.backbone: {', '.join(wrong)}")


def read_hf_folder(path: Path, cfg: BackboneConfig) -> dict[str, Tensor]:
    """A Hugging Face DINOv3 folder mapped onto official names. q/k/v are fused into `qkv`; a projection
    without bias gets a zero bias with `bias_mask` 0. `rope_embed.periods` is computed from `rope_theta`
    (transformers recomputes it too; it does not store it)."""
    config_file = path / "config.json"
    files = sorted(path.glob("*.safetensors"))
    if not config_file.exists() or not files:
        raise WeightsError(f"{path}: a Hugging Face folder needs config.json and *.safetensors files")
    config = json.loads(config_file.read_text())
    _check_hf_config(config, cfg, path)
    hf: dict[str, Tensor] = {}
    for file in files:
        with safe_open(str(file), framework="pt") as f:
            hf.update({k: f.get_tensor(k) for k in f.keys()})
    out: dict[str, Tensor] = {}
    unexpected = []
    qkv: dict[int, dict[str, Tensor]] = {}
    for key, value in hf.items():
        layer = HF_LAYER.match(key)
        if key in HF_TOP:
            out[HF_TOP[key]] = value
        elif key == "embeddings.mask_token":
            out["mask_token"] = value.reshape(1, -1)  # HF (1, 1, D) -> official (1, D)
        elif layer and layer.group(2) in HF_BLOCK:
            out[f"blocks.{layer.group(1)}.{HF_BLOCK[layer.group(2)]}"] = value
        elif layer and HF_QKV.match(layer.group(2)):
            qkv.setdefault(int(layer.group(1)), {})[layer.group(2).removeprefix("attention.")] = value
        else:
            unexpected.append(key)
    if unexpected:
        raise WeightsError(f"{path}: unexpected keys for DINOv3ViTModel: {sorted(unexpected)}")
    head_dim = cfg.embed_dim // cfg.num_heads
    base = float(config.get("rope_theta", cfg.rope_base))
    out["rope_embed.periods"] = base ** (4.0 * torch.arange(head_dim // 4, dtype=torch.float32) / head_dim)
    for i, parts in sorted(qkv.items()):
        missing = [f"layer.{i}.attention.{p}.weight" for p in QKV if f"{p}.weight" not in parts]
        if missing:
            raise WeightsError(f"{path}: missing keys {missing}")
        weights = [parts[f"{p}.weight"] for p in QKV]
        dim = weights[0].shape[0]
        biases = [parts.get(f"{p}.bias", torch.zeros(dim, dtype=weights[0].dtype)) for p in QKV]
        masks = [torch.full((dim,), float(f"{p}.bias" in parts)) for p in QKV]
        out[f"blocks.{i}.attn.qkv.weight"] = torch.cat(weights)
        out[f"blocks.{i}.attn.qkv.bias"] = torch.cat(biases)
        out[f"blocks.{i}.attn.qkv.bias_mask"] = torch.cat(masks)
    return out


def resolve_weights(weights: str | Path) -> Path:
    """The file or folder `model.backbone.weights` names: a path, or `builtin:NAME` for `talon/backbones/NAME.pth`."""
    text = str(weights)
    if not text.startswith(BUILTIN):
        return Path(text)
    name = text.removeprefix(BUILTIN)
    path = BUILTIN_DIR / f"{name}.pth"
    if not path.is_file():
        known = sorted(f"{BUILTIN}{f.stem}" for f in BUILTIN_DIR.glob("*.pth"))
        raise WeightsError(f"{text}: no built-in backbone {name!r} (built-in: {known})")
    return path


def load_backbone_weights(backbone: nn.Module, path: str | Path, cfg: BackboneConfig) -> None:
    """Load a local official `.pth` file, Hugging Face folder or `builtin:NAME` into `backbone`, strictly."""
    path = resolve_weights(path)
    if not path.exists():
        raise WeightsError(f"{path}: backbone weights not found (nothing is downloaded; give a local path)")
    state = read_hf_folder(path, cfg) if path.is_dir() else read_official(path)
    load_strictly(backbone, state, str(path))


def weights_sha256(path: str | Path) -> str:
    """sha256 of a weights file; for a Hugging Face folder, of the sorted `name:sha256` lines of its
    `config.json` and `*.safetensors` files."""
    path = resolve_weights(path)
    if not path.is_dir():
        return file_sha256(path)
    files = sorted([path / "config.json", *path.glob("*.safetensors")])
    lines = "".join(f"{f.name}:{file_sha256(f)}\n" for f in files)
    return hashlib.sha256(lines.encode()).hexdigest()
