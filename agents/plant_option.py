"""The ``--plant`` option of the command lines: which plant integrates the arm.

One rule for every command: ``--plant pybullet`` (the reference plant) or ``--plant servo`` (the
servo model without the engine, several times faster — the measured ratio is in docs/results.md;
``surftrack_env.sim.servo``) becomes the env kwarg
``plant``. Each command states its own default: evaluations report on the reference plant
(``pybullet``), training and the searches run on ``servo`` (docs/physics.md, "The servo plant",
measures that both give the same cell).
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from typing import Any

from surftrack_env.common.config_text import ConfigValueError
from surftrack_env.sim.cell import PLANTS

__all__ = ["PLANTS", "add_plant_argument", "with_plant"]


def add_plant_argument(group: argparse._ActionsContainer, default: str) -> None:
    """Add ``--plant {pybullet,servo}`` with `default` to a parser or argument group."""
    group.add_argument(
        "--plant",
        choices=PLANTS,
        default=default,
        help=f"what integrates the arm: pybullet (the reference) or servo (the same servo "
        f"without the engine, faster: docs/results.md; as-printed cell only); default {default}",
    )


def with_plant(env_kwargs: Mapping[str, Any], plant: str | None) -> dict[str, Any]:
    """`env_kwargs` with ``plant`` set to `plant` (None: unchanged).

    Raises:
        ConfigValueError: `env_kwargs` names another plant, or the servo plant with the ideal
            cell.
    """
    kw = dict(env_kwargs)
    if plant is None:
        return kw
    if plant not in PLANTS:
        raise ConfigValueError(f"--plant must be one of {PLANTS}, got {plant!r}")
    given = kw.get("plant")
    if given is not None and given != plant:
        raise ConfigValueError(
            f"--env-kwargs plant:{given} contradicts --plant {plant}; give the plant once"
        )
    if plant == "servo" and kw.get("realism", "as_printed") != "as_printed":
        raise ConfigValueError(
            "--plant servo needs the as-printed cell (the ideal cell's contact is PyBullet's own);"
            " use --plant pybullet with realism:ideal"
        )
    kw["plant"] = plant
    return kw
