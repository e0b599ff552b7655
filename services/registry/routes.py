"""Read-only REST routes over the registry: model versions with lineage, aliases, the
promotion log and the fleet. A thin adapter: ``registry_router`` reads the ``Registry`` from
``app.state.registry``, so any service (ingest now, the gate's dashboard later) can mount it.
Writes (new versions, promotions) go through ``Registry`` from the pipeline, not over HTTP.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Path, Query

from services.registry.deps import NOT_FOUND, Limit, ModelName, Offset, RegistryDep
from services.registry.errors import NotFoundError
from services.registry.schemas import (
    BusOut,
    ModelOut,
    ModelVersionDetail,
    ModelVersionOut,
    PromotionOut,
    PromotionPage,
    VersionPage,
)

registry_router = APIRouter(tags=["registry"])


@registry_router.get("/models", response_model=list[ModelOut])
def list_models(registry: RegistryDep) -> list[ModelOut]:
    """Every model name with its aliases."""
    aliases: dict[str, dict[str, int]] = {}
    for a in registry.list_aliases():
        aliases.setdefault(a.model_name, {})[a.alias] = a.version
    return [ModelOut(name=n, aliases=aliases.get(n, {})) for n in registry.model_names()]


@registry_router.get("/models/{model_name}/versions", response_model=VersionPage)
def list_versions(
    registry: RegistryDep, model_name: ModelName, limit: Limit = 50, offset: Offset = 0
) -> VersionPage:
    """Versions of one model, newest first."""
    page = registry.list_model_versions(model_name=model_name, limit=limit, offset=offset)
    return VersionPage(
        items=[ModelVersionOut.model_validate(v) for v in page.items],
        total=page.total,
        limit=page.limit,
        offset=page.offset,
    )


@registry_router.get(
    "/models/{model_name}/versions/{version}",
    response_model=ModelVersionDetail,
    responses=NOT_FOUND,
)
def get_version(
    registry: RegistryDep,
    model_name: ModelName,
    version: Annotated[int, Path(ge=1, le=2**31 - 1)],
) -> ModelVersionDetail:
    """One version with its lineage: parent, training run, clips used, config, metrics."""
    try:
        chain = registry.lineage(model_name, version)
    except NotFoundError as e:
        raise HTTPException(404, str(e)) from None
    out = ModelVersionOut.model_validate(chain[0]).model_dump()
    return ModelVersionDetail(**out, lineage=[v.version for v in chain])


@registry_router.get(
    "/models/{model_name}/aliases/{alias}", response_model=ModelVersionOut, responses=NOT_FOUND
)
def get_alias(
    registry: RegistryDep, model_name: ModelName, alias: Annotated[str, Path(max_length=50)]
) -> ModelVersionOut:
    """The version an alias (``champion``, ``candidate``) points at."""
    try:
        return ModelVersionOut.model_validate(registry.get_alias(model_name, alias))
    except NotFoundError as e:
        raise HTTPException(404, str(e)) from None


@registry_router.get("/promotions", response_model=PromotionPage)
def list_promotions(
    registry: RegistryDep,
    model_name: Annotated[str | None, Query(max_length=100)] = None,
    limit: Limit = 50,
    offset: Offset = 0,
) -> PromotionPage:
    """The append-only promotion log, newest first."""
    page = registry.promotions(model_name=model_name, limit=limit, offset=offset)
    return PromotionPage(
        items=[PromotionOut.model_validate(p) for p in page.items],
        total=page.total,
        limit=page.limit,
        offset=page.offset,
    )


@registry_router.get("/fleet", response_model=list[BusOut])
def fleet(registry: RegistryDep) -> list[BusOut]:
    """Every bus with the policy it last reported running."""
    return [BusOut.model_validate(b) for b in registry.list_buses()]


__all__ = ["registry_router"]
