"""Shared fixtures. Tests use tiny random models and generated data; nothing is downloaded."""

from __future__ import annotations

import os

import numpy as np
import pytest

# Two cores: keep torch and BLAS from oversubscribing when pytest and helpers share them.
os.environ.setdefault("OMP_NUM_THREADS", "2")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)
