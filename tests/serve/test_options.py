"""Service settings: the Serve config YAML resolves and validates, bad options fail early, the CLI's defaults."""

import importlib
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from pydantic import ValidationError

from talon.cli.main import build_parser
from talon.serve.options import ServeOptions

REPO = Path(__file__).resolve().parents[2]


def test_serve_config_import_path_is_the_builder_and_its_args_validate():
    config = yaml.safe_load((REPO / "deploy" / "serve_config.yaml").read_text())
    assert config["http_options"]["host"] == "127.0.0.1"
    (app,) = config["applications"]
    module, _, attr = app["import_path"].partition(":")
    builder = getattr(importlib.import_module(module), attr)
    from talon.serve.deployment import build_app

    assert builder is build_app
    options = ServeOptions.model_validate(app["args"])
    assert options.model == "models:/talon@champion" and options.max_payload_mb == 50
    assert options.max_ongoing_requests >= options.max_batch_clips


def test_unknown_or_inconsistent_options_are_rejected():
    with pytest.raises(ValidationError, match="max_bach_clips"):
        ServeOptions(model="m", max_bach_clips=4)
    with pytest.raises(ValidationError, match="max_ongoing_requests"):
        ServeOptions(model="m", max_batch_clips=32, max_ongoing_requests=8)
    assert ServeOptions(model="m", cpus_per_replica=0.5).threads == 1


def test_serve_command_binds_loopback_by_default_without_importing_ray():
    args = build_parser().parse_args(["serve", "--model", "models:/talon@champion"])
    assert (args.host, args.port, args.replicas) == ("127.0.0.1", 8000, 1)
    code = ("import sys; from talon.cli.main import build_parser; "
            "build_parser().parse_args(['serve', '--model', 'x']); "
            "print(sorted(m for m in ('ray', 'torch') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert done.stdout.strip() == "[]"


def test_gpus_per_replica_reaches_the_replica_actor_and_cuda_is_required_for_it():
    import torch

    from talon.cli.errors import InputError
    from talon.serve.cli import options_from_args
    from talon.serve.deployment import pose_app, replica_device

    cpu = ServeOptions(model="m")
    assert cpu.gpus_per_replica == 0 and replica_device(cpu) == torch.device("cpu")
    args = build_parser().parse_args(["serve", "--model", "m", "--gpus-per-replica", "1", "--cpus-per-replica", "4"])
    gpu = options_from_args(args)
    assert pose_app(gpu)._bound_deployment.ray_actor_options == {"num_cpus": 4.0, "num_gpus": 1.0}
    assert pose_app(cpu)._bound_deployment.ray_actor_options["num_gpus"] == 0
    with pytest.raises(InputError, match="backend 'onnx'; the ONNX backends run on the CPU"):
        replica_device(ServeOptions(model="m", backend="onnx", gpus_per_replica=1))
    if torch.cuda.is_available():
        assert replica_device(gpu) == torch.device("cuda", 0)
    else:
        with pytest.raises(InputError, match="gpus_per_replica: 1.0, but torch sees no CUDA device"):
            replica_device(gpu)
    with pytest.raises(ValidationError, match="gpus_per_replica"):
        ServeOptions(model="m", gpus_per_replica=-1)
