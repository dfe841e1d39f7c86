"""Storage locations: a local folder or an object-store URI (`s3://bucket/prefix`, or any scheme pyarrow's
filesystem layer knows) for Ray Train and Tune storage (checkpoints, experiment state), clip shards and
evaluation outputs.

Credentials and the endpoint come from the standard variables that pyarrow and boto3 read themselves
(`AWS_ENDPOINT_URL`, `AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`, `AWS_DEFAULT_REGION`, or an instance role);
the project keeps no copy of them. On a multi-node cluster every node needs them in its environment.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import pyarrow as pa
import pyarrow.fs as pafs

from talon.cli.errors import InputError
from talon.storage.files import LEDGER, foreign_entry, staged_dir

if TYPE_CHECKING:  # not imported at run time: Ray Data's loader actors read shards here and need no Ray Train
    from ray.train import Checkpoint


def is_remote(uri: str) -> bool:
    """True for a URI with a scheme other than `file://` (an object store), False for a local path."""
    return "://" in uri and not uri.startswith("file://")


def open_location(location: str | Path) -> tuple[pafs.FileSystem, str]:
    """The filesystem and the path within it of a local path or a URI."""
    loc = str(location)
    if is_remote(loc):
        try:  # an unknown scheme is ArrowInvalid; S3 with no endpoint resolves the bucket's region: OSError
            return pafs.FileSystem.from_uri(loc)
        except (pa.ArrowInvalid, OSError) as err:
            raise InputError(f"{loc}: cannot open this storage URI ({err}); for S3 set AWS_ENDPOINT_URL and the "
                             "credentials, or give a local folder") from err
    return pafs.LocalFileSystem(), str(Path(loc.removeprefix("file://")).resolve())


def file_info(fs: pafs.FileSystem, path: str, location: str | Path) -> pafs.FileInfo:
    """`fs.get_file_info(path)`; an object store that cannot be reached raises `InputError` naming `location`."""
    try:
        return fs.get_file_info(path)
    except OSError as err:
        raise InputError(f"{location}: cannot reach this storage: {err}") from err


def join(location: str | Path, *names: str) -> str:
    """`location/name/...`, for a URI as for a path."""
    return "/".join([str(location).rstrip("/"), *names])


def read_bytes(location: str | Path) -> bytes:
    """The whole file at `location`; a missing one raises FileNotFoundError naming it."""
    fs, path = open_location(location)
    if file_info(fs, path, location).type != pafs.FileType.File:
        raise FileNotFoundError(f"{location}: no such file")
    with fs.open_input_stream(path) as stream:
        return stream.read()


def list_files(location: str | Path) -> list[str]:
    """The files under `location`, as paths relative to it (empty when there is nothing there)."""
    fs, root = open_location(location)
    if file_info(fs, root, location).type != pafs.FileType.Directory:
        return []
    infos = fs.get_file_info(pafs.FileSelector(root, recursive=True))
    return sorted(i.path[len(root):].lstrip("/") for i in infos if i.type == pafs.FileType.File)


def check_remote_output(location: str, command: str) -> None:
    """`talon.storage.files.check_output` for an object-store `location`: refused, naming the first file there that
    `command` did not write, unless it is empty or holds only an earlier output of `command`."""
    files = list_files(location)
    ledger = None
    if LEDGER in files:
        try:
            ledger = json.loads(read_bytes(join(location, LEDGER)))
        except ValueError:
            ledger = None
    foreign = foreign_entry(files, ledger, command)
    if foreign is not None:
        raise InputError(f"--out {location}: holds {foreign}, which `{command}` did not write; refusing to replace "
                         "it (choose another --out)")


def upload_folder(local: Path, location: str, last: str | None = None, prune: bool = False) -> None:
    """Copy the files of the local folder `local` to `location`, the file named `last` after all the others (a
    marker of completeness, such as a manifest: readers who find it find everything it lists). `prune` then
    deletes the files under `location` that `local` does not have (those of an earlier upload)."""
    fs, root = open_location(location)
    files = sorted(p for p in Path(local).rglob("*") if p.is_file())
    for path in sorted(files, key=lambda p: p.name == last):
        pafs.copy_files(str(path), f"{root}/{path.relative_to(local).as_posix()}",
                        source_filesystem=pafs.LocalFileSystem(), destination_filesystem=fs)
    if prune:
        keep = {p.relative_to(local).as_posix() for p in files}
        for stale in set(list_files(location)) - keep:
            fs.delete_file(f"{root}/{stale}")


def storage_uri(storage: str | None, workdir: Path) -> str:
    """The storage to give Ray: `storage` as given when it is a URI, an absolute local folder otherwise
    (default `<workdir>/ray_results`). A URI pyarrow cannot open or reach is refused here, naming it."""
    if storage is None:
        return str((Path(workdir) / "ray_results").resolve())
    try:
        fs, path = open_location(storage)
    except InputError as err:
        raise InputError(f"--storage {err}") from err
    if isinstance(fs, pafs.LocalFileSystem):
        return path
    bucket = path.split("/", 1)[0]  # reachable, and its bucket there, before anything starts
    if file_info(fs, bucket, f"--storage {storage}").type == pafs.FileType.NotFound:
        raise InputError(f"--storage {storage}: no bucket {bucket!r} there; create it first")
    return storage


def local_checkpoint(checkpoint: Checkpoint, cache: Path) -> Path:
    """A local folder holding `checkpoint`: its own folder on local storage, else a copy downloaded into
    `cache/<checkpoint folder name>` (complete, or not there: it is fetched under a temporary name)."""
    if isinstance(checkpoint.filesystem, pafs.LocalFileSystem):
        return Path(checkpoint.path)
    dest = Path(cache) / Path(checkpoint.path).name
    with staged_dir(dest) as tmp:
        checkpoint.to_directory(str(tmp))
    return dest


def put_file(local: Path, checkpoint: Checkpoint) -> None:
    """Copy the file `local` into the checkpoint's own folder, wherever its storage is (an object-store put is
    atomic: readers see the old object or the new, never half of one)."""
    if isinstance(checkpoint.filesystem, pafs.LocalFileSystem) and Path(checkpoint.path) == Path(local).parent:
        return
    pafs.copy_files(str(local), f"{checkpoint.path}/{Path(local).name}",
                    source_filesystem=pafs.LocalFileSystem(), destination_filesystem=checkpoint.filesystem)
