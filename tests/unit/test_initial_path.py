"""Initial path (Algorithm 2 + 3) and the visit order."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from companion.planning.channel import Channel
from companion.planning.context import channel_with_jammers, jammers_at_start
from companion.planning.initial_path import build_initial_path
from companion.planning.leg_profile import leg_positions, min_time_s
from companion.planning.obstacles import segments_clear
from companion.planning.ordering import path_length_m, visit_order
from companion.planning.types import Corridor, InitialPath, Unservable, VehicleState
from uavdc.mission import Mission, load_mission, parse_mission

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = sorted((ROOT / "missions").glob("*.json"))
# Multi-sensor jammers at t = 0 of its simulation (j1 on its circle at 90°, j2 and j3 at their first waypoints).
MULTI_JAMMERS_XY = [(230.0, 190.0), (380.0, -170.0), (340.0, 220.0)]


def _setup(name: str) -> tuple[Mission, Channel, np.ndarray]:
    m = load_mission(ROOT / "missions" / f"{name}.json")
    ch = Channel.from_mission(m)
    if name == "multi-sensor":
        jam = ch.jammer_positions(MULTI_JAMMERS_XY)
    elif m.jammers:
        # The jammers where the simulation starts them (a jammer may have no prior).
        jam, _, _, keep = jammers_at_start(m)
        ch = channel_with_jammers(ch, keep)
    else:
        jam = np.zeros((0, 3))
    return m, ch, jam


def _bits(m: Mission) -> np.ndarray:
    return np.array([s.data_bits for s in m.sensors], dtype=float)


def _speeds(ip: InitialPath) -> np.ndarray:
    return np.linalg.norm(np.diff(ip.positions, axis=0), axis=1) / ip.slot_s


def _check_common(m: Mission, ch: Channel, jam: np.ndarray, ip: InitialPath, state: VehicleState) -> None:
    assert np.array_equal(ip.positions[0], state.p)
    assert np.allclose(ip.positions[-1], m.goal)
    assert ip.dwell.shape == (len(m.sensors), ip.positions.shape[0])
    assert _speeds(ip).max() <= m.vehicle.v_max_mps * (1 + 1e-9)
    assert segments_clear(ip.positions, m)
    for k in ip.order:
        cor = ip.corridors[k]
        assert isinstance(cor, Corridor)
        d = ip.positions[ip.dwell[k]]
        assert cor.contains(d[:, :2], tol_m=1e-6).all()
        assert ch.rate_bps(d, k, jam).min() >= ch.min_rate_bps


@pytest.mark.parametrize("path", MISSIONS, ids=lambda p: p.stem)
def test_initial_path_on_every_mission(path: Path) -> None:
    m, ch, jam = _setup(path.stem)
    state = VehicleState.at_rest(m.start)
    bits = _bits(m)
    ip = build_initial_path(m, ch, state, jam, bits)
    _check_common(m, ch, jam, ip, state)
    assert ip.slot_s == m.planner.slot_s and ip.t0_s == 0.0
    for k in ip.order:
        needed = math.ceil(bits[k] / (ch.min_rate_bps * ip.slot_s))
        assert ip.dwell[k].sum() >= needed
        # The dwell collects at least Q with the exact rate (11).
        assert ch.rate_bps(ip.positions[ip.dwell[k]], k, jam).sum() * ip.slot_s >= bits[k]


def test_zero_data_is_close_to_the_minimum_time_flight() -> None:
    m, ch, jam = _setup("paper-data-0")
    state = VehicleState.at_rest(m.start)
    dist = float(np.linalg.norm(np.subtract(m.goal, m.start)))
    t_min = min_time_s(dist, m.vehicle.v_max_mps, m.vehicle.a_max_mps2)
    straight = build_initial_path(m, ch, state, jam, [0.0], avoid_obstacles=False)
    assert straight.n_slots == math.ceil(t_min / m.planner.slot_s - 1e-9)
    assert not straight.dwell.any() and straight.order == ()
    around = build_initial_path(m, ch, state, jam, [0.0])
    # The tower blocks the straight line; flying around it costs a few slots only.
    assert around.n_slots * around.slot_s <= 1.3 * t_min + 2 * around.slot_s
    _check_common(m, ch, jam, around, state)


def test_slots_grow_with_the_data_requirement() -> None:
    m, ch, jam = _setup("paper-static-jamming")
    state = VehicleState.at_rest(m.start)
    n = [build_initial_path(m, ch, state, jam, [q]).n_slots for q in (0.0, 1e5, 2e5, 5e5, 1e6)]
    assert all(b > a for a, b in itertools.pairwise(n)), n


def test_multi_sensor_visits_all_four() -> None:
    m, ch, jam = _setup("multi-sensor")
    state = VehicleState.at_rest(m.start)
    ip = build_initial_path(m, ch, state, jam, _bits(m))
    assert sorted(ip.order) == [0, 1, 2, 3]
    _check_common(m, ch, jam, ip, state)
    # Dwell blocks come in visit order.
    firsts = [int(np.flatnonzero(ip.dwell[k])[0]) for k in ip.order]
    assert firsts == sorted(firsts)


def test_sensors_without_data_or_corridor_are_skipped() -> None:
    m, ch, jam = _setup("multi-sensor")
    state = VehicleState.at_rest(m.start)
    bits = _bits(m)
    bits[2] = 0.0
    ip = build_initial_path(m, ch, state, jam, bits)
    assert 2 not in ip.order and not ip.dwell[2].any()
    sn1 = m.sensors[0].position
    jam2 = jam.copy()
    jam2[0, :2] = (sn1[0] + 2.0, sn1[1])  # j1 sits on sn1
    ip2 = build_initial_path(m, ch, state, jam2, _bits(m))
    assert 0 not in ip2.order and isinstance(ip2.corridors[0], Unservable)
    assert "j1" in ip2.corridors[0].reason
    assert not ip2.dwell[0].any()
    _check_common(m, ch, jam2, ip2, state)


def test_start_inside_a_corridor_skips_the_approach() -> None:
    m, ch, jam = _setup("paper-static-jamming")
    sn = m.sensors[0].position
    state = VehicleState(t_s=12.0, p=np.array([sn[0] - 5.0, sn[1] + 3.0, 30.0]), v=np.zeros(3), a=np.zeros(3))
    ip = build_initial_path(m, ch, state, jam, [5e4])
    assert ip.t0_s == 12.0
    assert ip.dwell[0, 1], "the first slot already collects"
    _check_common(m, ch, jam, ip, state)


def test_moving_start_uses_the_current_velocity() -> None:
    m, ch, jam = _setup("paper-no-jamming")
    v0 = np.array([15.0, 0.0, 0.0])
    rest = build_initial_path(m, ch, VehicleState.at_rest(m.start), jam, [0.0], avoid_obstacles=False)
    moving = build_initial_path(
        m, ch, VehicleState(t_s=0.0, p=np.array(m.start), v=v0, a=np.zeros(3)), jam, [0.0], avoid_obstacles=False
    )
    assert moving.n_slots < rest.n_slots
    first_step = np.linalg.norm(moving.positions[1] - moving.positions[0]) / moving.slot_s
    assert first_step > 0.8 * 15.0
    assert _speeds(moving).max() <= m.vehicle.v_max_mps * (1 + 1e-9)


def test_flight_height_and_goal_height() -> None:
    m, ch, jam = _setup("paper-static-jamming")
    state = VehicleState.at_rest(m.start)
    ip = build_initial_path(m, ch, state, jam, [1e5], height_m=25.0)
    assert isinstance(ip.corridors[0], Corridor) and ip.corridors[0].height_m == 25.0
    assert np.allclose(ip.positions[ip.dwell[0], 2], 25.0)
    assert ip.positions[-1, 2] == m.goal[2]
    clamped = build_initial_path(m, ch, state, jam, [1e5], height_m=1.0, avoid_obstacles=False)
    cor = clamped.corridors[0]
    assert isinstance(cor, Corridor) and cor.height_m == m.vehicle.h_min_m
    assert np.allclose(clamped.positions[clamped.dwell[0], 2], m.vehicle.h_min_m)


@pytest.mark.parametrize(
    ("dist", "v0", "v1"), [(500.0, 0.0, 0.0), (60.0, 0.0, 0.0), (10.0, 0.0, 0.0), (300.0, 12.0, 3.0), (5.0, 20.0, 0.0)]
)
def test_leg_profile_respects_limits(dist: float, v0: float, v1: float) -> None:
    v_max, a_max, slot = 25.0, 5.0, 0.5
    a = np.array([10.0, -5.0, 30.0])
    u = np.array([0.6, 0.8, 0.0])
    b = a + dist * u
    pts = np.vstack([a, leg_positions(a, b, slot, v_max, a_max, v0=v0, v1=v1)])
    assert np.allclose(pts[-1], b)
    along = (pts - a) @ u
    assert np.allclose(pts, a + along[:, None] * u)  # on the segment's unit direction (docs/paper-corrections.md, (57))
    assert np.all(np.diff(along) >= -1e-9)  # never backwards, so never a negative N12
    speed = np.diff(along) / slot
    assert speed.max() <= v_max + 1e-9
    acc = np.diff(along, 2) / slot**2
    assert np.abs(acc).max() <= a_max * (1 + 1e-6)
    if dist < v_max**2 / a_max and v0 == 0.0:
        assert speed.max() < v_max  # triangular: the cruise phase vanished


def test_min_time_matches_trapezoid_and_triangle() -> None:
    assert min_time_s(500.0, 25.0, 5.0) == pytest.approx(500.0 / 25.0 + 25.0 / 5.0)
    assert min_time_s(20.0, 25.0, 5.0) == pytest.approx(2.0 * math.sqrt(20.0 / 5.0))


def test_visit_order_is_nearest_neighbour_improved_by_2opt() -> None:
    rng = np.random.default_rng(8)
    for _ in range(30):
        n = int(rng.integers(2, 7))
        sites = rng.uniform(-300.0, 300.0, (n, 2))
        start, goal = np.array([-400.0, 0.0]), np.array([400.0, 0.0])
        order = visit_order(start, goal, sites)
        assert sorted(order) == list(range(n))
        assert visit_order(start, goal, sites) == order  # deterministic
        best = min(path_length_m(start, goal, sites, p) for p in itertools.permutations(range(n)))
        got = path_length_m(start, goal, sites, order)
        assert got <= 1.25 * best + 1e-9
    # On a line the optimum is obvious; labels are passed through.
    sites = np.array([[300.0, 0.0], [100.0, 0.0], [200.0, 0.0]])
    assert visit_order([0.0, 0.0], [400.0, 0.0], sites, [7, 8, 9]) == (8, 9, 7)


def test_past_the_sensor_and_moving_on_does_not_turn_back() -> None:
    m, ch, jam = _setup("paper-static-jamming")
    sn = np.array(m.sensors[0].position)
    p = np.array([sn[0] + 15.0, sn[1] - 10.0, 30.0])
    v = np.array([3.0, -2.0, 0.0])  # away from the SN, towards the goal side
    state = VehicleState(t_s=40.0, p=p, v=v, a=np.zeros(3))
    cor = build_initial_path(m, ch, state, jam, [2e4]).corridors[0]
    assert isinstance(cor, Corridor) and cor.contains(p[:2])[0]
    ip = build_initial_path(m, ch, state, jam, [2e4])
    steps = np.diff(ip.positions[:6, :2], axis=0)
    assert np.all(steps @ v[:2] >= 0.0)
    assert ip.dwell[0].sum() >= math.ceil(2e4 / (ch.min_rate_bps * ip.slot_s))
    _check_common(m, ch, jam, ip, state)


def test_obstacle_on_the_sensor_still_gives_enough_safe_dwell() -> None:
    raw = json.loads((ROOT / "missions" / "paper-static-jamming.json").read_text())
    raw["obstacles"].append({"id": "mast", "center": [250.0, 62.0], "radius_m": 8.0, "height_m": 60.0})
    m = parse_mission(raw)
    ch = Channel.from_mission(m)
    jam = ch.jammer_positions([j.prior for j in m.jammers if j.prior is not None])
    state = VehicleState.at_rest(m.start)
    for q in (2e4, 2e5):
        ip = build_initial_path(m, ch, state, jam, [q])
        assert ip.dwell[0].sum() >= math.ceil(q / (ch.min_rate_bps * ip.slot_s))
        _check_common(m, ch, jam, ip, state)


@pytest.mark.parametrize("name", ["multi-sensor", "paper-dynamic-jamming"])
def test_random_states_and_jammers_never_crash_and_keep_invariants(name: str) -> None:
    m, ch, jam0 = _setup(name)
    rng = np.random.default_rng(99)
    box = m.box()
    done = 0
    while done < 15:
        p = np.array([rng.uniform(*box.x_m), rng.uniform(*box.y_m), rng.uniform(20.0, 40.0)])
        if not all(m.is_safe(p, ob) for ob in m.obstacles):
            continue
        v = rng.normal(0.0, 6.0, 3)
        v[2] = 0.0
        state = VehicleState(t_s=float(done), p=p, v=v, a=np.zeros(3))
        jam = jam0.copy()
        jam[:, :2] += rng.uniform(-100.0, 100.0, (jam.shape[0], 2))
        radius = rng.uniform(0.0, 20.0, jam.shape[0])
        bits = rng.uniform(-1e4, 2e5, len(m.sensors))
        ip = build_initial_path(m, ch, state, jam, bits, jammer_radius_m=radius)
        _check_common(m, ch, jam, ip, state)
        for k in range(len(m.sensors)):
            served = k in ip.order
            assert served == (bits[k] > 0 and isinstance(ip.corridors[k], Corridor))
            if served:
                assert ip.dwell[k].sum() >= math.ceil(bits[k] / (ch.min_rate_bps * ip.slot_s))
        done += 1
