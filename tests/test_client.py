"""The Python client's network behaviour: retries with backoff on connection errors
and 502/503/504, no retry on 4xx, errors carry the server's reason."""

from __future__ import annotations

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest
from test_service_support import free_port

from service.client import ApiError, Client


class Flaky(BaseHTTPRequestHandler):
    """Answers 503 to the first `fail` requests, then 200 {"ok": n}; /missing is 404."""

    fail = 2
    seen = 0

    def do_GET(self) -> None:
        type(self).seen += 1
        if self.path.endswith("/missing"):
            self._send(404, {"detail": "no job 'missing'"})
        elif type(self).seen <= type(self).fail:
            self._send(503, {"detail": "busy"})
        else:
            self._send(200, {"ok": type(self).seen})

    def _send(self, status: int, body: dict) -> None:
        data = json.dumps(body).encode()
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def log_message(self, *args: object) -> None:
        pass


def _serve(port: int, delay: float) -> ThreadingHTTPServer:
    holder: dict = {}

    def run() -> None:
        time.sleep(delay)
        srv = ThreadingHTTPServer(("127.0.0.1", port), Flaky)
        holder["srv"] = srv
        srv.serve_forever()

    threading.Thread(target=run, daemon=True).start()
    return holder


def test_retries_connection_errors_and_503_with_backoff() -> None:
    Flaky.seen, Flaky.fail = 0, 2
    port = free_port()
    holder = _serve(port, delay=1.0)  # nothing listens during the first second
    try:
        with Client(f"http://127.0.0.1:{port}", retries=8, backoff=0.2) as c:
            t0 = time.monotonic()
            body = c.request("GET", "/info").json()
            waited = time.monotonic() - t0
        assert body == {"ok": 3}  # two 503s were retried
        assert waited >= 1.0
    finally:
        holder["srv"].shutdown()


def test_gives_up_after_the_retries_and_keeps_4xx() -> None:
    Flaky.seen, Flaky.fail = 0, 100
    port = free_port()
    holder = _serve(port, delay=0.0)
    time.sleep(0.3)
    try:
        with Client(f"http://127.0.0.1:{port}", retries=2, backoff=0.05) as c:
            with pytest.raises(ApiError) as err:
                c.request("GET", "/info")
            assert err.value.status == 503 and Flaky.seen == 3
            before = Flaky.seen
            with pytest.raises(ApiError) as err:
                c.request("GET", "/jobs/missing")
            assert err.value.status == 404 and "missing" in err.value.detail
            assert Flaky.seen == before + 1  # a 4xx is not retried
    finally:
        holder["srv"].shutdown()
