"""The committed profile sets' identity: their seeds, families and manifests, and the checksums
a training draw must avoid.

Below both the generator (which never draws a reserved seed or checksum) and :mod:`.sets` (which
loads and regenerates the sets), so neither has to import the other.
"""

from __future__ import annotations

import json
import logging
from importlib.resources import files
from pathlib import Path
from typing import Any

from .base import ProfileError

logger = logging.getLogger(__name__)

__all__ = [
    "HELDOUT_SEEDS",
    "HELDOUT_SETS",
    "HELDOUT_WAVE_SEEDS",
    "VALIDATION_SEEDS",
    "committed_checksums",
    "reserved_seeds",
    "set_names",
]


#: Seeds whose profiles form the committed held-out test set; never drawn for training.
HELDOUT_SEEDS = range(1_000_000, 1_000_024)
#: Seeds whose profiles form the committed validation set; never drawn for training.
VALIDATION_SEEDS = range(2_000_000, 2_000_012)
#: Seeds of the held-out *family* set ``heldout_wave``: wave profiles (a family training never
#: draws, :data:`~.freeform.HELDOUT_FAMILIES`); never drawn for training either.
HELDOUT_WAVE_SEEDS = range(3_000_000, 3_000_008)

_SET_SEEDS: dict[str, range] = {
    "heldout": HELDOUT_SEEDS,
    "validation": VALIDATION_SEEDS,
    "heldout_wave": HELDOUT_WAVE_SEEDS,
}
#: The generator family of each set (the segments family unless named here).
_SET_FAMILY: dict[str, str] = {"heldout_wave": "wave"}
#: Sets that only the final evaluation may use (never training, never model selection).
HELDOUT_SETS: tuple[str, ...] = ("heldout", "heldout_wave")
_MANIFEST_FORMAT = "surftrack-profile-set/1"


def set_names() -> tuple[str, ...]:
    """Names of the committed profile sets."""
    return tuple(_SET_SEEDS)


def reserved_seeds() -> tuple[range, ...]:
    """The generator seeds of every committed set (training never draws them)."""
    return tuple(_SET_SEEDS.values())


def _set_dir(set_name: str) -> Path:
    return Path(str(files("assets").joinpath("profiles", set_name)))


def _read_manifest(folder: Path) -> dict[str, Any]:
    path = folder / "manifest.json"
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ProfileError(
            f"{path} not found; run 'python -m surftrack_env.profiles --write-sets'"
        ) from None
    except (OSError, json.JSONDecodeError) as exc:
        raise ProfileError(f"{path}: cannot read manifest ({exc})") from None
    if (
        not isinstance(manifest, dict)
        or manifest.get("format") != _MANIFEST_FORMAT
        or not isinstance(manifest.get("profiles"), list)
    ):
        raise ProfileError(f"{path}: not a {_MANIFEST_FORMAT} manifest")
    for e in manifest["profiles"]:
        if not (isinstance(e, dict) and {"name", "seed", "file", "sha256"} <= set(e)):
            raise ProfileError(f"{path}: entry {e!r} needs keys name, seed, file, sha256")
    return manifest


def committed_checksums() -> frozenset[str]:
    """sha256 of every profile in the committed sets' manifests (a missing set is logged and
    skipped), the checksums a training draw must avoid."""
    shas: set[str] = set()
    for set_name in _SET_SEEDS:
        try:
            manifest = _read_manifest(_set_dir(set_name))
        except ProfileError as exc:
            logger.warning("reserved set %s unavailable (%s)", set_name, exc)
            continue
        shas.update(e["sha256"] for e in manifest["profiles"])
    return frozenset(shas)
