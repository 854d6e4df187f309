"""Profile files: the CSV (header ``x_mm,z_mm``, read and written through :mod:`csv`) and the JSON
sidecar schema (keys, validation, defaults without a sidecar: contact margin, trims, regions from
the curvature sign). Units mm.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
from dataclasses import dataclass
from io import StringIO
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ..common.files import atomic_write_text
from .base import _CSV_HEADER, ProfileError, Region, _fmt


class ProfileRecord(Protocol):
    """What the file forms read of a profile (:class:`~.geometry.Profile` has it; this module
    needs no Profile: geometry builds on it, and builds the Profile of a file read here)."""

    name: str
    description: str
    x_mm: np.ndarray
    z_mm: np.ndarray
    contact_start_mm: float
    contact_end_mm: float
    trim_windows_mm: Any
    regions: Any
    layer_height_mm: float
    part_seed: int | None

    @property
    def sha256(self) -> str:
        """The profile's canonical checksum."""
        ...


@dataclass(frozen=True)
class ProfileFile:
    """A profile CSV and its sidecar as read: the profile's keyword arguments and the checks.

    Attributes:
        name: the profile's name (the caller's, the sidecar's, else the file stem).
        x_mm, z_mm: the samples [mm].
        kwargs: the other keyword arguments of the profile (contact range, trims, regions,
            layer height, part seed, description).
        sidecar: the sidecar's path (named in errors; it need not exist).
        sha256: the sidecar's recorded checksum, None without one.
    """

    name: str
    x_mm: np.ndarray
    z_mm: np.ndarray
    kwargs: dict[str, Any]
    sidecar: Path
    sha256: str | None


logger = logging.getLogger(__name__)

_SIDECAR_FORMAT = "surftrack-profile/1"
_REGION_KAPPA_MIN = 1.0 / 500.0  # |κ| [1/mm] above which a chord counts as curved (R < 0.5 m)
_REGION_MIN_LENGTH_MM = 1.0
_DEFAULT_TRIM_MM = 0.6
_DEFAULT_CONTACT_MARGIN_MM = 2.5


def sidecar_metadata(profile: ProfileRecord) -> dict[str, Any]:
    """The JSON sidecar content of `profile` (the keys of ``_SIDECAR_KEYS``; lengths in mm)."""
    return {
        "format": _SIDECAR_FORMAT,
        "name": profile.name,
        "description": profile.description,
        "contact_start_mm": profile.contact_start_mm,
        "contact_end_mm": profile.contact_end_mm,
        "trim_windows_mm": [[a, b] for a, b in profile.trim_windows_mm],
        "regions": [{"kind": r.kind, "x0_mm": r.x0_mm, "x1_mm": r.x1_mm} for r in profile.regions],
        "layer_height_mm": profile.layer_height_mm,
        **({} if profile.part_seed is None else {"part_seed": profile.part_seed}),
        "sha256": profile.sha256,
    }


def write_profile_csv(profile: ProfileRecord, path: str | os.PathLike[str]) -> None:
    """Write `profile` as CSV (header ``x_mm,z_mm``, 6 decimals, ``\\n`` line ends) and its JSON
    sidecar (same stem, ``.json``), each atomically."""
    path = Path(path)
    buf = StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(_CSV_HEADER.split(","))
    writer.writerows(
        (_fmt(a), _fmt(b))
        for a, b in zip(profile.x_mm.tolist(), profile.z_mm.tolist(), strict=True)
    )
    atomic_write_text(path, buf.getvalue())
    atomic_write_text(
        path.with_suffix(".json"), json.dumps(sidecar_metadata(profile), indent=2) + "\n"
    )


def read_profile_file(path: str | os.PathLike[str], name: str | None = None) -> ProfileFile:
    """Read a profile CSV and its optional sidecar (:meth:`~.geometry.Profile.from_csv` builds
    the profile of it).

    Raises:
        ProfileError: naming the file, the 1-based line and the fix for a malformed CSV, or
            the key for a malformed sidecar.
    """
    path = Path(path)
    x, z = _read_csv(path)
    side = path.with_suffix(".json")
    meta = _read_sidecar(side) if side.exists() else {}
    if not meta:
        logger.info("no sidecar %s: using default contact range, trims and regions", side)
    kw = _profile_kwargs_from_meta(meta, x, z, side)
    prof_name = name if name is not None else meta.get("name", path.stem)
    return ProfileFile(prof_name, x, z, kw, side, meta.get("sha256"))


def _read_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """x and z [mm] of a profile CSV, read with :mod:`csv` (blank and ``#`` lines skipped)."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise ProfileError(f"{path}: profile file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ProfileError(f"{path}: cannot read profile file ({exc})") from None
    lines = text.splitlines()
    reader = csv.reader(lines)
    header: list[str] | None = None
    xs: list[float] = []
    zs: list[float] = []
    line_of: list[int] = []
    try:
        for row in reader:
            no = reader.line_num
            raw = lines[no - 1].strip()
            cells = [c.strip() for c in row]
            if header is None:
                if raw:
                    header = cells
                    _check_header(path, no, raw, header)
                continue
            if not raw or raw.startswith("#"):
                continue
            x, z = _data_row(path, no, raw, cells)
            if xs and x <= xs[-1]:
                what = "duplicates" if x == xs[-1] else "is smaller than"
                raise ProfileError(
                    f"{path}, line {no}: x_mm = {cells[0]} {what} x_mm = {xs[-1]!r} on line "
                    f"{line_of[-1]}; x must be strictly increasing: sort the rows by x and remove "
                    "duplicate x values"
                )
            xs.append(x)
            zs.append(z)
            line_of.append(no)
    except csv.Error as exc:
        raise ProfileError(
            f"{path}, line {reader.line_num}: not valid CSV ({exc}); write plain 'x,z' rows"
        ) from None
    if header is None:
        raise ProfileError(
            f"{path}, line 1: file is empty; write a header line '{_CSV_HEADER}' followed by one "
            "'x,z' row per CAD point (mm)"
        )
    if len(xs) < 2:
        raise ProfileError(
            f"{path}, line {len(lines) if lines else 1}: found {len(xs)} data row(s), need at "
            "least 2 points 'x_mm,z_mm' after the header"
        )
    return np.array(xs), np.array(zs)


def _check_header(path: Path, no: int, raw: str, header: list[str]) -> None:
    if header == _CSV_HEADER.split(","):
        return
    try:
        [float(c) for c in header]
        hint = "the header line is missing: insert it as the first line"
    except ValueError:
        hint = "use exactly two columns named x_mm and z_mm (mm, z up in {P})"
    raise ProfileError(f"{path}, line {no}: header is {raw!r}, expected {_CSV_HEADER!r}; {hint}")


def _data_row(path: Path, no: int, raw: str, cells: list[str]) -> tuple[float, float]:
    if len(cells) != 2:
        raise ProfileError(
            f"{path}, line {no}: expected 2 values 'x_mm,z_mm', found {len(cells)} "
            f"({raw!r}); remove extra columns or fill the missing one"
        )
    vals = []
    for col, cell in zip(("x_mm", "z_mm"), cells, strict=True):
        try:
            v = float(cell)
        except ValueError:
            raise ProfileError(
                f"{path}, line {no}: {col} value {cell!r} is not a number; write a decimal "
                "number in mm (e.g. 12.5)"
            ) from None
        if not math.isfinite(v):
            raise ProfileError(
                f"{path}, line {no}: {col} value {cell!r} is not finite; replace NaN/inf "
                "with a measured value or delete the row"
            )
        vals.append(v)
    return vals[0], vals[1]


_SIDECAR_KEYS = (
    "format",
    "name",
    "description",
    "contact_start_mm",
    "contact_end_mm",
    "trim_windows_mm",
    "regions",
    "layer_height_mm",
    "part_seed",
    "sha256",
)


def _read_sidecar(path: Path) -> dict[str, Any]:
    try:
        meta = json.loads(path.read_text(encoding="utf-8-sig"))
    except json.JSONDecodeError as exc:
        raise ProfileError(
            f"{path}, line {exc.lineno}: sidecar is not valid JSON ({exc.msg}); fix the syntax "
            "or delete the sidecar to use defaults"
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ProfileError(f"{path}: cannot read sidecar ({exc})") from None
    if not isinstance(meta, dict):
        raise ProfileError(f"{path}: sidecar must be a JSON object, got {type(meta).__name__}")
    for key in meta:
        if key not in _SIDECAR_KEYS:
            raise ProfileError(
                f"{path}: unknown sidecar key {key!r}; allowed keys: {', '.join(_SIDECAR_KEYS)}"
            )
    return meta


def _num(meta: dict[str, Any], key: str, path: Path) -> float:
    v = meta[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ProfileError(f"{path}: sidecar key {key!r} must be a finite number (mm), got {v!r}")
    return float(v)


def _profile_kwargs_from_meta(
    meta: dict[str, Any], x: np.ndarray, z: np.ndarray, path: Path
) -> dict[str, Any]:
    kw: dict[str, Any] = {}
    for key in ("name", "description", "format", "sha256"):
        if key in meta and not isinstance(meta[key], str):
            raise ProfileError(f"{path}: sidecar key {key!r} must be a string, got {meta[key]!r}")
    if "format" in meta and meta["format"] != _SIDECAR_FORMAT:
        raise ProfileError(
            f"{path}: sidecar key 'format' is {meta['format']!r}, expected {_SIDECAR_FORMAT!r}"
        )
    length = float(x[-1] - x[0])
    margin = min(_DEFAULT_CONTACT_MARGIN_MM, 0.05 * length)
    cs = _num(meta, "contact_start_mm", path) if "contact_start_mm" in meta else x[0] + margin
    ce = _num(meta, "contact_end_mm", path) if "contact_end_mm" in meta else x[-1] - margin
    if not (x[0] <= cs < ce <= x[-1]):
        if not x[0] <= cs <= x[-1]:
            key = "contact_start_mm"
        elif not x[0] <= ce <= x[-1]:
            key = "contact_end_mm"
        else:
            key = "contact_start_mm' and 'contact_end_mm"
        raise ProfileError(
            f"{path}: sidecar key {key!r}: need {x[0]} ≤ contact_start_mm < contact_end_mm ≤ "
            f"{x[-1]} (the CSV's x range), got {cs} and {ce}"
        )
    kw["contact_start_mm"], kw["contact_end_mm"] = float(cs), float(ce)
    if "trim_windows_mm" in meta:
        tw = meta["trim_windows_mm"]
        ok = isinstance(tw, list) and all(
            isinstance(w, list)
            and len(w) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in w)
            and all(math.isfinite(v) for v in w)
            and w[0] < w[1]
            for w in tw
        )
        if not ok:
            raise ProfileError(
                f"{path}: sidecar key 'trim_windows_mm' must be a list of [x0_mm, x1_mm] pairs "
                f"with x0 < x1, got {tw!r}"
            )
        kw["trim_windows_mm"] = tuple((float(a), float(b)) for a, b in tw)
    else:
        w = min(_DEFAULT_TRIM_MM, 0.25 * (ce - cs))
        kw["trim_windows_mm"] = ((cs, cs + w), (ce - w, ce))
    if "regions" in meta:
        regs = meta["regions"]
        if not isinstance(regs, list):
            raise ProfileError(f"{path}: sidecar key 'regions' must be a list, got {regs!r}")
        out = []
        for r in regs:
            if not (isinstance(r, dict) and set(r) == {"kind", "x0_mm", "x1_mm"}):
                raise ProfileError(
                    f"{path}: sidecar key 'regions': each entry must be an object with keys "
                    f"kind, x0_mm, x1_mm, got {r!r}"
                )
            try:
                out.append(Region(r["kind"], r["x0_mm"], r["x1_mm"]))
            except (ProfileError, TypeError) as exc:
                raise ProfileError(f"{path}: sidecar key 'regions': {exc}") from None
        kw["regions"] = tuple(out)
    else:
        kw["regions"] = _regions_from_curvature(x, z)
    if "layer_height_mm" in meta:
        lh = _num(meta, "layer_height_mm", path)
        if lh < 0:
            raise ProfileError(f"{path}: sidecar key 'layer_height_mm' must be ≥ 0, got {lh}")
        kw["layer_height_mm"] = lh
    if "part_seed" in meta:
        ps = meta["part_seed"]
        if isinstance(ps, bool) or not isinstance(ps, int) or not 0 <= ps < 2**63:
            raise ProfileError(
                f"{path}: sidecar key 'part_seed' must be an integer in [0, 2^63), got {ps!r}"
            )
        kw["part_seed"] = ps
    if "description" in meta:
        kw["description"] = meta["description"]
    return kw


def _regions_from_curvature(
    x: np.ndarray,
    z: np.ndarray,
    kappa_min: float = _REGION_KAPPA_MIN,
    min_length_mm: float = _REGION_MIN_LENGTH_MM,
) -> tuple[Region, ...]:
    """Label chords with |κ| > kappa_min by the sign of κ and merge runs into regions."""
    dx = np.diff(x)
    phi = np.arctan(np.diff(z) / dx)
    kappa = np.append(np.diff(phi) / dx[:-1] * np.cos(phi[:-1]), 0.0)
    sign = np.where(kappa > kappa_min, 1, np.where(kappa < -kappa_min, -1, 0))
    regions: list[Region] = []
    i = 0
    while i < sign.size:
        if sign[i] == 0:
            i += 1
            continue
        j = i
        while j + 1 < sign.size and sign[j + 1] == sign[i]:
            j += 1
        # chord k's κ describes the bend at node k+1, so the region spans nodes i..j+2
        x0, x1 = float(x[i]), float(x[min(j + 2, x.size - 1)])
        if x1 - x0 >= min_length_mm:
            kind = "concave" if sign[i] > 0 else "convex"
            if regions and regions[-1].kind == kind and x0 - regions[-1].x1_mm < min_length_mm:
                regions[-1] = Region(kind, regions[-1].x0_mm, x1)
            elif regions and x0 < regions[-1].x1_mm:
                regions.append(Region(kind, regions[-1].x1_mm, x1))
            else:
                regions.append(Region(kind, x0, x1))
        i = j + 1
    return tuple(regions)


# ---------------------------------------------------------------------------------------------
# segment builder (built-ins and generator)
# ---------------------------------------------------------------------------------------------
