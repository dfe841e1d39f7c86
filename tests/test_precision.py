"""`precision: auto` picks bf16 only where the hardware runs it natively; the expectation is derived from the
kernel's CPU flags (`/proc/cpuinfo`), independently of the torch calls the code uses."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from talon.config.schema import load_config
from talon.config.settings import ConfigError
from talon.model.precision import autocast, resolve_precision

CPU = torch.device("cpu")


def _cpu_flags() -> set[str]:
    text = Path("/proc/cpuinfo").read_text()
    return {flag for line in text.splitlines() if line.startswith("flags") for flag in line.split(":", 1)[1].split()}


@pytest.mark.skipif(not Path("/proc/cpuinfo").exists(), reason="needs Linux /proc/cpuinfo")
def test_auto_follows_the_cpu_flags() -> None:
    native = bool(_cpu_flags() & {"amx_bf16", "amx_tile", "avx512_bf16"})
    assert resolve_precision("auto", CPU) == ("bf16" if native else "fp32")


def test_explicit_choices_are_kept_and_unknown_ones_rejected() -> None:
    assert resolve_precision("bf16", CPU) == "bf16"
    assert resolve_precision("fp32", CPU) == "fp32"
    with pytest.raises(ValueError, match="precision: 'fp16' is not one of"):
        resolve_precision("fp16", CPU)  # type: ignore[arg-type]


def test_autocast_runs_matmuls_in_the_chosen_dtype() -> None:
    a = torch.ones(4, 4)
    with autocast("bf16", CPU):
        assert (a @ a).dtype == torch.bfloat16
    with autocast("fp32", CPU):
        assert (a @ a).dtype == torch.float32


def test_every_preset_defaults_to_auto_and_the_config_rejects_other_names() -> None:
    for preset in ("tiny_cpu", "vits16_paper", "vitb16_paper"):
        assert load_config(preset).optim.precision == "auto"
    with pytest.raises(ConfigError, match="optim.precision: 'fp16' is not one of"):
        load_config("tiny_cpu", ["optim.precision=fp16"])
