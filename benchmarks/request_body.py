"""Why `POST /v1/pose` reads its body by hand: a declared FastAPI body model against the service's limit.

Two HTTP servers on loopback (uvicorn, one process each, so each one's peak RSS is its own), each with one
route taking a `PoseRequest` JSON body:
- `declared`: `async def pose(body: PoseRequest)`, FastAPI's declared body: it reads and parses the whole body
  before anything of the route runs, so a size limit can only be checked on what it already holds;
- `limited`: the service's route (`talon.serve.requests.read_body` under the same limit, then the same model),
  which answers 413 as soon as the declared or the received size passes the limit.

For bodies from the limit to several times it, it prints each server's answer, its time and its peak resident
memory (`VmHWM`) above its own idle peak. Bodies are sent in ascending size, so each peak is that size's.

    python benchmarks/request_body.py                       # the service's default limit, 50 MB, up to 8x
    python benchmarks/request_body.py --limit-mb 10 --sizes 1 2 4
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from pydantic import ValidationError

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from talon.cluster.head import free_port  # noqa: E402
from talon.serve.options import ServeOptions  # noqa: E402
from talon.serve.requests import RequestError, read_body  # noqa: E402
from talon.serve.schemas import PoseRequest  # noqa: E402

CHUNK = 1 << 20  # bytes per chunk the body is built of
CAMERA = {"K": [[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]], "width": 640, "height": 480}


def app(kind: str, limit: int) -> FastAPI:
    """The one-route application of `kind` (`declared` or `limited`), with `GET /peak` reporting `VmHWM` bytes.
    (The routes' annotations must name module-level types: FastAPI resolves them in the module's globals.)"""
    api = FastAPI()

    @api.get("/peak")
    def peak() -> dict:
        status = Path("/proc/self/status").read_text()
        kb = next(int(line.split()[1]) for line in status.splitlines() if line.startswith("VmHWM:"))
        return {"bytes": kb * 1024}

    if kind == "declared":
        @api.post("/v1/pose")
        async def declared(body: PoseRequest) -> dict:
            return {"frames": len(body.frames)}
    else:
        @api.post("/v1/pose")
        async def limited(request: Request) -> JSONResponse:
            try:
                body = PoseRequest.model_validate_json(await read_body(request, limit))
            except RequestError as err:
                return JSONResponse({"detail": err.problems}, err.status)
            except ValidationError as err:
                return JSONResponse({"detail": str(err)}, 422)
            return JSONResponse({"frames": len(body.frames)})

    return api


def serve(kind: str, port: int, limit: int) -> None:
    import uvicorn

    uvicorn.run(app(kind, limit), host="127.0.0.1", port=port, log_level="warning")


def body_chunks(size: int) -> Iterator[bytes]:
    """A valid `PoseRequest` JSON of `size` bytes: one frame whose base64 text fills it, in chunks."""
    head = b'{"camera": ' + json.dumps(CAMERA).encode() + b', "frames": ["'
    tail = b'"]}'
    fill = size - len(head) - len(tail)
    yield head
    for start in range(0, fill, CHUNK):
        yield b"A" * min(CHUNK, fill - start)
    yield tail


def start(kind: str, limit: int) -> tuple[subprocess.Popen, str]:
    port = free_port()
    proc = subprocess.Popen([sys.executable, __file__, "--serve", kind, "--port", str(port),
                             "--limit-mb", str(limit / 1e6)])
    url = f"http://127.0.0.1:{port}"
    for _ in range(300):
        try:
            httpx.get(f"{url}/peak", timeout=1.0)
            return proc, url
        except httpx.TransportError:
            time.sleep(0.1)
    proc.kill()
    raise RuntimeError(f"the {kind} server did not start")


def measure(limit: int, sizes: list[float]) -> None:
    print(f"limit {limit / 1e6:.0f} MB; peak RSS above each server's idle peak")
    print("| route | body (MB) | status | seconds | peak RSS above idle (MB) |")
    print("|---|---|---|---|---|")
    for kind in ("declared", "limited"):
        proc, url = start(kind, limit)
        try:
            idle = httpx.get(f"{url}/peak").json()["bytes"]
            for factor in sizes:
                size = int(factor * limit)
                begin = time.perf_counter()
                # Content-Length is declared (httpx sends it for a sized body), as a client posting a file does.
                reply = httpx.post(f"{url}/v1/pose", content=b"".join(body_chunks(size)),
                                   headers={"content-type": "application/json"}, timeout=600.0)
                seconds = time.perf_counter() - begin
                peak = httpx.get(f"{url}/peak").json()["bytes"]
                print(f"| {kind} | {size / 1e6:.0f} | {reply.status_code} | {seconds:.2f} | "
                      f"{(peak - idle) / 1e6:.0f} |")
        finally:
            proc.terminate()
            proc.wait(timeout=30)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--limit-mb", type=float, default=ServeOptions.model_fields["max_payload_mb"].default)
    parser.add_argument("--sizes", type=float, nargs="+", default=[1.0, 2.0, 4.0, 8.0],
                        help="body sizes as multiples of the limit")
    parser.add_argument("--smoke-test", action="store_true", help="a 1 MB limit, bodies of 1 and 2 times it")
    parser.add_argument("--serve", choices=("declared", "limited"), help=argparse.SUPPRESS)
    parser.add_argument("--port", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    limit = int(args.limit_mb * 1e6)
    if args.serve:
        serve(args.serve, args.port, limit)
        return
    if args.smoke_test:
        limit, args.sizes = 1_000_000, [1.0, 2.0]
    measure(limit, args.sizes)


if __name__ == "__main__":
    main()
