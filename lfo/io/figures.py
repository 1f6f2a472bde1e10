"""Figures as files, written atomically: a matplotlib figure as PNG (no ``Software``
metadata, so the same figure gives the same bytes) and an animation as a GIF; the
figures themselves are drawn by lfo/evaluation/plots.py."""
from __future__ import annotations

from pathlib import Path

from .atomic import atomic_path


def save_png(fig, path: str | Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120, bbox_inches="tight", metadata={"Software": None})


def save_animation(anim, path: str | Path, writer) -> None:
    """``anim`` (a matplotlib animation) through ``writer`` (e.g. PillowWriter)."""
    with atomic_path(path) as tmp:
        anim.save(str(tmp), writer=writer)
