# tcsr at scale: API + Celery workers + Redis (broker) + PostgreSQL (database),
# with one shared volume as the artifact store.
#
#   TCSR_TOKENS="alice:SECRET" docker compose up --build
#   docker compose up --scale worker=4                 # more CPU workers
#     (a job uses its container's cores, or its --cpus quota, divided by the
#     worker's --concurrency: give each worker `cpus:` when several share a host)
#   docker compose --profile gpu up worker-gpu         # a worker on the host's GPU
#
# The API listens on all interfaces, so auth is on: set TCSR_TOKENS
# ("user:token,...") or create tokens with `docker compose exec api tcsr token USER`.

x-tcsr-env: &tcsr-env
  TCSR_DATABASE_URL: postgresql+psycopg://tcsr:tcsr@postgres:5432/tcsr
  TCSR_BROKER_URL: redis://redis:6379/0
  TCSR_DATA_DIR: /data
  TCSR_AUTH: "on"
  TCSR_TOKENS: ${TCSR_TOKENS:-}
  TCSR_MAX_UPLOAD_BYTES: ${TCSR_MAX_UPLOAD_BYTES:-536870912}

services:
  api:
    build: .
    image: tcsr:latest
    command: ["tcsr", "serve", "--host", "0.0.0.0", "--port", "8000", "--no-worker"]
    environment: *tcsr-env
    ports: ["8000:8000"]
    volumes: ["artifacts:/data"]
    depends_on:
      postgres: {condition: service_healthy}
      redis: {condition: service_healthy}
    restart: unless-stopped

  worker:
    image: tcsr:latest
    command: ["tcsr", "worker", "--device", "auto"]
    environment: *tcsr-env
    volumes: ["artifacts:/data"]
    depends_on:
      api: {condition: service_started}
    restart: unless-stopped
    stop_grace_period: 2m   # a stopped job checkpoints; a killed one resumes anyway

  worker-gpu:
    profiles: ["gpu"]
    build:
      context: .
      args:
        TORCH_INDEX: https://download.pytorch.org/whl/cu124
    image: tcsr:gpu
    command: ["tcsr", "worker", "--device", "cuda"]
    environment: *tcsr-env
    volumes: ["artifacts:/data"]
    depends_on:
      api: {condition: service_started}
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
    restart: unless-stopped

  redis:
    image: redis:7-alpine
    command: ["redis-server", "--appendonly", "yes"]
    volumes: ["redis:/data"]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      retries: 10

  postgres:
    image: postgres:15-alpine
    environment:
      POSTGRES_USER: tcsr
      POSTGRES_PASSWORD: tcsr
      POSTGRES_DB: tcsr
    volumes: ["postgres:/var/lib/postgresql/data"]
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U tcsr"]
      interval: 5s
      retries: 10

volumes:
  artifacts:
  redis:
  postgres:
