"""One router per resource: health, users (and tokens), sweeps, runs, jobs, artifacts."""
