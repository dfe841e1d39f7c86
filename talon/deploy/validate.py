"""`python -m talon.deploy.validate DIR [DIR ...]`: render each kustomization with `kubectl kustomize` and
validate every object it renders, against its schema (`schemas`) and the project's rules (`checks`).

Prints one line per object, `DIR: Kind/name: valid`, or one line per problem, `DIR: Kind/name: JSON_PATH:
message` (`k8s/base: RayCluster/talon: $.spec.headGroupSpec.rayStartParms: unknown field ...`). Exit status
0 when every object of every DIR is valid, 2 otherwise; a DIR that does not render is one line
`python -m talon.deploy.validate: error: DIR: kubectl kustomize failed: ...` and status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from talon.cli.errors import reporting_input_errors
from talon.deploy import checks
from talon.deploy.render import render
from talon.deploy.schemas import KUBERNETES_VERSION, Finding, schema_findings

PROG = "python -m talon.deploy.validate"


def label(obj: dict[str, Any]) -> str:
    """`Kind/name` of an object (`?` for what it lacks)."""
    return f"{obj.get('kind', '?')}/{(obj.get('metadata') or {}).get('name', '?')}"


def validate_objects(objects: Sequence[dict[str, Any]], kubernetes_version: str = KUBERNETES_VERSION
                     ) -> list[list[Finding]]:
    """The findings of each object of one rendering, in its order: schema first, then the project's rules."""
    images = checks.check_images(objects)
    return [schema_findings(obj, kubernetes_version) + checks.check_security(obj) + checks.check_serve_config(obj)
            + checks.check_runtime_env(obj) + image for obj, image in zip(objects, images, strict=True)]


def report(folder: Path, kubernetes_version: str = KUBERNETES_VERSION) -> list[str]:
    """The lines `main` prints for one kustomization folder (see the module docstring); `InputError` when it
    does not render."""
    objects = render(folder)
    return [line for obj, found in zip(objects, validate_objects(objects, kubernetes_version), strict=True)
            for line in ([f"{folder}: {label(obj)}: {path}: {message}" for path, message in found]
                         or [f"{folder}: {label(obj)}: valid"])]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    parser.add_argument("folders", metavar="DIR", type=Path, nargs="+", help="a folder with a kustomization.yaml")
    parser.add_argument("--kubernetes-version", default=KUBERNETES_VERSION, help="of the built-in schemas")
    args = parser.parse_args(argv)

    def run() -> int:
        lines = [line for folder in args.folders for line in report(folder, args.kubernetes_version)]
        print("\n".join(lines))
        return 0 if all(line.endswith(": valid") for line in lines) else 2

    return reporting_input_errors(PROG, run)


if __name__ == "__main__":
    sys.exit(main())
