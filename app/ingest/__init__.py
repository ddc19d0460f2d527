"""Live ingest (issue 6): the device websocket ``/ws/device``, per-session estimator workers,
durable storage before acknowledgement, the live bus, and offline uploads.

``app.main`` includes :data:`router` and runs :func:`lifespan` inside its own.

The names here are loaded on first use (PEP 562): the helper processes (``python -m
app.ingest.child``) and the device client import a module of this package without the web
application behind it, and start in a fraction of the time.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from fastapi import APIRouter

    from app.ingest.hub import Hub
    from app.ingest.settings import IngestSettings

__all__ = ["router", "lifespan", "Hub", "IngestSettings"]

_router: APIRouter | None = None


def _make_router() -> APIRouter:
    from fastapi import APIRouter

    from app.ingest import connection, upload

    r = APIRouter()
    r.include_router(connection.router)
    r.include_router(upload.router)
    return r


def __getattr__(name: str) -> Any:
    global _router
    if name == "router":
        if _router is None:
            _router = _make_router()
        return _router
    if name == "lifespan":
        from app.ingest.app_lifespan import lifespan

        return lifespan
    if name == "Hub":
        from app.ingest.hub import Hub

        return Hub
    if name == "IngestSettings":
        from app.ingest.settings import IngestSettings

        return IngestSettings
    raise AttributeError(f"module 'app.ingest' has no attribute {name!r}")
