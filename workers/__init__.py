"""workers: Ray task wrappers around hjepa_core stage functions, artifact store, MLflow logging.

    artifacts.py    content-addressed artifact store: atomic publication with a `_COMPLETE` marker
    tracking.py     MLflow: an experiment per sweep, a run per run row, params once
    metric_logger.py  a running stage's metrics into MLflow, batched and buffered while it is down
    uris.py         store URIs made absolute, so every process reads them the same way
    tasks.py        the Ray tasks run_collect_shard, run_finalize_collect, run_train, run_evaluate
    ray_runtime.py  init_ray(address): a local Ray by default, a cluster by address

`workers` never imports `service`: results go back to the scheduler as task return values.
"""
