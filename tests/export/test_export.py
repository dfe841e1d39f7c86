"""`talon export`: the ONNX file computes what torch computes, `--backend onnx` evaluates like torch, the manifest
round-trips, and a corrupt or mismatched export is refused with a message naming the problem."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch

from talon.cli.main import main as talon_main
from talon.data.formats.base import KeypointModel
from talon.inference.manifest import ExportError, ExportManifest, read_manifest, write_manifest
from talon.inference.onnx_backend import load_export
from talon.model.checkpoint import load_model

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def export(sharp_checkpoint, tiny_dataset, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("export") / "tiny-onnx"
    assert talon_main(["export", "--model", str(sharp_checkpoint), "--data", str(tiny_dataset), "--split", "train",
                       "--sequences", "1", "--int8", "--calibration-sequences", "2", "--out", str(out),
                       "--no-mlflow"]) == 0
    return out


def test_the_onnx_file_computes_the_torch_networks_keypoints(export, sharp_checkpoint):
    model, cfg, _ = load_model(sharp_checkpoint, {"optim.precision": "fp32"})
    session = ort.InferenceSession(str(export / "model.onnx"), providers=["CPUExecutionProvider"])
    for batch in (1, 3):  # the batch axis is dynamic
        clip = torch.rand(batch, cfg.data.clip_len, 3, cfg.data.image_size, cfg.data.image_size,
                          generator=torch.Generator().manual_seed(batch))
        with torch.no_grad():
            want = model(clip)
        coords, confidence = session.run(None, {"clip": clip.numpy()})
        assert coords.shape == (batch, cfg.data.clip_len, len(_keypoints(export).names), 2)
        np.testing.assert_allclose(coords, want.keypoints.numpy(), atol=1e-4)
        np.testing.assert_allclose(confidence, want.confidence.numpy(), atol=1e-4)
        assert np.ptp(coords) > 0.05  # image-dependent keypoints: the comparison is not of constants
    parity = json.loads((export / "parity.json").read_text())
    assert parity["within_tolerance"] and parity["keypoints_abs_diff"]["max"] <= 1e-3 and parity["clips"] > 0
    int8 = json.loads((export / "parity-int8.json").read_text())
    assert int8["backend"] == "onnx-int8" and int8["keypoints_abs_diff"]["max"] > 0  # measured, not assumed
    assert "Parity: onnx against torch fp32" in (export / "parity.md").read_text()
    assert not [p for p in export.parent.iterdir() if p.name.startswith(".")]  # no partial folder left behind


def _keypoints(export: Path) -> KeypointModel:
    return read_manifest(export).keypoint_model()


def test_the_manifest_round_trips_and_describes_the_checkpoint(export, sharp_checkpoint, tiny_dataset, tmp_path):
    manifest = read_manifest(export)
    assert ExportManifest.model_validate_json((export / "export.json").read_text()) == manifest
    write_manifest(tmp_path, manifest)
    assert read_manifest(tmp_path) == manifest
    _, cfg, keypoints = load_model(sharp_checkpoint)
    assert (manifest.clip_len, manifest.image_size) == (cfg.data.clip_len, cfg.data.image_size) == (4, 128)
    dataset_kp = KeypointModel.from_json(tiny_dataset / "keypoints.json")
    assert manifest.keypoints.names == dataset_kp.names
    np.testing.assert_allclose(manifest.keypoints.points_3d, dataset_kp.points)
    assert manifest.config() == cfg and set(manifest.files) == {"fp32", "int8"}
    assert manifest.backbone.sha256 == json.loads((sharp_checkpoint / "state.json").read_text())["backbone"]["sha256"]


def test_onnx_backend_evaluates_like_torch(export, sharp_checkpoint, tiny_dataset, tmp_path):
    common = ["--data", str(tiny_dataset), "--split", "train", "--crop", "gt", "--workdir", str(tmp_path / "w"),
              "--no-mlflow"]
    # torch in fp32, as the export computes: `auto` is bf16 on a CPU with AMX or AVX-512 BF16
    assert talon_main(["evaluate", "--model", str(sharp_checkpoint), *common, "--precision", "fp32",
                       "--out", str(tmp_path / "torch")]) == 0
    assert talon_main(["evaluate", "--model", str(export), "--backend", "onnx", *common,
                       "--out", str(tmp_path / "onnx")]) == 0
    rows = {}
    for name in ("torch", "onnx"):
        with (tmp_path / name / "per_frame.csv").open() as fh:
            rows[name] = list(csv.DictReader(fh))
    assert len(rows["onnx"]) == len(rows["torch"]) > 0
    assert sum(r["pnp_ok"] == "1" for r in rows["torch"]) > 0
    keypoints = [np.load(tmp_path / name / "predictions.npz")["keypoints_px"] for name in ("torch", "onnx")]
    np.testing.assert_allclose(keypoints[1], keypoints[0], atol=1e-3)  # original pixels
    # An untrained model's keypoints fit no pose (RMS residuals of hundreds of pixels), and there PnP turns their
    # 1e-5 px differences into up to half a degree: the poses agree within that, the keypoints within 1e-3 px.
    for a, b in zip(rows["torch"], rows["onnx"], strict=True):
        assert (a["sequence"], a["frame"], a["pnp_ok"]) == (b["sequence"], b["frame"], b["pnp_ok"])
        if a["pnp_ok"] == "1":
            for key, tolerance in (("E_R_deg", 1.0), ("E_t_norm", 1e-2), ("E_P", 1e-2)):
                assert float(b[key]) == pytest.approx(float(a[key]), abs=tolerance), key
    summary = json.loads((tmp_path / "onnx" / "summary.json").read_text())
    assert summary["backend"] == "onnx" and "backend `onnx`" in (tmp_path / "onnx" / "summary.md").read_text()


@pytest.mark.parametrize(("flag", "value", "key"), [("--precision", "bf16", "optim.precision"),
                                                    ("--readout", "expectation", "model.decoder.readout")])
def test_a_precision_or_read_out_for_an_export_is_refused_with_a_message(export, tiny_dataset, tmp_path, capsys,
                                                                          flag, value, key):
    assert talon_main(["evaluate", "--model", str(export), "--backend", "onnx", flag, value, "--data",
                       str(tiny_dataset), "--split", "train", "--no-mlflow", "--workdir", str(tmp_path / "w"),
                       "--out", str(tmp_path / "out")]) == 2
    assert f"an export holds its whole network; ['{key}'] cannot change it" in capsys.readouterr().err


def _copy(export: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(export, tmp_path / "copy"))


def test_a_corrupt_file_is_refused(export, tmp_path):
    bad = _copy(export, tmp_path)
    data = (bad / "model.onnx").read_bytes()
    (bad / "model.onnx").write_bytes(data[: len(data) // 2])
    with pytest.raises(ExportError, match="sha256 differs.*corrupt or was replaced"):
        load_export(bad)
    from talon.storage.files import file_sha256

    manifest = read_manifest(bad)  # the checksum updated too: onnxruntime itself refuses the half file
    entry = manifest.files["fp32"].model_copy(update={"sha256": file_sha256(bad / "model.onnx")})
    write_manifest(bad, manifest.model_copy(update={"files": {**manifest.files, "fp32": entry}}))
    with pytest.raises(ExportError, match="onnxruntime cannot load it"):
        load_export(bad)


@pytest.mark.parametrize("change, message", [
    ({"clip_len": 2}, r"input has shape \[4, 3, 128, 128\].*says \[2, 3, 128, 128\] \(T=2"),
    ({"image_size": 96}, r"input has shape \[4, 3, 128, 128\].*says \[4, 3, 96, 96\]"),
])
def test_a_file_of_another_t_or_s_is_refused(export, tmp_path, change, message):
    bad = _copy(export, tmp_path)
    write_manifest(bad, read_manifest(bad).model_copy(update=change))
    with pytest.raises(ExportError, match=message):
        load_export(bad)


def test_a_file_of_another_keypoint_model_is_refused(export, tmp_path, tiny_dataset):
    bad = _copy(export, tmp_path)
    manifest = read_manifest(bad)
    kp = manifest.keypoints.model_copy(update={"names": manifest.keypoints.names[:5],
                                               "points_3d": manifest.keypoints.points_3d[:5]})
    write_manifest(bad, manifest.model_copy(update={"keypoints": kp}))
    with pytest.raises(ExportError, match=r"coords has shape \[4, 14, 2\].*says \[4, 5, 2\]"):
        load_export(bad)
    (bad / "export.json").write_text("{not json")
    with pytest.raises(ExportError, match="export manifest is not valid JSON"):
        load_export(bad)
    assert talon_main(["evaluate", "--model", str(tmp_path), "--backend", "onnx", "--data", str(tiny_dataset),
                       "--no-mlflow", "--workdir", str(tmp_path / "w")]) == 2  # a broken export: a clean error, exit 2
