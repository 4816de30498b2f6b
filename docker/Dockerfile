# The whole project in one image: ROS 2 Jazzy (PyPI wheels), the simulator, the agents.
# Build from the repository root (the build context is the repo, not docker/):
#   docker build -f docker/Dockerfile -t escort-teams .
#   docker run --rm escort-teams            # runs the demo (make demo-only)
FROM python:3.11-slim

# make: the demo command lives in the Makefile (DEMO_CMD), the one place it is defined.
# cmake + g++: setup.sh builds tf2_msgs (no wheel exists) from ros_ws/interfaces/.
RUN apt-get update \
 && apt-get install -y --no-install-recommends make cmake g++ \
 && rm -rf /var/lib/apt/lists/*

# CPU-only torch: the plain PyPI torch wheel for Linux pulls several GB of CUDA libraries.
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
ENV VENV=/opt/venv \
    PIP_EXTRA_INDEX_URL=${TORCH_INDEX} \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONUNBUFFERED=1
ENV PATH=/opt/venv/bin:${PATH} \
    AMENT_PREFIX_PATH=/opt/venv \
    RMW_IMPLEMENTATION=rmw_fastrtps_cpp

WORKDIR /app

# Dependencies first, in their own layer, so code edits do not reinstall them.
COPY requirements.txt ./
RUN python -m venv "$VENV" \
 && "$VENV/bin/pip" install --upgrade pip \
 && "$VENV/bin/pip" install -r requirements.txt

# The repository (docker/Dockerfile.dockerignore keeps .venv, .git, runs/ ... out), then the
# same install path as on a workstation; pip finds the requirements already satisfied. setup.sh
# also builds tf2_msgs and fills numba's cache (escort_sim/__pycache__) at build time; a host
# with another CPU model recompiles once at the first run (escort-teams says so on stderr).
COPY . .
RUN ./setup.sh

CMD ["make", "demo-only"]
