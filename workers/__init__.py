"""workers: Ray task wrappers around hjepa_core stage functions, artifact store, MLflow logging."""
