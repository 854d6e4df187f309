"""``SurfTrack-v0``'s reward and safety termination: their settings, declared and validated once
(:class:`RewardConfig`, the project's one validation mechanism, :mod:`.common.limits`), and the
reward terms of one episode's decisions (:class:`EpisodeReward`).

The terms are those of the env's manual (:mod:`surftrack_env.env`, "Rewards" and "Episode End"):
per decision, the force cost c = min(mean(((F_n − F_d)/(0.02 F_d))²), cap) of the interval's
measured normal force (a 2 % RMS error gives c = 1), charged as c (``"squared"``), ln max(c,
10⁻³) (``"log"``) or the change of ln(S₀ + S) with S the episode's cost sum (``"log_total"``);
the action-change penalty; and on a safety termination the fixed penalty plus the largest force
cost of every decision left. The env owns the cell and the control loop; this module only
prices what the loop measured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .common.limits import Choice, Interval, Limit, LimitedConfig
from .setpoint import FORCE_STOP_FACTOR

__all__ = [
    "FORCE_COSTS",
    "LOG_COST_FLOOR",
    "LOG_TOTAL_PRIOR",
    "RMS_UNIT_FRACTION",
    "EpisodeReward",
    "RewardConfig",
]

#: Force costs of the reward (:mod:`surftrack_env.env`, Rewards).
FORCE_COSTS = ("squared", "log", "log_total")
#: The force cost's unit: an RMS force error of this fraction of F_d costs 1 per decision.
RMS_UNIT_FRACTION = 0.02
#: ``force_cost="log"``: the cost is floored here (a 0.06 % RMS force error, below the sensor's
#: noise), so a decision of a perfectly steady force stays finite.
LOG_COST_FLOOR = 1e-3
#: ``force_cost="log_total"``: S₀, the cost sum an episode starts from — four decisions at a 2 %
#: RMS force error (an assumption: a few decisions' worth, so that the first decisions' rewards
#: stay bounded, at most ln(1 + cap/S₀), and the return still tracks the episode's variance).
LOG_TOTAL_PRIOR = 4.0


@dataclass(frozen=True, slots=True)
class RewardConfig(LimitedConfig, coerce=True):
    """The reward's weights and the safety termination's limits (the env's keywords of the same
    names; a value outside its range raises :class:`ValueError` naming it, which the env
    reports as its :class:`~surftrack_env.env.EnvError`).

    Attributes:
        force_limit_factor: terminate when the measured force exceeds this × F_d (default: the
            force stop's factor of every command, :data:`surftrack_env.setpoint.FORCE_STOP_FACTOR`).
        contact_loss_s: terminate when the true contact is lost this long [s].
        smooth_weight: weight of the action-change penalty −w‖a − a_prev‖².
        termination_penalty: fixed part of the reward subtracted on a safety termination.
        force_cost: ``"squared"``, ``"log"`` or ``"log_total"`` (module docstring).
        force_cost_cap: largest force cost of one decision (also charged per decision left on a
            safety termination); 100 is a 20 % RMS error.
    """

    LIMITS: ClassVar[dict[str, Limit]] = {
        "force_limit_factor": (1.2, 10.0),
        "contact_loss_s": (0.01, 10.0),
        "smooth_weight": (0.0, 100.0),
        "termination_penalty": (0.0, 1e6),
        "force_cost": Choice(FORCE_COSTS),
        "force_cost_cap": Interval(1.0, 1e6),
    }

    force_limit_factor: float = FORCE_STOP_FACTOR
    contact_loss_s: float = 0.3
    smooth_weight: float = 0.05
    termination_penalty: float = 200.0
    force_cost: str = "squared"
    force_cost_cap: float = 100.0


class EpisodeReward:
    """The reward terms of one episode's decisions under `config`; it holds the episode's cost
    sum S (S₀ = :data:`LOG_TOTAL_PRIOR` plus the force cost of every decision so far), which
    ``"log_total"`` charges against. Call :meth:`reset` when an episode starts."""

    def __init__(self, config: RewardConfig) -> None:
        self.config = config
        self.cost_sum = LOG_TOTAL_PRIOR

    def reset(self) -> None:
        """A new episode: the cost sum back to S₀."""
        self.cost_sum = LOG_TOTAL_PRIOR

    def _charge(self, c: float, decisions: float = 1.0) -> float:
        """The cost of `decisions` decisions of force cost `c` each, after the episode's
        decisions so far."""
        kind = self.config.force_cost
        if kind == "squared":
            return decisions * c
        if kind == "log":
            return decisions * math.log(max(c, LOG_COST_FLOOR))
        return math.log1p(decisions * c / self.cost_sum)  # log_total: ln(S_new / S)

    def force(self, mean_sq_error_n2: float, force_d_n: float) -> float:
        """The force term of a decision whose interval had mean squared force error
        `mean_sq_error_n2` [N²] at set-point `force_d_n` [N]; adds its cost to the sum."""
        unit_n = RMS_UNIT_FRACTION * force_d_n
        c = min(mean_sq_error_n2 / unit_n**2, self.config.force_cost_cap)
        reward = -self._charge(c)
        self.cost_sum += c
        return reward

    def smooth(self, action_change: np.ndarray) -> float:
        """The action-change term −w‖Δa‖² of a decision (Δa in the action's [−1, 1] units)."""
        da = np.asarray(action_change, dtype=float)
        return -self.config.smooth_weight * float(da @ da)

    def termination(self, decisions_left: float) -> float:
        """The term of a safety termination with `decisions_left` decisions to the profile's
        end: the fixed penalty plus every decision left at the cap, so that ending early is never
        cheaper than finishing at the worst force cost."""
        cfg = self.config
        return -(cfg.termination_penalty + self._charge(cfg.force_cost_cap, decisions_left))
