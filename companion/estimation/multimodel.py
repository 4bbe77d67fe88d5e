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

__all__ = ["MultiModelFilter", "Outcome"]

FloatArray = NDArray[np.float64]
Outcome = Literal["accepted", "gated", "degenerate"]


class MultiModelFilter:
    """Static (index 0) and moving (index 1) hypotheses of one jammer; mutated in place."""

    __slots__ = ("_misfit", "_reseed_speed_var", "models", "mu", "t_s")

    def __init__(self, x: FloatArray, p: FloatArray, t_s: float, *, static_prob: float, speed_max_mps: float) -> None:
        self.models = (BearingEkf(x, p, t_s, static=True), BearingEkf(x, p, t_s, static=False))
        self.mu = np.array([static_prob, 1.0 - static_prob])
        self.t_s = float(t_s)
        # A moving model restarted from a static one: it may be starting to move at any speed.
        self._reseed_speed_var = (0.5 * speed_max_mps) ** 2
        self._misfit = [0, 0]  # consecutive measurements outside each model's own gate

    def predict_to(self, t_s: float, q: float, q_static: float) -> None:
        for m in self.models:
            m.predict_to(t_s, q, q_static)
        self.t_s = max(self.t_s, t_s)

    def update(
        self, innovation_at: Callable[[FloatArray], Innovation | None], gate_nis: float, log_odds_max: float,
        reseed_after_n: int, reseed_sigma_m: float,
    ) -> Outcome:  # fmt: skip
        """Fuse one scalar measurement, linearised per model by ``innovation_at(x)``."""
        innovations = [innovation_at(m.x) for m in self.models]
        if any(inn is None for inn in innovations):
            return "degenerate"
        inns = [inn for inn in innovations if inn is not None]
        stats = [m.nis(inn) for m, inn in zip(self.models, inns, strict=True)]
        if not min(nis for nis, _ in stats) <= gate_nis:
            return "gated"
        # Robust likelihood: a bearing outside one model's gate counts as no worse than the
        # gate (outliers exist), and is not fused into that model.
        log_like = [-0.5 * min(nis, gate_nis) - 0.5 * math.log(s) for nis, s in stats]
        for j, (m, inn) in enumerate(zip(self.models, inns, strict=True)):
            if stats[j][0] <= gate_nis:
                m.apply(inn)
                self._misfit[j] = 0
            else:
                self._misfit[j] += 1
        odds = math.log(self.mu[0] / self.mu[1]) + log_like[0] - log_like[1]
        odds = min(max(odds, -log_odds_max), log_odds_max)
        mu0 = 1.0 / (1.0 + math.exp(-odds))
        self.mu = np.array([mu0, 1.0 - mu0])
        for j in (0, 1):
            if self._misfit[j] >= reseed_after_n:
                self._reseed(loser=j)
        if abs(odds) >= log_odds_max:
            # A confident winner re-seeds a model that has lost all weight, so the loser
            # stays ready to take over instead of wandering off (it would drag the mixture).
            winner = 0 if odds > 0 else 1
            pos = self.models[winner].p[0:2, 0:2]
            if float(np.max(np.linalg.eigvalsh(pos))) <= reseed_sigma_m**2:
                self._reseed(loser=1 - winner)
        return "accepted"

    def _reseed(self, loser: int) -> None:
        """Restart the losing model from the winner (its position; the moving model adds velocity doubt)."""
        win = self.models[1 - loser]
        x = win.x.copy()
        p = win.p.copy()
        if loser == 1:
            p[2:4, :] = 0.0
            p[:, 2:4] = 0.0
            p[2, 2] = p[3, 3] = self._reseed_speed_var
        self.models[loser].reset(x, p)
        self._misfit[loser] = 0

    def combined(self, dt_s: float = 0.0, q: float = 0.0, q_static: float = 0.0) -> tuple[FloatArray, FloatArray]:
        """Moment-matched mean and covariance, optionally predicted ``dt_s`` ahead."""
        preds = [m.predicted(dt_s, q, q_static) if dt_s > 0 else (m.x, m.p) for m in self.models]
        x = self.mu[0] * preds[0][0] + self.mu[1] * preds[1][0]
        p = np.zeros((4, 4))
        for mu_i, (xi, pi) in zip(self.mu, preds, strict=True):
            d = xi - x
            p += mu_i * (pi + np.outer(d, d))
        return x, 0.5 * (p + p.T)

    def is_finite(self) -> bool:
        # one sum per model: NaN and inf propagate into it
        return all(math.isfinite(float(m.x.sum()) + float(m.p.sum())) for m in self.models)

    def limit_speed(self, speed_max_mps: float) -> None:
        self.models[1].limit_speed(speed_max_mps)

    def inflate(self, factor: float, pos_sigma_max_m: float, speed_max_mps: float) -> None:
        for m in self.models:
            m.inflate(factor, pos_sigma_max_m, speed_max_mps)

    def forget_velocity(self, pos_sigma_m: float, speed_max_mps: float, static_prob: float) -> None:
        """After a very long gap: keep the position, reset its and the velocity's uncertainty and the modes."""
        x, p = self.combined()
        pos_var = max(pos_sigma_m * pos_sigma_m, float(np.max(np.linalg.eigvalsh(p[0:2, 0:2]))))
        x0 = np.array([x[0], x[1], 0.0, 0.0])
        p0 = np.diag([pos_var, pos_var, speed_max_mps**2, speed_max_mps**2])
        for m in self.models:
            m.reset(x0, p0)
        self.mu = np.array([static_prob, 1.0 - static_prob])

    def set_time(self, t_s: float) -> None:
        self.t_s = float(t_s)
        for m in self.models:
            m.t_s = float(t_s)
