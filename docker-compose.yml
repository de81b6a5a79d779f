# ISPACE_TOKEN must be set in the environment (or an .env file):
#   ISPACE_TOKEN=$(python3 -c 'import secrets; print(secrets.token_urlsafe(24))') docker compose up
services:
  server:
    build: .
    command: ["ispace", "server", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      ISPACE_TOKEN: ${ISPACE_TOKEN:?set ISPACE_TOKEN}
      ISPACE_SERVER_DB_PATH: /data/runs.sqlite3
    volumes:
      - runs:/data
    ports:
      - "127.0.0.1:8000:8000"
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2)"]
      interval: 5s
      timeout: 3s
      retries: 10

  ugv:
    build: .
    command: ["ispace", "ugv", "--server", "ws://server:8000", "--id", "ugv1", "--truth-port", "8001", "--start", "0.3,0.3,0"]
    environment:
      ISPACE_TOKEN: ${ISPACE_TOKEN:?set ISPACE_TOKEN}
      ISPACE_UGV_TRUTH_HOST: 0.0.0.0
    depends_on:
      server:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 8001), 2)"]
      interval: 5s
      timeout: 3s
      retries: 10

  camera:
    build: .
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
