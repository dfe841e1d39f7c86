"""The device machine's one-shot scripts run on the CPU with only the device image's packages (and the carried
wheels) importable: `research/gpu_pretrain.py` to a backbone the strict loader reads, returned in parts that `join`
puts back, and `benchmarks/gpu_check.py` to its report, where only the sections that need Ray fail."""

import itertools
import json
import subprocess
import sys
from pathlib import Path

import gpu_pretrain
import numpy as np
import pytest
import torch

from talon.config.schema import load_config
from talon.data.clips import Augment, train_clips
from talon.data.render_source import RenderLoader, render_config, rendered_clips
from talon.model.talon import build_model
from talon.train.batch import dense_labels

RESEARCH = Path(__file__).resolve().parents[1]
# Import names of the device image's packages that the scripts' imports reach, and of the wheels
# `benchmarks/device.sh wheels` carries (pydantic and its dependencies); the image lists no others of ours.
DEVICE = ("numpy", "torch", "torchgen", "cv2", "pyarrow", "yaml", "tqdm", "numba", "llvmlite", "scipy", "PIL",
          "safetensors", "cloudpickle", "charset_normalizer", "sympy", "mpmath", "networkx", "jinja2", "markupsafe",
          "filelock", "fsspec", "packaging", "psutil", "requests", "urllib3", "idna", "certifi")
CARRIED = ("pydantic", "pydantic_core", "annotated_types", "typing_inspection", "typing_extensions")
# Runs `sys.argv[2:]` as a script, with the top-level modules outside `sys.argv[1]` (comma-separated), the standard
# library, talon and the script's own folder unimportable, in this process and in the ones it forks (DataLoader
# workers; not in the ones it spawns).
ONLY_DEVICE = """
import runpy, sys
from pathlib import Path
script = Path(sys.argv[2])
sys.path.insert(0, str(script.parent))  # as `python script.py` does
allowed = (set(sys.argv.pop(1).split(",")) | set(sys.stdlib_module_names) | {"talon"}
           | {p.stem for p in script.parent.glob("*.py")})  # the script's own folder
class Only:  # each finder, finding nothing outside `allowed`: `import` fails and `find_spec` is None, as there
    def __init__(self, finder):
        self.finder = finder
    def find_spec(self, name, path=None, target=None):
        top = name.partition(".")[0]
        if top not in allowed and not top.startswith("_"):
            return None
        return self.finder.find_spec(name, path, target)
    def invalidate_caches(self):
        getattr(self.finder, "invalidate_caches", lambda: None)()
sys.meta_path[:] = [Only(f) for f in sys.meta_path]
sys.argv = sys.argv[1:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


def on_device_packages(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", ONLY_DEVICE, ",".join(DEVICE + CARRIED), *args],
                          capture_output=True, text=True, timeout=timeout, cwd=RESEARCH.parent)


def test_the_import_guard_refuses_what_the_device_lacks(tmp_path):
    (tmp_path / "uses_ray.py").write_text("import numpy, torch, pydantic\nimport ray\n")
    done = on_device_packages(str(tmp_path / "uses_ray.py"))
    assert done.returncode != 0 and "ModuleNotFoundError: No module named 'ray'" in done.stderr


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("work")


@pytest.fixture(scope="module")
def returned(tmp_path_factory, work) -> Path:
    """The output folder of a 1.5-minute CPU run (a 2-block model, 2 rendering workers, a save every 8 s) with the
    device's modules."""
    out = tmp_path_factory.mktemp("out")
    done = on_device_packages(str(RESEARCH / "gpu_pretrain.py"), "train", "--out", str(out), "--workdir", str(work),
                              "--minutes", "1.5", "--loaders", "2", "--device", "cpu", "--part-mib", "1",
                              "--progress-s", "5", "--save-s", "8", "model.backbone.depth=2", "train.batch_size=4")
    assert done.returncode == 0, done.stderr[-3000:]
    return out


def test_a_cpu_run_with_only_the_device_packages_trains_and_lowers_the_validation_loss(returned):
    recipe = json.loads((returned / "standin-gpu.json").read_text())
    assert recipe["steps"] > 0 and recipe["skipped_steps"] == 0
    assert recipe["frames_seen"] == recipe["steps"] * 4 * 2  # batch 4, clip_len 2 (pretrain_cpu)
    assert recipe["val"]["loss_hm"] < recipe["val_at_start"]["loss_hm"]
    assert "model.backbone.embed_dim=384" in recipe["overrides"]
    assert recipe["final"] and recipe["error"] is None
    assert [r["step"] for r in recipe["history"]] == sorted(r["step"] for r in recipe["history"])
    assert len(recipe["history"]) >= 2 and all(r["frames_per_s"] > 0 for r in recipe["history"])
    log = (returned / "progress.log").read_text()
    assert log.count(" frames/s, ") == len(recipe["history"]) and recipe["sha256"] in log


def test_two_rendering_workers_give_the_stream_of_one(returned, work):  # the run made the shards
    train_dir = next((work / "shards").glob("*-train-*"))
    cfg = load_config(gpu_pretrain.PRESET, [*gpu_pretrain.WIDE, "train.batch_size=2"])
    one = list(itertools.islice(iter(gpu_pretrain.batch_stream(train_dir, cfg, 0)), 3))
    two = list(itertools.islice(iter(gpu_pretrain.batch_stream(train_dir, cfg, 2)), 3))
    assert len({str(b["sequence"][0, 0]) for b in one}) == 3  # three batches of new clips
    for a, b in zip(one, two, strict=True):
        assert np.array_equal(a["sequence"], b["sequence"]) and np.array_equal(a["image"], b["image"])
        assert np.array_equal(a["dense"], b["dense"])
    # the workers' dense labels are the step's own conversion of the rendered ones (`dense_labels`, body frame)
    d, seed = cfg.data, cfg.train.seed
    refs = rendered_clips([{**c, "epoch": 0} for c in train_clips(train_dir, d.clip_len, d.train_strides, seed, 0)])
    raw = RenderLoader(str(train_dir), render_config(train_dir, seed), Augment.of(d), seed=seed).load(refs[:2])
    assert np.array_equal(dense_labels(raw, torch.device("cpu"), "body").numpy(), one[0]["dense"])


def test_the_parts_join_to_the_recipes_file_which_the_strict_loader_reads(returned, tmp_path):
    parts = sorted(returned.glob("standin-gpu.pth.part-*"))
    assert len(parts) > 1 and all(p.stat().st_size <= 2**20 for p in parts)
    assert not (returned / "standin-gpu.pth").exists()
    out = gpu_pretrain.join(returned, tmp_path / "standin-x.pth")
    assert json.loads(out.with_suffix(".json").read_text())["file"] == "standin-x.pth"
    state = torch.load(out, weights_only=True)
    assert state["blocks.0.attn.qkv.weight"].dtype == torch.bfloat16
    assert state["rope_embed.periods"].dtype == torch.float32  # vectors stay fp32
    cfg = load_config("pretrain_cpu", [*gpu_pretrain.WIDE[:2], "model.backbone.depth=2",
                                       f"model.backbone.weights={out}"])
    loaded = build_model(cfg.model, 8).backbone.state_dict()
    assert torch.equal(loaded["blocks.1.mlp.fc1.weight"], state["blocks.1.mlp.fc1.weight"].float())


def test_join_refuses_parts_whose_sha256_is_not_the_recipes(returned, tmp_path):
    tampered = tmp_path / "returned"
    tampered.mkdir()
    for f in returned.iterdir():
        if f.is_file():
            (tampered / f.name).write_bytes(f.read_bytes())
    part = sorted(tampered.glob("*.part-*"))[0]
    data = bytearray(part.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one byte flipped
    part.write_bytes(bytes(data))
    with pytest.raises(gpu_pretrain.InputError, match="do not give the recipe's sha256"):
        gpu_pretrain.join(tampered, tmp_path / "x.pth")
    assert not list(tmp_path.glob("*x.pth*"))  # nothing half-written


@pytest.mark.parametrize(("fraction", "factor"), [(0.025, 0.5), (0.05, 1.0), (0.525, 0.5), (1.0, 0.0), (2.0, 0.0)])
def test_the_learning_rate_follows_the_budgets_clock(fraction, factor):
    assert gpu_pretrain.time_schedule(fraction) == pytest.approx(factor, abs=1e-12)


def test_the_gpu_check_runs_its_model_sections_with_the_device_packages_and_reports_that_ray_is_missing(tmp_path):
    done = on_device_packages(str(RESEARCH.parent / "benchmarks" / "gpu_check.py"), str(tmp_path), "--device", "cpu",
                              "--smoke-test")
    assert done.returncode == 1, done.stderr[-3000:]  # not every section passed
    report = json.loads((tmp_path / "gpu_check.json").read_text())
    assert report["model"]["ok"] and report["sdpa"]["ok"], report
    for name in ("train", "serve"):
        assert "No module named 'ray'" in report[name]["error"], report[name]
