"""The research probes' tests, outside the product's suite (`python -m pytest research/tests`): the probes in
`research/` import as modules, and the small dataset some of them read."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

RESEARCH = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(RESEARCH))  # `import feature_probe`, and the probes' own `import _evaluation_cli`


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """A small synthetic SPADES dataset (5 sequences x 24 frames at 320 x 180), as the product suite's fixture."""
    from talon.data.synthetic import SynthConfig, generate

    root = tmp_path_factory.mktemp("tiny-data") / "spades"
    generate(root, SynthConfig(format="spades", sequences=5, frames=24, width=320, height=180, seed=3))
    return root
