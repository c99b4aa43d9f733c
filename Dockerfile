# EZREAL services image: one image, every role (`ezreal router`, `ezreal run <role>`).
#   docker build -t ezreal .                                    # CPU (robot)
#   docker build -t ezreal:gpu --build-arg TORCH_INDEX_URL=https://download.pytorch.org/whl/cu128 .
# compose.yaml builds both. docs/deployment.md: certificates, profiles, remote perception.
FROM python:3.11-slim

# CPU wheels by default: an unpinned torch from PyPI pulls a multi-GB CUDA build onto the robot.
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ARG TORCH_VERSION=2.13.0

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MUJOCO_GL=egl \
    OMP_NUM_THREADS=1 \
    MKL_NUM_THREADS=1 \
    OPENBLAS_NUM_THREADS=1 \
    EZREAL_TLS_DIR=/certs

# Mesa EGL for headless MuJoCo rendering (simulated base), glib for OpenCV, iproute2/can-utils to
# bring up and inspect can0 from the base driver's container, libusb for pyrealsense2 (the camera's).
RUN apt-get update \
 && apt-get install -y --no-install-recommends \
      libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libglib2.0-0 libgomp1 iproute2 can-utils libusb-1.0-0 \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/ezreal

RUN pip install --index-url "${TORCH_INDEX_URL}" "torch==${TORCH_VERSION}"

# Dependencies in their own layer, rebuilt only when pyproject.toml changes; with the `camera` extra
# (pyrealsense2, the camera service's RealSense source).
COPY pyproject.toml README.md ./
RUN python -c "import tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; \
print('\n'.join(p['dependencies'] + p['optional-dependencies']['camera']))" \
      | grep -v '^torch' > /tmp/requirements.txt \
 && pip install -r /tmp/requirements.txt

# Editable install: configs (config/) and shipped weights are found relative to the source tree.
COPY . .
RUN pip install --no-deps -e . && ezreal --help > /dev/null

# Certificates are mounted, never baked in (see .dockerignore): ezreal certs generate --out ./certs
VOLUME ["/certs"]
STOPSIGNAL SIGTERM
ENTRYPOINT []
CMD ["ezreal", "--help"]
