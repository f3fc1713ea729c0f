"""solver.budget: the submit-time estimate of a run's memory and time, checked
against a real run's peak RSS."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_service_support import TINY

from solver.budget import RUNTIME_BYTES, estimate
from solver.config import make_config
from solver.samples import make_sample

# Linux counts the RSS a process had when it forked (its parent's: pytest's, here)
# in its ru_maxrss; a small Python in between makes the count the command's own.
_MEASURE = ("import os, subprocess, sys; p = subprocess.Popen(sys.argv[1:]); "
            "_, status, usage = os.wait4(p.pid, 0); "
            "print(usage.ru_maxrss if status == 0 else -1)")


def peak_rss(command: list[str]) -> int:
    """The peak RSS (bytes) of `command`, run to its end (AssertionError if it fails)."""
    out = subprocess.run([sys.executable, "-c", _MEASURE, *command], capture_output=True,
                         text=True, check=True).stdout.split()
    assert out and int(out[-1]) > 0, f"{command[:2]} failed"
    return int(out[-1]) * 1024


def test_the_estimate_grows_with_the_input_and_the_parameters() -> None:
    config = make_config()
    base = estimate(config, 40, 10_000)
    assert base.peak_bytes == sum(base.parts.values()) > RUNTIME_BYTES
    assert estimate(config, 400, 10_000).parts["input"] == 10 * base.parts["input"]
    assert estimate(config, 40, 100_000).parts["input"] == base.parts["input"]  # subsampled
    wide = estimate(make_config(overrides={"model.decoder_widths": [512, 512, 512]}), 40, 10_000)
    assert wide.parts["decoder activations"] > base.parts["decoder activations"]
    assert wide.step_s > base.step_s
    grid = estimate(make_config(overrides={"outputs.mesh_resolution": 96}), 40, 10_000)
    assert grid.parts["surface grids"] == 16 * base.parts["surface grids"]
    assert "surface grids" not in estimate(make_config(method="nricp"), 40, 10_000).parts
    longer = estimate(make_config(overrides={"schedule.iterations": 24_000}), 40, 10_000)
    assert longer.seconds > 1.9 * base.seconds
    with pytest.raises(ValueError, match="frames and points"):
        estimate(config, 0, 100)


def test_a_real_run_stays_under_its_estimate(tmp_path: Path) -> None:
    """A TINY run's peak RSS (ru_maxrss of `tcsr reconstruct`) is below the estimate,
    and the estimate is no more than three times the measured peak."""
    frames, points = 6, 3000
    sample = make_sample("sheet", n_frames=frames, n_points=points)
    seq = tmp_path / "seq.npz"
    np.savez(seq, points=np.stack(sample.frames).astype(np.float32))
    params = {**TINY, "schedule.iterations": 30, "schedule.iterations_per_frame": 1}
    flags = []
    for key, value in params.items():
        text = ",".join(map(str, value)) if isinstance(value, list | tuple) else str(value)
        flags += ["--set", f"{key}={text}"]
    tcsr = str(Path(sys.executable).with_name("tcsr"))
    measured = peak_rss([tcsr, "reconstruct", str(seq), "-o", str(tmp_path / "out"), "--quiet",
                         "--threads", "1", *flags])
    assert json.loads((tmp_path / "out" / "report.json").read_text())["iterations"] == 30
    predicted = estimate(make_config(overrides={**params}), frames, points).peak_bytes
    assert measured < predicted < 3 * measured, (measured / 2**20, predicted / 2**20)
