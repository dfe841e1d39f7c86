"""Numeric precision chosen from the hardware: `auto` is bf16 autocast where bf16 is native, fp32 elsewhere.

Native bf16 means a CUDA device that supports it, or a CPU with AMX tiles or AVX-512 BF16 instructions. On
other CPUs (AVX2 only, for example) torch emulates bf16 matrix work, far slower than fp32 (docs/results.md,
"Measurements behind defaults"): `auto` must not pick it there. The CPU facts come from
what torch reports (`torch.cpu._is_amx_tile_supported`, `_is_avx512_bf16_supported`), which reads CPUID itself.
"""

from __future__ import annotations

from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from typing import Literal

import torch

from talon.cli.errors import InputError

Precision = Literal["auto", "bf16", "fp32"]
Resolved = Literal["bf16", "fp32"]


@dataclass(frozen=True)
class HardwareBf16:
    """What the device offers for bf16, with a one-line reason for logs."""

    native: bool
    reason: str


def bf16_support(device: torch.device) -> HardwareBf16:
    """Whether `device` runs bf16 matrix work natively."""
    if device.type == "cuda":
        name = torch.cuda.get_device_name(device)
        if torch.cuda.is_bf16_supported(including_emulation=False):
            return HardwareBf16(True, f"CUDA {name} supports bf16")
        return HardwareBf16(False, f"CUDA {name} has no native bf16")
    capability = torch.backends.cpu.get_cpu_capability()
    if torch.cpu._is_amx_tile_supported():
        return HardwareBf16(True, f"CPU {capability} with AMX")
    if torch.cpu._is_avx512_bf16_supported():
        return HardwareBf16(True, f"CPU {capability} with AVX-512 BF16")
    return HardwareBf16(False, f"CPU {capability} without AMX or AVX-512 BF16 (bf16 would be emulated)")


def resolve_precision(requested: Precision, device: torch.device) -> Resolved:
    """`auto` -> `bf16` on native-bf16 hardware, else `fp32`; explicit `bf16` / `fp32` are kept as asked."""
    if requested == "auto":
        return "bf16" if bf16_support(device).native else "fp32"
    if requested not in ("bf16", "fp32"):
        raise InputError(f"precision: {requested!r} is not one of ['auto', 'bf16', 'fp32']")
    return requested


def describe(requested: Precision, device: torch.device) -> str:
    """One line for logs: `precision auto -> fp32 (CPU AVX2 without ...)`."""
    return f"precision {requested} -> {resolve_precision(requested, device)} ({bf16_support(device).reason})"


def autocast(precision: Resolved, device: torch.device) -> AbstractContextManager:
    """bf16 autocast on `device` for `bf16`; no autocast (plain fp32) for `fp32`."""
    if precision == "bf16":
        return torch.autocast(device_type=device.type, dtype=torch.bfloat16)
    return nullcontext()
