"""Artifacts: metadata, and download of those stored on a local artifact root.

Most stage artifacts are directories (a dataset, a checkpoint): `GET /artifacts/{id}/files` lists
the files inside one, and `GET /artifacts/{id}/download?file=PATH` serves one of them. Every path
is resolved (symlinks too) and must stay inside the artifact, itself inside the artifact root.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any
from urllib.parse import unquote, urlparse

from fastapi import APIRouter, Query
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse

from service import reads
from service.api.deps import CurrentUser, IdPath, Limit, Offset, OptionalId, SessionDep, SettingsDep, get_or_404
from service.api.errors import Conflict, NotFound
from service.api.limits import CheckedBodyRoute
from service.api.schemas import ArtifactFile, ArtifactOut, Page
from service.tables import Artifact

router = APIRouter(tags=["artifacts"], route_class=CheckedBodyRoute)


@router.get("/artifacts", response_model=Page[ArtifactOut])
def list_artifacts(_: CurrentUser, session: SessionDep, job_id: OptionalId = None, run_id: OptionalId = None,
                   limit: Limit = 50, offset: Offset = 0) -> dict[str, Any]:
    items, total = reads.page(session, Artifact, reads.artifact_conditions(job_id, run_id), limit, offset)
    return {"items": items, "total": total, "limit": limit, "offset": offset}


@router.get("/artifacts/{artifact_id}", response_model=ArtifactOut)
def get_artifact(artifact_id: IdPath, _: CurrentUser, session: SessionDep) -> Artifact:
    return get_or_404(session, Artifact, artifact_id)


def local_path(uri: str, root: Path | None) -> Path | None:
    """The file behind `uri` if it is a local file inside the artifact root, else None."""
    if root is None:
        return None
    parsed = urlparse(uri)
    if parsed.scheme not in ("", "file"):
        return None
    path = Path(unquote(parsed.path)).resolve()
    return path if path.is_relative_to(root.resolve()) else None


def _local(artifact: Artifact, root: Path | None) -> Path:
    path = local_path(artifact.uri, root)
    if path is None:
        raise Conflict(("path", "artifact_id"), f"artifact {artifact.id} lives at {artifact.uri}, outside this "
                                                f"server's artifact root; fetch it from there")
    if not path.exists():
        raise NotFound("file of artifact", artifact.id)
    return path


def _files(directory: Path) -> list[Path]:
    """Regular files under `directory`, sorted; a symlink that leads outside it is left out."""
    inside = directory.resolve()
    return sorted(p for p in directory.rglob("*") if p.is_file() and p.resolve().is_relative_to(inside))


def _file_in(directory: Path, name: str, artifact_id: int) -> Path:
    """The file `name` (a relative path) inside `directory`, or a 404: nothing outside it is served."""
    candidate = (directory / name).resolve()
    if Path(name).is_absolute() or not candidate.is_relative_to(directory.resolve()) or not candidate.is_file():
        raise NotFound(f"file {name!r} in artifact", artifact_id)
    return candidate


@router.get("/artifacts/{artifact_id}/files", response_model=Page[ArtifactFile],
            responses={409: {"description": "not on this server's local artifact root"}})
def artifact_files(artifact_id: IdPath, _: CurrentUser, session: SessionDep, settings: SettingsDep,
                   limit: Limit = 1000, offset: Offset = 0) -> dict[str, Any]:
    """The files of an artifact (a directory's, by relative path; a plain file lists itself)."""
    path = _local(get_or_404(session, Artifact, artifact_id), settings.artifact_dir)
    files = _files(path) if path.is_dir() else [path]
    base = path if path.is_dir() else path.parent
    items = [{"path": f.relative_to(base).as_posix(), "size_bytes": f.stat().st_size}
             for f in files[offset:offset + limit]]
    return {"items": items, "total": len(files), "limit": limit, "offset": offset}


@router.get("/artifacts/{artifact_id}/download", response_class=FileResponse,
            responses={404: {"description": "no such artifact, or no such file in it"},
                       409: {"description": "not on this server's local artifact root"},
                       422: {"description": "the artifact is a directory: name one of its files"}})
def download_artifact(artifact_id: IdPath, _: CurrentUser, session: SessionDep, settings: SettingsDep,
                      file: Annotated[str | None, Query(min_length=1, max_length=1024,
                                                        description="a path from /artifacts/{id}/files")] = None,
                      ) -> FileResponse:
    """The artifact's file, or with `file`, one file of a directory artifact."""
    artifact = get_or_404(session, Artifact, artifact_id)
    path = _local(artifact, settings.artifact_dir)
    if path.is_dir():
        if file is None:
            raise RequestValidationError([{"loc": ("query", "file"), "type": "missing",
                                           "msg": f"artifact {artifact.id} is a directory: name one of its files "
                                                  f"(GET /artifacts/{artifact.id}/files)"}])
        target = _file_in(path, file, artifact.id)
        return FileResponse(target, filename=target.name)
    if file is not None and file != path.name:
        raise NotFound(f"file {file!r} in artifact", artifact.id)
    if not path.is_file():
        raise NotFound("file of artifact", artifact.id)
    return FileResponse(path, filename=path.name, headers={"X-Checksum": artifact.checksum})
