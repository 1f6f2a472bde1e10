"""One typed, frozen configuration parsed once from ``params.yaml``.

Every section of params.yaml is a frozen dataclass below, one documented field
per parameter.  :func:`load` rejects unknown keys, missing keys, wrong types and
out-of-range values with a :class:`ConfigError` that names the key path and the
value.  Stages receive a :class:`Config` and never read the YAML themselves.
"""
from __future__ import annotations

import dataclasses
import math
import re
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import yaml

from .errors import LfoError


class ConfigError(LfoError):
    """A parameter file is malformed; the message names the file, key and value."""


class _Loader(yaml.SafeLoader):
    """PyYAML's SafeLoader with the floats people write: YAML 1.1 wants a dot and a
    signed exponent, so ``1e-2`` or ``5E3`` were strings (YAML 1.2 and every other
    reader make them floats)."""


_Loader.add_implicit_resolver("tag:yaml.org,2002:float", re.compile(r"""^(?:
     [-+]?[0-9][0-9_]*\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+
    |[-+]?\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""", re.X), list("-+0123456789."))


def _refuse_duplicates(node: yaml.Node, source: str, prefix: str = "", seen_nodes: set | None = None) -> None:
    """A key given twice in one mapping (YAML says: an error; PyYAML keeps the last)."""
    seen_nodes = set() if seen_nodes is None else seen_nodes
    if id(node) in seen_nodes:  # an alias: checked where its anchor is
        return
    seen_nodes.add(id(node))
    if isinstance(node, yaml.MappingNode):
        lines: dict[str, int] = {}
        for key, value in node.value:
            if key.tag == "tag:yaml.org,2002:merge" or not isinstance(key, yaml.ScalarNode):
                continue
            line = key.start_mark.line + 1
            if key.value in lines:
                shown = value.value if isinstance(value, yaml.ScalarNode) else "..."
                raise ConfigError(f"{source}:{line}: {prefix}{key.value} = {shown}: given twice "
                                  f"(first on line {lines[key.value]}); keep one")
            lines[key.value] = line
            _refuse_duplicates(value, source, f"{prefix}{key.value}.", seen_nodes)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _refuse_duplicates(item, source, f"{prefix.rstrip('.')}[{i}].", seen_nodes)


def read_yaml(text: str, source: str) -> Any:
    """Parse YAML (params, sweeps) with :class:`_Loader`: floats in every written form,
    duplicate keys refused by key path and line."""
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _refuse_duplicates(node, source)
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{source}: not valid YAML: {' '.join(str(exc).split())}") from exc
    finally:
        loader.dispose()


@dataclass(frozen=True)
class Arena:
    x_min: float  #: m
    x_max: float  #: m
    y_min: float  #: m
    y_max: float  #: m

    def _check(self, chk: "_Checker") -> None:
        chk.require(self.x_min < self.x_max, "x_max", self.x_max, "must exceed x_min")
        chk.require(self.y_min < self.y_max, "y_max", self.y_max, "must exceed y_min")
        chk.require(self.x_min < 0 < self.x_max and self.y_min < 0 < self.y_max, "x_min",
                    self.x_min, "the arena must contain c_B = (0, 0)")


@dataclass(frozen=True)
class Robot:
    dt: float  #: s, time step
    v_max: float  #: m/s
    diameter: float  #: m
    wheel_radius: float  #: m
    base_length: float  #: m
    wheel_speed_max: float  #: rad/s
    projection_distance: float  #: m

    def _check(self, chk: "_Checker") -> None:
        for name in ("dt", "v_max", "diameter", "wheel_radius", "base_length",
                     "wheel_speed_max", "projection_distance"):
            chk.positive(name, getattr(self, name))


@dataclass(frozen=True)
class Barrier:
    gamma: float  #: pair barrier gain, 1/(m^6 s): the row is -2 dp.du <= gamma h^3 for h >= 0
    recovery_rate: float  #: 1/s, pair row below zero: -2 dp.du <= recovery_rate * h (h < 0), so h recovers
    safety_radius: float  #: m, between projected points
    wall_gamma: float  #: wall barrier gain
    wall_margin: float  #: m, robot centre to wall

    def _check(self, chk: "_Checker") -> None:
        for name in ("gamma", "recovery_rate", "safety_radius", "wall_gamma"):
            chk.positive(name, getattr(self, name))
        chk.nonnegative("wall_margin", self.wall_margin)


@dataclass(frozen=True)
class Team:
    n_robots: int  #: defenders
    leader: int  #: index of the leader robot

    def _check(self, chk: "_Checker") -> None:
        chk.require(self.n_robots >= 3, "n_robots", self.n_robots, "needs at least 3 robots")
        chk.require(0 <= self.leader < self.n_robots, "leader", self.leader,
                    "must index a robot of the team")


@dataclass(frozen=True)
class Regions:
    r_B: float  #: m, protected disc
    r_r: float  #: m, inner alarm radius
    r_R: float  #: m, outer alarm radius
    r_S: float  #: m, loitering region starts here
    s_margin: float  #: m, S keeps this far from the walls

    def _check(self, chk: "_Checker") -> None:
        for name in ("r_B", "r_r", "r_R", "r_S"):
            chk.positive(name, getattr(self, name))
        chk.nonnegative("s_margin", self.s_margin)
        chk.require(self.r_B < self.r_r, "r_r", self.r_r, f"must exceed r_B = {self.r_B}")
        chk.require(self.r_r < self.r_R, "r_r", self.r_r, f"must be below r_R = {self.r_R}")
        chk.require(self.r_S >= self.r_R, "r_S", self.r_S, f"must be at least r_R = {self.r_R}")


@dataclass(frozen=True)
class Intruders:
    n_intruders: int
    capture_radius: float  #: m, eps_d
    speed_loiter: float  #: m/s
    speed_attack: float  #: m/s
    speed_retreat: float  #: m/s
    loiter_step: float  #: m
    attack_rate: float  #: 1/s

    def _check(self, chk: "_Checker") -> None:
        chk.require(self.n_intruders >= 1, "n_intruders", self.n_intruders, "needs at least 1")
        for name in ("capture_radius", "speed_loiter", "speed_attack", "speed_retreat",
                     "loiter_step", "attack_rate"):
            chk.positive(name, getattr(self, name))


#: the paper's five controllers, in index order (lfo/world/controllers/)
DEFAULT_LIBRARY = ("cyclic_pursuit", "leader_follower", "circle", "wedge", "star")


@dataclass(frozen=True)
class Controllers:
    si_speed_max: float  #: m/s
    formation_gain: float
    goal_gain: float
    r_cp: float
    pursuit_gain: float
    radius_gain: float
    centre_gain: float
    delta_f: float
    r_circle: float
    wedge_spacing: float
    wedge_half_angle: float  #: degrees
    r_star: float
    r_block: float
    #: the library in index order: built-in names or modules' dotted names (docs/controllers.md);
    #: optional, default the paper's five
    library: tuple = DEFAULT_LIBRARY
    #: the own params sections ``controllers.<name>`` of the library's controllers that have
    #: a ``Params`` dataclass, as (name, params) pairs; written as nested mappings
    sections: tuple = ()

    def _check(self, chk: "_Checker") -> None:
        for f in dataclasses.fields(self):
            if f.name not in ("wedge_half_angle", "library", "sections"):
                chk.positive(f.name, getattr(self, f.name))
        chk.require(0 < self.wedge_half_angle < 90, "wedge_half_angle", self.wedge_half_angle,
                    "must lie in (0, 90) degrees")
        if self.library == DEFAULT_LIBRARY and not self.sections:
            return
        chk.require(all(isinstance(x, str) for x in self.library), "library", list(self.library),
                    "expected a list of controller names")
        chk.require(len(set(self.library)) == len(self.library), "library", list(self.library),
                    "names a controller twice")
        from .world.controllers import LibraryError, resolve  # only for a library other than the default
        raw, built = dict(self.sections), []
        for entry in self.library:
            try:
                cls = resolve(entry)
            except LibraryError as exc:
                chk.fail("library", list(self.library), str(exc))
            if cls.Params is not None:
                if cls.name not in raw:
                    raise ConfigError(f"{chk.source}: missing key {chk.prefix}{cls.name} "
                                      f"(the params section of controller {entry!r})")
                value = raw.pop(cls.name)
                built.append((cls.name, value if dataclasses.is_dataclass(value)
                              else _build(cls.Params, value, chk.source, f"{chk.prefix}{cls.name}.")))
        if raw:
            name = sorted(raw)[0]
            chk.fail(name, raw[name], "unknown key (no controller of controllers.library has this params section)")
        object.__setattr__(self, "sections", tuple(built))

    def section(self, name: str) -> Any:
        """The params section of the library's controller ``name``."""
        return dict(self.sections)[name]


@dataclass(frozen=True)
class Expert:
    r_gather: float  #: m

    def _check(self, chk: "_Checker") -> None:
        chk.positive("r_gather", self.r_gather)


IMITATOR_VIEWS = ("independent", "shared")


@dataclass(frozen=True)
class Noise:
    process_std: float  #: m per step
    sigma_z: float  #: m
    sigma_e: float  #: m
    dropout_rate: float  #: probability
    #: the imitator's view of the intruders: "independent" (its own noise draw, sigma_e)
    #: or "shared" (the very draw the expert acts on; an ablation)
    imitator_view: str

    def _check(self, chk: "_Checker") -> None:
        chk.nonnegative("process_std", self.process_std)
        chk.positive("sigma_z", self.sigma_z)
        chk.nonnegative("sigma_e", self.sigma_e)
        chk.probability("dropout_rate", self.dropout_rate)
        chk.require(self.imitator_view in IMITATOR_VIEWS, "imitator_view", self.imitator_view,
                    f"must be one of {IMITATOR_VIEWS}")


@dataclass(frozen=True)
class Mission:
    n_missions: int
    episodes_per_mission: int
    max_steps: int

    def _check(self, chk: "_Checker") -> None:
        for name in ("n_missions", "episodes_per_mission", "max_steps"):
            chk.require(getattr(self, name) >= 1, name, getattr(self, name), "must be at least 1")


@dataclass(frozen=True)
class Recording:
    scene_every: int  #: steps between two foxglove.SceneUpdate messages on /scene

    def _check(self, chk: "_Checker") -> None:
        chk.require(self.scene_every >= 1, "scene_every", self.scene_every, "must be at least 1")


MOTION_MODELS = ("nominal", "safety_filtered")


@dataclass(frozen=True)
class IMM:
    #: what each mode model predicts the team runs: "nominal" (the paper's sat(f_j)) or
    #: "safety_filtered" (sat(f_j) through the barrier QP's pair rows, lfo/inference/safety.py)
    motion_model: str
    process_std: float  #: m per step, std of q in every mode model
    stay_probability: float  #: Pi[i, i]; the rest spread uniformly
    em_iterations: int  #: Baum-Welch re-estimations of Pi before labelling (0: off)
    batch_missions: int  #: missions filtered together (fixed by params, not by workers)

    def _check(self, chk: "_Checker") -> None:
        chk.require(self.motion_model in MOTION_MODELS, "motion_model", self.motion_model,
                    f"must be one of {MOTION_MODELS}")
        chk.positive("process_std", self.process_std)
        chk.require(0.0 < self.stay_probability < 1.0, "stay_probability", self.stay_probability,
                    "must lie in (0, 1)")
        chk.require(self.em_iterations >= 0, "em_iterations", self.em_iterations, "must not be negative")
        chk.require(self.batch_missions >= 1, "batch_missions", self.batch_missions, "must be at least 1")


@dataclass(frozen=True)
class Validation:
    n_sequences: int  #: sequences per setting
    duration_s: float  #: s, length of one sequence
    switch_rate: float  #: 1/s, Poisson switching rate after the minimum sojourn
    min_sojourn_s: float  #: s, minimum time on a controller (the timeline setting)
    sweep_min_sojourn_s: tuple  #: s, minimum sojourn times of the accuracy sweep
    sweep_sigma_z: tuple  #: m, observation noises of the accuracy sweep

    def _check(self, chk: "_Checker") -> None:
        chk.require(self.n_sequences >= 1, "n_sequences", self.n_sequences, "must be at least 1")
        for name in ("duration_s", "switch_rate"):
            chk.positive(name, getattr(self, name))
        chk.nonnegative("min_sojourn_s", self.min_sojourn_s)
        for name in ("sweep_min_sojourn_s", "sweep_sigma_z"):
            values = getattr(self, name)
            chk.require(len(values) >= 1, name, list(values), "needs at least one value")
        for v in self.sweep_min_sojourn_s:
            chk.nonnegative("sweep_min_sojourn_s", v)
        for v in self.sweep_sigma_z:
            chk.positive("sweep_sigma_z", v)


FEATURES = ("team", "intruders", "intruder_distances", "previous_controller")
ACTIVATIONS = ("tanh", "relu")
LR_SCHEDULES = ("constant", "cosine")


@dataclass(frozen=True)
class Train:
    features: tuple  #: policy inputs, in order (see lfo.learning.imitator.features)
    sort_intruders: bool  #: order intruders by distance to c_B
    hidden: tuple  #: units per hidden layer
    activation: str  #: tanh or relu
    learning_rate: float  #: Adam's (peak) step size
    lr_schedule: str  #: constant, or cosine: annealed per step from learning_rate to 0 over ``epochs``
    batch_size: int
    epochs: int  #: at most (and the cosine schedule's length)
    patience: int
    validation_fraction: float  #: episodes for early stopping
    test_fraction: float  #: episodes held out for the reported accuracy (never used for a choice)
    seed: int

    def _check(self, chk: "_Checker") -> None:
        chk.require(len(self.features) >= 1 and all(f in FEATURES for f in self.features), "features",
                    list(self.features), f"must be a non-empty list of {FEATURES}")
        chk.require(len(set(self.features)) == len(self.features), "features", list(self.features),
                    "lists a feature twice")
        chk.require(len(self.hidden) >= 1 and all(h >= 1 and h == int(h) for h in self.hidden), "hidden",
                    list(self.hidden), "must be a non-empty list of positive integers")
        chk.require(self.activation in ACTIVATIONS, "activation", self.activation, f"must be one of {ACTIVATIONS}")
        chk.positive("learning_rate", self.learning_rate)
        chk.require(self.lr_schedule in LR_SCHEDULES, "lr_schedule", self.lr_schedule,
                    f"must be one of {LR_SCHEDULES}")
        for name in ("batch_size", "epochs", "patience"):
            chk.require(getattr(self, name) >= 1, name, getattr(self, name), "must be at least 1")
        chk.require(0.0 < self.validation_fraction < 1.0, "validation_fraction", self.validation_fraction,
                    "must lie in (0, 1)")
        chk.require(0.0 < self.test_fraction < 1.0, "test_fraction", self.test_fraction, "must lie in (0, 1)")
        chk.require(self.validation_fraction + self.test_fraction < 1.0, "test_fraction", self.test_fraction,
                    f"validation_fraction + test_fraction must leave episodes to train on "
                    f"(validation_fraction = {self.validation_fraction})")
        chk.require(self.seed >= 0, "seed", self.seed, "must be a non-negative integer")


@dataclass(frozen=True)
class Testbed:
    """The real Robotarium (``lfo robotarium``); no pipeline stage reads it."""

    base_length: float  #: m, wheel base certified by exported experiments (the current Robotarium: 0.11)
    time_limit_s: float  #: s, longest experiment ``lfo robotarium export`` writes
    intruder_gain: float  #: 1/s, an intruder robot's SI point steered to its state-machine point

    def _check(self, chk: "_Checker") -> None:
        for name in ("base_length", "time_limit_s", "intruder_gain"):
            chk.positive(name, getattr(self, name))


@dataclass(frozen=True)
class Evaluate:
    n_missions: int  #: evaluation missions per policy
    episodes_per_mission: int
    animation_mission: int  #: evaluation mission shown in the GIF
    animation_seconds: float  #: s of simulated time in the GIF
    animation_every: int  #: steps per GIF frame
    bootstrap_samples: int  #: resamples of the mission-level (cluster) bootstrap
    bootstrap_seed: int  #: seed of the bootstrap's resampling
    #: missions F and Phi_IMM run for the equivalence test (the first n_missions included)
    equivalence_missions: int
    equivalence_margin: float  #: the equivalence margin of Phi_IMM - F (0.03: 3 points)

    def _check(self, chk: "_Checker") -> None:
        chk.require(self.equivalence_missions >= self.n_missions, "equivalence_missions", self.equivalence_missions,
                    f"must be at least n_missions ({self.n_missions}): they include them")
        chk.positive("equivalence_margin", self.equivalence_margin)
        chk.require(self.bootstrap_samples >= 100, "bootstrap_samples", self.bootstrap_samples,
                    "must be at least 100")
        chk.require(self.bootstrap_seed >= 0, "bootstrap_seed", self.bootstrap_seed, "must not be negative")
        for name in ("n_missions", "episodes_per_mission", "animation_every"):
            chk.require(getattr(self, name) >= 1, name, getattr(self, name), "must be at least 1")
        chk.require(0 <= self.animation_mission < self.n_missions, "animation_mission", self.animation_mission,
                    "must index an evaluation mission")
        chk.positive("animation_seconds", self.animation_seconds)


@dataclass(frozen=True)
class Config:
    """The whole of params.yaml."""

    seed: int
    arena: Arena
    robot: Robot
    barrier: Barrier
    team: Team
    regions: Regions
    intruders: Intruders
    controllers: Controllers
    expert: Expert
    noise: Noise
    mission: Mission
    recording: Recording
    imm: IMM
    validation: Validation
    train: Train
    testbed: Testbed
    evaluate: Evaluate

    def _check(self, chk: "_Checker") -> None:
        chk.require(self.seed >= 0, "seed", self.seed, "must be a non-negative integer")
        a, r = self.arena, self.regions
        inner = min(-a.x_min, a.x_max, -a.y_min, a.y_max)
        chk.require(r.r_R < inner, "regions.r_R", r.r_R,
                    f"the outer alarm disc must fit in the arena (half-width {inner})")
        half = self.robot.diameter / 2
        chk.require(self.barrier.wall_margin >= half, "barrier.wall_margin", self.barrier.wall_margin,
                    f"the wall rows hold robot centres this far inside the walls; less than the robot "
                    f"radius {half} lets a body leave the arena")
        # every formation must keep its robots' SI points apart by the barrier's safety
        # radius, or the certificates forbid it (closest pair of each template, any N)
        n, c, R = self.team.n_robots, self.controllers, self.barrier.safety_radius
        closest = {"controllers.r_cp": 2 * c.r_cp * math.sin(math.pi / n),
                   "controllers.r_circle": 2 * c.r_circle * math.sin(math.pi / n),
                   "controllers.r_star": c.r_star * min(1.0, 2 * math.sin(math.pi / (n - 1))),
                   "controllers.wedge_spacing": c.wedge_spacing * min(
                       1.0, 2 * math.sin(math.radians(c.wedge_half_angle)))}
        for key, gap in closest.items():
            value = getattr(c, key.split(".")[1])
            chk.require(gap >= R, key, value, f"puts the closest two of {n} robots {gap:.3f} m apart, less than "
                        f"barrier.safety_radius {R}: the barrier certificates forbid this formation")

    def to_dict(self) -> dict[str, Any]:
        """The params as params.yaml holds them (the optional controllers.library only when
        not the default; the controllers' own sections as nested mappings)."""
        d = dataclasses.asdict(self)
        c = d["controllers"]
        sections = c.pop("sections")
        if tuple(c["library"]) == DEFAULT_LIBRARY:
            del c["library"]
        else:
            c["library"] = list(c["library"])
        for name, params in self.controllers.sections:
            c[name] = dataclasses.asdict(params)
        assert len(sections) == len(self.controllers.sections)
        return d

    def sections(self, names: tuple[str, ...]) -> dict[str, Any]:
        d = self.to_dict()
        return {k: d[k] for k in names}


#: The params that shape a recorded mission: MCAP files written under other values
#: of these are refused by extract.  Later stages' sections are not among them.
SIMULATION = ("seed", "arena", "robot", "barrier", "team", "regions", "intruders", "controllers",
              "expert", "noise", "mission", "recording")


class _Checker:
    def __init__(self, source: str, prefix: str):
        self.source, self.prefix = source, prefix

    def fail(self, key: str, value: Any, why: str) -> typing.NoReturn:
        raise ConfigError(f"{self.source}: {self.prefix}{key} = {value!r}: {why}")

    def require(self, ok: bool, key: str, value: Any, why: str) -> None:
        if not ok:
            self.fail(key, value, why)

    def positive(self, key: str, value: float) -> None:
        self.require(value > 0, key, value, "must be positive")

    def nonnegative(self, key: str, value: float) -> None:
        self.require(value >= 0, key, value, "must not be negative")

    def probability(self, key: str, value: float) -> None:
        self.require(0.0 <= value <= 1.0, key, value, "must be a probability in [0, 1]")


def _build(cls: type, data: Any, source: str, prefix: str) -> Any:
    chk = _Checker(source, prefix)
    if not isinstance(data, Mapping):
        chk.fail(prefix.rstrip(".") or "<root>", data, f"expected a mapping for {cls.__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name for f in dataclasses.fields(cls)}
    optional = {f.name for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING}
    unknown = sorted(set(data) - fields)
    kwargs = {}
    if "sections" in optional:  # nested mappings are the controllers' own sections (checked by cls)
        kwargs["sections"] = tuple((k, data[k]) for k in unknown if isinstance(data[k], Mapping))
        unknown = [k for k in unknown if not isinstance(data[k], Mapping)]
        fields = fields - {"sections"}
    if unknown:
        known = sorted(fields)
        chk.fail(unknown[0], data[unknown[0]], f"unknown key (known: {', '.join(known)})")
    missing = [f for f in fields if f not in data and f not in optional]
    if missing:
        raise ConfigError(f"{source}: missing key {prefix}{sorted(missing)[0]}")
    for name in sorted(f for f in fields if f in data):
        hint, value = hints[name], data[name]
        if dataclasses.is_dataclass(hint):
            kwargs[name] = _build(hint, value, source, f"{prefix}{name}.")
        elif hint is int:
            if isinstance(value, float) and value.is_integer() and abs(value) < 2 ** 53:
                value = int(value)  # 4e4 steps
            if isinstance(value, bool) or not isinstance(value, int):
                chk.fail(name, value, "expected an integer")
            kwargs[name] = value
        elif hint is str:
            if not isinstance(value, str):
                chk.fail(name, value, "expected a string")
            kwargs[name] = value
        elif hint is bool:
            if not isinstance(value, bool):
                chk.fail(name, value, "expected true or false")
            kwargs[name] = value
        elif hint is tuple:
            if not isinstance(value, (list, tuple)) or not value:
                chk.fail(name, value, "expected a non-empty list")
            if all(isinstance(v, str) for v in value):
                kwargs[name] = tuple(value)
            elif all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
                kwargs[name] = tuple(value)
            else:
                chk.fail(name, value, "expected a list of numbers or a list of names")
        elif hint is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                chk.fail(name, value, "expected a number")
            if not math.isfinite(value):
                chk.fail(name, value, "must be finite")
            kwargs[name] = float(value)
        else:  # pragma: no cover - a new field type needs a branch here
            raise TypeError(f"unsupported config field type {hint!r}")
    obj = cls(**kwargs)
    if hasattr(obj, "_check"):  # a controller's Params may have no checks of its own
        obj._check(chk)
    return obj


def from_dict(data: Mapping[str, Any], source: str = "<params>") -> Config:
    """Build and validate a :class:`Config` from a nested mapping."""
    return _build(Config, data, source, "")


def load(path: str | Path = "params.yaml") -> Config:
    """Parse and validate a params file."""
    from .io.files import read_text
    path = Path(path)
    try:
        text = read_text(path)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read parameter file: {exc}") from exc
    return from_dict(read_yaml(text, str(path)), str(path))


def replace(cfg: Config, **overrides: Any) -> Config:
    """A copy of ``cfg`` with dotted-key overrides, e.g. ``replace(cfg, **{"noise.sigma_z": 0.02})``,
    validated again."""
    data = cfg.to_dict()
    for key, value in overrides.items():
        node = data
        *head, last = key.split(".")
        for part in head:
            node = node[part]
        if last not in node:
            raise ConfigError(f"<override>: unknown key {key}")
        node[last] = list(value) if isinstance(value, tuple) else value
    return from_dict(data, "<override>")


def for_team(cfg: Config, n: int, margin: float = 1.3) -> Config:
    """``cfg`` for a team of ``n`` robots: the formation radii grown (never shrunk) so that
    each formation's closest pair is at least ``margin`` safety radii apart, the chain
    and wedge spacings shrunk to keep their lengths, and ``expert.r_gather`` kept beyond
    the cyclic-pursuit polygon.  A starting point for
    other team sizes (the benchmarks and the N = 8 tests use it)."""
    c, want, n0 = cfg.controllers, margin * cfg.barrier.safety_radius, cfg.team.n_robots
    r_cp = max(c.r_cp, want / (2 * math.sin(math.pi / n)))
    wing = lambda k: k // 2  # robots on the longer wedge wing: ceil((k - 1) / 2)  # noqa: E731
    return replace(cfg, **{
        "team.n_robots": n, "controllers.r_cp": r_cp,
        # the leader-follower chain and the wedge's wings keep their length (so they fit
        # in the arena), down to ``margin`` safety radii between neighbours
        "controllers.delta_f": max(want, min(c.delta_f, c.delta_f * (n0 - 1) / (n - 1))),
        "controllers.wedge_spacing": max(want, min(c.wedge_spacing, c.wedge_spacing * wing(n0) / wing(n))),
        "controllers.r_circle": max(c.r_circle, want / (2 * math.sin(math.pi / n))),
        "controllers.r_star": max(c.r_star, want / min(1.0, 2 * math.sin(math.pi / (n - 1)))),
        "expert.r_gather": max(cfg.expert.r_gather, r_cp + 0.15)})
