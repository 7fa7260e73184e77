"""``GET /schema``: the ``lyapcert/v1`` certificate JSON Schema."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from verifier.model.certificate_io import json_schema

router = APIRouter(tags=["schema"])


@router.get("/schema", response_model=dict[str, Any])
async def certificate_schema() -> dict[str, Any]:
    """The JSON Schema every certificate document (and every ``/verify`` body) follows."""
    return json_schema()
