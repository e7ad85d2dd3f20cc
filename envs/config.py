"""The IRP environment's configuration: one declaration per key, from which defaults, validation and docs come.

Each :class:`Key` states the default, the type and range, the unit and a one-line description.
:func:`irp_default_config` returns the defaults, :func:`validate_config` checks a whole config (a
``ValueError`` naming the key and the value), and :func:`config_table` renders the Markdown table of
``docs/config.md`` (regenerate it with ``python -m envs.config > docs/config.md``; a test checks that
it is current). Dict-valued keys (``localization_noise``, ``reward``, ...) are groups of keys: their
entries are declared the same way and merged one level deep by :meth:`envs.base.IRPEnv.configure`.

Checks that involve several keys (the simulation rate is a multiple of the policy rate, the road goes
on past the goal, ...) are in :func:`_check_relations`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from envs.vehicles import LANE_WIDTH
from sb3_irp.world.layout import ActionRanges, RewardWeights

DEG = math.pi / 180.0
KMH = 1.0 / 3.6

PREDICTORS = ("constant_velocity", "lane_following", "oracle")


@dataclass(frozen=True)
class Key:
    """One configuration key.

    ``kind``: ``"number"`` (finite float in ``[lo, hi]``, ``lo`` excluded if ``lo_open``),
    ``"optional_number"`` (the same or ``None``), ``"integer"``, ``"interval"`` (``[low, high]`` with
    ``low <= high``, both in ``[lo, hi]``), ``"choice"`` (one of ``options``), ``"flag"`` (bool) or
    ``"group"`` (a dict of the sub-keys ``fields``; ``default`` is unused).
    """

    name: str
    kind: str
    default: Any
    doc: str
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    options: tuple[str, ...] = ()
    fields: tuple[Key, ...] = field(default=())

    def default_value(self) -> Any:
        if self.kind == "group":
            return {f.name: f.default_value() for f in self.fields}
        if self.kind == "interval":
            return list(self.default)
        return self.default

    def check(self, value: Any, name: str | None = None) -> Any:
        """Validate ``value`` (``name``: the dotted key for messages); return it normalised."""
        name = name or self.name
        kind = self.kind
        if kind == "number":
            return _number(name, value, self.lo, self.hi, self.lo_open)
        if kind == "optional_number":
            return None if value is None else _number(name, value, self.lo, self.hi, self.lo_open)
        if kind == "integer":
            return _integer(name, value, int(self.lo), None if self.hi is None else int(self.hi))
        if kind == "interval":
            return _interval(name, value, self.lo, self.hi)
        if kind == "choice":
            if value not in self.options:
                raise _err(name, value, f"expected one of {self.options}")
            return value
        if kind == "flag":
            if not isinstance(value, (bool, np.bool_)):
                raise _err(name, value, "expected True or False")
            return bool(value)
        if kind == "group":
            if not isinstance(value, dict):
                raise _err(name, value, "expected a dict")
            subs = {f.name: f for f in self.fields}
            for sub, v in value.items():
                if sub not in subs:
                    raise ValueError(f"unknown config key {name}.{sub!r}")
                subs[sub].check(v, f"{name}.{sub}")
            return value
        raise AssertionError(kind)  # pragma: no cover

    def range_text(self) -> str:
        """The accepted values, as the docs table shows them."""
        if self.kind == "choice":
            return " / ".join(f"`{o}`" for o in self.options)
        if self.kind == "flag":
            return "bool"
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        text = f"{'(' if self.lo_open else '['}{lo}, {hi}]"
        if self.kind == "integer":
            text = "integer " + text
        elif self.kind == "interval":
            text = "[low, high] in " + text
        elif self.kind == "optional_number":
            text += " or None"
        return text


def _err(key: str, value: Any, why: str) -> ValueError:
    return ValueError(f"config key {key!r}: {why}, got {value!r}")


def _number(key: str, value: Any, lo: float | None = None, hi: float | None = None, lo_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise _err(key, value, "expected a number")
    v = float(value)
    if not math.isfinite(v):
        raise _err(key, value, "expected a finite number")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise _err(key, value, f"expected a value {'>' if lo_open else '>='} {lo:g}")
    if hi is not None and v > hi:
        raise _err(key, value, f"expected a value <= {hi:g}")
    return v


def _integer(key: str, value: Any, lo: int, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise _err(key, value, "expected an integer")
    if value < lo or (hi is not None and value > hi):
        raise _err(key, value, f"expected an integer in [{lo}, {hi if hi is not None else 'inf'}]")
    return int(value)


def _interval(key: str, value: Any, lo: float | None = None, hi: float | None = None) -> tuple[float, float]:
    if not isinstance(value, (list, tuple, np.ndarray)) or len(value) != 2:
        raise _err(key, value, "expected [low, high]")
    try:
        a, b = (_number(key, v, lo, hi) for v in value)
    except ValueError as e:
        why = str(e).split(": ", 1)[1].rsplit(", got ", 1)[0]
        raise _err(key, value, f"{why} for both ends") from None
    if a > b:
        raise _err(key, value, "expected low <= high")
    return a, b


def _num(
    name: str, default: float, doc: str, unit: str = "", lo: float | None = 0.0, hi: float | None = None, lo_open: bool = False
) -> Key:
    return Key(name, "number", default, doc, unit, lo, hi, lo_open)


def _int(name: str, default: int, doc: str, lo: int, hi: int | None = None) -> Key:
    return Key(name, "integer", default, doc, "", lo, hi)


def _ivl(name: str, default: tuple[float, float], doc: str, unit: str, lo: float | None = 0.0, hi: float | None = None) -> Key:
    return Key(name, "interval", tuple(default), doc, unit, lo, hi)


def _choice(name: str, default: str, options: tuple[str, ...], doc: str) -> Key:
    return Key(name, "choice", default, doc, options=options)


def _flag(name: str, default: bool, doc: str) -> Key:
    return Key(name, "flag", default, doc)


def _group(name: str, doc: str, *fields: Key) -> Key:
    return Key(name, "group", None, doc, fields=tuple(fields))


def _dataclass_group(name: str, doc: str, cls: type, fields: dict[str, tuple[str, str, tuple]]) -> Key:
    """A group of the fields of dataclass ``cls``, defaults from the dataclass: ``fields[f] = (doc, unit,
    (lo, hi, lo_open))`` for every field ``f``; a field typed ``... | None`` also accepts ``None``."""
    keys = []
    for f in dataclasses.fields(cls):
        fdoc, unit, (lo, hi, lo_open) = fields[f.name]
        kind = "optional_number" if f.default is None or "None" in str(f.type) else "number"
        keys.append(Key(f.name, kind, f.default, fdoc, unit, lo, hi, lo_open))
    return _group(name, doc, *keys)


_ANY = (None, None, False)
_POSITIVE = (0.0, None, True)
_NON_NEGATIVE = (0.0, None, False)
#: RewardWeights fields: (doc, unit, bounds)
_REWARD_FIELDS = {
    "lat_acc": ("weight of |lateral acceleration|", "1/(m/s^2)", _ANY),
    "lat_jerk": ("weight of |lateral jerk|", "1/(m/s^3)", _ANY),
    "long_acc": ("weight of |longitudinal acceleration|", "1/(m/s^2)", _ANY),
    "long_jerk": ("weight of |longitudinal jerk|", "1/(m/s^3)", _ANY),
    "d": ("weight of |d| from the target lane centre", "1/m", _ANY),
    "v": ("weight of |s_dot - v_des|", "1/(m/s)", _ANY),
    "no_collision": ("reward of a step without collision", "", _ANY),
    "collision": ("reward of a colliding step (ends the episode)", "", _ANY),
    "offroad": ("reward of a step off the road (ends the episode)", "", _ANY),
    "penalty_floor": (
        "lower bound of the summed penalties per step (<= 0); with it a step on the road pays "
        "no_collision * exp(max(P, floor) / no_collision) > 0 and an ending its outcome alone; None: the paper's "
        "unbounded linear reward",
        "",
        (None, 0.0, False),
    ),
}
#: ActionRanges fields: (doc, unit, bounds)
_ACTION_FIELDS = {
    "t_min": ("shortest goal time T", "s", _POSITIVE),
    "t_max": ("longest goal time T", "s", _POSITIVE),
    "d_max": (
        "lateral goals reach at most d_max from the target lane centre (and stay within the drivable width)",
        "m",
        _POSITIVE,
    ),
    "v_max": ("goal speed range [0, v_max]", "m/s", _POSITIVE),
    "ds_ratio": ("longitudinal goal offset, fraction of the constant-acceleration distance", "", _NON_NEGATIVE),
    "ds_margin": ("longitudinal goal offset, constant part", "m", _NON_NEGATIVE),
    "edge_margin": ("room between the car's side and the road edge at the widest lateral goal", "m", _NON_NEGATIVE),
}

#: every key of the IRP environment, in the order of the docs table
KEYS: tuple[Key, ...] = (
    # --- action and timing
    _choice(
        "action",
        "goal",
        ("goal", "control"),
        "trajectory goal in [-1, 1]^4, or (acceleration, steering) in [-1, 1]^2 (baseline 1)",
    ),
    _int("simulation_frequency", 20, "bicycle integration rate (Hz); a multiple of policy_frequency", 1),
    _int("policy_frequency", 10, "decision rate (Hz); the world model's dt = 1 / policy_frequency", 1),
    _num(
        "duration",
        16.0,
        "time limit of success (truncation, a failure); the goal at 60 % of the desired speed takes 16.5 s, at 100 % 10.6 s",
        "s",
        lo_open=True,
    ),
    # --- road and goal
    _int("lanes_count", 3, "number of lanes (4 m wide)", 1, 10),
    _num("road_length", 400.0, "road length; must continue past the goal", "m", lo_open=True),
    _num("speed_limit", 50.0 * KMH, "speed limit, also the desired speed v_des", "m/s", lo_open=True),
    _num("ego_start_s", 60.0, "initial s of the ego", "m"),
    _num("goal_distance", 130.0, "the goal is this far ahead of the ego's start", "m", lo_open=True),
    _choice("target_lane", "ego", ("ego", "neighbour"), "the lane the ego spawns in, or a random adjacent lane"),
    # --- ego spawn (the paper's ranges)
    _num("spawn_lateral_deviation", 1.5, "ego spawn: uniform lateral offset from its lane centre, +-", "m", hi=LANE_WIDTH),
    _num("spawn_heading_deviation", 20.0 * DEG, "ego spawn: uniform heading, +-", "rad", hi=math.pi / 2),
    _ivl("spawn_speed", (5.0 * KMH, 15.0 * KMH), "ego spawn: uniform speed", "m/s"),
    # --- static obstacles
    _int("obstacles_count", 0, "maximum number of static obstacles (parked cars) in the ego lane; drawn in [1, max]", 0, 20),
    _ivl("obstacle_s_range", (25.0, 95.0), "obstacle spawn: uniform s relative to the ego start", "m", lo=None),
    _num(
        "obstacle_lateral_deviation",
        0.5,
        "obstacle spawn: uniform lateral offset from the lane centre, +-",
        "m",
        hi=0.5 * LANE_WIDTH,
    ),
    _num("obstacle_heading_deviation", 20.0 * DEG, "obstacle spawn: uniform heading, +-", "rad", hi=math.pi / 2),
    # --- traffic spawn
    _int("traffic_count", 0, "maximum number of traffic participants; drawn in [1, max]", 0, 50),
    _ivl(
        "traffic_s_range", (-40.0, 120.0), "traffic spawn: uniform s relative to the ego start, on a lane centre", "m", lo=None
    ),
    _ivl("traffic_speed", (8.0, 13.0), "traffic spawn: uniform initial and target speed", "m/s"),
    _num(
        "leader_probability",
        0.8,
        "probability that a participant is a slower leader ahead of the ego, in leader_lane",
        hi=1.0,
    ),
    _choice("leader_lane", "target", ("target", "ego"), "the slower leader's lane: the target lane or the ego's spawn lane"),
    _ivl("leader_s_range", (15.0, 45.0), "slower leader spawn: s relative to the ego start", "m"),
    _ivl("leader_speed", (3.0, 6.0), "slower leader: uniform initial and target speed", "m/s"),
    _int(
        "target_lane_traffic",
        2,
        "in scenarios with target_lane = neighbour: participants spawned in the target lane near the ego (from the count)",
        0,
        50,
    ),
    _ivl("target_lane_s_range", (-15.0, 15.0), "target-lane traffic spawn: s relative to the ego start", "m", lo=None),
    _ivl("target_lane_speed", (8.0, 13.0), "target-lane traffic: uniform initial and target speed", "m/s"),
    _int(
        "passing_lane_traffic",
        1,
        "with obstacles: participants spawned in a lane next to the obstacles, behind them (from the count)",
        0,
        50,
    ),
    # --- traffic behaviour
    _num("lane_change_probability", 0.2, "per 1-s decision: probability of a random lane change (if safe)", hi=1.0),
    _num(
        "ignore_ego_probability",
        0.5,
        "per lane-change decision: probability that the safety check treats the ego as absent (a cut-in)",
        hi=1.0,
    ),
    _num("cut_in_gap", 3.0, "a cut-in that ignores the ego still keeps this bumper gap ahead of the ego", "m"),
    _num(
        "speed_change_probability",
        0.05,
        "per 1-s decision: probability that a participant draws a new target speed from speed_change_range",
        hi=1.0,
    ),
    _ivl("speed_change_range", (3.0, 13.0), "new target speeds of speed changes (a low one is a brake event)", "m/s"),
    # --- observation and prediction
    _int("max_others", 5, "K observation slots (nearest participants within the sensor range)", 1, 64),
    _int("prediction_steps", 30, "H predicted policy steps", 1, 1000),
    _choice("predictor", "constant_velocity", PREDICTORS, "prediction of the others (oracle: the true future, for tests)"),
    _num(
        "sensor_range",
        100.0,
        "detection range, centre to centre, applied by sb3_irp.world.observe at every (predicted) step; "
        "the world holds every participant",
        "m",
        lo_open=True,
    ),
    # --- tracking
    _flag("perfect_tracking", False, "place the ego exactly on the plan (no tracker, no actuation noise)"),
    _choice(
        "replan_from",
        "perceived_position",
        ("perceived", "perceived_position"),
        "tracked mode: plans start at the perceived s, d (and s_dot, d_dot with 'perceived'); the rest from the previous plan",
    ),
    _num("replan_velocity_tolerance", 1.0, "a plan velocity further than this from perception is replaced by it", "m/s"),
    _flag(
        "safety_filter",
        False,
        "goal actions whose plan the world model predicts to collide or leave the road are replaced by the "
        "lattice planner's decision (envs/safety.py; not in the paper)",
    ),
    # --- uncertainty
    _flag("uncertainty", False, "observations carry Minkowski-inflated sizes (IRP+UP)"),
    _num("k_sigma", 2.0, "inflation in standard deviations"),
    _num(
        "static_speed",
        0.0,
        "participants perceived slower than this are parked: their covariance has no process noise (0: one model for all)",
        "m/s",
    ),
    _group(
        "localization_noise",
        "ego localization noise stds",
        _num("position", 0.1, "s and d", "m"),
        _num("heading", 0.01, "heading", "rad"),
        _num("velocity", 0.1, "s_dot and d_dot", "m/s"),
    ),
    _group(
        "actuation_noise",
        "actuation noise stds per simulation step",
        _num("acceleration", 0.3, "acceleration", "m/s^2"),
        _num("steering", 0.005, "steering", "rad"),
    ),
    _group(
        "detection_noise",
        "detection noise stds of the others",
        _num("position", 0.2, "s and d", "m"),
        _num("heading", 0.02, "heading", "rad"),
        _num("velocity", 0.2, "v_s and v_d", "m/s"),
    ),
    _group(
        "tracking_error",
        "model-only std of the tracker's own error (uncertainty propagation)",
        _num("acceleration_s", 0.2, "longitudinal", "m/s^2"),
        _num("acceleration_d", 0.2, "lateral", "m/s^2"),
    ),
    _group(
        "prediction_error",
        "model-only std of the others' unknown lane and speed changes (uncertainty propagation)",
        _num("acceleration_s", 0.5, "longitudinal", "m/s^2"),
        _num("acceleration_d", 0.5, "lateral", "m/s^2"),
    ),
    _dataclass_group(
        "reward", "RewardWeights of sb3_irp.world.layout (the paper's Eq. reward)", RewardWeights, _REWARD_FIELDS
    ),
    _dataclass_group(
        "action_ranges", "ActionRanges of sb3_irp.world.layout (goal action -> (T, d, s, s_dot))", ActionRanges, _ACTION_FIELDS
    ),
    _group(
        "control_ranges",
        "control action magnitudes (baseline 1); +-0.2 rad already gives ~7 m/s^2 lateral at 14 m/s",
        _num("acceleration", 5.0, "acceleration", "m/s^2", lo_open=True),
        _num("steering", 0.2, "steering", "rad", hi=math.pi / 4, lo_open=True),
    ),
)

KEYS_BY_NAME: dict[str, Key] = {k.name: k for k in KEYS}


def irp_default_config() -> dict[str, Any]:
    """The IRP-specific configuration keys and their defaults (a fresh dict); see ``docs/config.md``."""
    return {k.name: k.default_value() for k in KEYS}


def validate_config(config: dict[str, Any]) -> None:
    """Raise a one-line ``ValueError`` naming the key and value of the first invalid IRP setting."""
    for key in KEYS:
        key.check(config[key.name])
    _check_relations(config)


def _check_relations(c: dict[str, Any]) -> None:
    """Checks across keys."""
    sim, pol = c["simulation_frequency"], c["policy_frequency"]
    if sim % pol:
        raise _err("simulation_frequency", sim, f"must be a multiple of policy_frequency ({pol})")
    s0, length = c["ego_start_s"], c["road_length"]
    if s0 + c["goal_distance"] >= length:
        raise _err("road_length", length, "the road must continue past the goal (ego_start_s + goal_distance)")
    if c["target_lane"] == "neighbour" and c["lanes_count"] < 2:
        raise _err("target_lane", "neighbour", "needs lanes_count >= 2")
    for name in ("traffic_s_range", "target_lane_s_range"):
        if s0 + c[name][0] < 0.0:
            raise _err(name, c[name], f"traffic would spawn before the road starts (ego_start_s {s0:g})")
    if c["safety_filter"] and c["action"] != "goal":
        raise _err("safety_filter", True, "filters trajectory goals: needs action='goal'")
    r = c["action_ranges"]
    if r["t_max"] < r["t_min"]:
        raise _err("action_ranges.t_max", r["t_max"], f"expected a value >= t_min ({r['t_min']:g})")


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return repr(value) if isinstance(value, str) else str(value)


def config_table() -> str:
    """The Markdown reference table of every key (``docs/config.md``)."""
    lines = [
        "# Environment configuration",
        "",
        "Generated by `python -m envs.config > docs/config.md` from `envs/config.py` (the one declaration of",
        "each key; validation comes from the same declarations). Pass keys as `gym.make(id, config={...})`;",
        "dict-valued keys are merged one level deep. Scenario defaults that differ from these are in",
        "`envs/scenarios.py` and `docs/scenarios.md`.",
        "",
        "| key | default | unit | accepted | meaning |",
        "| --- | --- | --- | --- | --- |",
    ]
    for key in KEYS:
        subs = key.fields if key.kind == "group" else (key,)
        if key.kind == "group":
            lines.append(f"| `{key.name}` | | | dict | {key.doc} |")
        for k in subs:
            name = f"{key.name}.{k.name}" if key.kind == "group" else k.name
            lines.append(f"| `{name}` | {_fmt(k.default_value())} | {k.unit} | {k.range_text()} | {k.doc} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(config_table(), end="")
