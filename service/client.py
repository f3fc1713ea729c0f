"""A small Python client of the tcsr HTTP API (httpx).

    c = Client("http://127.0.0.1:8000", token=None)
    job = c.submit(["scan_000.ply", "scan_001.ply"], params={"iterations": 500})
    job = c.wait(job["id"], progress=lambda j: print(j["progress"]))
    c.download(job["id"], "animation.glb", "out.glb")
    points, nearest = c.correspondences(job["id"], source=0, target=3)

Network errors and 502/503/504 answers are retried with exponential backoff.
A submit carries a client-chosen job id, so a retried (or timed-out) submit
never creates a second job: the server answers the existing one.
"""

from __future__ import annotations

import io
import json
import os
import time
import uuid
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from service.status import TERMINAL

RETRY_STATUS = (502, 503, 504)


class ApiError(Exception):
    """The server answered an error (4xx/5xx); `detail` says why."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(f"HTTP {status}: {detail}")
        self.status = status
        self.detail = detail


class Client:
    """Talks to one tcsr server; `token` is the API token (None without auth)."""

    def __init__(self, server: str, token: str | None = None, *, timeout: float = 60.0,
                 retries: int = 5, backoff: float = 0.5) -> None:
        self.server = server.rstrip("/")
        self.api = f"{self.server}/api/v1"
        self.retries = retries
        self.backoff = backoff
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.http = httpx.Client(headers=headers, timeout=timeout)

    def close(self) -> None:
        self.http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ transport
    def request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        """One API call with retries; raises ApiError for an error answer."""
        url = path if path.startswith("http") else f"{self.api}{path}"
        delay = self.backoff
        for attempt in range(self.retries + 1):
            try:
                for _, (_, handle) in kwargs.get("files") or []:
                    handle.seek(0)  # a retry sends the files again from their start
                response = self.http.request(method, url, **kwargs)
            except httpx.TransportError:
                if attempt == self.retries:
                    raise
            else:
                if response.status_code not in RETRY_STATUS or attempt == self.retries:
                    break
            time.sleep(delay)
            delay = min(delay * 2, 30.0)
        if response.status_code >= 400:
            try:
                detail = response.json().get("detail", response.text)
            except ValueError:
                detail = response.text
            raise ApiError(response.status_code, str(detail))
        return response

    # ------------------------------------------------------------------ jobs
    def info(self) -> dict:
        return self.request("GET", "/info").json()

    def submit(self, inputs: str | os.PathLike | Iterable[str | os.PathLike], *,
               method: str = "our", preset: str = "fast", params: dict | None = None,
               name: str = "", ground_truth: str | os.PathLike | None = None,
               job_id: str | None = None) -> dict:
        """Upload a sequence (one zip/npz, or per-frame files) and queue it; the job."""
        paths = [Path(inputs)] if isinstance(inputs, str | os.PathLike) else [
            Path(p) for p in inputs]
        job_id = job_id or str(uuid.uuid4())
        data = {"method": method, "preset": preset, "name": name, "job_id": job_id,
                "params": json.dumps(params or {})}
        handles = [open(p, "rb") for p in paths]  # noqa: SIM115 - closed below
        try:
            files: list[tuple[str, tuple[str, Any]]] = [
                ("files", (p.name, h)) for p, h in zip(paths, handles, strict=True)]
            if ground_truth is not None:
                gt = open(ground_truth, "rb")  # noqa: SIM115 - closed below
                handles.append(gt)
                files.append(("ground_truth", (Path(ground_truth).name, gt)))
            return self.request("POST", "/jobs", data=data, files=files).json()
        finally:
            for h in handles:
                h.close()

    def submit_sample(self, sample: str, *, method: str = "our", preset: str = "fast",
                      params: dict | None = None, sample_options: dict | None = None,
                      name: str | None = None, job_id: str | None = None) -> dict:
        """Queue a built-in sample sequence (GET /samples)."""
        body = {"sample": sample, "method": method, "preset": preset, "params": params or {},
                "sample_options": sample_options or {}, "name": name,
                "job_id": job_id or str(uuid.uuid4())}
        return self.request("POST", "/jobs/from-sample", json=body).json()

    def job(self, job_id: str, frames: bool = False) -> dict:
        """The job's state; `frames` adds per-frame point counts and bounding boxes."""
        params = {"frames": "true"} if frames else None
        return self.request("GET", f"/jobs/{job_id}", params=params).json()

    def jobs(self, status: str | None = None, limit: int = 50, offset: int = 0) -> dict:
        params: dict[str, Any] = {"limit": limit, "offset": offset}
        if status:
            params["status"] = status
        return self.request("GET", "/jobs", params=params).json()

    def cancel(self, job_id: str) -> dict:
        return self.request("POST", f"/jobs/{job_id}/cancel").json()

    def restart(self, job_id: str) -> dict:
        return self.request("POST", f"/jobs/{job_id}/restart").json()

    def delete(self, job_id: str) -> None:
        self.request("DELETE", f"/jobs/{job_id}")

    def events(self, job_id: str) -> Iterator[tuple[str, dict]]:
        """The job's server-sent events as (event name, JSON data) until `end`."""
        with self.http.stream("GET", f"{self.api}/jobs/{job_id}/events",
                              timeout=httpx.Timeout(60.0, read=120.0)) as response:
            if response.status_code >= 400:
                response.read()
                raise ApiError(response.status_code, response.json().get("detail", ""))
            event, data = "message", []
            for line in response.iter_lines():
                if line.startswith("event:"):
                    event = line[6:].strip()
                elif line.startswith("data:"):
                    data.append(line[5:].strip())
                elif line == "" and data:
                    yield event, json.loads("\n".join(data))
                    if event == "end":
                        return
                    event, data = "message", []

    def wait(self, job_id: str, progress: Callable[[dict], None] | None = None, *,
             timeout: float | None = None, poll: float = 1.0) -> dict:
        """Block until the job is finished; `progress(job)` on each change. The job."""
        deadline = None if timeout is None else time.monotonic() + timeout
        last = None
        while True:
            try:
                for _, job in self.events(job_id):
                    if progress is not None and job != last:
                        progress(job)
                    last = job
                    if job.get("status") in TERMINAL:
                        return self.job(job_id)
                    if deadline is not None and time.monotonic() > deadline:
                        raise TimeoutError(f"job {job_id} not finished after {timeout} s")
            except (httpx.TransportError, httpx.RemoteProtocolError):
                pass  # the stream broke: poll, then reconnect
            job = self.job(job_id)
            if job["status"] in TERMINAL:
                return job
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"job {job_id} not finished after {timeout} s")
            time.sleep(poll)

    # ------------------------------------------------------------------ results
    def download(self, job_id: str, asset: str, dest: str | os.PathLike) -> Path:
        """Save an asset (animation.glb, frames/{k}.glb, reconstruction.npz, ...) to dest."""
        response = self.request("GET", f"/jobs/{job_id}/assets/{asset}")
        dest = Path(dest)
        if dest.is_dir():
            dest = dest / asset.replace("/", "_")
        tmp = dest.with_name(f".{dest.name}.part")
        tmp.write_bytes(response.content)
        tmp.replace(dest)
        return dest

    def assets(self, job_id: str) -> list[str]:
        return self.request("GET", f"/jobs/{job_id}/assets").json()

    def correspondences(self, job_id: str, source: int, target: int
                        ) -> tuple[np.ndarray, np.ndarray]:
        """(N_source, 3) points on surface `target`, (N_source,) nearest input indices."""
        response = self.request("GET", f"/jobs/{job_id}/correspondences",
                                params={"source": source, "target": target, "format": "npy"})
        arr = np.load(io.BytesIO(response.content))
        return arr[:, :3], arr[:, 3].astype(np.int64)
