# One image for the three processes; docker-compose.yml picks the command.
# BASE is any Debian-like image with python3 (>= 3.11) and its venv module: the default,
# or one made without a registry by debootstrap (docker/smoke.sh), whose Debian python3
# has neither the `python` nor the `pip` name. Both get the same venv, /opt/venv.
ARG BASE=python:3.11-slim

# The build stage: scikit-fmm has no Linux wheels on PyPI, so pip compiles it (C++,
# against Python.h: python:3.11-slim ships the headers, Debian's python3 needs
# python3-dev). The compiler stays in this stage.
FROM ${BASE} AS build
# PATH is spelt out: an imported base image (podman import) carries no PATH to extend.
ENV PYTHONDONTWRITEBYTECODE=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
RUN headers=$(python3 -c 'import os, sysconfig; print(os.path.exists(os.path.join(sysconfig.get_paths()["include"], "Python.h")))') \
    && apt-get update \
    && apt-get install -y --no-install-recommends g++ $([ "$headers" = True ] || echo python3-dev) \
    && rm -rf /var/lib/apt/lists/* \
    && python3 -m venv /opt/venv
# The dependencies only: this stage, and the image's copy of its venv, are rebuilt when
# pyproject.toml changes, not when the code does.
WORKDIR /app
COPY pyproject.toml ./
RUN python3 -c 'import tomllib; print("\n".join(tomllib.load(open("pyproject.toml", "rb"))["project"]["dependencies"]))' > requirements.txt \
    && pip install -r requirements.txt

# The image: the venv, the project (pure Python: no compiler), iproute2 for
# docker-compose.netem.yml's tc.
FROM ${BASE}
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
# /data is the run store's volume: created here, owned by the user the server runs as,
# so that a new named volume takes that owner (an empty one would be root's).
RUN apt-get update && apt-get install -y --no-install-recommends iproute2 && rm -rf /var/lib/apt/lists/* \
    && useradd --create-home ispace \
    && mkdir -p /data && chown ispace:ispace /data
COPY --from=build /opt/venv /opt/venv
COPY docker/netem-entrypoint.sh /usr/local/bin/netem-entrypoint
WORKDIR /app
COPY pyproject.toml README.md ./
COPY shared ./shared
COPY server ./server
COPY ugv_client ./ugv_client
COPY camera_sim ./camera_sim
COPY experiments ./experiments
COPY netem ./netem
COPY ispace_cli ./ispace_cli
# Installed into the venv, the sources are not needed: what runs is the venv's copy.
RUN pip install --no-deps . && cd / && rm -rf /app && ispace --help > /dev/null
USER ispace
WORKDIR /home/ispace
EXPOSE 8000 8001
CMD ["ispace", "server"]
