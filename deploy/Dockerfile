# The image of deploy/rayjob.yaml's head and workers: Python, the project and exactly the versions pinned in
# constraints.txt (torch, ray, mujoco, ...), with the `phased-amp` command on the PATH.
#   docker build -f deploy/Dockerfile -t phased-amp:0.1.0 .
# torch comes from PyPI (CUDA builds, for a GPU learner); for CPU-only nodes a far smaller image:
#   docker build -f deploy/Dockerfile --build-arg TORCH_INDEX=https://download.pytorch.org/whl/cpu -t phased-amp:0.1.0-cpu .
FROM python:3.11-slim

# KubeRay's health probes run wget in the container.
RUN apt-get update && apt-get install -y --no-install-recommends wget && rm -rf /var/lib/apt/lists/*

ARG TORCH_INDEX=
WORKDIR /opt/phased-amp
COPY pyproject.toml constraints.txt README.md LICENSE ./
COPY protocol protocol
COPY nets nets
COPY motions motions
COPY balancer balancer
COPY actors actors
COPY learner learner
RUN pip install --no-cache-dir ${TORCH_INDEX:+--extra-index-url $TORCH_INDEX} -c constraints.txt . \
    && pip check \
    && phased-amp ray-config

# Ray's images run as uid 1000 (KubeRay's examples and security contexts assume it).
RUN useradd --create-home --uid 1000 ray && mkdir -p /runs && chown ray /runs
USER ray
WORKDIR /home/ray
