"""`GET /sweeps/{id}/report`: the paper's study of one or more sweeps as a page.

Any member may read any sweep's report (as its runs and fits). `format=html` (the default) is one
self-contained HTML page, `md` its Markdown twin (whose images are files: ask for `zip` to get them),
`zip` both with the images (what `hjepa report --out DIR` unpacks). Making a report writes nothing in
SQL; it is logged to each sweep's MLflow experiment as a "report" run (`mlflow=false` skips that), the
same report once (`service.report.publish`). See `service.report` for what it shows.
"""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query
from fastapi.responses import Response
from pydantic import Field

from service import report as reports
from service.api.deps import CurrentUser, DatabaseDep, IdPath, SettingsDep
from service.api.errors import NotFound
from service.report.publish import HTML_FILE, MARKDOWN_FILE, zip_files
from service.tables import MAX_ID

router = APIRouter(tags=["fits"])

MAX_ALSO = 20  # more sweeps one report may cover besides the path's
MEDIA_TYPES = {"html": "text/html; charset=utf-8", "md": "text/markdown; charset=utf-8", "zip": "application/zip"}
REPORT_KEY_HEADER = "X-Report-Key"
MLFLOW_HEADER = "X-Report-MLflow"  # "logged", "skipped", or why not


@router.get("/sweeps/{sweep_id}/report", response_class=Response,
            responses={200: {"content": {media: {} for media in MEDIA_TYPES.values()},
                             "description": "the report (HTML, Markdown, or a zip of both with the images)"},
                       404: {"description": "no such sweep (the path's or one of `also`)"}})
def sweep_report(
    sweep_id: IdPath, user: CurrentUser, db: DatabaseDep, settings: SettingsDep,
    also: Annotated[list[Annotated[int, Field(ge=1, le=MAX_ID)]], Query(
        max_length=MAX_ALSO, description="more sweeps reported beside this one (repeat: also=4&also=5)")] = [],  # noqa: B006
    format: Annotated[Literal["html", "md", "zip"], Query(description="html, md, or zip (both + images)")] = "html",
    mlflow: Annotated[bool, Query(description="log the report to the sweeps' MLflow experiments")] = True,
) -> Response:
    """The paper's tables beside ours (mean ± σ over seeds), the Eq. 15 fit with a plot per factor, the
    ablations with the collapse detector's verdicts, a rollout GIF per planner and task, the energy
    diagnostics per model, what is unidentified and why, and the spec hash, code version and seeds
    behind every number."""
    try:
        made = reports.make_report(db, settings, [sweep_id, *also], user.name, log=mlflow)
    except reports.UnknownSweep as error:
        raise NotFound("sweep", error.sweep_id) from None
    content = {"html": lambda: made.files[HTML_FILE], "md": lambda: made.files[MARKDOWN_FILE],
               "zip": lambda: zip_files(made.files)}[format]()
    logged = "logged" if made.mlflow.get("logged") else "skipped" if made.mlflow.get("skipped") else (
        " ".join(made.mlflow.get("error", "not logged").split())[:200].encode("ascii", "replace").decode())
    headers = {REPORT_KEY_HEADER: made.report.key, MLFLOW_HEADER: logged}
    if format == "zip":
        headers["Content-Disposition"] = f'attachment; filename="report-sweep-{sweep_id}.zip"'
    return Response(content, media_type=MEDIA_TYPES[format], headers=headers)
