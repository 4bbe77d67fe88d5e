"""The mission model (docs/mission-format.md) with full validation, and its JSON Schema.

A mission is a frozen pydantic model. :func:`load_mission` / :func:`parse_mission`
are the only entry points from bytes or dicts; they either return a valid
:class:`Mission` or raise :class:`~uavdc.errors.MissionValidationError`
listing every problem as ``path: reason`` (e.g. ``sensors[0].tx_power_mw: must be > 0``).

Frames: x north, y east, h up, metres from ``home`` (docs/frames.md).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

import pydantic
from pydantic import BaseModel, ConfigDict, Field, model_validator

from uavdc.errors import MissionError, MissionValidationError

__all__ = [
    "FORMAT",
    "MAX_FILE_BYTES",
    "Bounds",
    "CircleMotion",
    "Faults",
    "Home",
    "Jammer",
    "JammerMotion",
    "Mission",
    "Obstacle",
    "Payload",
    "PayloadMeasures",
    "PlannerConfig",
    "Radio",
    "Sensor",
    "Sim",
    "StaticMotion",
    "Vehicle",
    "WaypointMotion",
    "load_mission",
    "mission_json_schema",
    "parse_mission",
]

FORMAT = "uavdc-mission/1"
# A mission is a few kB; anything this large is a mistake, refused before parsing.
MAX_FILE_BYTES = 8 * 1024 * 1024
# Ids travel as uint8 on MAVLink (docs/mavlink.md), so at most 256 of each.
MAX_SENSORS = 256
MAX_JAMMERS = 256
MAX_OBSTACLES = 4096
MAX_WAYPOINTS = 10_000
# JSON nesting the format never needs; deeper input is refused before pydantic sees it.
MAX_DEPTH = 16
# Coordinates beyond this are not a local mission (and would overflow MAVLink floats' precision).
MAX_COORD_M = 1.0e6

Finite = Annotated[float, Field(allow_inf_nan=False)]
Coord = Annotated[float, Field(allow_inf_nan=False, ge=-MAX_COORD_M, le=MAX_COORD_M)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Probability = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]
Point2 = tuple[Coord, Coord]
Point3 = tuple[Coord, Coord, Coord]
Ident = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.\-]+$")]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, strict=False)


class Home(_Model):
    """Geodetic origin of the mission frame."""

    lat_deg: Annotated[float, Field(ge=-90, le=90, allow_inf_nan=False)]
    lon_deg: Annotated[float, Field(ge=-180, le=180, allow_inf_nan=False)]
    alt_m: Annotated[float, Field(ge=-1000, le=10000, allow_inf_nan=False)]


class Vehicle(_Model):
    v_max_mps: Positive
    a_max_mps2: Positive
    h_min_m: NonNegative
    h_max_m: Positive
    safe_distance_m: NonNegative = 10.0
    takeoff_h_m: Positive | None = None
    # The fastest climb or descent the planner may ask for; None: 0.2 · v_max (the companion lowers it to
    # the autopilot's climb/descent limits, e.g. PX4's MPC_Z_VEL_MAX_UP/DN).
    v_z_max_mps: Positive | None = None

    @model_validator(mode="after")
    def _limits(self) -> Vehicle:
        if self.h_min_m >= self.h_max_m:
            raise _FieldError("h_min_m", f"must be < h_max_m ({self.h_max_m:g})")
        if self.takeoff_h_m is not None and not self.h_min_m <= self.takeoff_h_m <= self.h_max_m:
            raise _FieldError(
                "takeoff_h_m", f"must be within [h_min_m, h_max_m] = [{self.h_min_m:g}, {self.h_max_m:g}]"
            )
        return self


class Radio(_Model):
    bandwidth_hz: Positive
    noise_psd_dbm_hz: Annotated[float, Field(ge=-250, le=0, allow_inf_nan=False)]
    path_loss_exponent: Annotated[float, Field(ge=1.0, le=6.0, allow_inf_nan=False)] = 2.0
    carrier_hz: Positive = 2.0e9
    ref_gain_db: Annotated[float, Field(ge=-200, le=0, allow_inf_nan=False)] | None = None
    rician_k_db: Annotated[float, Field(ge=-50, le=60, allow_inf_nan=False)] = 10.0
    min_rate_bps: Positive

    @property
    def mu0(self) -> float:
        """μ0, the channel power gain at 1 m: ``ref_gain_db`` or free space at the carrier."""
        if self.ref_gain_db is not None:
            return float(10.0 ** (self.ref_gain_db / 10.0))
        wavelength = 299_792_458.0 / self.carrier_hz
        return float((wavelength / (4.0 * math.pi)) ** 2)


class Sensor(_Model):
    id: Ident
    position: Point3
    tx_power_mw: Positive
    data_bits: Annotated[int, Field(ge=0, le=2**32 - 1)]

    @model_validator(mode="after")
    def _on_ground(self) -> Sensor:
        if self.position[2] != 0.0:
            raise _FieldError("position[2]", "sensor nodes sit at h = 0")
        return self


class Obstacle(_Model):
    id: Ident
    center: Point2
    radius_m: Positive
    height_m: Positive


class Jammer(_Model):
    id: Ident
    tx_power_mw: Positive
    height_m: NonNegative
    prior: Point2 | None = None


class StaticMotion(_Model):
    type: Literal["static"]
    position: Point2


class WaypointMotion(_Model):
    type: Literal["waypoints"]
    points: Annotated[list[Point3], Field(min_length=1, max_length=MAX_WAYPOINTS)]
    repeat: Literal["none", "loop", "pingpong"] = "none"

    @model_validator(mode="after")
    def _times(self) -> WaypointMotion:
        times = [p[0] for p in self.points]
        for i in range(1, len(times)):
            if not times[i] > times[i - 1]:
                raise _FieldError(f"points[{i}][0]", f"waypoint times must increase (after {times[i - 1]:g})")
        if times[0] < 0:
            raise _FieldError("points[0][0]", "must be >= 0")
        if self.repeat != "none" and len(self.points) < 2:
            raise _FieldError("repeat", f"'{self.repeat}' needs at least 2 points")
        return self


class CircleMotion(_Model):
    type: Literal["circle"]
    center: Point2
    radius_m: Positive
    period_s: Positive
    phase_deg: Finite = 0.0


JammerMotion = Annotated[StaticMotion | WaypointMotion | CircleMotion, Field(discriminator="type")]


class Dropout(_Model):
    """A window with no traffic in one or both directions (vehicle->companion is 'down')."""

    start_s: NonNegative
    duration_s: Positive
    direction: Literal["down", "up", "both"] = "down"


class GpsGlitch(_Model):
    """The vehicle's reported position jumps by ``offset_m`` (x, y, h) for a while."""

    start_s: NonNegative
    duration_s: Positive
    offset_m: Point3


class Faults(_Model):
    """Injected faults of the SITL; 'up' = companion -> vehicle, 'down' = vehicle -> companion."""

    loss: Probability = 0.0
    loss_up: Probability | None = None
    loss_down: Probability | None = None
    latency_ms: Annotated[float, Field(ge=0, le=10_000, allow_inf_nan=False)] = 0.0
    latency_jitter_ms: Annotated[float, Field(ge=0, le=10_000, allow_inf_nan=False)] = 0.0
    duplicate: Probability = 0.0
    dropouts: Annotated[list[Dropout], Field(max_length=1000)] = []
    gps_glitch: GpsGlitch | None = None


# The direction finder's reported quantities (docs/sitl-fidelity.md, "the direction finder"): a DF antenna
# array measures the azimuth (with or without elevation) and usually the received power; an RSSI receiver
# measures the power alone.
PayloadMeasures = Literal["bearing_power", "bearing", "bearing_elevation", "bearing_elevation_power", "power"]
MAX_PAYLOADS = 8


class Payload(_Model):
    """One simulated direction-finding payload: what it measures and how its readings err.

    ``readings = "realistic"`` (the default): the received power is Rician-faded with the mission's
    K (eq. (5)) and offset by a calibration bias (``power_bias_db``, or drawn uniformly within
    ±``power_bias_max_db`` from the seed); bearings (and elevations) carry Gaussian noise of
    ``bearing_noise_deg`` and, with probability ``outlier_prob``, a multipath reflection offset by
    ``outlier_deg`` (either side); a jammer whose faded, biased power is below ``sensitivity_dbm``
    is not detected (no reading). ``"exact"``: Gaussian bearing noise only, the expected power of
    (6)-(7), every jammer detected (for unit tests and comparisons).
    """

    measures: PayloadMeasures = "bearing_power"
    readings: Literal["realistic", "exact"] = "realistic"
    rate_hz: Annotated[float, Field(gt=0, le=1000, allow_inf_nan=False)] | None = None  # default: sim.bearing_hz
    bearing_noise_deg: Annotated[float, Field(ge=0, le=180, allow_inf_nan=False)] | None = None  # sim's
    power_bias_db: Annotated[float, Field(ge=-30, le=30, allow_inf_nan=False)] | None = None
    power_bias_max_db: Annotated[float, Field(ge=0, le=30, allow_inf_nan=False)] = 3.0
    outlier_prob: Probability = 0.05
    outlier_deg: tuple[
        Annotated[float, Field(ge=0, le=180, allow_inf_nan=False)],
        Annotated[float, Field(ge=0, le=180, allow_inf_nan=False)],
    ] = (20.0, 40.0)
    sensitivity_dbm: Annotated[float, Field(ge=-200, le=50, allow_inf_nan=False)] = -90.0

    @model_validator(mode="after")
    def _outlier_range(self) -> Payload:
        lo, hi = self.outlier_deg
        if not lo <= hi:
            raise _FieldError("outlier_deg", "must be [min, max] with min <= max")
        return self

    @property
    def has_bearing(self) -> bool:
        return self.measures != "power"

    @property
    def has_elevation(self) -> bool:
        return "elevation" in self.measures

    @property
    def has_power(self) -> bool:
        return self.measures.endswith("power")


class Sim(_Model):
    """Ground truth for the SITL only; a real flight ignores it."""

    seed: Annotated[int, Field(ge=0, le=2**63 - 1)] = 0
    jammer_motion: dict[str, JammerMotion] = {}
    bearing_hz: Annotated[float, Field(gt=0, le=1000, allow_inf_nan=False)] = 5.0
    bearing_noise_deg: Annotated[float, Field(ge=0, le=180, allow_inf_nan=False)] = 2.0
    # The direction-finding payloads on the vehicle (component 158, then MAV_COMP_ID_USER1 + k - 1).
    payloads: Annotated[list[Payload], Field(min_length=1, max_length=MAX_PAYLOADS)] = [Payload()]
    wind_mps: Point3 = (0.0, 0.0, 0.0)
    faults: Faults = Faults()


class PlannerConfig(_Model):
    slot_s: Annotated[float, Field(gt=0, le=60, allow_inf_nan=False)] = 1.0
    weights: tuple[NonNegative, NonNegative, NonNegative] = (1.0, 1.0, 1.0)
    replan_hz: Annotated[float, Field(gt=0, le=100, allow_inf_nan=False)] = 1.0
    setpoint_hz: Annotated[float, Field(gt=0, le=1000, allow_inf_nan=False)] = 50.0
    sca_max_iters: Annotated[int, Field(ge=1, le=1000)] = 20
    sca_tol: Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False)] = 1e-3
    initializer: Literal["cfc", "astar", "dwa"] = "cfc"
    # The chance that each jammer is no closer to a corridor point than the corridor assumes: the estimate
    # is inflated by Φ⁻¹(p) of its position σ (a chance constraint); null: by 1 σ, whatever p that is.
    corridor_confidence: Annotated[float, Field(gt=0.5, lt=1, allow_inf_nan=False)] | None = None

    @model_validator(mode="after")
    def _weights(self) -> PlannerConfig:
        if sum(self.weights) <= 0:
            raise _FieldError("weights", "at least one weight must be > 0")
        return self


class Bounds(_Model):
    """The mission box (geofence) in the mission frame; derived when the file has none."""

    x_m: tuple[Coord, Coord]
    y_m: tuple[Coord, Coord]

    @model_validator(mode="after")
    def _ordered(self) -> Bounds:
        for name in ("x_m", "y_m"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise _FieldError(name, "must be [min, max] with min < max")
        return self

    def contains(self, x: float, y: float) -> bool:
        return self.x_m[0] <= x <= self.x_m[1] and self.y_m[0] <= y <= self.y_m[1]


# Margin of the derived mission box around everything the mission names.
DERIVED_BOX_MARGIN_M = 200.0


class Mission(_Model):
    format: Literal["uavdc-mission/1"]
    name: Annotated[str, Field(min_length=1, max_length=200)]
    description: Annotated[str, Field(max_length=10_000)] = ""
    home: Home
    vehicle: Vehicle
    start: Point3
    goal: Point3
    radio: Radio
    sensors: Annotated[list[Sensor], Field(max_length=MAX_SENSORS)]
    obstacles: Annotated[list[Obstacle], Field(max_length=MAX_OBSTACLES)] = []
    jammers: Annotated[list[Jammer], Field(max_length=MAX_JAMMERS)] = []
    planner: PlannerConfig = PlannerConfig()
    bounds: Bounds | None = None
    sim: Sim | None = None

    @model_validator(mode="after")
    def _cross_checks(self) -> Mission:
        errors: list[tuple[str, str]] = []
        v = self.vehicle
        for name, p in (("start", self.start), ("goal", self.goal)):
            if not v.h_min_m <= p[2] <= v.h_max_m:
                limits = f"[h_min_m, h_max_m] = [{v.h_min_m:g}, {v.h_max_m:g}]"
                errors.append((f"{name}[2]", f"height must be within {limits}"))
            for i, ob in enumerate(self.obstacles):
                if not self.is_safe(p, ob):
                    errors.append((name, f"inside obstacles[{i}] ('{ob.id}') or its safe distance"))
        for group in ("sensors", "obstacles", "jammers"):
            seen: dict[str, int] = {}
            for i, item in enumerate(getattr(self, group)):
                if item.id in seen:
                    errors.append((f"{group}[{i}].id", f"duplicate id '{item.id}' (also {group}[{seen[item.id]}])"))
                else:
                    seen[item.id] = i
        if self.bounds is not None:
            for name, p in (("start", self.start), ("goal", self.goal)):
                if not self.bounds.contains(p[0], p[1]):
                    errors.append((name, "outside bounds"))
        if self.sim is not None:
            ids = {j.id for j in self.jammers}
            for key in self.sim.jammer_motion:
                if key not in ids:
                    errors.append((f"sim.jammer_motion.{key}", "names no jammer"))
            for i, j in enumerate(self.jammers):
                if j.id not in self.sim.jammer_motion:
                    errors.append((f"jammers[{i}]", f"jammer '{j.id}' has no sim.jammer_motion entry"))
        if errors:
            raise _CrossErrors(errors)
        return self

    # -- derived quantities -------------------------------------------------

    @property
    def takeoff_h_m(self) -> float:
        """Climb height after take-off: ``vehicle.takeoff_h_m`` or the h of ``start``."""
        return self.vehicle.takeoff_h_m if self.vehicle.takeoff_h_m is not None else self.start[2]

    def is_safe(self, p: Iterable[float], ob: Obstacle) -> bool:
        """Eq. (44): horizontally clear of radius + safe distance, or above height + safe distance."""
        x, y, h = p
        sd = self.vehicle.safe_distance_m
        return math.hypot(x - ob.center[0], y - ob.center[1]) >= ob.radius_m + sd or h >= ob.height_m + sd

    def box(self) -> Bounds:
        """The mission box: ``bounds`` when given, else everything named plus a margin."""
        if self.bounds is not None:
            return self.bounds
        xs = [self.start[0], self.goal[0]] + [s.position[0] for s in self.sensors]
        ys = [self.start[1], self.goal[1]] + [s.position[1] for s in self.sensors]
        for ob in self.obstacles:
            xs += [ob.center[0] - ob.radius_m, ob.center[0] + ob.radius_m]
            ys += [ob.center[1] - ob.radius_m, ob.center[1] + ob.radius_m]
        m = DERIVED_BOX_MARGIN_M
        return Bounds(x_m=(min(xs) - m, max(xs) + m), y_m=(min(ys) - m, max(ys) + m))


# -- errors: path formatting -------------------------------------------------


class _FieldError(ValueError):
    """Raised inside a model validator to point at one field of that model."""

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(reason)


class _CrossErrors(ValueError):
    """Several cross-field errors of the top-level model at once."""

    def __init__(self, errors: list[tuple[str, str]]) -> None:
        self.errors = errors
        super().__init__("; ".join(f"{p}: {r}" for p, r in errors))


def _join(path: Iterable[int | str]) -> str:
    out = ""
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in ("static", "waypoints", "circle"):
            continue  # discriminator tag pydantic inserts; not part of the file's path
        else:
            out += ("." if out else "") + part
    return out


def _reason(err: Mapping[str, Any]) -> str:
    kind = err["type"]
    ctx = {k: (f"{v:g}" if isinstance(v, float) else v) for k, v in (err.get("ctx") or {}).items()}
    simple = {
        "greater_than": lambda: f"must be > {ctx.get('gt')}",
        "greater_than_equal": lambda: f"must be >= {ctx.get('ge')}",
        "less_than": lambda: f"must be < {ctx.get('lt')}",
        "less_than_equal": lambda: f"must be <= {ctx.get('le')}",
        "missing": lambda: "required field is missing",
        "extra_forbidden": lambda: "unknown field",
        "finite_number": lambda: "must be a finite number",
        "float_type": lambda: "must be a number",
        "float_parsing": lambda: "must be a number",
        "int_type": lambda: "must be an integer",
        "int_parsing": lambda: "must be an integer",
        "int_from_float": lambda: "must be an integer",
        "string_type": lambda: "must be a string",
        "bool_type": lambda: "must be true or false",
        "dict_type": lambda: "must be an object",
        "model_type": lambda: "must be an object",
        "list_type": lambda: "must be an array",
        "tuple_type": lambda: "must be an array",
        "literal_error": lambda: f"must be one of {ctx.get('expected')}",
        "union_tag_invalid": lambda: f"type must be one of {ctx.get('expected_tags')}",
        "union_tag_not_found": lambda: "missing 'type'",
        "too_short": lambda: f"must have at least {ctx.get('min_length')} items",
        "too_long": lambda: f"must have at most {ctx.get('max_length')} items",
        "string_too_short": lambda: "must not be empty",
        "string_too_long": lambda: f"must be at most {ctx.get('max_length')} characters",
        "string_pattern_mismatch": lambda: "may contain only letters, digits, '_', '-', '.'",
    }
    if kind in simple:
        return simple[kind]()
    return str(err.get("msg", kind))


def _format_errors(exc: pydantic.ValidationError) -> list[str]:
    lines: list[str] = []
    for err in exc.errors(include_url=False):
        loc = list(err["loc"])
        original = (err.get("ctx") or {}).get("error")
        if isinstance(original, _CrossErrors):
            lines += [f"{_join([*loc, p]) if p else _join(loc)}: {r}" for p, r in original.errors]
            continue
        if isinstance(original, _FieldError):
            sub = original.field
            path = _join(loc)
            lines.append(f"{path + '.' if path else ''}{sub}: {original.reason}")
            continue
        path = _join(loc) or "mission"
        lines.append(f"{path}: {_reason(err)}")
    # Dotted sub-fields with indices ("position[2]") joined after a dot read oddly; tidy them.
    return [line.replace(".[", "[") for line in dict.fromkeys(lines)]


def _depth_ok(obj: Any, limit: int) -> bool:
    stack: list[tuple[Any, int]] = [(obj, 1)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, dict):
            if depth > limit:
                return False
            stack.extend((v, depth + 1) for v in node.values())
        elif isinstance(node, list):
            if depth > limit:
                return False
            stack.extend((v, depth + 1) for v in node)
    return True


def _reject_constant(name: str) -> float:
    raise ValueError(f"'{name}' is not valid JSON")


def parse_mission(data: Any, *, source: str | None = None) -> Mission:
    """Validate a decoded JSON value as a mission; raises MissionValidationError."""
    if not isinstance(data, dict):
        raise MissionValidationError(["mission: must be a JSON object"], source=source)
    if not _depth_ok(data, MAX_DEPTH):
        raise MissionValidationError([f"mission: nested deeper than {MAX_DEPTH} levels"], source=source)
    try:
        return Mission.model_validate(data)
    except pydantic.ValidationError as exc:
        raise MissionValidationError(_format_errors(exc), source=source) from exc
    except (RecursionError, OverflowError, ValueError, TypeError) as exc:
        # pydantic translates validator errors itself; this is defence against pathological input.
        raise MissionValidationError([f"mission: {exc}"], source=source) from exc


def parse_mission_bytes(raw: bytes | str, *, source: str | None = None) -> Mission:
    """Decode and validate a mission from JSON text; raises MissionValidationError."""
    if len(raw) > MAX_FILE_BYTES:
        raise MissionValidationError([f"mission: larger than {MAX_FILE_BYTES} bytes"], source=source)
    try:
        data = json.loads(raw, parse_constant=_reject_constant)
    except RecursionError as exc:
        raise MissionValidationError(["mission: JSON nested too deeply"], source=source) from exc
    except UnicodeDecodeError as exc:
        raise MissionValidationError(["mission: not UTF-8 text"], source=source) from exc
    except ValueError as exc:
        raise MissionValidationError([f"mission: not valid JSON ({exc})"], source=source) from exc
    return parse_mission(data, source=source)


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission file; raises MissionError / MissionValidationError."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > MAX_FILE_BYTES:
            raise MissionValidationError([f"mission: larger than {MAX_FILE_BYTES} bytes"], source=str(p))
        raw = p.read_bytes()
    except OSError as exc:
        raise MissionError(f"{p}: cannot read ({exc.strerror or exc})") from exc
    return parse_mission_bytes(raw, source=str(p))


def mission_json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of the mission format."""
    schema = Mission.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["$id"] = "https://uavdc.invalid/schema/uavdc-mission-1.json"
    schema["title"] = "uavdc mission (uavdc-mission/1)"
    return schema
