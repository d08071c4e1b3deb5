# Bike Lab's dashboard in one container: one process (`bikelab serve`, one worker),
# listening on 0.0.0.0:8000.
#
#   docker build -t bikelab .
#   docker run -p 8000:8000 bikelab
#
# The install is README's: a venv and `pip install .`, without the test extras. On a
# network where pip cannot reach its index, put the project's and its dependencies' wheels
# in ./wheels (pip wheel / pip download on the host) and build with
# --build-arg PIP_NO_INDEX=1: the same steps then install from ./wheels alone.

FROM debian:bookworm-slim AS base
ENV DEBIAN_FRONTEND=noninteractive \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3 \
 && rm -rf /var/lib/apt/lists/* /var/cache/apt/*.bin /var/cache/apt/archives/*.deb

FROM base AS build
# 1: install from ./wheels only, never from the index.
ARG PIP_NO_INDEX=0
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3-venv \
 && rm -rf /var/lib/apt/lists/*
COPY . /src
RUN python3 -m venv /opt/bikelab \
 && PIP_NO_INDEX="$PIP_NO_INDEX" PIP_FIND_LINKS=/src/wheels PIP_DISABLE_PIP_VERSION_CHECK=1 \
    /opt/bikelab/bin/pip install --no-cache-dir /src \
 && /opt/bikelab/bin/pip uninstall -y -q pip setuptools

FROM base
COPY --from=build /opt/bikelab /opt/bikelab
RUN useradd --system --no-create-home --home-dir /nonexistent bikelab \
 && /opt/bikelab/bin/python -c "import app.web.serving"
# Port forwarding can make every client appear as 127.0.0.1 (rootless Podman,
# --network host): in the container, loopback is a student like any other.
ENV PATH=/opt/bikelab/bin:$PATH \
    BIKELAB_HOST=0.0.0.0 \
    BIKELAB_PORT=8000 \
    BIKELAB_TRUST_LOOPBACK=false
USER bikelab
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
  CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/api/health' % os.environ.get('BIKELAB_PORT', '8000'), timeout=4)"]
CMD ["bikelab", "serve"]
