"""A Python client of the pose service's stream (`WS /v1/stream`, protocol in `talon.serve.stream`), synchronous,
and the `talon stream` command that sends a folder of frames through it and prints each pose as it arrives.

    with StreamClient("http://127.0.0.1:8000", camera) as stream:   # camera: CameraIn fields as a dict
        for path in sorted(Path("frames").glob("*.png")):
            answer = stream.send(path.read_bytes())                  # {"type": "pose", "q": [...], ...}
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit, urlunsplit

from websockets.exceptions import ConnectionClosed, InvalidHandshake
from websockets.sync.client import ClientConnection, connect

from talon.cli.errors import InputError
from talon.data.dense import SUFFIX as DENSE_SUFFIX

TOKEN_ENV = "TALON_API_TOKEN"
FRAME_SUFFIXES = (".png", ".jpg", ".jpeg")


class StreamClosed(Exception):
    """The server closed the stream: `code` (`talon.serve.stream.CLOSE_CODES`) and `reason`."""

    def __init__(self, code: int | None, reason: str) -> None:
        super().__init__(f"stream closed by the server ({code}): {reason}")
        self.code, self.reason = code, reason


def _closed(err: ConnectionClosed) -> StreamClosed:
    rcvd = err.rcvd
    return StreamClosed(rcvd.code if rcvd else None, rcvd.reason if rcvd else "no close frame")


def stream_url(url: str) -> str:
    """`http(s)://host[:port][/prefix]` or `ws(s)://...` -> the `ws(s)://.../v1/stream` address."""
    parts = urlsplit(url)
    scheme = {"http": "ws", "https": "wss", "ws": "ws", "wss": "wss"}.get(parts.scheme)
    if scheme is None or not parts.netloc:
        raise InputError(f"--url {url!r}: expected http(s):// or ws(s):// and a host")
    path = parts.path.rstrip("/")
    path = path if path.endswith("/v1/stream") else f"{path}/v1/stream"
    return urlunsplit((scheme, parts.netloc, path, "", ""))


class StreamClient:
    """One streaming session: opens on construction (the server's `ready` message is `self.ready`), `send`
    answers one frame, `close` (or the `with` block's end) ends it. `token` goes in the Authorization header, or
    with `token_in_message` in the opening message, as a browser sends it. A `url` where no pose service
    answers raises `InputError` naming it."""

    def __init__(self, url: str, camera: Mapping[str, Any], box: list[float] | None = None,
                 token: str | None = None, options: Mapping[str, Any] | None = None, timeout: float = 60.0,
                 token_in_message: bool = False) -> None:
        headers = {"Authorization": f"Bearer {token}"} if token and not token_in_message else None
        self.timeout = timeout
        address = stream_url(url)
        try:
            self.ws: ClientConnection = connect(address, additional_headers=headers, open_timeout=timeout,
                                                max_size=None, compression=None, proxy=None)
        except (OSError, InvalidHandshake) as err:  # refused, unresolvable, timed out, or not the stream's route
            raise InputError(f"--url {url}: no pose service stream answers at {address} ({err})") from err
        opening: dict[str, Any] = {"camera": dict(camera), "box": box, "options": dict(options or {})}
        if token and token_in_message:
            opening["token"] = token
        try:
            self.ws.send(json.dumps(opening))
        except ConnectionClosed as err:  # refused at once (a full replica)
            raise _closed(err) from err
        self.ready = self._receive()

    def _receive(self) -> dict[str, Any]:
        try:
            return json.loads(self.ws.recv(timeout=self.timeout))
        except ConnectionClosed as err:
            raise _closed(err) from err

    def send(self, frame: bytes | str, box: list[float] | None = None) -> dict[str, Any]:
        """One frame (PNG / JPEG bytes as a binary message; a str is sent as base64 JSON with `box`) -> the
        server's `pose` or `error` answer. `StreamClosed` if the server closed the stream."""
        if isinstance(frame, bytes) and box is not None:
            raise InputError("box: send the frame as base64 text to give it a box")
        try:
            self.ws.send(json.dumps({"frame": frame, "box": box}) if isinstance(frame, str) else frame)
        except ConnectionClosed as err:
            raise _closed(err) from err
        return self._receive()

    def close(self) -> None:
        self.ws.close()

    def __enter__(self) -> StreamClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def frame_files(folder: Path) -> list[Path]:
    """The PNG / JPEG files of `folder` in name order (the stream's time order), without dense-label files."""
    if not Path(folder).is_dir():
        raise InputError(f"--frames {folder}: not a folder")
    files = sorted(p for p in Path(folder).iterdir()
                   if p.suffix.lower() in FRAME_SUFFIXES and not p.name.endswith(DENSE_SUFFIX))
    if not files:
        raise InputError(f"--frames {folder}: no {', '.join(FRAME_SUFFIXES)} files")
    return files


def read_camera(path: Path) -> dict[str, Any]:
    """A camera JSON file: `K` (3x3), `dist` (optional), `width`, `height` (the request's `camera` object)."""
    try:
        camera = json.loads(Path(path).read_text())
    except (OSError, ValueError) as err:
        raise InputError(f"--camera {path}: cannot read it as JSON: {err}") from err
    missing = [k for k in ("K", "width", "height") if not isinstance(camera, dict) or k not in camera]
    if missing:
        raise InputError(f"--camera {path}: missing {', '.join(missing)}")
    return camera


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--url", default="http://127.0.0.1:8000", help="the service (default: %(default)s, where "
                   "`talon serve` listens by default)")
    p.add_argument("--frames", required=True, type=Path, help="folder of PNG / JPEG frames, sent in name order")
    p.add_argument("--camera", required=True, type=Path, help="camera JSON: K, dist, width, height")
    p.add_argument("--box", type=float, nargs=4, metavar=("X0", "Y0", "X1", "Y1"), help="box in the first frame")
    p.add_argument("--fps", type=float, default=0.0, help="send at this rate (0: as fast as answers come)")
    p.add_argument("--no-cache", action="store_true", help="run the prefix blocks on the whole window each time")
    p.add_argument("--json", action="store_true", help="print each answer as a JSON line")


def run(args: argparse.Namespace) -> int:
    """`talon stream`; the server closing the stream (a camera or frame it refuses) is an `InputError`."""
    try:
        return _stream(args)
    except StreamClosed as err:
        raise InputError(f"--url {args.url}: {err}") from err


def _stream(args: argparse.Namespace) -> int:
    if args.fps < 0:
        raise InputError(f"--fps: expected 0 or more, got {args.fps}")
    files = frame_files(args.frames)
    camera = read_camera(args.camera)
    period = 1.0 / args.fps if args.fps > 0 else 0.0
    with StreamClient(args.url, camera, box=args.box, token=os.environ.get(TOKEN_ENV) or None,
                      options={"cache": not args.no_cache}) as stream:
        print(f"stream {stream.ready['session']}: T={stream.ready['clip_len']}, cache "
              f"{'on' if stream.ready['cache'] else 'off'}, {len(files)} frames from {args.frames}", flush=True)
        start = time.perf_counter()
        for i, path in enumerate(files):
            time.sleep(max(0.0, start + i * period - time.perf_counter()))
            sent = time.perf_counter()
            answer = stream.send(path.read_bytes())
            latency_ms = 1000.0 * (time.perf_counter() - sent)
            if args.json:
                print(json.dumps({**answer, "file": path.name, "latency_ms": latency_ms}), flush=True)
            elif answer["type"] == "error":
                print(f"{path.name}: error: {answer['error']}", flush=True)
            else:
                q, t = (", ".join(f"{v:.4f}" for v in answer[k]) for k in ("q", "t"))
                pnp = "ok" if answer["pnp_ok"] else "failed"
                print(f"{answer['index']:5d} {path.name}: q=({q}) t=({t}) m, pnp {pnp}, crop {answer['crop_source']}, "
                      f"{latency_ms:.1f} ms", flush=True)
    return 0
