"""The imitator's policy Phi(x, e_hat) -> controller (paper sections IV, V-B-3).

Features (``train.features``, in this order, concatenated):

* ``team``: the team's SI points, 2N numbers (x0, y0, x1, y1, ...);
* ``intruders``: the observed intruder positions, 2M numbers (sorted by distance to
  c_B when ``train.sort_intruders``, since F is symmetric in the intruders);
* ``intruder_distances``: ||e_hat_m - c_B||, M numbers (same order);
* ``previous_controller``: one-hot of the previous step's controller, 5 numbers
  (all zero at the first step).

Features are standardised with the training split's mean and std, saved with the
model.  The MLP: hidden layers (``train.hidden``, ``train.activation``), a linear
output of 5 logits; softmax / cross-entropy; Adam; early stopping on the validation
loss; deterministic on CPU.  A saved model (the policy file ``policy.npz``: weights,
scaling, layout, controller names; docs/data.md) is all that :class:`MLPPolicy` needs:
no training state, numpy only.
"""
from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any, NamedTuple, Sequence

import numpy as np
import torch
from torch import nn

from ..config import DEFAULT_LIBRARY
from ..io.policy_file import PolicyFileError, read_policy, write_policy  # noqa: F401  (PolicyFileError: what MLPPolicy raises)
from .serving import mlp_logits


class FeatureLayout(NamedTuple):
    features: tuple
    sort_intruders: bool
    n_robots: int
    n_intruders: int
    controllers: tuple = DEFAULT_LIBRARY  # the library's names: the previous-controller one-hot, the outputs

    @property
    def width(self) -> int:
        w = {"team": 2 * self.n_robots, "intruders": 2 * self.n_intruders,
             "intruder_distances": self.n_intruders, "previous_controller": len(self.controllers)}
        return sum(w[f] for f in self.features)

    def as_dict(self) -> dict[str, Any]:
        return {"features": list(self.features), "sort_intruders": self.sort_intruders,
                "n_robots": self.n_robots, "n_intruders": self.n_intruders}

    @classmethod
    def from_dict(cls, d: dict[str, Any], controllers=DEFAULT_LIBRARY) -> "FeatureLayout":
        """The inverse of :meth:`as_dict` (the controllers are kept beside it, in the policy file)."""
        return cls(tuple(d["features"]), bool(d["sort_intruders"]), int(d["n_robots"]), int(d["n_intruders"]),
                   tuple(controllers))


def layout_from_config(cfg) -> FeatureLayout:
    from ..world.controllers import names
    return FeatureLayout(tuple(cfg.train.features), cfg.train.sort_intruders, cfg.team.n_robots,
                         cfg.intruders.n_intruders, names(cfg))


def feature_names(layout: FeatureLayout) -> list[str]:
    """Column names of :func:`features`, in order: ``robot<i>_x``, ``robot<i>_y``,
    ``intruder<m>_x``, ``intruder<m>_y`` (m = 0 nearest c_B when sorted),
    ``intruder<m>_distance``, ``previous_<controller>``."""
    names = {"team": [f"robot{i}_{a}" for i in range(layout.n_robots) for a in "xy"],
             "intruders": [f"intruder{m}_{a}" for m in range(layout.n_intruders) for a in "xy"],
             "intruder_distances": [f"intruder{m}_distance" for m in range(layout.n_intruders)],
             "previous_controller": [f"previous_{c}" for c in layout.controllers]}
    return [n for f in layout.features for n in names[f]]


def features(layout: FeatureLayout, p: np.ndarray, e_hat: np.ndarray, previous: np.ndarray | None = None
             ) -> np.ndarray:
    """p [..., robot, 2], e_hat [..., intruder, 2], previous [...] (int, -1 = none) -> [..., F]."""
    d = np.sqrt((e_hat ** 2).sum(-1))
    if layout.sort_intruders:
        order = np.argsort(d, axis=-1, kind="stable")
        e_hat = np.take_along_axis(e_hat, order[..., None], axis=-2)
        d = np.take_along_axis(d, order, axis=-1)
    parts = []
    for f in layout.features:
        if f == "team":
            parts.append(p.reshape(p.shape[:-2] + (-1,)))
        elif f == "intruders":
            parts.append(e_hat.reshape(e_hat.shape[:-2] + (-1,)))
        elif f == "intruder_distances":
            parts.append(d)
        elif f == "previous_controller":
            prev = np.asarray(previous if previous is not None else np.full(p.shape[:-2], -1))
            parts.append((prev[..., None] == np.arange(len(layout.controllers))).astype(float))
        else:
            raise ValueError(f"unknown feature {f!r}")
    return np.concatenate(parts, axis=-1)


def make_mlp(width: int, hidden: Sequence[int], activation: str, outputs: int) -> nn.Sequential:
    act = {"tanh": nn.Tanh, "relu": nn.ReLU}[activation]
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(width, int(h)), act()]
        width = int(h)
    layers.append(nn.Linear(width, outputs))
    return nn.Sequential(*layers)


class TrainResult(NamedTuple):
    model: nn.Sequential
    mean: np.ndarray
    std: np.ndarray
    history: dict  # per epoch: train_loss, val_loss, train_accuracy, val_accuracy
    best_epoch: int


TRAIN, VALIDATION, TEST = 0, 1, 2
SPLITS = ("train", "validation", "test")


def split_episodes(keys: np.ndarray, validation_fraction: float, test_fraction: float, seed: int) -> np.ndarray:
    """Split rows by episode: int8 [row] of TRAIN (fit), VALIDATION (early stopping)
    and TEST (reported only, never used for any choice).  ``keys`` name each row's
    episode (e.g. mission * 10^6 + episode); the distinct keys are permuted with
    ``seed`` and the first ``round(test_fraction * n)`` go to TEST, the next
    ``round(validation_fraction * n)`` to VALIDATION (at least one each, and one left to
    train), so no episode is in two splits, and the same keys and seed give the same
    split for every variant."""
    uniq = np.unique(keys)
    if len(uniq) < 3:
        raise ValueError(f"cannot split {len(uniq)} episode(s) into train, validation and test: need at least 3")
    rng = np.random.default_rng(seed)
    order = rng.permutation(uniq)
    n = len(uniq)
    n_test = min(max(1, int(round(test_fraction * n))), n - 2)
    n_val = min(max(1, int(round(validation_fraction * n))), n - 1 - n_test)
    split = np.full(len(keys), TRAIN, np.int8)
    split[np.isin(keys, order[:n_test])] = TEST
    split[np.isin(keys, order[n_test:n_test + n_val])] = VALIDATION
    return split


def _learning_rate(cfg_train, step: int, total_steps: int) -> float:
    """The step's Adam step size: ``learning_rate`` throughout (``constant``), or annealed
    from it to 0 along half a cosine over ``epochs`` whole epochs (``cosine``)."""
    if cfg_train.lr_schedule == "constant":
        return cfg_train.learning_rate
    return cfg_train.learning_rate * 0.5 * (1.0 + math.cos(math.pi * step / total_steps))


def train_policy(X: np.ndarray, y: np.ndarray, split: np.ndarray, cfg_train, n_controllers: int,
                 on_epoch=None) -> TrainResult:
    """Fit the MLP on the TRAIN rows of ``split`` (see :func:`split_episodes`),
    early-stop on the VALIDATION rows; TEST rows are not looked at.

    Every epoch visits the TRAIN rows once in a fresh seeded order, in mini-batches of
    ``batch_size`` (the rows are gathered in that order once per epoch, then sliced);
    the step size follows ``lr_schedule``.  The history's train loss and accuracy are
    running means over the epoch's batches (as each batch was scored before its step),
    the validation ones are scored after the epoch."""
    torch.manual_seed(cfg_train.seed)
    g = torch.Generator().manual_seed(cfg_train.seed)
    split = np.asarray(split)
    val_mask = split == VALIDATION
    Xtr, ytr = X[split == TRAIN], y[split == TRAIN]
    mean = Xtr.mean(axis=0)
    std = Xtr.std(axis=0)
    std = np.where(std > 1e-12, std, 1.0)
    to_t = lambda a: torch.as_tensor((a - mean) / std, dtype=torch.float32)  # noqa: E731
    Xt, Xv = to_t(Xtr), to_t(X[val_mask])
    yt, yv = torch.as_tensor(ytr, dtype=torch.long), torch.as_tensor(y[val_mask], dtype=torch.long)
    model = make_mlp(X.shape[1], cfg_train.hidden, cfg_train.activation, n_controllers)
    opt = torch.optim.Adam(model.parameters(), lr=_learning_rate(cfg_train, 0, 1))
    loss_fn = nn.CrossEntropyLoss()
    hist: dict[str, list[float]] = {"train_loss": [], "val_loss": [], "train_accuracy": [], "val_accuracy": []}
    best, best_state, best_epoch, bad = np.inf, None, 0, 0
    bs = cfg_train.batch_size
    per_epoch = -(-len(Xt) // bs)
    step = 0
    for epoch in range(cfg_train.epochs):
        model.train()
        perm = torch.randperm(len(Xt), generator=g)
        Xe, ye = torch.index_select(Xt, 0, perm), torch.index_select(yt, 0, perm)  # 2x Xt[perm]'s speed
        total, correct = 0.0, 0
        for s in range(0, len(Xt), bs):
            xb, yb = Xe[s:s + bs], ye[s:s + bs]
            for group in opt.param_groups:
                group["lr"] = _learning_rate(cfg_train, step, cfg_train.epochs * per_epoch)
            opt.zero_grad()
            logits = model(xb)
            loss = loss_fn(logits, yb)
            loss.backward()
            opt.step()
            step += 1
            total += loss.item() * len(yb)
            correct += int((logits.detach().argmax(1) == yb).sum())
        model.eval()
        with torch.no_grad():
            lv = model(Xv)
            vl = float(loss_fn(lv, yv))
            va = float((lv.argmax(1) == yv).float().mean())
        hist["train_loss"].append(total / len(Xt))
        hist["val_loss"].append(vl)
        hist["train_accuracy"].append(correct / len(Xt))
        hist["val_accuracy"].append(va)
        if on_epoch is not None:
            on_epoch(epoch, hist)
        if vl < best - 1e-6:
            best, best_state, best_epoch, bad = vl, copy.deepcopy(model.state_dict()), epoch, 0
        else:
            bad += 1
            if bad >= cfg_train.patience:
                break
    model.load_state_dict(best_state)
    model.eval()
    return TrainResult(model, mean, std, hist, best_epoch)


def save_policy(path: str | Path, result: TrainResult, layout: FeatureLayout, cfg_train, variant: str) -> None:
    """The policy file (lfo/io/policy_file.py, docs/data.md): everything evaluate, MLflow
    and the Robotarium need; the weights as trained (float32)."""
    layers = [(m.weight.detach().numpy(), m.bias.detach().numpy()) for m in result.model if isinstance(m, nn.Linear)]
    meta = {"variant": variant, "layout": layout.as_dict(), "columns": feature_names(layout),
            "hidden": [int(h) for h in cfg_train.hidden], "activation": cfg_train.activation,
            "controllers": list(layout.controllers)}
    write_policy(path, meta, result.mean, result.std, layers)


class MLPPolicy:
    """A trained Phi as a mission policy: Phi(p, e_hat[, previous]) -> controller index.
    Inference in numpy (:func:`lfo.learning.serving.mlp_logits`; identical argmax to the
    torch model, tested)."""

    def __init__(self, path: str | Path, expected: FeatureLayout | None = None, name: str | None = None,
                 data: bytes | None = None):
        """Load ``path`` (or ``data``, the file's bytes, when given: ``path`` then only names it);
        a file saved for another feature layout than ``expected`` or other controllers
        raises :class:`PolicyFileError`."""
        path = Path(path)
        want = expected.controllers if expected is not None else DEFAULT_LIBRARY
        saved = read_policy(path, data, want, None if expected is None else expected.as_dict())
        meta = saved.meta
        self.path, self.layout, self.variant = path, FeatureLayout.from_dict(meta["layout"], meta["controllers"]), meta["variant"]
        self.name = name or f"phi_{meta['variant']}"
        self.mean, self.std, self._layers = saved.mean, saved.std, list(saved.layers)
        self.activation, self.controllers = meta["activation"], tuple(meta["controllers"])

    def logits(self, X: np.ndarray) -> np.ndarray:
        return mlp_logits(X, self.mean, self.std, self._layers, self.activation)

    def choose(self, X: np.ndarray, chunk: int = 65536) -> np.ndarray:
        """argmax of the logits of feature rows ``X`` [row, F], ``chunk`` rows at a time (a
        whole table's hidden layers would take several hundred MB; the same bits, tested)."""
        return np.concatenate([self.logits(X[i:i + chunk]).argmax(-1) for i in range(0, len(X), chunk)]
                              or [np.zeros(0, np.int64)])

    def predict(self, p: np.ndarray, e_hat: np.ndarray, previous: np.ndarray | None = None) -> np.ndarray:
        return self.logits(features(self.layout, p, e_hat, previous)).argmax(-1)

    def __call__(self, inp, rngs) -> np.ndarray:
        """A mission policy (lfo/world/policies.py).  Each team's row goes through the MLP as
        its own (1, F) product, so its logits, bit for bit, do not depend on the batch."""
        X = features(self.layout, inp.p, inp.e_hat, inp.previous)
        return self.logits(X[:, None, :])[:, 0, :].argmax(-1)
