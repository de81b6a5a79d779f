# ISPACE_TOKEN must be set in the environment (or an .env file):
#   ISPACE_TOKEN=$(python3 -c 'import secrets; print(secrets.token_urlsafe(24))') docker compose up
# Optional: ISPACE_BASE, the image to build on (default python:3.11-slim; docker/smoke.sh
# builds on a debootstrap one), ISPACE_IMAGE, the image's name (default ispace-nav), and
# ISPACE_PORT, the server's port on the host's loopback (default 8000).
# Under podman (podman-compose 1.0.3, no systemd), depends_on only orders the starts
# and the health checks are not run: the UGV and the camera retry their links until the
# server (and the UGV) listen, so the stack comes up the same (docs/operations.md#docker).
x-image: &image
  build:
    context: .
    args:
      BASE: ${ISPACE_BASE:-python:3.11-slim}
  image: ${ISPACE_IMAGE:-ispace-nav}

services:
  server:
    <<: *image
    command: ["ispace", "server", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      ISPACE_TOKEN: ${ISPACE_TOKEN:?set ISPACE_TOKEN}
      ISPACE_SERVER_DB_PATH: /data/runs.sqlite3
    volumes:
      - runs:/data
    ports:
      - "127.0.0.1:${ISPACE_PORT:-8000}:8000"
    healthcheck:
      test: ["CMD-SHELL", "python -c \"import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2)\""]
      interval: 5s
      timeout: 3s
      retries: 10

  ugv:
    <<: *image
    command: ["ispace", "ugv", "--server", "ws://server:8000", "--id", "ugv1", "--truth-port", "8001", "--start", "0.3,0.3,0"]
    environment:
      ISPACE_TOKEN: ${ISPACE_TOKEN:?set ISPACE_TOKEN}
      ISPACE_UGV_TRUTH_HOST: 0.0.0.0
    depends_on:
      server:
        condition: service_healthy
    healthcheck:
      test: ["CMD-SHELL", "python -c \"import socket; socket.create_connection(('127.0.0.1', 8001), 2)\""]
      interval: 5s
      timeout: 3s
      retries: 10

  camera:
    <<: *image
    command: ["ispace", "camera", "--server", "ws://server:8000", "--ugv-truth", "ws://ugv:8001", "--scene", "several-boxes"]
    environment:
      ISPACE_TOKEN: ${ISPACE_TOKEN:?set ISPACE_TOKEN}
    depends_on:
      server:
        condition: service_healthy
      ugv:
        condition: service_healthy

volumes:
  runs:
