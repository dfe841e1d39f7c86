# The TALON image for the Ray pods of deploy/k8s (head, GPU workers, RayJob submitter, Serve replicas).
# Build from the repository root (the build context is the repository; .dockerignore keeps work/, .venv/ out):
#   docker build -f deploy/docker/Dockerfile -t REGISTRY/talon:0.1.0 .
# Versions must stay inside pyproject.toml's ranges (tests/deploy checks): Ray 2.61 (`ray[...]>=2.60,<2.70`,
# and the manifests' `rayVersion`), Python 3.11 (`requires-python >=3.11`), torch 2.13 (`torch>=2.9,<2.15`)
# as the CUDA 12.8 build. The rayproject/ray GPU images carry CUDA and no torch, and run as user `ray`
# (uid 1000, gid 100), the uid the manifests' securityContext names.
ARG RAY_VERSION=2.61.0
ARG PYTHON_TAG=py311
FROM rayproject/ray:${RAY_VERSION}-${PYTHON_TAG}-gpu

ARG TORCH_VERSION=2.13.0
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cu128

USER 1000:100
# Created as `ray` (WORKDIR alone may create it owned by root), so the in-tree build below can write to it.
RUN mkdir -p /home/ray/talon
WORKDIR /home/ray/talon

# torch first, from the CUDA index, so that installing the package keeps it (its range admits it).
RUN pip install --no-cache-dir "torch==${TORCH_VERSION}" --index-url "${TORCH_INDEX_URL}"

COPY --chown=1000:100 pyproject.toml README.md ./
COPY --chown=1000:100 talon ./talon
RUN pip install --no-cache-dir . \
    && rm -rf build talon.egg-info \
    && python -c "import talon.serve.deployment, talon.train.tune"

# The entry scripts and search spaces a RayJob's `working_dir: /home/ray/talon` ships to the job.
COPY --chown=1000:100 ray_jobs ./ray_jobs
COPY --chown=1000:100 search_spaces ./search_spaces
COPY --chown=1000:100 deploy/serve_config.yaml ./deploy/serve_config.yaml
