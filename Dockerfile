# One image for the three processes; docker-compose.yml picks the command.
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /app
COPY pyproject.toml README.md ./
COPY shared ./shared
COPY server ./server
COPY ugv_client ./ugv_client
COPY camera_sim ./camera_sim
COPY experiments ./experiments
COPY netem ./netem
COPY ispace_cli ./ispace_cli
COPY docker/netem-entrypoint.sh /usr/local/bin/netem-entrypoint
# /data is the run store's volume: created here, owned by the user the server runs as,
# so that a new named volume takes that owner (an empty one would be root's).
RUN apt-get update && apt-get install -y --no-install-recommends iproute2 && rm -rf /var/lib/apt/lists/* \
    && pip install . && useradd --create-home ispace \
    && mkdir -p /data && chown ispace:ispace /data
USER ispace
WORKDIR /home/ispace
EXPOSE 8000 8001
CMD ["ispace", "server"]
