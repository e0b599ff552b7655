"""The dependencies of the registry's routes: the app's ``Registry`` and the paging bounds."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, Path, Query, Request

from services.registry.repository import MAX_PAGE, Registry
from services.registry.schemas import ErrorOut


def app_registry(request: Request) -> Registry:
    """The ``Registry`` the app keeps on ``app.state.registry`` (ingest's, the gate's)."""
    registry: Registry = request.app.state.registry
    return registry


RegistryDep = Annotated[Registry, Depends(app_registry)]
ModelName = Annotated[str, Path(max_length=100)]
Limit = Annotated[int, Query(ge=1, le=MAX_PAGE)]
Offset = Annotated[int, Query(ge=0, le=2**62)]
NOT_FOUND: dict[int | str, dict[str, Any]] = {404: {"model": ErrorOut}}
