"""The pipeline around the pure package: the ``lfo`` commands (one per DVC stage and
tool), MLflow tracking and parameter sweeps (docs/pipeline.md)."""
