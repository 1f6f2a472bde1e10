"""The paper's figures (matplotlib, written as PNG through the io layer's atomic paths)."""
from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..io.figures import save_animation, save_png  # noqa: E402
from ..world.controllers import labels as controller_labels  # noqa: E402
from ..world.policies import registry  # noqa: E402



def short_label(label: str) -> str:
    """A controller's label for a matrix tick: initials of a label of several words
    ("cyclic pursuit" -> "CP", "leader-follower" -> "LF"), else the label."""
    words = [w for w in label.replace("-", " ").split() if w]
    return "".join(w[0].upper() for w in words) if len(words) > 1 else label


def _save(fig, path: str | Path) -> None:
    save_png(fig, path)
    plt.close(fig)


def inference_recall(path: str | Path, reports: Mapping[str, Mapping], confusions: Sequence[str], title: str,
                     labels: Mapping[str, str]) -> None:
    """Paper fig. 6, normalised: per-controller recall (correct / occurrences) of every
    labelling method, each controller's share of the steps under its name (a frequent
    controller cannot hide the others), and the row-normalised confusion matrices of
    the methods named in ``confusions`` (rows: true controller; columns: label).
    ``reports``: method name -> :func:`lfo.evaluation.metrics.accuracy_report`;
    ``labels``: the library's controller name -> label, in index order."""
    names = list(labels)
    occ = next(iter(reports.values()))["occurrences"]
    total = max(sum(occ.values()), 1)
    fig = plt.figure(figsize=(7 + 3.2 * len(confusions), 3.9))
    grid = fig.add_gridspec(1, 1 + len(confusions), width_ratios=[7] + [3.2] * len(confusions))
    ax = fig.add_subplot(grid[0, 0])
    x = np.arange(len(names))
    width = 0.8 / max(len(reports), 1)
    for i, (method, rep) in enumerate(reports.items()):
        vals = [rep["per_controller"][n] if rep["per_controller"][n] is not None else np.nan for n in names]
        ax.bar(x - 0.4 + width * (i + 0.5), vals, width=width * 0.9, label=method)
    ax.set_xticks(x, [f"{labels[n]}\n{100 * occ[n] / total:.1f}% of steps" for n in names], fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("recall (correct / occurrences)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=2)  # below: no bar hidden
    short = [short_label(labels[n]) for n in names]
    for c, method in enumerate(confusions):
        C = np.asarray(reports[method]["confusion"], float)
        R = C / np.maximum(C.sum(axis=1, keepdims=True), 1.0)
        axc = fig.add_subplot(grid[0, 1 + c])
        axc.imshow(R, vmin=0, vmax=1, cmap="Blues")
        for i in range(len(names)):
            for j in range(len(names)):
                axc.text(j, i, f"{R[i, j]:.2f}", ha="center", va="center", fontsize=7,
                         color="white" if R[i, j] > 0.5 else "black")
        axc.set_xticks(range(len(names)), short, fontsize=7, rotation=45)
        axc.set_yticks(range(len(names)), short, fontsize=7)
        axc.set_xlabel("label", fontsize=8)
        axc.set_ylabel("true controller", fontsize=8)
        axc.set_title(textwrap.fill(method, 32), fontsize=8)
    _save(fig, path)


def mode_timeline(path: str | Path, t: np.ndarray, truth: np.ndarray, estimates: Mapping[str, np.ndarray],
                  title: str, labels: Mapping[str, str]) -> None:
    """Paper fig. 4: the controller executed (solid) and the IMM's estimates (dashed)."""
    fig, ax = plt.subplots(figsize=(9, 3.2))
    ax.step(t, truth + 1, where="post", color="k", lw=2, label="expert (true)")
    styles = ["--", ":", "-.", (0, (1, 3))]
    for (name, est), ls in zip(estimates.items(), styles):
        ax.step(t, est + 1, where="post", ls=ls, lw=1.3, label=name)
    ax.set_yticks(range(1, len(labels) + 1), [f"{i + 1} {lab}" for i, lab in enumerate(labels.values())])
    ax.set_xlabel("time [s]")
    ax.set_title(title)
    ax.legend(fontsize=8, loc="upper right")
    _save(fig, path)


def sweep_plot(path: str | Path, x: Sequence[float], series: Mapping[str, Sequence[float]], xlabel: str,
               title: str, ylabel: str = "inference accuracy", logx: bool = False,
               errors: Mapping[str, Sequence[float]] | None = None) -> None:
    """One line per series; ``errors`` (same keys) draws +-1 standard error bars."""
    fig, ax = plt.subplots(figsize=(5, 3.4))
    for name, ys in series.items():
        err = None if errors is None else [np.nan if e is None else e for e in errors[name]]
        ax.errorbar(x, ys, yerr=err, marker="o", capsize=3, label=name)
    if logx:
        ax.set_xscale("log")
    ax.set_xticks(list(x), [f"{v:g}" for v in x])
    ax.minorticks_off()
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


def episode_animation(path: str | Path, rec, cfg, policy_name: str, seconds: float, every: int) -> None:
    """A GIF of one evaluation episode: regions, walls, robots (heading ticks),
    intruders coloured by mode with their capture discs, and, as in the paper's fig. 5,
    the expert's controller beside the learned policy's."""
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.patches import Circle, Rectangle

    a, r = cfg.arena, cfg.regions
    dt = cfg.robot.dt
    shown = list(controller_labels(cfg).values())
    start = int(rec.attack_start[0]) if len(rec.attack_start) else 0
    frames = range(start, min(len(rec.t), start + int(seconds / dt)), every)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.set_xlim(a.x_min - 0.05, a.x_max + 0.05)
    ax.set_ylim(a.y_min - 0.05, a.y_max + 0.25)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.add_patch(Rectangle((a.x_min, a.y_min), a.x_max - a.x_min, a.y_max - a.y_min, fill=False, lw=2))
    for rad, col in ((r.r_R, "#cfe0ff"), (r.r_r, "#8fb3f0"), (r.r_B, "#1f3f99")):
        ax.add_patch(Circle((0, 0), rad, color=col, zorder=0))
    robots = ax.scatter([], [], s=90, c="tab:green", edgecolors="k", zorder=3)
    heads, = ax.plot([], [], "k-", lw=1.5, zorder=4)
    discs = [ax.add_patch(Circle((0, 0), cfg.intruders.capture_radius, color="gold", alpha=0.35, zorder=2))
             for _ in range(rec.intruder_pos.shape[1])]
    dots = ax.scatter([], [], s=40, c="k", zorder=5)
    text = ax.text(a.x_min, a.y_max + 0.08, "", fontsize=10, family="monospace")
    mode_col = np.array(["goldenrod", "red", "gray"])

    def draw(k):
        pose = rec.pose[k]
        robots.set_offsets(pose[:, :2])
        tips = pose[:, :2] + 0.08 * np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], -1)
        seg = np.full((len(pose) * 3, 2), np.nan)
        seg[0::3], seg[1::3] = pose[:, :2], tips
        heads.set_data(seg[:, 0], seg[:, 1])
        for d, e in zip(discs, rec.intruder_pos[k]):
            d.center = tuple(e)
        dots.set_offsets(rec.intruder_pos[k])
        dots.set_color(mode_col[rec.intruder_mode[k]])
        text.set_text(f"t={k * dt:5.1f}s  F: {shown[rec.expert_choice[k]]:15s} "
                      f"{policy_name}: {shown[rec.controller[k]]}")
        return robots, heads, dots, text

    anim = FuncAnimation(fig, draw, frames=list(frames), blit=False)
    save_animation(anim, path, PillowWriter(fps=int(round(1 / (dt * every)))))
    plt.close(fig)


def ablation(path: str | Path, sweep, rows) -> None:
    """One subplot per panel of a sweep: each column's value against the swept key
    (a numeric axis) or the point labels (categories), with intervals as error bars."""
    panels = sweep.panels
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 3.6), squeeze=False)
    numeric = sweep.plot_x != "label"
    xs = [float(r.point.value(sweep.plot_x)) for r in rows] if numeric else list(range(len(rows)))
    span = (max(xs) - min(xs)) or 1.0
    for ax, (title, cols) in zip(axes[0], panels):
        for i, c in enumerate(cols):
            ys = np.array([np.nan if r.values[c] is None else r.values[c] for r in rows], float)
            ci = [r.intervals[c] for r in rows]
            if any(v is not None for v in ci):  # dodge the series so that the bars do not overlap
                shift = (i - (len(cols) - 1) / 2) * 0.025
                xd = [x * (1 + shift) for x in xs] if numeric and sweep.log_x else [x + shift * span for x in xs]
                lo = np.array([y - v[0] if v else 0.0 for y, v in zip(ys, ci)])
                hi = np.array([v[1] - y if v else 0.0 for y, v in zip(ys, ci)])
                ax.errorbar(xd, ys, yerr=[lo, hi], marker="o", capsize=3, label=c)
            else:
                ax.plot(xs, ys, marker="o", label=c)
        if numeric:
            ax.set_xlabel(sweep.x_label)
            if sweep.log_x:
                ax.set_xscale("log")
            ax.set_xticks(xs, [f"{x:g}" for x in xs])
            ax.minorticks_off()
        else:
            ax.set_xticks(xs, [r.point.label for r in rows], rotation=20, ha="right", fontsize=8)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    lines = textwrap.wrap(f"{sweep.study}: {sweep.question}", 60 * len(panels))
    fig.suptitle("\n".join(lines), fontsize=9, y=1.0 + 0.045 * len(lines))
    _save(fig, path)




def mission_performance(path: str | Path, policies: Mapping[str, Mapping], vs_expert: Mapping[str, Mapping],
                        pretty: Mapping[str, str], missions: int, episodes: int) -> None:
    """Paper fig. 9: each policy's thwarted / (thwarted + breached) on the same
    evaluation missions, with the mission-bootstrap 95% interval; the counts (and the
    censored attacks) under each bar, the paired difference with F above it."""
    names = list(policies)
    fig, ax = plt.subplots(figsize=(2.1 * len(names) + 1, 4.4))
    vals = [policies[n]["mission_performance"] for n in names]
    ci = [policies[n]["ci95_bootstrap"] for n in names]
    yerr = np.array([[v - c[0], c[1] - v] for v, c in zip(vals, ci)]).T
    colours = {e.name: e.colour for e in registry().values()}
    ax.bar(range(len(names)), vals, yerr=yerr, capsize=6, color=[colours.get(n, "tab:purple") for n in names])
    for i, n in enumerate(names):
        p = policies[n]
        ax.text(i, 0.03, f"{p['thwarted']}/{p['decided']}\n{p['censored']} censored", ha="center", va="bottom",
                fontsize=7, color="white")
        txt = f"{vals[i]:.3f}"
        if n in vs_expert:
            d = vs_expert[n]
            txt += (f"\n{pretty[n]} − F = {d['difference']:+.3f}\n"
                    f"[{d['ci95_bootstrap'][0]:+.3f}, {d['ci95_bootstrap'][1]:+.3f}]")
        ax.text(i, ci[i][1] + 0.01, txt, ha="center", va="bottom", fontsize=7)
    ax.set_xticks(range(len(names)), [pretty[n] for n in names])
    ax.set_ylim(0, 1.3)
    ax.set_yticks(np.linspace(0, 1, 6))
    ax.set_ylabel("thwarted / (thwarted + breached)")
    ax.set_title(f"Mission performance (paper fig. 9): the same {missions} evaluation missions, {episodes} episodes "
                 "per policy\nbars: mission-level bootstrap 95%; differences paired over the missions", fontsize=9)
    _save(fig, path)


def learning_bars(path: str | Path, rows: Mapping[str, Mapping[str, float]], title: str) -> None:
    """Paper fig. 7: grouped bars per policy (e.g. test accuracy on its own labels and
    against the expert's true controller)."""
    names = list(rows)
    series = list(next(iter(rows.values())))
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    w = 0.8 / len(series)
    for k, s in enumerate(series):
        xs = np.arange(len(names)) - 0.4 + w * (k + 0.5)
        vals = [rows[n][s] for n in names]
        ax.bar(xs, vals, width=w * 0.9, label=s)
        for x, v in zip(xs, vals):
            ax.text(x, v + 0.01, f"{v:.3f}", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(range(len(names)), names)
    ax.set_ylim(0, 1.12)
    ax.set_ylabel("accuracy")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    _save(fig, path)


def imitation_panels(path: str | Path, reports: Mapping[str, Mapping], title: str, labels: Mapping[str, str]) -> None:
    """Paper fig. 8, one panel per policy (each ran its own trajectories, so its
    occurrences are its own): occurrences of F's choice per controller (translucent)
    and the instants where the policy chose the same (solid)."""
    names = list(labels)
    fig, axes = plt.subplots(1, len(reports), figsize=(5.2 * len(reports), 3.6), squeeze=False)
    x = np.arange(len(names))
    for ax, (policy, rep) in zip(axes[0], reports.items()):
        ax.bar(x, [rep["occurrences"][n] for n in names], width=0.8, color="tab:blue", alpha=0.25,
               label="F's choice (occurrences)")
        ax.bar(x, [rep["correct"][n] for n in names], width=0.5, color="tab:blue", label="policy chose the same")
        ax.set_xticks(x, [labels[n] for n in names], rotation=15, fontsize=8)
        ax.set_title(f"{policy}: {rep['accuracy']:.3f} pooled, {rep['balanced_accuracy']:.3f} balanced", fontsize=9)
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("instants")
    fig.suptitle(title, fontsize=10)
    _save(fig, path)
