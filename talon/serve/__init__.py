"""The pose service on Ray Serve: `build_app` (Serve config `import_path: talon.serve:build_app`) and `pose_app`.

They load lazily, so `talon serve --help` (and anything importing `talon.serve.options`) does not import Ray.
"""

from __future__ import annotations

from typing import Any

__all__ = ["build_app", "pose_app"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from talon.serve import deployment

        return getattr(deployment, name)
    raise AttributeError(f"module 'talon.serve' has no attribute {name!r}")
