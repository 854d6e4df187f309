"""The paper's two experiments: what it says differed between them, in one place.

The paper gives F_d and the gains of each experiment (Tables 1 and 4) and says of the cell only that
exp. II's part was rougher, with printing layer sections, and that "in exp. I the overall stiffness
of sensor and tool was lower". The as-printed cell's one calibrated unknown per experiment is the
series stiffness that remains besides the sensor's datasheet compliance (tool mount, printed part,
fixture); its values come from ``python benchmarks/calibration.py`` (docs/physics.md). exp. II's is
twice exp. I's, as its K_p is half of exp. I's: the paper kept the loop gain K_p·k about equal.
No simulator import: the controller, the env and the real driver read it.
"""

from __future__ import annotations

from dataclasses import dataclass

from .controller import ControllerGains

__all__ = ["EXPERIMENTS", "Experiment", "experiment"]


@dataclass(frozen=True)
class Experiment:
    """One of the paper's experiments.

    Attributes:
        name: ``"exp1"`` or ``"exp2"``.
        force_d_n: desired normal force F_d [N].
        gains: the paper's gains (ε = 0; the paper varied ε).
        series_stiffness_n_mm: as-printed cell: stiffness in series with the sensor's compliance
            along the contact normal [N/mm] (calibrated).
    """

    name: str
    force_d_n: float
    gains: ControllerGains
    series_stiffness_n_mm: float


EXPERIMENTS: dict[str, Experiment] = {
    "exp1": Experiment("exp1", 15.0, ControllerGains.paper_exp1(), 19.0),
    "exp2": Experiment("exp2", 6.0, ControllerGains.paper_exp2(), 39.0),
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
