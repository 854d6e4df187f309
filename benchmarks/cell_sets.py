"""How many drawn cells of a set are paper-consistent (issue 32, item 1).

Draws N cells of ``--cell-set`` (default the plausible set, surftrack_env/cells.py) with the
evaluation's seed and runs the paper's five runs (exp. I at ε 0 and 0.12, exp. II at ε 0, 0.15 and
0.5, its gains) on each, servo plant, one seed (``agents.evaluation.cells.paper_consistent``);
prints each cell, the first run that stopped on it, and the count::

    python benchmarks/cell_sets.py --n 16
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agents.evaluation.cells import paper_consistent  # noqa: E402
from surftrack_env.cells import CELL_DRAW_SEED, cell_set  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    """Print the cells and the count; 0."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=16, help="cells drawn")
    p.add_argument("--cell-set", default="plausible", help="plausible or training_v1")
    p.add_argument("--cell-seed", type=int, default=CELL_DRAW_SEED, help="seed of the draw")
    p.add_argument("--plant", default="servo", help="servo or pybullet")
    p.add_argument("--json", default=None, help="write the result here")
    a = p.parse_args(argv)
    t0 = time.perf_counter()
    cells = cell_set(a.cell_set).draw(a.n, a.cell_seed)
    chk = paper_consistent(cells, plant=a.plant)
    kept = {c.label for c in chk.kept}
    for c in cells:
        d = c.to_dict()
        vals = ", ".join(
            f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
            for k, v in d.items()
            if k not in ("index", "tag") and v is not None
        )
        why = "consistent" if c.label in kept else f"stops: {chk.stops[c.label][0]}"
        print(f"{c.label:7} {why:22} {vals}")
    print(
        f"{len(chk.kept)} of {len(cells)} {a.cell_set} cells (seed {a.cell_seed}) are "
        f"paper-consistent ({a.plant} plant, episode seed {chk.seed}; "
        f"{time.perf_counter() - t0:.0f} s)"
    )
    if a.json:
        Path(a.json).write_text(
            json.dumps(
                {
                    "cells": [c.to_dict() for c in cells],
                    "kept": sorted(kept),
                    "stops": chk.stops,
                },
                indent=1,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
