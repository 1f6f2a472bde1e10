"""The paper's figures (matplotlib, written as PNG through the io layer's atomic paths)."""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .controllers import CONTROLLERS  # noqa: E402
from .io.atomic import atomic_path  # noqa: E402

PRETTY = {"cyclic_pursuit": "cyclic pursuit", "leader_follower": "leader-follower", "circle": "circle",
          "wedge": "wedge", "star": "star"}


def _save(fig, path: str | Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)


def occurrence_bars(path: str | Path, occurrences: Mapping[str, int], correct: Mapping[str, Mapping[str, int]],
                    title: str, ylabel: str = "instants") -> None:
    """Paper figs. 6 and 8: translucent bars = occurrences per controller, solid bars =
    correctly inferred/imitated, one solid series per method."""
    names = list(CONTROLLERS)
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(7, 3.6))
    ax.bar(x, [occurrences[n] for n in names], width=0.8, color="tab:blue", alpha=0.25, label="occurrences")
    k = len(correct)
    width = 0.8 / max(k, 1)
    for i, (method, corr) in enumerate(correct.items()):
        vals = [corr[n] for n in names]
        ax.bar(x - 0.4 + width * (i + 0.5), vals, width=width * 0.9, label=f"correct: {method}")
    ax.set_xticks(x, [PRETTY[n] for n in names])
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    _save(fig, path)


def mode_timeline(path: str | Path, t: np.ndarray, truth: np.ndarray, estimates: Mapping[str, np.ndarray],
                  title: str) -> None:
    """Paper fig. 4: the controller executed (solid) and the IMM's estimates (dashed)."""
    fig, ax = plt.subplots(figsize=(9, 3.2))
    ax.step(t, truth + 1, where="post", color="k", lw=2, label="expert (true)")
    styles = ["--", ":", "-."]
    for (name, est), ls in zip(estimates.items(), styles):
        ax.step(t, est + 1, where="post", ls=ls, lw=1.3, label=name)
    ax.set_yticks(range(1, len(CONTROLLERS) + 1), [f"{i + 1} {PRETTY[n]}" for i, n in enumerate(CONTROLLERS)])
    ax.set_xlabel("time [s]")
    ax.set_title(title)
    ax.legend(fontsize=8, loc="upper right")
    _save(fig, path)


def sweep_plot(path: str | Path, x: Sequence[float], series: Mapping[str, Sequence[float]], xlabel: str,
               title: str, ylabel: str = "inference accuracy", logx: bool = False) -> None:
    fig, ax = plt.subplots(figsize=(5, 3.4))
    for name, ys in series.items():
        ax.plot(x, ys, marker="o", label=name)
    if logx:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.set_title(title)
    ax.legend(fontsize=8)
    _save(fig, path)


def learning_curve(path: str | Path, history: Mapping[str, Sequence[float]], title: str) -> None:
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.2))
    ep = np.arange(1, len(history["train_loss"]) + 1)
    a1.plot(ep, history["train_loss"], label="train")
    a1.plot(ep, history["val_loss"], label="validation")
    a1.set_xlabel("epoch")
    a1.set_ylabel("cross-entropy")
    a1.legend()
    a2.plot(ep, history["train_accuracy"], label="train")
    a2.plot(ep, history["val_accuracy"], label="validation")
    a2.set_xlabel("epoch")
    a2.set_ylabel("accuracy")
    a2.legend()
    fig.suptitle(title)
    _save(fig, path)
