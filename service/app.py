"""The FastAPI application: /api/v1 routes, error bodies, the web front end at /.

`create_app(settings)` builds one service. Its lifespan migrates the database,
requeues unfinished jobs when the broker is in-process (it lost them on
restart), runs the reconciler (service.reconcile) and, for the embedded default,
one Celery worker thread in the same process, which whoever composes the
service passes in (`tcsr serve`: worker.embedded.EmbeddedWorker), so that
service/ never imports worker/.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Protocol

from fastapi import FastAPI, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles

import solver
from service import lifecycle
from service.auth import AuthFirst
from service.errors import RequestIds
from service.limits import BodyLimit
from service.origin import LoopbackGuard
from service.reconcile import Reconciler
from service.routes import router
from service.settings import Settings
from service.state import ServiceState

log = logging.getLogger("tcsr.service")
WEB = Path(__file__).resolve().parents[1] / "web"


def _validation_message(exc: RequestValidationError) -> str:
    parts = []
    for err in exc.errors():
        where = ".".join(str(x) for x in err.get("loc", ()) if x not in ("body", "query", "path"))
        parts.append(f"{where or 'request'}: {err.get('msg', 'invalid')}")
    return "; ".join(parts) or "invalid request"


class InProcessWorker(Protocol):
    """A worker the service runs in its own process (worker.embedded.EmbeddedWorker)."""

    hostname: str  # its Celery node name (/info's workers)

    def start(self) -> None: ...

    def stop(self) -> None: ...


def create_app(settings: Settings, *, host: str | None = None,
               embedded_worker_factory: Callable[[Settings], InProcessWorker] | None = None
               ) -> FastAPI:
    """A service for `settings`; with `embedded_worker_factory` it runs the worker
    that factory makes for `settings` (one Celery worker thread) while it serves."""
    state = ServiceState(settings, host=host)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        state.db.migrate()
        if state.queue.in_process:
            ids = lifecycle.requeue_unfinished(state.db, state.queue, settings.max_crashes)
            if ids:
                log.warning("requeued %d unfinished job(s) from the last run", len(ids))
        worker = None
        if embedded_worker_factory is not None:
            worker = embedded_worker_factory(settings)
            worker.start()
            state.embedded_worker = worker
        reaper = Reconciler(state.db, state.queue, settings)
        reaper.start()
        state.parser.warm()
        try:
            yield
        finally:
            reaper.stop.set()
            if worker is not None:
                worker.stop()
            state.parser.close()
            state.db.dispose()

    app = FastAPI(
        title="tcsr", version=solver.__version__, lifespan=lifespan,
        description="Temporally consistent surface reconstruction of point-cloud sequences "
                    "(Bednarik et al., TPAMI 2022) as a service: upload a sequence, follow "
                    "its progress, download consistent surfaces (glTF) and correspondences.",
        openapi_url="/api/v1/openapi.json", docs_url="/api/v1/docs", redoc_url=None,
    )
    app.state.tcsr = state

    @app.exception_handler(HTTPException)
    async def http_error(request: Request, exc: HTTPException) -> JSONResponse:
        return JSONResponse({"detail": str(exc.detail)}, status_code=exc.status_code,
                            headers=getattr(exc, "headers", None))

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": _validation_message(exc)}, status_code=422)

    app.include_router(router)
    app.add_middleware(BodyLimit, max_bytes=settings.max_upload_bytes + 1024 * 1024)
    app.add_middleware(AuthFirst, auth=state.auth)  # before BodyLimit reads a byte
    if not state.auth.enabled:  # loopback without tokens: this machine's pages only
        app.add_middleware(LoopbackGuard, hosts=settings.loopback_hosts)
    app.add_middleware(RequestIds)  # outermost of ours: every answer carries the id
    web = settings.web_dir or (WEB / "dist" if (WEB / "dist").is_dir() else WEB)
    if web.is_dir():
        app.mount("/", StaticFiles(directory=web, html=True), name="web")
    return app
