"""The /api/v1 routes, one module per resource over service.queries (reads) and
service.lifecycle (state changes): submit (new jobs), jobs, assets,
correspondences, meta (samples, parameters, info, health); deps holds what
they share."""

from __future__ import annotations

from fastapi import APIRouter

from service.routes import assets, correspondences, jobs, meta, submit
from service.routes.deps import ERRORS, PREFIX

router = APIRouter(prefix=PREFIX, responses=ERRORS)
router.include_router(submit.router)  # in this order: the OpenAPI schema's order
router.include_router(jobs.router)
router.include_router(assets.router)
router.include_router(correspondences.router)
router.include_router(meta.router)
