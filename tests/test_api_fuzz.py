"""Property-based fuzzing of the whole API from its OpenAPI schema (schemathesis):
no request, valid or not, gets a 5xx. Runs against a real `tcsr serve --no-worker`
(jobs it manages to create stay queued, so fuzzing costs no optimisation)."""

from __future__ import annotations

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from test_service_support import TOKENS, Server, base_env

pytestmark = pytest.mark.server
EXAMPLES = 40  # per operation: 14 operations, well under a minute on 2 cores
SKIP = {"GET /api/v1/jobs/{job_id}/events"}  # a stream; fuzzed ids answer 404 below


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz")
    env = base_env(TCSR_AUTH="on", TCSR_TOKENS=f"alice:{TOKENS['alice']}",
                   TCSR_MAX_UPLOAD_BYTES=str(2 * 1024 * 1024))
    srv = Server(root / "data", env, no_worker=True)
    yield srv
    srv.stop()


def fuzz(op, url: str, headers: dict, statuses: list[int], failures: list[str]):
    """A hypothesis test of one operation that records every status and every 5xx."""

    @settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(case=op.as_strategy())
    def run(case) -> None:
        response = case.call(base_url=url, headers=headers, timeout=30)
        statuses.append(response.status_code)
        if response.status_code >= 500:
            failures.append(f"{case.method} {case.formatted_path}: "
                            f"{response.status_code} {response.text[:200]}")
        elif response.status_code >= 400:
            body = response.json()
            assert isinstance(body.get("detail"), str), (op.label, body)

    return run


def test_no_request_gets_a_server_error(server) -> None:
    schema = schemathesis.openapi.from_url(f"{server.url}/api/v1/openapi.json")
    headers = {"Authorization": f"Bearer {TOKENS['alice']}"}
    failures: list[str] = []
    statuses: list[int] = []
    tested = 0
    for result in schema.get_all_operations():
        op = result.ok()
        if op.label in SKIP:
            continue
        tested += 1

        fuzz(op, server.url, headers, statuses, failures)()
    assert tested >= 14
    assert len(statuses) >= 5 * tested, f"only {len(statuses)} requests were made"
    assert any(200 <= s < 300 for s in statuses) and any(s >= 400 for s in statuses)
    assert not failures, "\n".join(failures[:20])
    r = httpx.get(f"{server.url}/api/v1/jobs/00000000-0000-0000-0000-000000000000/events",
                  headers=headers)
    assert r.status_code == 404


@pytest.mark.parametrize(("params", "named"), [
    ('{"alpha_mc": Infinity}', "alpha_mc"),
    ('{"learning_rate": NaN}', "learning_rate"),
    ('{"iterations": 1e400}', "iterations"),
    ('{"eval_points": 1000000000}', "eval_points"),
    ('{"decoder_widths": [4096, 4096, 4096, 4096, 4096, 4096, 4096, 4096]}', "decoder_widths"),
    ('{"decoder_widths": [8, 8, 8, 8, 8, 8, 8, 8, 8]}', "decoder_widths"),
    ('{"mesh_resolution": 256}', "mesh_resolution"),
    ('{"iterations": 100000, "log_every": 1}', "log_every"),
])
def test_out_of_range_parameters_get_a_422_naming_them(server, params, named) -> None:
    """Python's json reads Infinity, NaN and 1e400 (inf): none may reach the solver."""
    import numpy as np

    buf = __import__("io").BytesIO()
    np.savez(buf, points=np.random.default_rng(0).normal(size=(3, 200, 3)).astype(np.float32))
    r = httpx.post(f"{server.url}/api/v1/jobs", files={"files": ("seq.npz", buf.getvalue())},
                   data={"params": params},
                   headers={"Authorization": f"Bearer {TOKENS['alice']}"}, timeout=30)
    assert r.status_code == 422, (params, r.status_code, r.text)
    assert f"'{named}'" in r.json()["detail"], r.json()
