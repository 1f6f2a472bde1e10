"""How many evaluation missions the equivalence statement Phi_IMM ~ F needs (docs/results.md).

The claim: Phi_IMM's mission performance is within ``margin`` (3 points) of F's, shown by two
one-sided tests at 2.5% each in their interval-inclusion form: the paired 95% interval of
Phi_IMM - F (the mission-level bootstrap of :func:`lfo.evaluation.metrics.paired_bootstrap`)
lies inside ±margin.  Whether a run of M missions shows it depends on the difference's
standard error at M missions, SE(M) = SE_K sqrt(K / M), with SE_K measured on K *sizing*
missions: evaluation missions (seed purpose EVALUATION, the same conditions) whose indices
start at :data:`SIZING_OFFSET`, so never the missions a report is made on.  With the
estimate normal around the true difference delta, the chance that M missions show
equivalence (TOST's power) is

    P(|d| <= margin - z SE(M)) = Phi((margin - z SE - delta) / SE) - Phi((-margin + z SE - delta) / SE),

z = 1.96 (0 when margin <= z SE).  ``python -m lfo.evaluation.sizing`` runs F and Phi_IMM
(the trained policy files) on the sizing missions and prints the smallest M with the power
asked for, at delta = 0 and at the difference the sizing missions measured.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from typing import NamedTuple

import numpy as np

from .metrics import paired_resamples, thwart_rate

#: first evaluation-mission index of the sizing missions (reports use 0 .. n_missions - 1)
SIZING_OFFSET = 1000
Z95 = 1.959963984540054


class PairedSpread(NamedTuple):
    difference: float  # a - b, pooled over the missions
    se: float  # the bootstrap standard deviation of the difference over K missions
    missions: int  # K


def paired_spread(thwarted_a, decided_a, thwarted_b, decided_b, samples: int = 10000,
                  seed: int = 0) -> PairedSpread:
    """The paired difference a - b of thwart rates on the same missions and its standard
    error: the spread of the difference over mission-level resamples (the bootstrap that
    :func:`~lfo.evaluation.metrics.paired_bootstrap` takes its interval from)."""
    th_a, dec_a, th_b, dec_b = (np.asarray(x, np.int64) for x in (thwarted_a, decided_a, thwarted_b, decided_b))
    d = paired_resamples(th_a, dec_a, th_b, dec_b, samples, seed)
    return PairedSpread(thwart_rate(th_a, dec_a) - thwart_rate(th_b, dec_b), float(np.nanstd(d, ddof=1)), len(th_a))


def _phi(x: float) -> float:
    return 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))


def tost_power(se: float, margin: float, delta: float = 0.0, z: float = Z95) -> float:
    """P(the 95% interval d ± z se lies inside ±margin) for d ~ N(delta, se^2)."""
    room = margin - z * se
    if room <= 0:
        return 0.0
    return max(0.0, _phi((room - delta) / se) - _phi((-room - delta) / se))


def missions_needed(spread: PairedSpread, margin: float, power: float, delta: float = 0.0,
                    most: int = 1000) -> int:
    """The smallest number of missions M whose SE(M) = se sqrt(K / M) gives ``power``."""
    for m in range(1, most + 1):
        if tost_power(spread.se * math.sqrt(spread.missions / m), margin, delta) >= power:
            return m
    raise ValueError(f"more than {most} missions needed for power {power} at margin {margin}")


def _counts(cfg, models, missions: list[int], workers: int | None):
    """Per-mission (thwarted, decided) of F and Phi_IMM on the given evaluation missions."""
    from ..parallel import batches, imap_ordered
    from .closed_loop import _run
    from functools import partial

    from ..world import policies
    pair = (policies.EXPERT, policies.entry("phi_imm").name)
    runs = [(p, m) for p in pair for m in missions]
    tasks = batches(runs, workers)
    run = partial(_run, cfg=cfg, models=models, rate=0.0, record=False)
    out = {p: ([], []) for p in pair}
    for batch, results in zip(tasks, imap_ordered(run, tasks, workers, desc="sizing", size=len)):
        for (name, _), res in zip(batch, results):
            s = res.summary
            out[name][0].append(s.thwarted)
            out[name][1].append(s.thwarted + s.breached)
    return out


def main(argv: list[str] | None = None) -> int:
    from .. import config
    from ..io import catalog
    from ..io.policy_file import read_policy_bytes
    p = argparse.ArgumentParser(prog="python -m lfo.evaluation.sizing", description=__doc__.splitlines()[0])
    p.add_argument("--params", default=catalog.PARAMS)
    p.add_argument("--missions", type=int, default=24, help="sizing missions K (default 24)")
    p.add_argument("--margin", type=float, default=0.03, help="equivalence margin (default 0.03)")
    p.add_argument("--power", type=float, default=0.9, help="TOST power asked for (default 0.9)")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--json", default=None, help="write the result here too")
    args = p.parse_args(argv)
    cfg = config.load(args.params)
    path = catalog.policy_path("imm")
    models = {"imm": (str(path), read_policy_bytes(path))}
    missions = list(range(SIZING_OFFSET, SIZING_OFFSET + args.missions))
    c = _counts(cfg, models, missions, args.workers)
    from ..world import policies
    spread = paired_spread(*c[policies.entry("phi_imm").name], *c[policies.EXPERT], cfg.evaluate.bootstrap_samples, cfg.evaluate.bootstrap_seed)
    per = cfg.evaluate.episodes_per_mission
    rows = []
    for m in sorted({6, 12, 16, 18, 20, 24, 30, 36, cfg.evaluate.n_missions}):
        se = spread.se * math.sqrt(spread.missions / m)
        rows.append({"missions": m, "episodes": m * per, "half_width": Z95 * se,
                     "power_delta_0": tost_power(se, args.margin), "power_delta_measured":
                     tost_power(se, args.margin, spread.difference)})
    result = {"sizing_missions": missions[0], "sizing_missions_end": missions[-1] + 1,
              "episodes_per_mission": per, "phi_imm_minus_f": spread.difference, "se_at_sizing": spread.se,
              "margin": args.margin, "power": args.power,
              "missions_needed_delta_0": missions_needed(spread, args.margin, args.power),
              "missions_needed_delta_measured": missions_needed(spread, args.margin, args.power, spread.difference),
              "table": rows, "per_mission": {p: {"thwarted": c[p][0], "decided": c[p][1]} for p in c}}
    print(f"sizing: F and Phi_IMM on evaluation missions {missions[0]}..{missions[-1]} "
          f"({args.missions} x {per} episodes): Phi_IMM - F {spread.difference:+.4f}, SE {spread.se:.4f}")
    print("missions  episodes  95% half-width  power(delta=0)  power(delta=measured)")
    for r in rows:
        print(f"{r['missions']:8d}  {r['episodes']:8d}  {r['half_width']:14.4f}  {r['power_delta_0']:14.3f}  "
              f"{r['power_delta_measured']:21.3f}")
    print(f"missions for power {args.power} inside ±{args.margin}: {result['missions_needed_delta_0']} at delta = 0, "
          f"{result['missions_needed_delta_measured']} at the measured difference")
    if args.json:
        from ..io.reports import write_json
        write_json(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
