"""What one plan needs besides the vehicle state: the mission, the jammers in use and the channel.

:func:`context_for` makes a :class:`PlanContext` from jammer estimates (the
receding-horizon replanner) or from the mission's own jammers at a time (the
offline plan, :func:`jammers_at_start`: the truth of ``mission.sim`` when
present, else ``prior``; a jammer with neither is absent, with a note).
:func:`per_slot_jammers` places every jammer, slot by slot, at its worst
plausible position for a reference path — or, for an oracle plan
(:func:`oracle_context`), at its true position at the slot's time.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from companion.planning.channel import Channel
from companion.planning.types import JammerEstimate
from uavdc.mission import Mission

__all__ = [
    "JammerPath",
    "PlanContext",
    "channel_with_jammers",
    "context_for",
    "jammers_at_start",
    "oracle_context",
    "per_slot_jammers",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class JammerPath:
    """The true jammer trajectories of ``mission.sim``, slot by slot from ``t0_s`` (an oracle's knowledge)."""

    mission: Mission
    t0_s: float
    slot_s: float

    def along(self, n_states: int) -> FloatArray:
        """(n_states, J, 3): every jammer at t0 + n δ, n = 0 .. n_states - 1, at its height."""
        from companion.motion import jammers_xy

        heights = np.array([j.height_m for j in self.mission.jammers], dtype=float)
        out = np.empty((n_states, heights.size, 3))
        for n in range(n_states):
            out[n, :, :2] = jammers_xy(self.mission, self.t0_s + n * self.slot_s)
            out[n, :, 2] = heights
        return out


@dataclass(frozen=True, slots=True)
class PlanContext:
    """What one plan needs besides the state: mission, channel (with the jammers in use)."""

    mission: Mission
    channel: Channel
    jammers_xyh: FloatArray  # (J, 3) present jammers
    jammer_radius_m: FloatArray  # (J,) uncertainty radius per jammer (0 = exact)
    jammer_ids: tuple[str, ...]
    initializer: str = "cfc"  # label in the plan's stats: which initial path the plan starts from
    notes: tuple[str, ...] = ()
    # The oracle's true jammer trajectories (None: the jammers stay where ``jammers_xyh`` puts them).
    jammer_path: JammerPath | None = None


def jammers_at_start(
    mission: Mission, t0_s: float = 0.0
) -> tuple[FloatArray, tuple[str, ...], tuple[str, ...], list[int]]:
    """Jammer (x, y, h) at t0 (truth from ``sim``, else ``prior``), ids, notes, kept indices."""
    from companion.motion import mission_jammers_at

    xy = mission_jammers_at(mission, t0_s)
    rows: list[list[float]] = []
    ids: list[str] = []
    keep: list[int] = []
    notes: list[str] = []
    for i, (jam, pos) in enumerate(zip(mission.jammers, xy, strict=True)):
        if pos is None:
            notes.append(f"jammer {jam.id}: position unknown (no sim motion, no prior); treated as absent")
            continue
        rows.append([float(pos[0]), float(pos[1]), jam.height_m])
        ids.append(jam.id)
        keep.append(i)
    return np.array(rows, dtype=float).reshape(-1, 3), tuple(ids), tuple(notes), keep


def channel_with_jammers(channel: Channel, keep: Sequence[int]) -> Channel:
    """The channel restricted to the jammers ``keep`` (their powers and heights)."""
    idx = np.asarray(list(keep), dtype=int)
    return replace(channel, jammer_power_w=channel.jammer_power_w[idx], jammer_height_m=channel.jammer_height_m[idx])


def context_for(
    mission: Mission,
    jammers: list[JammerEstimate] | None,
    *,
    t0_s: float = 0.0,
    initializer: str = "cfc",
    channel: Channel | None = None,
) -> PlanContext:
    """The jammers in use (estimates, or the mission's at t0) and the channel restricted to them."""
    base = channel or Channel.from_mission(mission)
    if jammers is None:
        xyh, ids, notes, keep = jammers_at_start(mission, t0_s)
        radius = np.zeros(len(keep))
    else:
        keep = [j.index for j in jammers if 0 <= j.index < len(mission.jammers)]
        est = [j for j in jammers if 0 <= j.index < len(mission.jammers)]
        xyh = np.array([[*j.position[:2], mission.jammers[j.index].height_m] for j in est], dtype=float).reshape(-1, 3)
        ids = tuple(mission.jammers[j.index].id for j in est)
        radius = np.array([j.radius_m for j in est], dtype=float)
        missing = sorted(set(range(len(mission.jammers))) - set(keep))
        notes = tuple(f"jammer {mission.jammers[i].id}: no estimate; treated as absent" for i in missing)
    return PlanContext(
        mission=mission,
        channel=channel_with_jammers(base, keep),
        jammers_xyh=xyh,
        jammer_radius_m=radius,
        jammer_ids=ids,
        initializer=initializer,
        notes=notes,
    )


def oracle_context(mission: Mission, *, t0_s: float = 0.0, initializer: str = "cfc") -> PlanContext:
    """The context of an oracle plan: every jammer on its true trajectory of ``mission.sim``.

    Raises UsageError when the mission has no ``sim`` block or a jammer has no motion in it
    (there is no truth to plan with).
    """
    from uavdc.errors import UsageError

    if mission.sim is None:
        raise UsageError(f"mission {mission.name!r} has no sim block: an oracle plan needs the true jammer motion")
    missing = [j.id for j in mission.jammers if j.id not in mission.sim.jammer_motion]
    if missing:
        raise UsageError(f"mission {mission.name!r}: sim.jammer_motion has no motion for {', '.join(missing)}")
    ctx = context_for(mission, None, t0_s=t0_s, initializer=initializer)
    return replace(ctx, jammer_path=JammerPath(mission, t0_s, mission.planner.slot_s))


def per_slot_jammers(ctx: PlanContext, ref: FloatArray) -> FloatArray:
    """(N+1, J, 3): each jammer moved by its uncertainty radius towards the reference path ``ref`` (worst case).

    The rate (11) a slot of ``ref`` gets is lowest with each jammer at the point of
    its uncertainty disc closest to that slot; a jammer stops 1 m short of the
    path (the far-field model (4) diverges at d -> 0). Exact jammers stay put.
    With a :class:`JammerPath` (an oracle plan from ``t0_s``), slot n of ``ref``
    has every jammer at its true position at t0 + n δ.
    """
    if ctx.jammer_path is not None:
        return ctx.jammer_path.along(ref.shape[0])
    jam = ctx.jammers_xyh
    n1 = ref.shape[0]
    out = np.broadcast_to(jam[None], (n1, jam.shape[0], 3)).copy()
    if jam.shape[0] == 0 or not np.any(ctx.jammer_radius_m > 0):
        return out
    gap = ref[:, None, :2] - jam[None, :, :2]
    dist = np.linalg.norm(gap, axis=2, keepdims=True)
    step = np.minimum(ctx.jammer_radius_m[None, :, None], np.maximum(dist - 1.0, 0.0))
    out[:, :, :2] += np.where(dist > 1e-9, gap / np.maximum(dist, 1e-9), 0.0) * step
    return out
