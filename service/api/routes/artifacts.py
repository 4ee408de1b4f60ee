"""Artifacts: metadata, and download of those stored on a local artifact root."""

from __future__ import annotations

from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlparse

import sqlalchemy as sa
from fastapi import APIRouter
from fastapi.responses import FileResponse

from service.api.deps import CurrentUser, IdPath, Limit, Offset, OptionalId, SessionDep, SettingsDep
from service.api.errors import Conflict, NotFound
from service.api.limits import CheckedBodyRoute
from service.api.schemas import ArtifactOut, Page
from service.tables import Artifact, RunJob

router = APIRouter(tags=["artifacts"], route_class=CheckedBodyRoute)


@router.get("/artifacts", response_model=Page[ArtifactOut])
def list_artifacts(_: CurrentUser, session: SessionDep, job_id: OptionalId = None, run_id: OptionalId = None,
                   limit: Limit = 50, offset: Offset = 0) -> dict[str, Any]:
    conditions = []
    if job_id is not None:
        conditions.append(Artifact.job_id == job_id)
    if run_id is not None:
        conditions.append(Artifact.job_id.in_(sa.select(RunJob.job_id).where(RunJob.run_id == run_id)))
    total = session.scalar(sa.select(sa.func.count()).select_from(Artifact).where(*conditions)) or 0
    items = session.scalars(sa.select(Artifact).where(*conditions).order_by(Artifact.id).limit(limit)
                            .offset(offset)).all()
    return {"items": items, "total": total, "limit": limit, "offset": offset}


def _artifact(session, artifact_id: int) -> Artifact:
    artifact = session.get(Artifact, artifact_id)
    if artifact is None:
        raise NotFound("artifact", artifact_id)
    return artifact


@router.get("/artifacts/{artifact_id}", response_model=ArtifactOut)
def get_artifact(artifact_id: IdPath, _: CurrentUser, session: SessionDep) -> Artifact:
    return _artifact(session, artifact_id)


def local_path(uri: str, root: Path | None) -> Path | None:
    """The file behind `uri` if it is a local file inside the artifact root, else None."""
    if root is None:
        return None
    parsed = urlparse(uri)
    if parsed.scheme not in ("", "file"):
        return None
    path = Path(unquote(parsed.path)).resolve()
    return path if path.is_relative_to(root.resolve()) else None


@router.get("/artifacts/{artifact_id}/download", response_class=FileResponse,
            responses={409: {"description": "not on this server's local artifact root"}})
def download_artifact(artifact_id: IdPath, _: CurrentUser, session: SessionDep, settings: SettingsDep) -> FileResponse:
    artifact = _artifact(session, artifact_id)
    path = local_path(artifact.uri, settings.artifact_dir)
    if path is None:
        raise Conflict(("path", "artifact_id"), f"artifact {artifact.id} lives at {artifact.uri}, outside this "
                                                f"server's artifact root; fetch it from there")
    if not path.is_file():
        raise NotFound("file of artifact", artifact.id)
    return FileResponse(path, filename=path.name, headers={"X-Checksum": artifact.checksum})
