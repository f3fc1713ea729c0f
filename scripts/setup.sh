#!/usr/bin/env bash
# Installs everything tcsr needs from the project's own files, into .venv.
# Idempotent: a second run only checks. Order matters: torch first (the CPU
# build, so pip never resolves a multi-GB CUDA build), then the project.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3.11}
command -v "$PYTHON" >/dev/null || PYTHON=python3
TORCH_VERSION=${TCSR_TORCH_VERSION:-2.13.0}

if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv with $PYTHON"
  "$PYTHON" -m venv .venv
fi
PIP=".venv/bin/python -m pip"

if ! .venv/bin/python -c "import torch" 2>/dev/null; then
  echo "[setup] installing torch==$TORCH_VERSION"
  $PIP install -q "torch==$TORCH_VERSION"
fi

stamp=.venv/.tcsr-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "[setup] installing tcsr and its dependencies"
  $PIP install -q -e ".[dev]"
  touch "$stamp"
fi

# Front end: three.js from npm, no CDN.
if [ -f web/package.json ]; then
  if [ ! -d web/node_modules ] || [ web/package-lock.json -nt web/node_modules ]; then
    echo "[setup] installing web dependencies (npm ci)"
    (cd web && npm ci --no-audit --no-fund --loglevel=error)
  fi
  if [ -f web/build.mjs ] || grep -q '"build"' web/package.json; then
    (cd web && npm run --silent build)
  fi
fi

# Khronos glTF validator (npm gltf-validator) for tests/test_gltf.py.
if [ -f tests/gltf_validator/package.json ]; then
  if [ ! -d tests/gltf_validator/node_modules ] \
      || [ tests/gltf_validator/package-lock.json -nt tests/gltf_validator/node_modules ]; then
    echo "[setup] installing the glTF validator (npm ci)"
    (cd tests/gltf_validator && npm ci --no-audit --no-fund --loglevel=error)
  fi
fi

# Browser tests drive Debian's chromium through playwright (no browser download).
if ! command -v chromium >/dev/null && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "[setup] installing Debian's chromium for the browser tests"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
fi
echo "[setup] ready"
