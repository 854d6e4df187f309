"""The paper's two experiments as the project runs them: what the paper published
(:mod:`surftrack_env.paper`: F_d, the gains, ε, the tables) and what the project calibrated where
the paper is silent.

The paper says of the cell only that exp. II's part was rougher, with printing layer sections, and
that "in exp. I the overall stiffness of sensor and tool was lower". The as-printed cell's one
calibrated unknown per experiment is the series stiffness that remains besides the sensor's
datasheet compliance (tool mount, printed part, fixture); its values come from
``python benchmarks/calibration.py`` (docs/physics.md). exp. II's is twice exp. I's, as its K_p is
half of exp. I's: the paper kept the loop gain K_p·k about equal.
No simulator import: the controller, the env and the real driver read it.
"""

from __future__ import annotations

from dataclasses import dataclass

from .controller import ControllerGains
from .paper import PAPER_EXPERIMENTS, PaperExperiment

__all__ = ["EXPERIMENTS", "Experiment", "experiment", "settings_for"]


@dataclass(frozen=True)
class Experiment:
    """One of the paper's experiments as the project runs it: what the paper published of it and
    the stiffness the project calibrated.

    Attributes:
        paper: what the paper published (:class:`~surftrack_env.paper.PaperExperiment`).
        series_stiffness_n_mm: as-printed cell: stiffness in series with the sensor's compliance
            along the contact normal [N/mm] (calibrated).
    """

    paper: PaperExperiment
    series_stiffness_n_mm: float

    @property
    def name(self) -> str:
        """``"exp1"`` or ``"exp2"``."""
        return self.paper.name

    @property
    def force_d_n(self) -> float:
        """Desired normal force F_d [N]."""
        return self.paper.force_d_n

    @property
    def gains(self) -> ControllerGains:
        """The paper's gains at ε = 0 (the paper varied ε)."""
        return ControllerGains.paper(self.paper.name)

    @property
    def eps_paper(self) -> float:
        """The ε the paper proposes for it."""
        return self.paper.eps_paper


EXPERIMENTS: dict[str, Experiment] = {
    "exp1": Experiment(PAPER_EXPERIMENTS["exp1"], series_stiffness_n_mm=19.0),
    "exp2": Experiment(PAPER_EXPERIMENTS["exp2"], series_stiffness_n_mm=39.0),
}


def experiment(name: str) -> Experiment:
    """The experiment called `name` (``"exp1"`` or ``"exp2"``); ValueError otherwise."""
    try:
        return EXPERIMENTS[name]
    except KeyError:
        raise ValueError(f"experiment must be one of {sorted(EXPERIMENTS)}, got {name!r}") from None


def settings_for(settings: str, profile_name: str) -> str:
    """The paper's settings a part runs with: ``settings`` itself, or for ``"auto"`` exp2's on
    the profile named "exp2" and exp1's on every other (the env, the evaluation and the driver
    all decide it here)."""
    if settings != "auto":
        return settings
    return "exp2" if profile_name == "exp2" else "exp1"
