"""Hypothesis: mutated missions either load or raise MissionValidationError — nothing else."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uavdc.errors import MissionValidationError
from uavdc.mission import Mission, parse_mission, parse_mission_bytes

ROOT = Path(__file__).resolve().parents[2]
BASES = [json.loads(p.read_text()) for p in sorted((ROOT / "missions").glob("*.json"))]

scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 1e308, -1e308, 1e-320, math.nan, math.inf, -math.inf, "", "x", "uavdc-mission/1"]),
    st.text(max_size=20),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=6), st.dictionaries(st.text(max_size=8), inner, max_size=5)
    ),
    max_leaves=20,
)


def _paths(obj: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix]
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _paths(v, (*prefix, i))
    return out


@st.composite
def mutated(draw: st.DrawFn) -> Any:
    doc = copy.deepcopy(draw(st.sampled_from(BASES)))
    for _ in range(draw(st.integers(1, 4))):
        paths = _paths(doc)
        path = draw(st.sampled_from(paths))
        action = draw(st.sampled_from(["replace", "delete", "add", "huge"]))
        if not path:
            doc = draw(values) if action == "replace" else doc
            continue
        parent: Any = doc
        for part in path[:-1]:
            parent = parent[part]
        key = path[-1]
        if action == "replace":
            parent[key] = draw(values)
        elif action == "delete":
            del parent[key]
        elif action == "add" and isinstance(parent, dict):
            parent[draw(st.text(max_size=8))] = draw(values)
        elif action == "huge":
            parent[key] = [draw(scalars)] * draw(st.integers(0, 20_000))
    return doc


@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(mutated())
def test_mutated_missions_load_or_raise_validation_error(doc: Any) -> None:
    try:
        m = parse_mission(doc)
    except MissionValidationError as exc:
        assert exc.errors and all(isinstance(e, str) and ": " in e for e in exc.errors)
    else:
        assert isinstance(m, Mission)
        # A mission that loads is really valid: every number is finite and the heights are consistent.
        assert m.vehicle.h_min_m < m.vehicle.h_max_m
        assert all(math.isfinite(v) for v in (*m.start, *m.goal))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2000) | st.text(max_size=2000))
def test_random_bytes_never_crash(raw: bytes | str) -> None:
    try:
        parse_mission_bytes(raw)
    except MissionValidationError as exc:
        assert exc.errors
