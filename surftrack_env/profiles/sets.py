"""The committed held-out and validation sets under ``assets/profiles/<set>/``: loading with
checksum verification, regeneration (:func:`write_sets`), and :func:`get_profile` (built-ins, set
members and CSV paths by spec). Their seeds and manifests are :mod:`.reserved`'s (re-exported
here).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
from pathlib import Path
from typing import Literal

from ..common.files import atomic_write_text
from .builder import _BUILTINS, _builtin, builtin_names
from .generator import GeneratorConfig, ProfileGenerator
from .geometry import Profile, ProfileError
from .reserved import (
    _MANIFEST_FORMAT,
    _SET_FAMILY,
    _SET_SEEDS,
    HELDOUT_SEEDS,
    HELDOUT_WAVE_SEEDS,
    VALIDATION_SEEDS,
    _read_manifest,
    _set_dir,
    set_names,
)

logger = logging.getLogger(__name__)


def get_profile(spec: str) -> Profile:
    """A profile by spec: "exp1", "exp2", "heldout:<i>", "validation:<i>", "heldout_wave:<i>"
    or a CSV path.

    Built-ins and sets are cached; profiles are immutable, so sharing them is safe.

    Raises:
        ProfileError: for an unknown spec (listing the valid names) or a bad file/index.
    """
    s = str(spec).strip()
    if s in _BUILTINS:
        return _builtin(s)
    kind, sep, idx = s.partition(":")
    if sep and kind in _SET_SEEDS:
        profiles = _load_set_cached(kind)
        try:
            i = int(idx)
        except ValueError:
            i = None
        if i is None or not 0 <= i < len(profiles):
            raise ProfileError(
                f"profile spec {spec!r}: index must be an integer 0..{len(profiles) - 1}"
            )
        return profiles[i]
    p = Path(s)
    if p.suffix.lower() == ".csv" or p.exists():
        return Profile.from_csv(p)
    raise ProfileError(
        f"unknown profile {spec!r}; valid: {', '.join(builtin_names())}, "
        f"heldout:0..{len(HELDOUT_SEEDS) - 1}, validation:0..{len(VALIDATION_SEEDS) - 1}, "
        f"heldout_wave:0..{len(HELDOUT_WAVE_SEEDS) - 1}, or a path to a .csv file"
    )


def load_profile_set(name: Literal["heldout", "validation", "heldout_wave"]) -> list[Profile]:
    """Load a committed profile set, verifying each profile's sha256 against the manifest.

    Raises:
        ProfileError: unknown set name, missing manifest/file, or a checksum mismatch.
    """
    return list(_load_set_cached(name))


@functools.cache
def _load_set_cached(name: str) -> tuple[Profile, ...]:
    if name not in _SET_SEEDS:
        raise ProfileError(f"unknown profile set {name!r}; valid: {', '.join(_SET_SEEDS)}")
    folder = _set_dir(name)
    manifest = _read_manifest(folder)
    out = []
    for e in manifest["profiles"]:
        prof = Profile.from_csv(folder / e["file"], name=e["name"])
        if prof.sha256 != e["sha256"]:
            raise ProfileError(
                f"{folder / e['file']}: sha256 {prof.sha256} does not match the manifest "
                f"({e['sha256']}); the file was modified — restore it from git or rerun "
                "'python -m surftrack_env.profiles --write-sets'"
            )
        out.append(prof)
    return tuple(out)


def write_sets(
    root: Path | None = None,
    config: GeneratorConfig | None = None,
    sets: tuple[str, ...] | None = None,
) -> list[Path]:
    """Generate and write the committed sets (CSV + sidecar + manifest.json).

    Args:
        root: folder holding one sub-folder per set (default ``assets/profiles``).
        config: generator bounds (default :class:`GeneratorConfig`).
        sets: the sets to write (default all, :func:`set_names`); the files of a set are
            byte-identical whenever the generator reproduces it.

    Returns the manifest paths. Each file is written atomically; the manifest last.

    Raises:
        ProfileError: an unknown set name.
    """
    gen = ProfileGenerator(config)
    written = []
    for set_name in sets if sets is not None else set_names():
        if set_name not in _SET_SEEDS:
            raise ProfileError(f"unknown profile set {set_name!r}; valid: {', '.join(_SET_SEEDS)}")
        seeds = _SET_SEEDS[set_name]
        family = _SET_FAMILY.get(set_name, "segments")
        folder = (root / set_name) if root is not None else _set_dir(set_name)
        entries = []
        for i, seed in enumerate(seeds):
            pname = f"{set_name}_{i:02d}"
            # each profile of a set is one fixed printed part: its part seed is the set seed
            prof = dataclasses.replace(
                gen.generate(seed, name=pname, family=family), part_seed=seed
            )
            prof.to_csv(folder / f"{pname}.csv")
            entries.append(
                {
                    "name": pname,
                    "seed": seed,
                    "part_seed": prof.part_seed,
                    "file": f"{pname}.csv",
                    "sha256": prof.sha256,
                    "layer_height_mm": prof.layer_height_mm,
                    "length_mm": prof.length_mm,
                }
            )
        manifest = {
            "format": _MANIFEST_FORMAT,
            "set": set_name,
            "seeds": [seeds.start, seeds.stop],
            # the family only where it is not the segments family (older manifests stay as they are)
            **({"family": family} if family != "segments" else {}),
            "generator_config": gen.config.to_dict(),
            "sha256_note": "Profile.sha256: 6-decimal text of x, z, contact, trims, layer height",
            "profiles": entries,
        }
        mpath = folder / "manifest.json"
        atomic_write_text(mpath, json.dumps(manifest, indent=2) + "\n")
        written.append(mpath)
        logger.info("wrote %d profiles to %s", len(entries), folder)
    _load_set_cached.cache_clear()
    return written
