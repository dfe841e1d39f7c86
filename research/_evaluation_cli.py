"""The command line of the scripts that read one `talon evaluate` output folder (imported, not run)."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path


def evaluation_folder_main(doc: str, add_options: Callable[[argparse.ArgumentParser], None],
                           smoke_test: Callable[[], None],
                           report: Callable[[Path, argparse.Namespace], None]) -> None:
    """`script FOLDER [options]` runs `report(folder, args)`; `script --smoke-test` runs `smoke_test()`."""
    parser = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    parser.add_argument("folder", nargs="?", type=Path, help="a `talon evaluate` output folder")
    add_options(parser)
    parser.add_argument("--smoke-test", action="store_true")
    args = parser.parse_args()
    if args.smoke_test:
        smoke_test()
    elif args.folder is None:
        parser.error("folder: a `talon evaluate` output folder is needed (or --smoke-test)")
    else:
        report(args.folder, args)
