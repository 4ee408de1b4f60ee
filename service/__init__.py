"""service: FastAPI app, auth, SQL store, job queue, scheduler, fits endpoint and the CLI."""
