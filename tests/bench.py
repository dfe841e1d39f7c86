"""The `benchmarks/` scripts as modules, for tests of their functions (the folder is not a package)."""

import importlib
import sys
from pathlib import Path
from types import ModuleType

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def benchmark(name: str) -> ModuleType:
    """`benchmarks/<name>.py` imported as a module; its own imports of the folder's `_*.py` helpers resolve."""
    sys.path.insert(0, str(BENCHMARKS))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.pop(0)
