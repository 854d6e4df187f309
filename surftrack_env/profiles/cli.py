"""``python -m surftrack_env.profiles --write-sets | --verify | --show SPEC``."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
from collections.abc import Iterable

import numpy as np

from ..common.cli import command_parser, configure_logging_from
from .sets import _SET_SEEDS, get_profile, load_profile_set, write_sets

logger = logging.getLogger(__name__)


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    ap = command_parser(
        "python -m surftrack_env.profiles",
        "CAD profiles: regenerate or verify the committed sets, or show one profile",
    )
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--write-sets", action="store_true", help="regenerate the committed sets")
    g.add_argument("--verify", action="store_true", help="check the committed sets' checksums")
    g.add_argument("--show", metavar="SPEC", help="print a summary of a profile")
    return ap


def main(argv: Iterable[str] | None = None) -> int:
    """CLI: ``python -m surftrack_env.profiles --write-sets | --verify | --show SPEC``."""
    args = build_parser().parse_args(list(argv) if argv is not None else None)
    configure_logging_from(args, timestamps=False)
    if args.write_sets:
        for p in write_sets():
            logger.info("manifest %s", p)
        return 0
    if args.verify:
        for set_name in _SET_SEEDS:
            profs = load_profile_set(set_name)
            n_layer = sum(p.layer_height_mm > 0 for p in profs)
            logger.info("%s: %d profiles OK (%d layered)", set_name, len(profs), n_layer)
        return 0
    p = get_profile(args.show)
    info = {
        "repr": repr(p),
        "sha256": p.sha256,
        "z_range_mm": [float(p.z_mm.min()), float(p.z_mm.max())],
        "phi_range_deg": [
            float(np.degrees(p.phi_nodes_rad).min()),
            float(np.degrees(p.phi_nodes_rad).max()),
        ],
        "regions": [dataclasses.astuple(r) for r in p.regions],
        "trim_windows_mm": p.trim_windows_mm,
        "description": p.description,
    }
    print(json.dumps(info, indent=2))  # CLI output
    return 0
