"""Property-based fuzzing of the whole API from its OpenAPI schema (schemathesis):
no request, valid or not, with a valid token, a wrong one or none, gets a 5xx,
and every answer conforms to the schema (its status documented, its content
type and body as declared). Runs against a real `tcsr serve` with its embedded
worker and one finished job, whose id replaces the fuzzed ids half the time so
that the result routes (assets, correspondences) are reached too. Submissions
beyond TCSR_MAX_ITERATIONS are refused, so fuzzed jobs cost no optimisation."""

from __future__ import annotations

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)
from test_service_support import TINY, TOKENS, Server, base_env

from service.client import Client

pytestmark = pytest.mark.server
EXAMPLES = 30  # per operation and token: 17 operations x 3, about a minute on 2 cores
SKIP = {"GET /api/v1/jobs/{job_id}/events"}  # a stream; fuzzed ids answer 404 below
CHECKS = [status_code_conformance, content_type_conformance, response_schema_conformance]
TOKEN_CASES = {"valid token": {"Authorization": f"Bearer {TOKENS['alice']}"},
               "wrong token": {"Authorization": "Bearer not-a-token"}, "no token": {}}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz")
    env = base_env(TCSR_AUTH="on", TCSR_TOKENS=f"alice:{TOKENS['alice']}",
                   TCSR_MAX_UPLOAD_BYTES=str(2 * 1024 * 1024), TCSR_MAX_ITERATIONS="200",
                   TCSR_MAX_SUBMITS_PER_MINUTE="10000")
    srv = Server(root / "data", env)
    with Client(srv.url, TOKENS["alice"]) as alice:
        job = alice.submit_sample("sheet", params={**TINY, "schedule.iterations": 40},
                                  sample_options={"n_frames": 3, "n_points": 200})
        srv.finished = alice.wait(job["id"], timeout=240)
    assert srv.finished["status"] == "succeeded", srv.finished["error"]
    yield srv
    srv.stop()


def fuzz(op, url: str, headers: dict, job_id: str, statuses: list[int], failures: list[str]):
    """A hypothesis test of one operation that records every status, every 5xx and
    every answer that does not conform to the schema."""

    @settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(case=op.as_strategy(), real_id=st.booleans())
    def run(case, real_id: bool) -> None:
        if real_id and "job_id" in (case.path_parameters or {}):
            case.path_parameters["job_id"] = job_id
        response = case.call(base_url=url, headers=headers, timeout=60)
        statuses.append(response.status_code)
        where = f"{case.method} {case.formatted_path}"
        if response.status_code >= 500:
            failures.append(f"{where}: {response.status_code} {response.text[:200]}")
            return
        try:
            case.validate_response(response, checks=CHECKS)
        except Exception as exc:  # schemathesis' FailureGroup: what did not conform
            failures.append(f"{where}: {response.status_code}: {str(exc)[:300]}")

    return run


@pytest.mark.parametrize("credentials", list(TOKEN_CASES))
def test_no_request_gets_a_server_error_or_breaks_the_schema(server, credentials) -> None:
    schema = schemathesis.openapi.from_url(f"{server.url}/api/v1/openapi.json")
    headers = TOKEN_CASES[credentials]
    failures: list[str] = []
    statuses: list[int] = []
    tested = 0
    for result in schema.get_all_operations():
        op = result.ok()
        if op.label in SKIP:
            continue
        tested += 1
        fuzz(op, server.url, headers, server.finished["id"], statuses, failures)()
    assert tested >= 14
    assert len(statuses) >= 5 * tested, f"only {len(statuses)} requests were made"
    if credentials == "valid token":
        assert any(200 <= s < 300 for s in statuses) and any(s >= 400 for s in statuses)
    else:  # only the public routes (health, info, samples, the schema) answer
        assert 401 in statuses
    assert not failures, "\n".join(failures[:20])
    r = httpx.get(f"{server.url}/api/v1/jobs/00000000-0000-0000-0000-000000000000/events",
                  headers=headers)
    assert r.status_code == (404 if credentials == "valid token" else 401)


@pytest.mark.parametrize(("params", "named"), [
    ('{"losses.alpha_mc": Infinity}', "losses.alpha_mc"),
    ('{"schedule.learning_rate": NaN}', "schedule.learning_rate"),
    ('{"schedule.iterations": 1e400}', "schedule.iterations"),
    ('{"outputs.eval_points": 1000000000}', "outputs.eval_points"),
    ('{"model.decoder_widths": [4096, 4096, 4096, 4096, 4096, 4096, 4096, 4096]}',
     "model.decoder_widths"),
    ('{"model.decoder_widths": [8, 8, 8, 8, 8, 8, 8, 8, 8]}', "model.decoder_widths"),
    ('{"outputs.mesh_resolution": 256}', "outputs.mesh_resolution"),
    ('{"schedule.iterations": 100000, "outputs.log_every": 1}', "outputs.log_every"),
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
