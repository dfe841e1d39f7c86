"""The synthetic spacecraft dataset generator (`talon synth`): an embedded target (or a mesh the user brings) on
tumbling, approaching / retreating / flying-around trajectories, rendered with a z-buffer, sun lighting,
star-field and Earth-limb backgrounds, sensor noise and hard frames, written in the SPARK, SPADES or BOP layout."""

from talon.data.synthetic.cli import add_cli_arguments, run_from_args
from talon.data.synthetic.config import FORMATS, PROFILES, SynthConfig
from talon.data.synthetic.generator import GENERATOR_VERSION, assign_splits, generate, generate_dataset
from talon.data.synthetic.mesh import load_mesh_target
from talon.data.synthetic.spacecraft import DEFAULT_TARGET, TARGETS, Spacecraft, build_spacecraft

__all__ = ["DEFAULT_TARGET", "FORMATS", "GENERATOR_VERSION", "PROFILES", "TARGETS", "Spacecraft", "SynthConfig",
           "add_cli_arguments", "assign_splits", "build_spacecraft", "generate", "generate_dataset",
           "load_mesh_target", "run_from_args"]
