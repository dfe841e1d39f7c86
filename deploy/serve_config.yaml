# Ray Serve config of the TALON pose service: `serve deploy deploy/serve_config.yaml` (or `serve run` it) against
# a running Ray; a KubeRay RayService embeds this same file as its `serveConfigV2`. Application args are the
# fields of talon/serve/options.py (ServeOptions); unknown keys are rejected when the application is built.
#
# Loopback by default. In a cluster set http_options.host to 0.0.0.0 and put the Service (with TLS) in front.
# Auth: set TALON_API_TOKEN in the replicas' environment (a Kubernetes Secret as an env var of the worker pods,
# or runtime_env.env_vars below for a local test) and /v1/* requires `Authorization: Bearer <token>`;
# /healthz, /docs and /openapi.json stay open.
proxy_location: EveryNode
http_options:
  host: 127.0.0.1
  port: 8000
applications:
  - name: talon
    route_prefix: /
    import_path: talon.serve:build_app
    args:
      model: models:/talon@champion   # or a checkpoint folder, models:/talon/<version>, runs:/<id>/checkpoint
      backend: torch                # or onnx / onnx-int8: the version's `talon export` (onnxruntime, CPU)
      tracking_uri: http://127.0.0.1:5000   # the MLflow server (default: MLFLOW_TRACKING_URI of the replicas)
      # backbone_weights: /weights/dinov3_vits16_pretrain_lvd1689m.pth   # override the checkpoint's path
      max_frames: 64
      max_payload_mb: 50
      max_batch_clips: 16        # model windows of T frames per forward pass, across concurrent requests
      max_ongoing_requests: 16   # at least max_batch_clips
      replicas: 1
      cpus_per_replica: 1
      gpus_per_replica: 0   # GPUs per replica (Ray num_gpus); model and inputs on its CUDA device
      health_check_period_s: 10
