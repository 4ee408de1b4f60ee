"""Jobs: listing, one job with its payload, result and artifacts, its log tail; cancel."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from fastapi.responses import PlainTextResponse

from service import auth, control, reads
from service.api.deps import CurrentUser, DatabaseDep, IdPath, Limit, Offset, OptionalId, SessionDep, get_or_404
from service.api.limits import CheckedBodyRoute
from service.api.schemas import JobDetail, JobOutputOut, JobSummary, Outcome, Page
from service.tables import Job
from service.jobs.states import JobStatus, Stage

router = APIRouter(tags=["jobs"], route_class=CheckedBodyRoute)


@router.get("/jobs", response_model=Page[JobSummary])
def list_jobs(_: CurrentUser, session: SessionDep, stage: Stage | None = None, status: JobStatus | None = None,
              sweep_id: OptionalId = None, run_id: OptionalId = None, limit: Limit = 50,
              offset: Offset = 0) -> dict[str, Any]:
    conditions = reads.job_conditions(stage, status, sweep_id, run_id)
    items, total = reads.page(session, Job, conditions, limit, offset)
    return {"items": items, "total": total, "limit": limit, "offset": offset}


@router.get("/jobs/{job_id}", response_model=JobDetail)
def get_job(job_id: IdPath, _: CurrentUser, session: SessionDep) -> dict[str, Any]:
    return reads.job_detail(session, get_or_404(session, Job, job_id))


@router.get("/jobs/{job_id}/log", response_class=PlainTextResponse)
def job_log(job_id: IdPath, _: CurrentUser, session: SessionDep) -> str:
    """The job's status line as the scheduler last reported it, then what each attempt of its stage
    printed: its stdout and stderr, stored when the attempt ended."""
    job = get_or_404(session, Job, job_id)
    return reads.job_log_text(job, reads.job_outputs(session, job.id))


@router.get("/jobs/{job_id}/output", response_model=list[JobOutputOut])
def job_output(job_id: IdPath, _: CurrentUser, session: SessionDep) -> list[Any]:
    """What each ended attempt of the job's stage printed (stdout, stderr), first attempt first."""
    return reads.job_outputs(session, get_or_404(session, Job, job_id).id)


@router.post("/jobs/{job_id}/cancel", response_model=Outcome)
def cancel_job(job_id: IdPath, user: CurrentUser, db: DatabaseDep) -> control.Outcome:
    """Cancel a job and what waits on it. Members may cancel only work that no other
    member's live run needs; admins may cancel anything."""
    def cancel(session) -> control.Outcome:  # repeated whole if it is a deadlock victim
        job = get_or_404(session, Job, job_id)
        if not user.is_admin:
            owners = control.live_run_owners(session, job.id) or {job.owner_id}
            if owners != {user.id}:
                raise auth.PermissionDenied("this job is needed by another member's runs")
        return control.cancel_job(session, job)

    return db.transact(cancel)
