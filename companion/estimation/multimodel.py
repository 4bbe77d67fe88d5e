"""Two hypotheses of one jammer side by side: a static and a moving EKF (a multiple-model bank).

Bearings alone hardly tell a static emitter from one moving at constant velocity
unless the vehicle manoeuvres, so a single moving-model EKF leaves a static jammer
tens of metres off. The bank runs both models on every measurement and weighs
them by their likelihoods N(ν_j; 0, S_j); the output is the moment-matched mixture.

Unlike an IMM (Blom & Bar-Shalom), the models do not mix at every step: with
bearings only, the moving model is briefly favoured whenever the estimate is
still converging, and IMM mixing then drags the static model along with it.
Instead each model runs on its own; the log-odds between them is clipped to
±``log_odds_max`` (so the bank can switch within a few updates when the jammer
starts or stops), and a model whose own innovations have been outside the gate
``reseed_after_n`` times in a row (the static model of a jammer that started
moving) is re-seeded from the other one. So is a model that has lost all weight
while the other is confident (position 1-sigma within ``reseed_sigma_m``).

A measurement is gated (an outlier) when it fits *neither* model; one that fits
only one model updates only that one.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from companion.estimation.ekf import BearingEkf, Innovation
from companion.estimation.turn import TurnEkf

__all__ = ["MultiModelFilter", "Outcome"]

FloatArray = NDArray[np.float64]
Outcome = Literal["accepted", "gated", "degenerate"]


class MultiModelFilter:
    """Static (index 0), moving (1) and, optionally, turning (2) hypotheses of one jammer; mutated in place.

    The moving hypotheses share the prior weight ``1 - static_prob``. With a ``turn``
    model (:class:`~companion.estimation.turn.TurnEkf`) a circling jammer is explained
    without process noise; :meth:`combined` mixes the models' (x, y, vx, vy) parts.
    """

    __slots__ = ("_misfit", "_reseed_speed_var", "log_w", "models", "mu", "t_s")

    def __init__(self, x: FloatArray, p: FloatArray, t_s: float, *, static_prob: float, speed_max_mps: float,
                 turn: TurnEkf | None = None, bias_sigma_db: float = 3.0,
                 bias_walk_db2ps: float = 0.0, velocity_tau_s: float = math.inf) -> None:  # fmt: skip
        models: list[BearingEkf] = [
            BearingEkf(x, p, t_s, static=static, bias_sigma_db=bias_sigma_db, bias_walk_db2ps=bias_walk_db2ps,
                       velocity_tau_s=velocity_tau_s)
            for static in (True, False)
        ]
        if turn is not None:
            turn.t_s = float(t_s)
            turn.reset(x, p)
            models.append(turn)
        self.models = tuple(models)
        n_moving = len(models) - 1
        self.mu = np.array([static_prob] + [(1.0 - static_prob) / n_moving] * n_moving)
        self.log_w = np.log(self.mu)
        self.t_s = float(t_s)
        # A moving model restarted from a static one: it may be starting to move at any speed.
        self._reseed_speed_var = (0.5 * speed_max_mps) ** 2
        self._misfit = [0] * len(models)  # consecutive measurements outside each model's own gate

    def predict_to(self, t_s: float, q: float, q_static: float) -> None:
        for m in self.models:
            m.predict_to(t_s, q, q_static)
        self.t_s = max(self.t_s, t_s)

    def update(
        self, innovation_at: Callable[[FloatArray], Innovation | None], gate_nis: float, log_odds_max: float,
        reseed_after_n: int, reseed_sigma_m: float, outlier_density: float = 0.0,
    ) -> Outcome:  # fmt: skip
        """Fuse one scalar measurement, linearised per model by ``innovation_at(x)``.

        ``outlier_density`` λ > 0 (per unit of the measurement; for bearings the outlier
        probability over 2π) says a measurement inside the gate may still be an outlier:
        each model weighs it by β = N(ν; 0, S) / (N(ν; 0, S) + λ) (the probabilistic data
        association of one measurement), and the models' likelihoods are N + λ.
        """
        innovations = [innovation_at(m.x) for m in self.models]
        if any(inn is None for inn in innovations):
            return "degenerate"
        inns = [inn for inn in innovations if inn is not None]
        stats = [m.nis(inn) for m, inn in zip(self.models, inns, strict=True)]
        if not min(nis for nis, _ in stats) <= gate_nis:
            return "gated"
        # Robust likelihood: a bearing outside one model's gate counts as no worse than the
        # gate (outliers exist), and is not fused into that model.
        dens = [math.exp(-0.5 * min(nis, gate_nis)) / math.sqrt(2.0 * math.pi * s) for nis, s in stats]
        log_like = np.array([math.log(d + outlier_density) for d in dens])
        for j, (m, inn) in enumerate(zip(self.models, inns, strict=True)):
            if stats[j][0] <= gate_nis:
                m.apply(inn, dens[j] / (dens[j] + outlier_density))
                self._misfit[j] = 0
            else:
                self._misfit[j] += 1
        # Log-weights relative to the best, clipped: no model falls further than e^-log_odds_max
        # behind, so the bank can switch within a few updates when the jammer starts or stops.
        lw = self.log_w + log_like
        lw = np.maximum(lw - lw.max(), -log_odds_max)
        self.log_w = lw
        w = np.exp(lw)
        self.mu = w / w.sum()
        best = int(np.argmax(lw))
        for j in range(len(self.models)):
            if j != best and self._misfit[j] >= reseed_after_n:
                self._reseed(loser=j, winner=best)
        pos = self.models[best].p[0:2, 0:2]
        if float(np.max(np.linalg.eigvalsh(pos))) <= reseed_sigma_m**2:
            # A confident winner re-seeds the models that have lost all weight, so they stay
            # ready to take over instead of wandering off (they would drag the mixture).
            for lost in np.nonzero(lw <= -log_odds_max)[0].tolist():
                self._reseed(loser=lost, winner=best)
        return "accepted"

    def _reseed(self, loser: int, winner: int) -> None:
        """Restart the losing model from the winner (its position and bias; from a static winner, velocity doubt)."""
        x, p = self.models[winner].kinematic_and_bias()
        if winner == 0 and loser != 0:
            p[2:4, :] = 0.0
            p[:, 2:4] = 0.0
            p[2, 2] = p[3, 3] = self._reseed_speed_var
        self.models[loser].reset(x, p)
        self._misfit[loser] = 0

    def combined(self, dt_s: float = 0.0, q: float = 0.0, q_static: float = 0.0, *,
                 with_bias: bool = False) -> tuple[FloatArray, FloatArray]:  # fmt: skip
        """Moment-matched mean and covariance of (x, y, vx, vy), optionally predicted ``dt_s`` ahead.

        ``with_bias``: of (x, y, vx, vy, b), the power bias and its cross-covariance included.
        """
        preds = [m.predicted(dt_s, q, q_static) if dt_s > 0 else (m.x, m.p) for m in self.models]
        if with_bias:
            idx = [0, 1, 2, 3, -1]
            parts = [(xi[idx], pi[np.ix_(idx, idx)]) for xi, pi in preds]
        else:  # the per-reading path: plain slices
            parts = [(xi[:4], pi[:4, :4]) for xi, pi in preds]
        n = 5 if with_bias else 4
        x = np.zeros(n)
        for mu_i, (xi, _) in zip(self.mu, parts, strict=True):
            x += mu_i * xi
        p = np.zeros((n, n))
        for mu_i, (xi, pi) in zip(self.mu, parts, strict=True):
            d = xi - x
            p += mu_i * (pi + np.outer(d, d))
        return x, 0.5 * (p + p.T)

    def bias(self) -> tuple[float, float]:
        """Moment-matched mean (dB) and variance of the power bias."""
        means = np.array([m.x[-1] for m in self.models])
        var = np.array([m.p[-1, -1] for m in self.models])
        mean = float(self.mu @ means)
        return mean, float(self.mu @ (var + (means - mean) ** 2))

    def observe_bias(self, value_db: float, var_db2: float) -> None:
        """A direct measurement of the power bias, in every model alike (the model weights do not change)."""
        for m in self.models:
            m.observe_bias(value_db, var_db2)

    def is_finite(self) -> bool:
        # one sum per model: NaN and inf propagate into it
        return all(math.isfinite(float(m.x.sum()) + float(m.p.sum())) for m in self.models)

    def limit_speed(self, speed_max_mps: float) -> None:
        for m in self.models[1:]:
            m.limit_speed(speed_max_mps)

    def inflate(self, factor: float, pos_sigma_max_m: float, speed_max_mps: float) -> None:
        for m in self.models:
            m.inflate(factor, pos_sigma_max_m, speed_max_mps)

    def forget_velocity(self, pos_sigma_m: float, speed_max_mps: float, static_prob: float) -> None:
        """After a very long gap: keep the position and the bias, reset the kinematic uncertainty and the modes."""
        x, p = self.combined()
        b, b_var = self.bias()
        pos_var = max(pos_sigma_m * pos_sigma_m, float(np.max(np.linalg.eigvalsh(p[0:2, 0:2]))))
        x0 = np.array([x[0], x[1], 0.0, 0.0, b])
        p0 = np.diag([pos_var, pos_var, speed_max_mps**2, speed_max_mps**2, b_var])
        for m in self.models:
            m.reset(x0, p0)
        n_moving = len(self.models) - 1
        self.mu = np.array([static_prob] + [(1.0 - static_prob) / n_moving] * n_moving)
        self.log_w = np.log(self.mu)

    def set_time(self, t_s: float) -> None:
        self.t_s = float(t_s)
        for m in self.models:
            m.t_s = float(t_s)
