"""Storage locations: a local folder or an object-store URI (`s3://bucket/prefix`, or any scheme pyarrow's
filesystem layer knows) for Ray Train and Tune storage (checkpoints, experiment state), clip shards and
evaluation outputs.

Credentials and the endpoint come from the standard variables that pyarrow and boto3 read themselves
(`AWS_ENDPOINT_URL`, `AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`, `AWS_DEFAULT_REGION`, or an instance role);
the project keeps no copy of them. On a multi-node cluster every node needs them in its environment.
"""

from __future__ import annotations

from pathlib import Path

import pyarrow.fs as pafs
from ray.train import Checkpoint

from talon.errors import InputError
from talon.io import staged_dir


def is_remote(uri: str) -> bool:
    """True for a URI with a scheme other than `file://` (an object store), False for a local path."""
    return "://" in uri and not uri.startswith("file://")


def open_location(location: str | Path) -> tuple[pafs.FileSystem, str]:
    """The filesystem and the path within it of a local path or a URI."""
    loc = str(location)
    if is_remote(loc):
        try:
            return pafs.FileSystem.from_uri(loc)
        except (pafs.ArrowInvalid, OSError) as err:
            raise InputError(f"{loc}: not a storage URI pyarrow can open: {err}") from err
    return pafs.LocalFileSystem(), str(Path(loc.removeprefix("file://")).resolve())


def join(location: str | Path, *names: str) -> str:
    """`location/name/...`, for a URI as for a path."""
    return "/".join([str(location).rstrip("/"), *names])


def read_bytes(location: str | Path) -> bytes:
    """The whole file at `location`; a missing one raises FileNotFoundError naming it."""
    fs, path = open_location(location)
    if fs.get_file_info(path).type != pafs.FileType.File:
        raise FileNotFoundError(f"{location}: no such file")
    with fs.open_input_stream(path) as stream:
        return stream.read()


def list_files(location: str | Path) -> list[str]:
    """The files under `location`, as paths relative to it (empty when there is nothing there)."""
    fs, root = open_location(location)
    if fs.get_file_info(root).type != pafs.FileType.Directory:
        return []
    infos = fs.get_file_info(pafs.FileSelector(root, recursive=True))
    return sorted(i.path[len(root):].lstrip("/") for i in infos if i.type == pafs.FileType.File)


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
    (default `<workdir>/ray_results`). A URI pyarrow cannot open is refused here, naming it."""
    if storage is None:
        return str((Path(workdir) / "ray_results").resolve())
    fs, path = open_location(storage)
    return path if isinstance(fs, pafs.LocalFileSystem) else storage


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
