"""The wheel, built from this clone's sources and installed into a fresh venv outside the clone, runs from a
folder outside it: `talon --help`, `talon synth`, `talon params`, and the package data the installed code reads
(presets, the smoke search space, the CRD schemas, the viewer, shipped weights and the shipped model).

The fresh venv has no pip and no packages of its own but the wheel: this venv's site-packages is appended to its
path by a `.pth` line (torch, Ray and the rest come from there), and that line does not run this venv's own `.pth`
files, so the clone's editable install of `talon` is not on its path. Built offline (`--no-index`,
`--no-build-isolation`: this venv's setuptools)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

from talon.config.schema import load_config
from talon.model.summary import parameter_table

REPO = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "talon")
DATA_CHECK = """
from importlib import resources
from talon.train.space import load_space
from talon.train.sweep_cli import SMOKE_SPACE
with resources.as_file(SMOKE_SPACE) as path:
    print("space", load_space(path).name)
print("crds", len(list((resources.files("talon.deploy") / "crds").iterdir())))
print("ui", sorted(f.name for f in (resources.files("talon.serve") / "ui").iterdir()))
from talon.inference.source import builtin_models
print("models", builtin_models())
import talon
print("talon", talon.__file__)
"""


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The `bin/` folder of a fresh venv holding the wheel of this clone's `talon`."""
    root = tmp_path_factory.mktemp("wheel")
    src = root / "src"
    src.mkdir()
    for name in SOURCES:
        path = REPO / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(path, src / name)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-w", str(root / "dist"),
                    str(src)], check=True, capture_output=True, timeout=120)
    wheel = next((root / "dist").glob("talon-*.whl"))
    env_dir = root / "venv"
    venv.create(env_dir, with_pip=False)
    python = env_dir / "bin" / "python"
    subprocess.run([*pip, "--python", str(python), "install", "--no-deps", "--no-index", str(wheel)], check=True,
                   capture_output=True, timeout=120)
    purelib = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                             check=True, capture_output=True, text=True).stdout.strip()
    (Path(purelib) / "outer_venv.pth").write_text(sysconfig.get_path("purelib") + "\n")
    return env_dir / "bin"


def run(cmd: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=300,
                          env={"PATH": "/usr/bin:/bin", "HOME": str(cwd), "OMP_NUM_THREADS": "1"})


def test_the_installed_package_is_the_wheel_and_finds_its_data(installed, tmp_path):
    done = run([str(installed / "python"), "-c", DATA_CHECK], tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    lines = dict(line.split(" ", 1) for line in done.stdout.splitlines())
    assert lines["space"] == "smoke"
    assert int(lines["crds"]) == len(list((REPO / "talon" / "deploy" / "crds").glob("*.yaml")))
    assert lines["ui"] == str(sorted(p.name for p in (REPO / "talon" / "serve" / "ui").iterdir()))
    assert lines["models"] == "['talon-tiny']"
    assert Path(lines["talon"]).is_relative_to(installed.parent) and not Path(lines["talon"]).is_relative_to(REPO)


def test_talon_help_lists_the_verbs(installed, tmp_path):
    done = run([str(installed / "talon"), "--help"], tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "synth" in done.stdout and "params" in done.stdout


def test_talon_synth_writes_a_dataset_outside_the_clone(installed, tmp_path):
    done = run([str(installed / "talon"), "synth", "--out", "data", "--sequences", "3", "--frames", "2",
                "--width", "96", "--height", "64", "--workers", "1", "--quiet"], tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert len(list((tmp_path / "data").rglob("*.jpg"))) == 3 * 2  # every frame of every sequence, all splits


def test_talon_params_counts_as_the_clone_does(installed, tmp_path):
    done = run([str(installed / "talon"), "params", "--config", "tiny_cpu", "--json"], tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    rows = json.loads(done.stdout)
    assert rows == parameter_table(load_config("tiny_cpu", []), num_keypoints=11)
    parts = [row for row in rows if row["part"] != "total"]
    assert rows[-1]["total"] == sum(row["total"] for row in parts) == rows[-1]["trainable"] + rows[-1]["frozen"]
