"""Atomic file writes: write to a temporary name in the same folder, then rename into place, so a crash never
leaves a half-written file under the final name. Output folders of the commands (`staged_output`): built under a
temporary name, and an existing one replaced only when the same command wrote everything it holds."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from talon.cli.errors import InputError

LEDGER = ".talon-output.json"
"""The marker of a command's output folder: which command wrote it and every entry it wrote."""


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
        old = dest.with_name(f".{dest.name}.{uuid.uuid4().hex}.old")  # a fresh name: nothing else is removed
        os.replace(dest, old)
        os.replace(finished, dest)
        shutil.rmtree(old)
    else:
        os.replace(finished, dest)
    return dest


def foreign_entry(present: list[str], ledger: Any, command: str) -> str | None:
    """The first (sorted) of the relative paths `present` in a folder that `command` did not write, by the folder's
    parsed `LEDGER` (`None` or anything malformed: none of them is the command's); `None` when all are its own."""
    valid = isinstance(ledger, dict) and ledger.get("command") == command and isinstance(ledger.get("entries"), list)
    ours = set(ledger["entries"]) if valid else set()
    return next((p for p in sorted(present) if p != LEDGER and p not in ours), None)


def folder_entries(folder: Path) -> list[str]:
    """Every file, folder and link under `folder` as a relative POSIX path (links are not followed)."""
    found = []
    for root, dirs, files in os.walk(folder):
        base = Path(root).relative_to(folder)
        found += [(base / name).as_posix() for name in [*dirs, *files]]
    return sorted(found)


def check_creatable(path: str | Path, flag: str) -> None:
    """Raise `InputError` naming `flag` when `path` cannot be made because one of its parents is not a folder."""
    parent = Path(path).absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"{flag} {path}: {parent} is not a folder")


def check_output(dest: str | Path, command: str, *, overwrite: bool = True, flag: str = "--out") -> None:
    """Raise `InputError` naming `dest` unless writing `command`'s output there deletes nothing of anyone else's:
    `dest` is absent, an empty folder, or (with `overwrite`) a folder `command` wrote before, its `LEDGER` listing
    everything in it. The message names the first entry it did not write; without `overwrite` any non-empty
    folder is refused, and the message says `--overwrite`."""
    dest = Path(dest)
    check_creatable(dest, flag)
    if not dest.exists() and not dest.is_symlink():
        return
    if not dest.is_dir() or dest.is_symlink():
        raise InputError(f"{flag} {dest}: exists and is not a folder; choose another {flag}")
    present = folder_entries(dest)
    if not present:
        return
    if not overwrite:
        raise InputError(f"{flag} {dest}: exists and is not empty; pass --overwrite to replace an earlier output of "
                         f"`{command}`")
    try:
        ledger = json.loads((dest / LEDGER).read_text())
    except (OSError, ValueError):
        ledger = None
    foreign = foreign_entry(present, ledger, command)
    if foreign is None:
        return
    ours = isinstance(ledger, dict) and ledger.get("command") == command
    what = f", which `{command}` did not write" if ours else f" and is not an earlier output of `{command}`"
    raise InputError(f"{flag} {dest}: holds {foreign}{what}; refusing to replace it (move it away or choose "
                     f"another {flag})")


def check_file_output(path: str | Path, card: str | Path, command: str, *, flag: str = "--out") -> None:
    """Raise `InputError` naming the file unless writing `command`'s file `path` and its JSON card `card` (which
    names it by `file` and `sha256`) overwrites nothing of anyone else's: each is absent, or `card` is such a card
    and `path` the very file it names."""
    path, card = Path(path), Path(card)
    check_creatable(path, flag)
    refuse = f"; refusing to overwrite it (move it away or choose another {flag})"
    if path.is_dir() or card.is_dir():
        raise InputError(f"{flag} {path}: {path if path.is_dir() else card} is a folder{refuse}")
    if not path.exists() and not card.exists():
        return
    try:
        recipe = json.loads(card.read_text())
    except (OSError, ValueError):
        recipe = None
    if not isinstance(recipe, dict) or recipe.get("file") != path.name:
        shown = card if card.exists() else path
        raise InputError(f"{flag} {path}: {shown} is not an earlier output of `{command}`{refuse}")
    if path.exists() and recipe.get("sha256") != file_sha256(path):
        raise InputError(f"{flag} {path}: not the file {card} records (its sha256 differs){refuse}")


@contextmanager
def staged_output(dest: str | Path, command: str, *, overwrite: bool = True, flag: str = "--out") -> Iterator[Path]:
    """A new folder beside `dest` to fill with `command`'s output, checked first (`check_output`). Once the block
    ends it gets its `LEDGER` and replaces `dest` (`replace_dir`); on an error it is removed."""
    dest = Path(dest)
    check_output(dest, command, overwrite=overwrite, flag=flag)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(f".{dest.name}.{uuid.uuid4().hex}.partial")
    tmp.mkdir()  # mode from the umask, like any new folder (mkdtemp's would be private)
    try:
        yield tmp
        atomic_write_json(tmp / LEDGER, {"command": command, "entries": folder_entries(tmp)})
        check_output(dest, command, overwrite=overwrite, flag=flag)  # again: something may have come meanwhile
        replace_dir(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
