"""The shipped champion, `builtin:talon-tiny`: resolved from the package and checked against its card, refused
where it cannot serve, the model of every command that takes one when none is given, and a pose estimator on a
split of the default target generated with a seed it never trained on."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from talon.cli.errors import InputError
from talon.cli.main import build_parser
from talon.cli.main import main as talon_main
from talon.data.synthetic import SynthConfig, generate
from talon.inference import DEFAULT_MODEL
from talon.inference.source import CARD, MODELS_DIR, builtin_models, resolve_model
from talon.model.checkpoint import load_model

SHIPPED = MODELS_DIR / "talon-tiny"
MAX_SHIPPED_BYTES = 25_000_000  # issue 42: each shipped file under 25 MB


def _chance_median_deg() -> float:
    """The median rotation error of a guess that knows nothing: for uniformly random rotations the angle has
    CDF `(theta - sin theta) / pi` on `[0, pi]`, so the median solves `theta - sin theta = pi / 2` (bisection)."""
    lo, hi = 0.0, np.pi
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if mid - np.sin(mid) < np.pi / 2 else (lo, mid)
    return float(np.degrees(lo))


def test_the_shipped_champion_is_the_default_and_matches_its_card() -> None:
    assert DEFAULT_MODEL == "builtin:talon-tiny" and builtin_models() == ["talon-tiny"]
    card = json.loads((SHIPPED / CARD).read_text())
    for name, digest in card["sha256"].items():
        path = SHIPPED / name
        assert path.stat().st_size < MAX_SHIPPED_BYTES, name
        assert hashlib.sha256(path.read_bytes()).hexdigest() == digest, name
    source = resolve_model(DEFAULT_MODEL)
    assert (source.folder, source.name, source.version) == (SHIPPED, "talon-tiny", None)
    model, cfg, keypoints = load_model(source.folder)  # the backbone's checksum at training time must match
    assert cfg.model.backbone.weights == "builtin:standin-body2" and not model.training
    assert len(keypoints.names) == card["keypoints"]


def test_an_unknown_builtin_and_an_onnx_backend_are_refused_by_name() -> None:
    with pytest.raises(InputError, match=r"model 'builtin:nope': no built-in model 'nope' "
                                         r"\(built-in: \['talon-tiny'\]\)"):
        resolve_model("builtin:nope")
    with pytest.raises(InputError, match=r"built-in models ship as torch checkpoints; for --backend onnx run "
                                         r"`talon export --model builtin:talon-tiny --out DIR`"):
        resolve_model(DEFAULT_MODEL, backend="onnx")


@pytest.mark.parametrize("verb, required", [("serve", []), ("evaluate", ["--data", "d"]),
                                            ("export", ["--out", "o", "--data", "d"])])
def test_a_command_without_a_model_takes_the_shipped_one(verb: str, required: list[str]) -> None:
    assert build_parser().parse_args([verb, *required]).model == DEFAULT_MODEL


def test_the_stream_client_defaults_to_where_serve_listens_by_default() -> None:
    parser = build_parser()
    serve = parser.parse_args(["serve"])
    stream = parser.parse_args(["stream", "--frames", "f", "--camera", "c"])
    assert stream.url == f"http://{serve.host}:{serve.port}"


def test_the_shipped_champion_estimates_pose_on_a_seed_it_never_trained_on(tmp_path: Path) -> None:
    card = json.loads((SHIPPED / CARD).read_text())
    seed = 4242
    assert seed not in card["data_seeds"]
    data = tmp_path / "tango"
    generate(data, SynthConfig(format="spades", sequences=20, frames=8, width=1280, height=720, seed=seed))
    out = tmp_path / "eval"
    assert talon_main(["evaluate", "--data", str(data), "--split", "test", "--out", str(out),
                       "--workdir", str(tmp_path / "w"), "--actors", "0"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failures"] == 0
    assert summary["E_R_deg_median"] < _chance_median_deg() / 2
