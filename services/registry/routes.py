"""REST routes over the registry: model versions with lineage, aliases, the promotion log
and the fleet (reads: a viewer token, or none where reads are open), and an operator's alias
moves (set, roll back) and the audit log (an operator token always; ``services.registry.
access``). A thin adapter: ``registry_router`` reads the ``Registry`` from
``app.state.registry``, so any service (ingest, the gate's dashboard) can mount it. New
versions and the gate's promotions go through ``Registry`` from the pipeline, not over HTTP.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Path, Query

from services.registry.access import OperatorDep, require_viewer
from services.registry.deps import NOT_FOUND, Limit, ModelName, Offset, RegistryDep
from services.registry.errors import NotFoundError
from services.registry.schemas import (
    AliasMoveIn,
    AliasMoveOut,
    AuditOut,
    AuditPage,
    BusOut,
    ErrorOut,
    ModelOut,
    ModelVersionDetail,
    ModelVersionOut,
    PromotionOut,
    PromotionPage,
    RollBackIn,
    ValidationErrorOut,
    VersionPage,
)

registry_router = APIRouter(tags=["registry"], dependencies=[Depends(require_viewer)])
AUTH_ERRORS: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorOut} for code in (401, 403, 429)
}
AliasName = Annotated[str, Path(max_length=50)]
# A body that is not JSON: FastAPI's own 400.
BAD_BODY: dict[int | str, dict[str, Any]] = {400: {"model": ErrorOut}}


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


@registry_router.put(
    "/models/{model_name}/aliases/{alias}",
    response_model=AliasMoveOut,
    responses={**NOT_FOUND, **AUTH_ERRORS, **BAD_BODY, 422: {"model": ValidationErrorOut}},
    tags=["operator"],
)
def set_alias(
    registry: RegistryDep, caller: OperatorDep, model_name: ModelName, alias: AliasName,
    move: AliasMoveIn,
) -> AliasMoveOut:  # fmt: skip
    """Point an alias at a version (an operator's promotion); logged and audited."""
    try:
        moved = registry.operator_set_alias(
            model_name, alias, move.version, operator=caller.name, reason=move.reason
        )
    except NotFoundError as e:
        raise HTTPException(404, str(e)) from None
    except ValueError as e:
        raise HTTPException(422, str(e)) from None
    promotion = PromotionOut.model_validate(moved) if moved is not None else None
    return AliasMoveOut(model_name=model_name, alias=alias, version=move.version,
                        promotion=promotion)  # fmt: skip


@registry_router.post(
    "/models/{model_name}/aliases/{alias}/rollback",
    response_model=AliasMoveOut,
    responses={**NOT_FOUND, **AUTH_ERRORS, **BAD_BODY, 422: {"model": ValidationErrorOut}},
    tags=["operator"],
)
def roll_back(
    registry: RegistryDep, caller: OperatorDep, model_name: ModelName, alias: AliasName,
    body: RollBackIn,
) -> AliasMoveOut:  # fmt: skip
    """Undo an alias's last move (e.g. the champion back to the one before); logged and
    audited. 404 when it never pointed elsewhere."""
    try:
        moved = registry.operator_roll_back(
            model_name, alias, operator=caller.name, reason=body.reason
        )
    except NotFoundError as e:
        raise HTTPException(404, str(e)) from None
    assert moved.to_version is not None
    return AliasMoveOut(model_name=model_name, alias=alias, version=moved.to_version,
                        promotion=PromotionOut.model_validate(moved))  # fmt: skip


@registry_router.get("/audit", response_model=AuditPage, responses=AUTH_ERRORS, tags=["operator"])
def audit(
    registry: RegistryDep, caller: OperatorDep, limit: Limit = 50, offset: Offset = 0
) -> AuditPage:
    """Who did what with a REST token or the CLI (token lifecycle, alias moves), newest
    first."""
    page = registry.audit_log(limit=limit, offset=offset)
    return AuditPage(items=[AuditOut.model_validate(a) for a in page.items], total=page.total,
                     limit=page.limit, offset=page.offset)  # fmt: skip


__all__ = ["registry_router"]
