# tcsr image: the API (`tcsr serve`) and the workers (`tcsr worker`) run from it.
# CPU build by default; for a GPU worker build with
#   --build-arg TORCH_INDEX=https://download.pytorch.org/whl/cu124
# (docker-compose.yml's worker-gpu service does that).

FROM node:20-bookworm-slim AS web
WORKDIR /src/web
COPY web/package.json web/package-lock.json ./
RUN npm ci --no-audit --no-fund --loglevel=error
COPY web/ ./
RUN npm run --silent build

FROM python:3.11-slim-bookworm
ARG TORCH_VERSION=2.13.0
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 TCSR_DATA_DIR=/data TCSR_WEB_DIR=/app/web/dist
RUN apt-get update && apt-get install -y --no-install-recommends libgomp1 libspatialindex-dev \
    && rm -rf /var/lib/apt/lists/*
RUN pip install "torch==${TORCH_VERSION}" --index-url "${TORCH_INDEX}"
WORKDIR /app
COPY pyproject.toml README.md ./
COPY solver/ solver/
COPY service/ service/
COPY worker/ worker/
RUN pip install . && pip install "nvidia-ml-py>=12"
COPY --from=web /src/web/dist web/dist
RUN useradd --create-home tcsr && mkdir -p /data && chown tcsr /data
USER tcsr
VOLUME /data
EXPOSE 8000
HEALTHCHECK CMD python -c "import urllib.request as u; u.urlopen('http://127.0.0.1:8000/api/v1/health')" || exit 1
CMD ["tcsr", "serve", "--host", "0.0.0.0", "--port", "8000", "--no-worker"]
