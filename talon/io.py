"""Atomic file writes: write to a temporary name in the same folder, then rename into place, so a crash never
leaves a half-written file under the final name."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


def atomic_write_json(path: str | Path, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


def file_sha256(path: str | Path) -> str:
    """Hex sha256 of a file."""
    with Path(path).open("rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def read_json(path: str | Path, error: type[Exception] = ValueError, what: str = "file") -> Any:
    """Parse a JSON file; a missing or malformed one raises `error` naming the path (`what` says what it is)."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError as err:
        raise error(f"{path}: {what} not found") from err
    except json.JSONDecodeError as err:
        raise error(f"{path}: {what} is not valid JSON: {err}") from err


@contextmanager
def staged_dir(dest: str | Path) -> Iterator[Path]:
    """A new temporary folder beside `dest` to fill: once the block ends it replaces `dest` (`replace_dir`); on an
    error it is removed. Either way `dest` is never half-written."""
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=dest.parent, prefix=f".{dest.name}."))
    try:
        yield tmp
        replace_dir(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def replace_dir(finished: Path, dest: Path) -> Path:
    """Move the complete folder `finished` to `dest`. An existing `dest` is moved aside first and removed last,
    so at every moment either the old or the new folder is in place, never neither."""
    if dest.exists():
        old = dest.with_name(f".{dest.name}.old")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(dest, old)
        os.replace(finished, dest)
        shutil.rmtree(old)
    else:
        os.replace(finished, dest)
    return dest
