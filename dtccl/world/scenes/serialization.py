"""JSON formats for scenarios and ego trajectories, so others can check our metric numbers.

Two documents, each tagged with a ``format_version`` and described by a JSON Schema (draft
2020-12) shipped as package data (``dtccl/schemas/*.schema.json``); field by field in
``docs/FORMATS.md``:

- ``dtccl.scenario/1``: a ``Scenario`` with every field. The road network is referenced by
  name (``network``; networks load offline by name), the route by the cropped
  ``RouteReference`` the scenario carries. Arrays are nested lists with the shapes of the
  dataclass fields. Real numbers that may be NaN (invalid agent frames, "none" arc lengths) are
  written ``null``; infinities as the strings ``"Infinity"`` / ``"-Infinity"``. Agent kinds and
  light states are written by name (``"pedestrian"``, ``"red"``).
- ``dtccl.trajectory/1``: the ego states to score, ``(T, 6)`` with ``T = horizon + 1``, row 0
  at the scenario's "now" frame.

Loading checks, in order: strict JSON (no ``NaN`` tokens), the schema, the shapes across
fields (``T``, ``A``, ...), then ``Scenario.validate()``. Any failure raises ``FormatError``
naming the file and the field path, e.g. ``scenario.json: agents.xy[3][10]: expected 2
numbers, got 3``. Writes are atomic: a temp file in the same folder, then ``os.replace``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from dtccl import DT
from dtccl.atomic import write_json_atomic
from dtccl.errors import UserFacingError
from dtccl.geometry import FloatArray, wrap_angle
from dtccl.world.map.types import LIGHT_GREEN, LIGHT_RED, LIGHT_UNKNOWN, LIGHT_YELLOW
from dtccl.world.routes.types import RouteReference
from dtccl.world.scenes.fast_schema import Unsupported, compile_schema
from dtccl.world.scenes.types import (
    AGENT_KIND_NAMES,
    EGO_STATE_DIM,
    AgentBehavior,
    AgentTracks,
    Scenario,
)

SCENARIO_FORMAT = "dtccl.scenario/1"
TRAJECTORY_FORMAT = "dtccl.trajectory/1"
SCENARIO_SCHEMA = "scenario.schema.json"
TRAJECTORY_SCHEMA = "trajectory.schema.json"

# Light state names in the file, indexed by the LIGHT_* ints of map_types.
LIGHT_NAMES = ("green", "yellow", "red", "unknown")
assert (LIGHT_GREEN, LIGHT_YELLOW, LIGHT_RED, LIGHT_UNKNOWN) == (0, 1, 2, 3)

POSINF, NEGINF = "Infinity", "-Infinity"  # how infinities are written; NaN is null

# Tolerances when a trajectory is checked against its scenario.
_DT_TOL = 1e-9  # s
_START_TOL = 1e-3  # m and rad: row 0 must be the scenario's initial state


class FormatError(UserFacingError, ValueError):
    """Input that does not follow a dtccl format; the message names the file and field path.

    ``source`` (the file) and ``path`` (the field, e.g. ``agents.xy[3][10]``) are kept as
    attributes when known; ``FormatError.at`` builds the usual ``"file: field: problem"``.
    """

    def __init__(self, message: str, *, source: str = "", path: str = "") -> None:
        super().__init__(message)
        self.source, self.path = source, path

    @classmethod
    def at(cls, source: str, path: str, problem: str) -> FormatError:
        message = f"{source}: {path}: {problem}" if path else f"{source}: {problem}"
        return cls(message, source=source, path=path)


# --------------------------------------------------------------------------------------------
# Schemas


@cache
def load_schema(name: str) -> dict[str, Any]:
    """The JSON Schema ``name`` ("scenario.schema.json" or "trajectory.schema.json")."""
    text = resources.files("dtccl").joinpath("schemas", name).read_text(encoding="utf-8")
    return json.loads(text)


@cache
def _validator(name: str):
    import jsonschema

    schema = load_schema(name)
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def _field_path(parts: Sequence[Any]) -> str:
    out = ""
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


def _json_type(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int | float):
        return "a number"
    if isinstance(value, str):
        return f"the string {_short(value)}"
    if isinstance(value, list):
        return f"a list of {len(value)}"
    return "an object"


def _short(value: Any, limit: int = 40) -> str:
    text = json.dumps(value) if not isinstance(value, str) else repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


_NOUNS = {"real": "numbers", "real_pair": "points", "pair": "pairs", "ego_state": "states"}


def _describe(error) -> tuple[str, str]:
    """(field path, message) for a jsonschema ``ValidationError``, in this module's words."""
    path = list(error.absolute_path)
    kw, schema, inst = error.validator, error.schema, error.instance
    if kw == "required":
        missing = [k for k in error.validator_value if k not in inst]
        return _field_path([*path, missing[0]]), "missing required field"
    if kw == "additionalProperties":
        extra = sorted(set(inst) - set(schema.get("properties", {})))
        return _field_path([*path, extra[0]]), "unexpected field"
    if kw in ("minItems", "maxItems"):
        lo, hi = schema.get("minItems"), schema.get("maxItems")
        items = schema.get("items", {})
        ref = items.get("$ref", "").rsplit("/", 1)[-1]
        noun = "numbers" if items.get("type") == "number" else _NOUNS.get(ref, "items")
        if lo == hi:
            return _field_path(path), f"expected {lo} {noun}, got {len(inst)}"
        bound = f"at least {lo}" if kw == "minItems" else f"at most {hi}"
        return _field_path(path), f"expected {bound} {noun}, got {len(inst)}"
    if kw == "pattern" or (kw == "type" and schema.get("pattern")):
        return _field_path(path), (
            f"expected a number, null (NaN), {POSINF!r} or {NEGINF!r}, got {_json_type(inst)}"
        )
    if kw == "type":
        want = schema["type"]
        want = " or ".join(want) if isinstance(want, list) else want
        article = "an" if want[0] in "aeiou" else "a"
        return _field_path(path), f"expected {article} {want}, got {_json_type(inst)}"
    if kw == "const":
        return _field_path(path), f"expected {error.validator_value!r}, got {_short(inst)}"
    if kw == "enum":
        opts = ", ".join(repr(v) for v in error.validator_value)
        return _field_path(path), f"expected one of {opts}; got {_short(inst)}"
    return _field_path(path), error.message


@cache
def _fast_check(name: str) -> Callable[[Any], bool] | None:
    try:
        return compile_schema(load_schema(name))
    except Unsupported:  # a keyword the fast checker lacks: always use jsonschema
        return None


def _check_schema(doc: Any, name: str, source: str) -> None:
    """Validate ``doc`` against schema ``name``; ``FormatError`` with the best-matching error.

    The fast checker answers for valid documents; ``jsonschema`` (the reference) runs when it
    says no, to confirm and to find the first error (the schemas have no ``anyOf`` / ``oneOf``
    whose branches would make some errors better than others).
    """
    fast = _fast_check(name)
    if fast is not None and fast(doc):
        return
    error = next(iter(_validator(name).iter_errors(doc)), None)
    if error is not None:
        raise FormatError.at(source, *_describe(error))


# --------------------------------------------------------------------------------------------
# Arrays <-> nested lists


def _encode_real(a: np.ndarray) -> list:
    """Float array -> nested lists; NaN -> None, +-inf -> "Infinity" / "-Infinity"."""
    a = np.asarray(a, dtype=np.float64)
    finite = np.isfinite(a)
    if finite.all():
        return a.tolist()
    obj = a.astype(object)
    obj[np.isnan(a)] = None
    obj[a == np.inf] = POSINF
    obj[a == -np.inf] = NEGINF
    return obj.tolist()


def _encode_int(a: np.ndarray) -> list:
    return np.asarray(a).astype(np.int64).tolist()


def _encode_bool(a: np.ndarray) -> list:
    return np.asarray(a).astype(bool).tolist()


# A dimension the loader expects: (length, or None for "any, the same across siblings"; noun).
_Dim = tuple[int | None, str]


def _resolve_shape(value: Any, path: str, dims: Sequence[_Dim], source: str) -> tuple[int, ...]:
    """Walk nested lists; return their shape or raise naming the first offending index."""
    want, noun = dims[0]
    if not isinstance(value, list):
        raise FormatError.at(source, path, f"expected a list of {noun}, got {_json_type(value)}")
    if want is not None and len(value) != want:
        raise FormatError.at(source, path, f"expected {want} {noun}, got {len(value)}")
    if len(dims) == 1:
        return (len(value),)
    sub = list(dims[1:])
    child: tuple[int, ...] | None = None
    for i, v in enumerate(value):
        got = _resolve_shape(v, f"{path}[{i}]", sub, source)
        if child is None:  # free lengths are now fixed by the first child
            child = got
            first = f"{path}[0]"
            sub = [
                (n, f"{what} (as {first})" if w is None else what)
                for (w, what), n in zip(sub, got, strict=True)
            ]
    if child is None:  # an empty list carries no inner lengths
        child = tuple(w or 0 for w, _ in sub)
    return (len(value), *child)


class _Reader:
    """Reads arrays out of a schema-checked document, checking shapes across fields."""

    def __init__(self, doc: Mapping[str, Any], source: str) -> None:
        self.doc, self.source = doc, source

    def get(self, path: str) -> Any:
        value: Any = self.doc
        for key in path.split("."):
            value = value[key]
        return value

    def array(self, path: str, dtype: type, *dims: _Dim) -> np.ndarray:
        """Field ``path`` as an array of ``dtype``, shape ``dims``; null -> NaN for floats."""
        value = self.get(path)
        arr: np.ndarray | None
        try:
            arr = np.array(value, dtype=dtype)
        except (ValueError, TypeError):  # ragged lists
            arr = None
        if (
            arr is not None
            and arr.ndim == len(dims)
            and arr.size > 0
            and all(w in (None, n) for (w, _), n in zip(dims, arr.shape, strict=True))
        ):
            return arr
        shape = _resolve_shape(value, path, dims, self.source)  # raises on a mismatch
        if arr is not None and arr.size == 0:
            return arr.reshape(shape)
        raise FormatError.at(self.source, path, f"cannot read as a {shape} array")  # unreachable

    def real(self, path: str, *dims: _Dim) -> FloatArray:
        return self.array(path, np.float64, *dims)

    def ints(self, path: str, *dims: _Dim, lo: int = 0, hi: int | None = None) -> np.ndarray:
        """An int64 array whose values must lie in ``[lo, hi)``."""
        arr = self.array(path, np.int64, *dims)
        bad = np.argwhere((arr < lo) | (arr >= hi) if hi is not None else arr < lo)
        if len(bad):
            where = path + "".join(f"[{i}]" for i in bad[0])
            want = f"in [{lo}, {hi - 1}]" if hi is not None else f">= {lo}"
            raise FormatError.at(self.source, where, f"expected {want}, got {arr[tuple(bad[0])]}")
        return arr

    def bools(self, path: str, *dims: _Dim) -> np.ndarray:
        return self.array(path, np.bool_, *dims)

    def names(self, path: str, table: Sequence[str], *dims: _Dim) -> np.ndarray:
        """Names (schema-checked to be in ``table``) -> their int64 indices, shape ``dims``."""
        value = self.get(path)
        shape = _resolve_shape(value, path, dims, self.source)
        flat: Iterable[Any] = np.array(value, dtype=object).reshape(-1) if 0 not in shape else []
        lookup = {n: i for i, n in enumerate(table)}
        return np.array([lookup[n] for n in flat], dtype=np.int64).reshape(shape)

    def strings(self, path: str, *dims: _Dim) -> tuple[str, ...]:
        _resolve_shape(self.get(path), path, dims, self.source)
        return tuple(self.get(path))


# --------------------------------------------------------------------------------------------
# Scenario


def scenario_to_dict(s: Scenario) -> dict[str, Any]:
    """The ``dtccl.scenario/1`` document of ``s`` (plain JSON types, strict: no NaN floats)."""
    ag, b, r = s.agents, s.behavior, s.reference
    kind = np.asarray(ag.kind).astype(np.int64)
    lights = np.asarray(s.light_states).astype(np.int64)
    if np.any((kind < 0) | (kind >= len(AGENT_KIND_NAMES))):
        raise ValueError(f"scenario {s.id!r}: agents.kind holds an unknown agent kind")
    if np.any((lights < 0) | (lights >= len(LIGHT_NAMES))):
        raise ValueError(f"scenario {s.id!r}: light_states holds an unknown light state")
    names = np.array(LIGHT_NAMES, dtype=object)
    return {
        "format_version": SCENARIO_FORMAT,
        "id": str(s.id),
        "network": str(s.network),
        "route": str(s.route),
        "kind": str(s.kind),
        "place": str(s.place),
        "seed": int(s.seed),
        "history_steps": int(s.history_steps),
        "dt": float(s.dt),
        "ego_log": _encode_real(s.ego_log),
        "agents": {
            "ids": [str(i) for i in ag.ids],
            "kind": [AGENT_KIND_NAMES[k] for k in kind.tolist()],
            "size": _encode_real(ag.size),
            "xy": _encode_real(ag.xy),
            "yaw": _encode_real(ag.yaw),
            "speed": _encode_real(ag.speed),
            "valid": _encode_bool(ag.valid),
        },
        "behavior": {
            "path_xy": _encode_real(b.path_xy),
            "path_len": _encode_int(b.path_len),
            "desired_speed": _encode_real(b.desired_speed),
            "reactive": _encode_bool(b.reactive),
            "stop_s": _encode_real(b.stop_s),
            "stop_light": _encode_int(b.stop_light),
            "yield_s": _encode_real(b.yield_s),
        },
        "reference": {
            "route": str(r.route),
            "lane_ids": [str(i) for i in r.lane_ids],
            "step": float(r.step),
            "xy": _encode_real(r.xy),
            "yaw": _encode_real(r.yaw),
            "s": _encode_real(r.s),
            "lane_index": _encode_int(r.lane_index),
            "speed_limit": _encode_real(r.speed_limit),
            "left_clearance": _encode_real(r.left_clearance),
            "right_clearance": _encode_real(r.right_clearance),
            "guardrail_left": _encode_bool(r.guardrail_left),
            "guardrail_right": _encode_bool(r.guardrail_right),
            "stop_s": _encode_real(r.stop_s),
            "stop_light_lane": [str(i) for i in r.stop_light_lane],
            "crosswalk_s": _encode_real(np.asarray(r.crosswalk_s).reshape(-1, 2)),
            "bus_stop_s": _encode_real(np.asarray(r.bus_stop_s).reshape(-1, 2)),
        },
        "light_lane_ids": [str(i) for i in s.light_lane_ids],
        "light_states": names[lights].tolist() if lights.size else [[] for _ in lights],
    }


def _check_version(doc: Any, want: str, source: str) -> None:
    if not isinstance(doc, dict):
        raise FormatError.at(source, "", f"expected a JSON object, got {_json_type(doc)}")
    got = doc.get("format_version")
    if got != want:
        if got is None:
            raise FormatError.at(
                source, "format_version", f"missing required field (want {want!r})"
            )
        raise FormatError.at(source, "format_version", f"expected {want!r}, got {_short(got)}")


def scenario_from_dict(d: Mapping[str, Any], source: str = "<scenario>") -> Scenario:
    """Build a ``Scenario`` from a ``dtccl.scenario/1`` document; ``FormatError`` if bad.

    ``source`` names the document in error messages (the file name when loading a file).
    """
    _check_version(d, SCENARIO_FORMAT, source)
    _check_schema(d, SCENARIO_SCHEMA, source)
    rd = _Reader(d, source)
    # Dimensions: the lengths that fix the others' shapes (docs/FORMATS.md).
    T = (len(d["ego_log"]), "frames")
    A = (len(d["agents"]["ids"]), "agents (as agents.ids)")
    L = (len(d["light_lane_ids"]), "lights (as light_lane_ids)")
    N = (len(d["reference"]["s"]), "samples (as reference.s)")
    K = (len(d["reference"]["stop_s"]), "stop lines (as reference.stop_s)")
    P, XY, STATE = (None, "points"), (2, "numbers"), (EGO_STATE_DIM, "numbers")

    agents = AgentTracks(
        ids=rd.strings("agents.ids", A),
        kind=rd.names("agents.kind", AGENT_KIND_NAMES, A),
        size=rd.real("agents.size", A, XY),
        xy=rd.real("agents.xy", A, T, XY),
        yaw=rd.real("agents.yaw", A, T),
        speed=rd.real("agents.speed", A, T),
        valid=rd.bools("agents.valid", A, T),
    )
    path_xy = rd.real("behavior.path_xy", A, P, XY)
    stop_s = rd.real("behavior.stop_s", A, (None, "stop lines"))
    K_agent = (stop_s.shape[1], "stop lines (as behavior.stop_s)")
    behavior = AgentBehavior(
        path_xy=path_xy,
        path_len=rd.ints("behavior.path_len", A, lo=0, hi=path_xy.shape[1] + 1),
        desired_speed=rd.real("behavior.desired_speed", A),
        reactive=rd.bools("behavior.reactive", A),
        stop_s=stop_s,
        stop_light=rd.ints("behavior.stop_light", A, K_agent, lo=-1, hi=L[0]),
        yield_s=rd.real("behavior.yield_s", A),
    )
    reference = RouteReference(
        route=rd.get("reference.route"),
        lane_ids=rd.strings("reference.lane_ids", (None, "lane ids")),
        step=float(rd.get("reference.step")),
        xy=rd.real("reference.xy", N, XY),
        yaw=rd.real("reference.yaw", N),
        s=rd.real("reference.s", N),
        lane_index=rd.ints("reference.lane_index", N, hi=len(d["reference"]["lane_ids"])),
        speed_limit=rd.real("reference.speed_limit", N),
        left_clearance=rd.real("reference.left_clearance", N),
        right_clearance=rd.real("reference.right_clearance", N),
        guardrail_left=rd.bools("reference.guardrail_left", N),
        guardrail_right=rd.bools("reference.guardrail_right", N),
        stop_s=rd.real("reference.stop_s", K),
        stop_light_lane=rd.strings("reference.stop_light_lane", K),
        crosswalk_s=rd.real("reference.crosswalk_s", (None, "crosswalks"), XY),
        bus_stop_s=rd.real("reference.bus_stop_s", (None, "bus stops"), XY),
    )
    scenario = Scenario(
        id=d["id"],
        network=d["network"],
        route=d["route"],
        kind=d["kind"],
        place=d["place"],
        seed=int(d["seed"]),
        ego_log=rd.real("ego_log", T, STATE),
        agents=agents,
        behavior=behavior,
        reference=reference,
        light_lane_ids=rd.strings("light_lane_ids", L),
        light_states=rd.names("light_states", LIGHT_NAMES, L, T),
        history_steps=int(d["history_steps"]),
        dt=float(d["dt"]),
    )
    try:
        scenario.validate()
    except ValueError as e:
        raise FormatError.at(source, "", str(e)) from None
    return scenario


def save_scenario(s: Scenario, path: str | os.PathLike[str]) -> Path:
    """Validate ``s`` and write it as ``dtccl.scenario/1`` JSON, atomically. Returns the path."""
    s.validate()
    return write_json_atomic(path, scenario_to_dict(s), compact=True)


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Read a ``dtccl.scenario/1`` file; ``FormatError`` naming the file and field if bad."""
    source = str(path)
    return scenario_from_dict(_read_json(path, source), source=source)


# --------------------------------------------------------------------------------------------
# Trajectory


def trajectory_to_dict(scenario_id: str, states: FloatArray, dt: float = DT) -> dict[str, Any]:
    """The ``dtccl.trajectory/1`` document: ``states (T, 6)`` rear-axle, finite, from "now"."""
    states = np.asarray(states, dtype=np.float64)
    if states.ndim != 2 or states.shape[1] != EGO_STATE_DIM or len(states) == 0:
        raise ValueError(f"trajectory states have shape {states.shape}, want (T >= 1, 6)")
    if not np.all(np.isfinite(states)):
        bad = np.argwhere(~np.isfinite(states))[0]
        raise ValueError(f"trajectory states[{bad[0]}][{bad[1]}] is not finite")
    return {
        "format_version": TRAJECTORY_FORMAT,
        "scenario_id": str(scenario_id),
        "dt": float(dt),
        "states": states.tolist(),
    }


def trajectory_from_dict(
    d: Mapping[str, Any], source: str = "<trajectory>", *, scenario: Scenario | None = None
) -> tuple[str, float, FloatArray]:
    """``(scenario_id, dt, states (T, 6))`` from a ``dtccl.trajectory/1`` document.

    With ``scenario``, also checks that the trajectory belongs to it: same id and ``dt``,
    ``T = scenario.horizon_steps + 1`` rows, and row 0 at the scenario's initial state
    ``ego_log[history_steps]`` (x, y, yaw within 1e-3).
    """
    _check_version(d, TRAJECTORY_FORMAT, source)
    _check_schema(d, TRAJECTORY_SCHEMA, source)
    sid, dt = d["scenario_id"], float(d["dt"])
    states = _Reader(d, source).real("states", (None, "frames"), (EGO_STATE_DIM, "numbers"))
    if not np.all(np.isfinite(states)):  # only from documents built in Python: JSON has no NaN
        bad = np.argwhere(~np.isfinite(states))[0]
        raise FormatError.at(source, f"states[{bad[0]}][{bad[1]}]", "expected a finite number")
    if scenario is not None:
        if sid != scenario.id:
            raise FormatError.at(
                source, "scenario_id", f"trajectory is for {sid!r}, scenario is {scenario.id!r}"
            )
        if abs(dt - scenario.dt) > _DT_TOL:
            raise FormatError.at(
                source, "dt", f"expected {scenario.dt} s for scenario {scenario.id!r}, got {dt}"
            )
        want = scenario.horizon_steps + 1
        if len(states) != want:
            raise FormatError.at(
                source,
                "states",
                f"expected {want} frames for scenario {scenario.id!r}, got {len(states)}",
            )
        start = scenario.ego_log[scenario.history_steps]
        err = np.abs(states[0, :3] - start[:3])
        err[2] = abs(float(wrap_angle(states[0, 2] - start[2])))
        if np.any(err > _START_TOL):
            raise FormatError.at(
                source,
                "states[0]",
                f"expected the scenario's initial state ego_log[{scenario.history_steps}] "
                f"(x, y, yaw = {start[0]:.3f}, {start[1]:.3f}, {start[2]:.4f}), got "
                f"{states[0, 0]:.3f}, {states[0, 1]:.3f}, {states[0, 2]:.4f}",
            )
    return sid, dt, states


def save_trajectory(
    scenario_id: str, states: FloatArray, path: str | os.PathLike[str], *, dt: float = DT
) -> Path:
    """Write ``states (T, 6)`` (from "now", rear axle) as ``dtccl.trajectory/1`` JSON, atomically.

    Returns the path. Arguments in the file's field order: ``scenario_id``, then the states.
    """
    return write_json_atomic(path, trajectory_to_dict(scenario_id, states, dt), compact=True)


def load_trajectory(
    path: str | os.PathLike[str], *, scenario: Scenario | None = None
) -> tuple[str, float, FloatArray]:
    """Read a ``dtccl.trajectory/1`` file -> ``(scenario_id, dt, states (T, 6))``.

    With ``scenario``, also checks it belongs to that scenario (see ``trajectory_from_dict``).
    """
    source = str(path)
    return trajectory_from_dict(_read_json(path, source), source=source, scenario=scenario)


# --------------------------------------------------------------------------------------------
# Files


def _reject_constant(token: str) -> float:
    raise ValueError(f"non-standard JSON token {token}")


def _read_json(path: str | os.PathLike[str], source: str) -> Any:
    raw = Path(path).read_bytes()  # a missing file raises FileNotFoundError (names the file)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise FormatError.at(source, "", f"not UTF-8 text (byte {e.start})") from None
    try:
        return json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as e:
        where = f"line {e.lineno}, column {e.colno}"
        hint = " (truncated file?)" if e.pos >= len(text.rstrip()) - 64 else ""  # near the end
        raise FormatError.at(source, "", f"invalid JSON at {where}: {e.msg}{hint}") from None
    except ValueError as e:  # NaN / Infinity tokens
        raise FormatError.at(
            source, "", f'{e}; write NaN as null and infinities as "Infinity" / "-Infinity"'
        ) from None
