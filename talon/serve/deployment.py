"""The Ray Serve deployment: a FastAPI ingress whose replicas batch model windows across concurrent requests,
and its application builders (`build_app` is the Serve config's `import_path: talon.serve:build_app`).

Each request is read and checked (`talon.serve.requests`), cropped and cut into windows of `T` frames by the
shared `PoseEstimator`; its model calls go to the replica's one batcher, the model thread of `SharedNetwork`,
so the windows of concurrent requests and streams share a forward pass (up to `max_batch_clips` windows).
Serve's `@serve.batch` in front of it measured no better under `benchmarks/serve_load.py` and is not used.
`WS /v1/stream` holds streaming sessions (`talon.serve.stream`) and `/ui` is a live viewer of them. Auth: with
`TALON_API_TOKEN` set in the replica's environment, `/v1/*` needs `Authorization: Bearer <token>` (a stream may
carry it in its opening message); `/healthz`, `/ui`, `/docs` and `/openapi.json` stay open (they reveal no model
data).
"""

import asyncio
import hmac
import logging
import math
import os
from importlib import resources
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import torch
from fastapi import Depends, Request, WebSocket
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse, Response
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi_offline import FastAPIOffline
from ray import serve
from ray.serve import Application

from talon.cli.errors import InputError
from talon.inference import ModelOutput, PoseEstimate, PoseEstimator
from talon.inference.source import resolve_model
from talon.serve.options import ServeOptions
from talon.serve.requests import Limits, RequestError, parse_pose_request
from talon.serve.schemas import ErrorResponse, ModelInfo, PoseRequest, PoseResponse, frame_pose_body
from talon.serve.shared_network import SharedNetwork
from talon.serve.stream import StreamHub, StreamLimits

logger = logging.getLogger("ray.serve")
UI = resources.files("talon.serve") / "ui"  # the live viewer (package data): static HTML and JS, no build step
TOKEN_ENV = "TALON_API_TOKEN"
# The scheme OpenAPI documents; without a token (or with another scheme) the route sees None and answers 401.
Bearer = Annotated[HTTPAuthorizationCredentials | None,
                   Depends(HTTPBearer(auto_error=False, description=f"the replica's {TOKEN_ENV}, when it has one"))]
ERRORS = {status: {"model": ErrorResponse} for status in (400, 401, 413, 415, 422)}
MULTIPART = {"type": "object", "required": ["frames", "camera"], "properties": {
    "frames": {"type": "array", "items": {"type": "string", "format": "binary"}},
    "camera": {"type": "string", "description": "CameraIn as JSON"},
    "boxes": {"type": "string", "description": "[[x0, y0, x1, y1], ...] as JSON, one box per frame"}}}

# FastAPIOffline: FastAPI whose /docs and /redoc serve Swagger UI's files from the installed package, not a CDN
# (ground stations and test benches are often offline).
app = FastAPIOffline(title="TALON pose service", version="1", description=(
    "6-DoF spacecraft pose from image sequences. Pose is body -> camera, quaternion (x, y, z, w) with w >= 0, "
    "translation in metres; pixels follow OpenCV. Without boxes the crop comes from a first pass over the "
    "letterboxed full frames. Any number of frames up to the limit: windows of the model's clip length cover "
    "every frame once (fewer frames are padded with the last one)."))


@app.exception_handler(RequestError)
async def _request_error(_: Request, err: RequestError) -> JSONResponse:
    headers = {"WWW-Authenticate": "Bearer"} if err.status == 401 else None
    return JSONResponse({"detail": [{"field": f, "message": m} for f, m in err.problems]}, err.status,
                        headers=headers)


# `POST /v1/pose` reads its body by hand: one operation that takes JSON or multipart/form-data is outside what
# FastAPI's declared parameters express (a body is JSON or form, fastapi/fastapi#990), and the 413 for a body
# over the limit comes before it is buffered: a declared body model is read and parsed whole first, at about 3x
# its size in memory, whatever the limit (`benchmarks/request_body.py`, docs/results.md "Measurements behind
# defaults"). The route declares both encodings in `openapi_extra`; this adds the JSON encoding's model, which no
# declared parameter names.
def _openapi() -> dict:
    """FastAPI's schema plus the request body's model (`PoseRequest` and the models it holds)."""
    if app.openapi_schema is None:
        schema = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
        request = PoseRequest.model_json_schema(ref_template="#/components/schemas/{model}")
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        components.update(request.pop("$defs", {}))
        components["PoseRequest"] = request
        app.openapi_schema = schema
    return app.openapi_schema


app.openapi = _openapi


def response_body(estimate: PoseEstimate, model: dict, decode_s: float) -> dict:
    """The JSON body of a pose response (`PoseResponse`)."""
    frames = [frame_pose_body(p) for p in estimate.poses]
    timings = {"decode": decode_s, **estimate.timings}
    return {"model": model, "frames": frames, "timings_ms": {k: 1000.0 * v for k, v in timings.items()}}


# Defined before `PoseService`: Serve pickles the deployment class when the decorator runs, with the module-level
# names its methods use that exist at that moment (one defined below it was a NameError in every replica).
def replica_device(options: ServeOptions) -> torch.device:
    """Where a replica's model runs: its CUDA device when it was given GPUs (Ray sets `CUDA_VISIBLE_DEVICES` to
    them, so it is `cuda:0`), the CPU otherwise. GPUs asked for where torch sees none is an error, not a silent
    CPU fallback; so is a GPU for the onnxruntime backends (their sessions are CPU-only)."""
    if options.gpus_per_replica == 0:
        return torch.device("cpu")
    if options.backend != "torch":
        raise InputError(f"gpus_per_replica: {options.gpus_per_replica} with backend {options.backend!r}; the ONNX "
                         "backends run on the CPU")
    if not torch.cuda.is_available():
        raise InputError(f"gpus_per_replica: {options.gpus_per_replica}, but torch sees no CUDA device on this "
                         "replica (a CPU build of torch, or no GPU node)")
    return torch.device("cuda", 0)


def replica_network(options: ServeOptions, folder: Path) -> SharedNetwork:
    """The model in `folder` as `options` say, loaded on the replica's one model thread, which then runs every
    torch operation of the replica (`talon.serve.shared_network`)."""
    overrides = {"model.backbone.weights": options.backbone_weights} if options.backbone_weights else {}
    device = replica_device(options)
    return SharedNetwork(lambda: PoseEstimator.load(folder, options.backend, overrides, options.threads, device),
                         max_rows=options.max_batch_clips)


@serve.deployment
@serve.ingress(app)
class PoseService:
    """One replica: the model, loaded from `options.model`, warmed up before it takes traffic."""

    def __init__(self, options: dict) -> None:
        self.options = ServeOptions.model_validate(options)
        torch.set_num_threads(self.options.threads)
        self.source = resolve_model(self.options.model, self.options.tracking_uri, self.options.cache_dir,
                                    self.options.backend)
        self.network = replica_network(self.options, self.source.folder)  # for /v1/pose and every stream
        self.estimator = self.network.estimator
        windows = math.ceil(self.options.max_frames / self.estimator.clip_len)
        if windows > self.options.max_batch_clips:
            raise InputError(f"max_batch_clips: {self.options.max_batch_clips} is below the {windows} windows of "
                             f"T={self.estimator.clip_len} that max_frames={self.options.max_frames} needs")
        self.limits = Limits(self.options.max_frames, int(self.options.max_payload_mb * 1e6), self.options.threads)
        self.token = os.environ.get(TOKEN_ENV) or None
        self.model_ref = {"name": self.source.name, "version": self.source.version, "uri": self.source.uri}
        o = self.options
        self.streams = StreamHub(self.estimator, StreamLimits(int(o.stream_max_frame_mb * 1e6), o.stream_max_frames,
                                                              o.stream_idle_s, o.stream_max_sessions),
                                 self.token, self.model_ref)
        warm = self.estimator.warm_up()
        self.estimator.self_check()
        logger.info("TALON model %s (version %s) from %s ready on %s (%s); warm-up %.2f s, auth %s", self.source.name,
                    self.source.version, self.source.folder, self.estimator.backend, self.estimator.precision, warm,
                    "on" if self.token else "off")

    def check_health(self) -> None:
        """Serve's periodic probe: raises (and the replica is replaced) when the model cannot run."""
        self.estimator.self_check()

    def _authorize(self, credentials: HTTPAuthorizationCredentials | None) -> None:
        if self.token is None:
            return
        given = credentials.credentials if credentials is not None else ""
        if not hmac.compare_digest(given.encode(), self.token.encode()):
            raise RequestError.one(401, "authorization", "missing or wrong bearer token")

    async def _predict(self, clips: np.ndarray) -> ModelOutput:
        """A request's windows `(W, T, S, S, 3)` -> the model's outputs, batched on the model thread with the
        calls of concurrent requests and streams; awaited from a thread so the event loop reads on."""
        return await asyncio.to_thread(self.estimator.predict, clips)

    @app.post("/v1/pose", response_model=PoseResponse, responses=ERRORS, openapi_extra={"requestBody": {
        "required": True, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/PoseRequest"}},
                                      "multipart/form-data": {"schema": MULTIPART}}}})
    async def pose(self, request: Request, credentials: Bearer) -> JSONResponse:
        """Poses of posted frames: JSON (`PoseRequest`) or multipart/form-data (`frames` files, `camera` JSON)."""
        self._authorize(credentials)
        data = await parse_pose_request(request, self.limits)
        estimate = await self.estimator.estimate(data.images, data.camera, data.boxes, predict=self._predict)
        return JSONResponse(response_body(estimate, self.model_ref, data.decode_s))

    @app.get("/v1/model", response_model=ModelInfo, responses=ERRORS)
    async def model_info(self, credentials: Bearer) -> dict:
        """The served model: registry name and version, keypoint model, input size and clip length."""
        self._authorize(credentials)
        cfg, kp = self.estimator.cfg, self.estimator.keypoints
        return {"model": self.model_ref, "keypoints": {"names": list(kp.names), "points_3d": kp.points.tolist(),
                                                       "diameter": kp.diameter},
                "input_size": self.estimator.size, "clip_len": self.estimator.clip_len,
                "backbone": cfg.model.backbone.name,
                "adapter": {"placement": cfg.model.adapter.placement, "depth": cfg.model.adapter.depth},
                "backend": self.estimator.backend, "precision": self.estimator.precision,
                "max_frames": self.limits.max_frames,
                "max_payload_bytes": self.limits.max_payload_bytes,
                "crop_without_boxes": "full" if cfg.data.crop == "full" else "two-pass"}

    @app.websocket("/v1/stream")
    async def stream(self, websocket: WebSocket) -> None:
        """A streaming pose session (`talon.serve.stream`): an opening JSON message, then frames, each answered
        with its pose from the causal window of the last T frames."""
        await self.streams.serve(websocket)

    @app.get("/ui", include_in_schema=False)
    async def viewer(self) -> Response:
        """The live viewer page (open: static files; the API calls it makes carry the user's token)."""
        return Response((UI / "index.html").read_bytes(), media_type="text/html")

    @app.get("/ui/viewer.js", include_in_schema=False)
    async def viewer_script(self) -> Response:
        return Response((UI / "viewer.js").read_bytes(), media_type="text/javascript")

    @app.get("/healthz")
    async def healthz(self) -> dict:
        """Liveness and readiness (open without a token): the replica is up and its model ran at start-up;
        `streams` counts the stream sessions it holds now, `model_calls` the model's batched calls and the
        callers' calls they served since start-up, and the median milliseconds of its recent passes by kind."""
        return {"status": "ok", "model": self.model_ref, "replica": serve.get_replica_context().replica_id.unique_id,
                "streams": len(self.streams.sessions),
                "model_calls": {"batches": self.network.batches, "served": self.network.served,
                                "pass_ms": self.network.pass_ms()}}


def pose_app(options: ServeOptions, runtime_env: dict[str, Any] | None = None) -> Application:
    """The pose service with `options.replicas` replicas of `options.cpus_per_replica` CPUs (and
    `options.gpus_per_replica` GPUs) each; `runtime_env` (e.g. `env_vars`) applies to the replicas."""
    actor = {"num_cpus": options.cpus_per_replica, "num_gpus": options.gpus_per_replica,
             **({"runtime_env": runtime_env} if runtime_env else {})}
    return PoseService.options(num_replicas=options.replicas, max_ongoing_requests=options.max_ongoing_requests,
                               health_check_period_s=options.health_check_period_s,
                               ray_actor_options=actor).bind(options.model_dump())


def build_app(args: dict[str, Any]) -> Application:
    """Serve's application builder: `args` are `ServeOptions` fields (e.g. `model: models:/talon@champion`)."""
    return pose_app(ServeOptions.model_validate(args))
