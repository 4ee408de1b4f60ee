"""The job system: stage jobs in SQL and the loop that runs them on Ray; large fits and their worker.

    states.py        the states of jobs, runs and fits, and which are final
    queue.py         the durable queue: claim, heartbeat, complete, fail, requeue (its SQL: queue_sql.py)
    graph.py         job dependencies and the run statuses that follow from their jobs
    run_records.py   run bookkeeping: metrics, MLflow run ids, what tracking a run needs
    scheduler.py     the loop: claims jobs, dispatches them to Ray, records outcomes (no SQL of its own)
    run_tracking.py  the MLflow run of each run row, created once and ended when the run is final
    fit_queue.py     large fits, queued in the `fits` table: enqueue, claim, heartbeat, complete, fail, requeue
    fit_worker.py    the threads beside the API that run queued fits (no SQL of its own)

The domain operations that create and change this work (sweeps, control, fits) sit beside it in `service`.
"""
