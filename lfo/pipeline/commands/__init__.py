"""One module per ``lfo`` command (and DVC stage): each reads params and inputs, calls
the pure package function, writes its outputs atomically and records an MLflow run.
A stage's DVC deps list its own command module, so editing one command re-runs only
its stage."""
from __future__ import annotations

import os


def workers(args) -> int | None:
    """--workers, else $LFO_WORKERS, else all cores."""
    if args.workers is not None:
        return args.workers
    env = os.environ.get("LFO_WORKERS")
    return int(env) if env else None
