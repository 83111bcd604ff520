"""Policies: the offline (SARSOP) policy files that `alpha-vectors` missions may name."""

from __future__ import annotations

from typing import Any

import anyio.to_thread
from fastapi import APIRouter

from service.deps import ManagerDep, OperatorDep, StrictQuery
from service.errors import ApiError
from service.schemas import ErrorBody, PolicyList, error_responses

router = APIRouter(prefix="/api/v1/policies", tags=["policies"],
                   dependencies=[StrictQuery], responses=error_responses(401, 403, 422))


@router.get("", response_model=PolicyList, responses={
    503: {"model": ErrorBody, "description": "the policy folder cannot be read"}})
async def list_policies(manager: ManagerDep, _operator: OperatorDep) -> dict[str, Any]:
    """The `.policy` files of the service's policy folder, by name: what `planner.policy_file`
    may name. No folder configured: an empty list and `policy_dir_configured: false`."""
    library = manager.policies
    try:
        files = await anyio.to_thread.run_sync(library.listing)
    except OSError as error:
        # The folder existed at start (`serve` checks); it went away or lost its permissions.
        raise ApiError(503, "policy_dir_unreadable", "the service's policy folder cannot be "
                       f"read: {error.strerror or error}") from None
    return {"policies": [{"name": f.name, "size_bytes": f.size_bytes, "modified": f.modified}
                         for f in files],
            "policy_dir_configured": library.configured}
