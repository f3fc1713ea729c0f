"""The installed distribution: packages import, the console script runs."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest


@pytest.mark.parametrize("name", ["solver", "service", "worker", "cli.main"])
def test_packages_import(name: str) -> None:
    __import__(name)


def _tcsr_executable() -> str:
    exe = Path(sys.executable).with_name("tcsr")
    found = str(exe) if exe.exists() else shutil.which("tcsr")
    assert found, "the tcsr console script is not installed"
    return found


def test_console_script_help() -> None:
    result = subprocess.run([_tcsr_executable(), "--help"], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert "usage: tcsr" in result.stdout


def test_console_script_version() -> None:
    import solver

    result = subprocess.run([_tcsr_executable(), "--version"], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == f"tcsr {solver.__version__}"
    assert solver.__version__ == "0.1.0"


def test_service_does_not_import_torch() -> None:
    """service/ must stay torch-free: importing it in a fresh process loads no torch."""
    code = "import sys, service, service.app, service.client; print('torch' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "False"
