"""Gain schedules: ε, K_p, K_i, K_d as functions of the path position x_d [mm].

A schedule is what a real cell can run without a neural network: the export
(:mod:`agents.export`, with :mod:`agents.schedule_build`) rolls a trained tuner out in the
simulator on a profile whose CAD is known ahead, records the gains it applied against x_d, and
reduces them to a table on a regular x grid. The driver then calls :meth:`GainSchedule.at` every
control cycle (10 ms). This module only reads, checks, writes and runs a schedule (numpy only).

Units (``docs/conventions.md``): x [mm], ε [1], K_p [(mm/s)/N], K_i [(mm/s)/N per cycle-sum],
K_d [(mm/s)·s/N], F_d [N], Δx [mm per cycle], Δt [s]. x is the controller's x_d in the workpiece
frame {P} (eq. (14)), the same coordinate as the profile's ``x_mm``.

File format (``surftrack-gain-schedule/1``), written by :meth:`GainSchedule.save`::

    {
      "schema": "surftrack-gain-schedule/1",
      "units": {"x_mm": "mm", "eps": "1", "kp": "(mm/s)/N", ...},
      "interpolation": "linear in x_mm, held constant outside [x_mm[0], x_mm[-1]]",
      "profile": {"name", "sha256", "contact_start_mm", "contact_end_mm"},
      "controller": {"force_d_n", "dx_mm", "dt_s", "decision_interval", "action_mode",
                     "tuning_limits": {"eps": [lo, hi], "kp_scale": [lo, hi], ...},
                     "base_gains": {"kp", "ki", "kd"}},
      "processing": {"grid_mm", "reduction", "smoothing": {"method", "window_mm", ...}, "bounded"},
      "source": {"model_sha256", "export_command", ...},
      "table_csv": "<stem>.csv",
      "table": {"x_mm": [...], "eps": [...], "kp": [...], "ki": [...], "kd": [...]}
    }

The JSON table is authoritative; the CSV next to it (header ``x_mm,eps,kp,ki,kd``) is the same
table for tools that read CSV. :meth:`GainSchedule.load` refuses a CSV that disagrees with it.

Every gain in a schedule lies within the declared limits (:class:`~surftrack_env.tuning.TuningLimits`)
× the base gains, so :meth:`TuningSpace.action_for` maps it back to an action in [−1, 1].
"""

from __future__ import annotations

import bisect
import json
import logging
import math
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..common.files import atomic_write_text
from ..common.jsonio import json_field, read_document
from ..controller import ControllerGains
from ..profiles import Profile, get_profile
from ..tuning import ACTION_MODES, TuningLimits, recorded_limits

log = logging.getLogger(__name__)

__all__ = [
    "GAIN_COLUMNS",
    "LIMIT_REL_TOL",
    "SCHEDULE_SCHEMA",
    "UNITS",
    "GainSchedule",
    "ScheduleError",
    "ScheduleTuner",
    "csv_table_hint",
    "gain_bounds",
]

SCHEDULE_SCHEMA = "surftrack-gain-schedule/1"
#: Units of every quantity in a schedule file (checked on load: a file in other units is refused).
UNITS: dict[str, str] = {
    "x_mm": "mm",
    "eps": "1",
    "kp": "(mm/s)/N",
    "ki": "(mm/s)/N per cycle",
    "kd": "(mm/s)*s/N",
    "force_d_n": "N",
    "dx_mm": "mm per cycle",
    "dt_s": "s",
}
INTERPOLATION = "linear in x_mm, held constant outside [x_mm[0], x_mm[-1]]"
COLUMNS = ("x_mm", "eps", "kp", "ki", "kd")
GAIN_COLUMNS = ("kp", "ki", "kd")
_LIMIT_OF = {"kp": "kp_scale", "ki": "ki_scale", "kd": "kd_scale"}
_SHA_RE = re.compile(r"^[0-9a-f]{64}$")
#: Tolerance of the limit checks, relative to the bound (float round-off).
LIMIT_REL_TOL = 1e-9


def csv_table_hint(path: str | Path) -> str:
    """The hint for a schedule's CSV table given where its JSON document belongs: "; this looks
    like the schedule's CSV table; pass the .json beside it: X.json" when `path` starts with the
    table's header (``x_mm,eps,kp,ki,kd``), else ``""``."""
    p = Path(path)
    try:
        with p.open(encoding="utf-8", errors="replace") as fh:
            head = fh.readline()
    except OSError:
        return ""
    if [c.strip() for c in head.split(",")] != list(COLUMNS):
        return ""
    beside = p.with_suffix(".json")
    return f"; this looks like the schedule's CSV table; pass the .json beside it: {beside}"


class ScheduleError(ValueError):
    """A gain schedule (file or table) is invalid, or does not belong to the cell it is used on.

    Attributes:
        field: the offending field as a JSON path (``"table.eps[3]"``, ``"profile.sha256"``).
    """

    def __init__(self, field: str, detail: str) -> None:
        super().__init__(f"{field}: {detail}")
        self.field = field
        self.detail = detail


# ---------------------------------------------------------------------------------------------
# the schedule
# ---------------------------------------------------------------------------------------------


def _readonly(values: Any, name: str) -> np.ndarray:
    try:
        a = np.array(values, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise ScheduleError(name, f"must be a list of numbers ({exc})") from None
    if a.ndim != 1 or a.size == 0:
        raise ScheduleError(name, f"must be a non-empty 1-D list of numbers, got shape {a.shape}")
    a.setflags(write=False)
    return a


def gain_bounds(
    action_mode: str, base: ControllerGains, limits: TuningLimits
) -> dict[str, tuple[float, float]]:
    """Absolute bounds of ε and of K_p, K_i, K_d (declared limits × base gains).

    In mode ``"eps"`` the PID gains are held at their base values (the bounds are a point).
    """
    eps = (max(0.0, limits.eps[0]), min(1.0, limits.eps[1]))
    out = {"eps": eps}
    for g in GAIN_COLUMNS:
        b = float(getattr(base, g))
        lo, hi = getattr(limits, _LIMIT_OF[g])
        out[g] = (b, b) if action_mode == "eps" else (b * lo, b * hi)
    return out


@dataclass(frozen=True, eq=False)
class GainSchedule:
    """ε and PID gains tabulated against x_d [mm]; linear in between, held outside.

    Construction validates everything (see :meth:`load` for the file checks) and raises
    :class:`ScheduleError` naming the field.

    Attributes:
        x_mm: strictly increasing table positions x_d in {P} [mm] (read-only array).
        eps: ε ∈ [0, 1] at each x (within ``limits.eps``).
        kp, ki, kd: absolute gains at each x (units in the module docstring), within
            ``limits`` × ``base_gains`` (equal to the base gains in mode ``"eps"``).
        action_mode: the :class:`~surftrack_env.tuning.TuningSpace` mode the schedule runs in.
        base_gains: the base gains the limits scale (its ε is unused).
        limits: the declared tuning limits.
        profile_name, profile_sha256: the profile the schedule was made for
            (:attr:`Profile.sha256`).
        force_d_n: F_d [N]; dx_mm: Δx [mm per cycle]; dt_s: Δt [s] of the controller it was made
            with.
        source_model_sha256: SHA-256 of the model file it was exported from.
        export_command: the command line that made it.
        decision_interval: control cycles per decision of the source tuner (informative).
        contact_mm: (contact start, contact end) of the profile [mm], for x from path progress.
        processing: how the table was made (grid, reduction, smoothing), informative.
        source: further provenance (algo, paths, env kwargs, versions), informative.
    """

    x_mm: np.ndarray
    eps: np.ndarray
    kp: np.ndarray
    ki: np.ndarray
    kd: np.ndarray
    action_mode: str
    base_gains: ControllerGains
    limits: TuningLimits
    profile_name: str
    profile_sha256: str
    force_d_n: float
    dx_mm: float
    dt_s: float
    source_model_sha256: str
    export_command: str
    decision_interval: int | None = None
    contact_mm: tuple[float, float] | None = None
    processing: dict[str, Any] = field(default_factory=dict)
    source: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        cols = {}
        for name in COLUMNS:
            cols[name] = _readonly(getattr(self, name), f"table.{name}")
            set_(self, name, cols[name])
        n = cols["x_mm"].size
        for name in COLUMNS:
            a = cols[name]
            if a.size != n:
                raise ScheduleError(
                    f"table.{name}",
                    f"has {a.size} values but table.x_mm has {n}; every column needs one per x",
                )
            bad = np.flatnonzero(~np.isfinite(a))
            if bad.size:
                i = int(bad[0])
                raise ScheduleError(
                    f"table.{name}[{i}]", f"is {a[i]} (not finite); re-export the schedule"
                )
        dx = np.diff(cols["x_mm"])
        if (dx <= 0).any():
            i = int(np.argmax(dx <= 0)) + 1
            raise ScheduleError(
                f"table.x_mm[{i}]",
                f"x must be strictly increasing but x[{i}] = {cols['x_mm'][i]} follows "
                f"x[{i - 1}] = {cols['x_mm'][i - 1]} mm; sort the rows and drop duplicates",
            )
        if self.action_mode not in ACTION_MODES:
            raise ScheduleError(
                "controller.action_mode", f"must be one of {ACTION_MODES}, got {self.action_mode!r}"
            )
        if not isinstance(self.base_gains, ControllerGains):
            raise ScheduleError("controller.base_gains", "must be a ControllerGains")
        if not isinstance(self.limits, TuningLimits):
            raise ScheduleError("controller.tuning_limits", "must be a TuningLimits")
        for name, value, lo in (("force_d_n", self.force_d_n, 0.0), ("dt_s", self.dt_s, 0.0)):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > lo):
                raise ScheduleError(f"controller.{name}", f"must be a number > 0, got {value!r}")
        if not (isinstance(self.dx_mm, int | float) and math.isfinite(self.dx_mm)):
            raise ScheduleError("controller.dx_mm", f"must be a number ≥ 0, got {self.dx_mm!r}")
        if self.dx_mm < 0:
            raise ScheduleError("controller.dx_mm", f"must be ≥ 0 mm per cycle, got {self.dx_mm}")
        for name in ("force_d_n", "dx_mm", "dt_s"):
            set_(self, name, float(getattr(self, name)))
        for fname, value in (
            ("profile.sha256", self.profile_sha256),
            ("source.model_sha256", self.source_model_sha256),
        ):
            if not (isinstance(value, str) and _SHA_RE.match(value)):
                raise ScheduleError(fname, f"must be 64 lower-case hex digits, got {value!r}")
        if not isinstance(self.profile_name, str) or not self.profile_name:
            raise ScheduleError("profile.name", "must be a non-empty string")
        if not isinstance(self.export_command, str):
            raise ScheduleError("source.export_command", "must be a string")
        if self.decision_interval is not None and not (
            isinstance(self.decision_interval, int) and self.decision_interval >= 1
        ):
            raise ScheduleError(
                "controller.decision_interval",
                f"must be a positive integer or null, got {self.decision_interval!r}",
            )
        if self.contact_mm is not None:
            c = tuple(float(v) for v in self.contact_mm)
            if len(c) != 2 or not (math.isfinite(c[0]) and math.isfinite(c[1]) and c[0] < c[1]):
                raise ScheduleError(
                    "profile.contact_start_mm", f"need contact start < end, got {self.contact_mm}"
                )
            set_(self, "contact_mm", c)
        self._check_bounds()
        # the 10 ms path: plain Python lists, no numpy scalar overhead
        set_(self, "_xl", cols["x_mm"].tolist())
        set_(self, "_cols", tuple(cols[c].tolist() for c in ("eps", "kp", "ki", "kd")))

    def _check_bounds(self) -> None:
        for name, (lo, hi) in self.bounds().items():
            a = getattr(self, name)
            if name == "eps":
                lo_ok, hi_ok = a >= 0.0, a <= 1.0
                i = np.flatnonzero(~(lo_ok & hi_ok))
                if i.size:
                    raise ScheduleError(
                        f"table.eps[{int(i[0])}]",
                        f"ε = {a[i[0]]} is outside [0, 1]; ε is a weight (eq. (19))",
                    )
            elif (a < 0).any():
                i = int(np.argmax(a < 0))
                raise ScheduleError(f"table.{name}[{i}]", f"gain {a[i]} is negative; gains are ≥ 0")
            tol_lo = LIMIT_REL_TOL * max(abs(lo), 1e-12)
            tol_hi = LIMIT_REL_TOL * max(abs(hi), 1e-12)
            out = np.flatnonzero((a < lo - tol_lo) | (a > hi + tol_hi))
            if out.size:
                i = int(out[0])
                what = (
                    "the base gain (mode 'eps' keeps the PID gains)"
                    if self.action_mode == "eps" and name != "eps"
                    else "the declared limits" + ("" if name == "eps" else " × base gain")
                )
                raise ScheduleError(
                    f"table.{name}[{i}]",
                    f"{a[i]} at x = {self.x_mm[i]} mm is outside [{lo}, {hi}] ({what}); "
                    "re-export with bounding on, or fix controller.tuning_limits",
                )

    # -- queries ---------------------------------------------------------------------------------

    def bounds(self) -> dict[str, tuple[float, float]]:
        """Absolute bounds of ε, K_p, K_i, K_d: declared limits × base gains."""
        return gain_bounds(self.action_mode, self.base_gains, self.limits)

    def at(self, x_mm: float) -> ControllerGains:
        """Gains at path position ``x_mm`` [mm]: linear interpolation, held outside the table.

        Scalar and allocation-light (runs every 10 ms control cycle).

        Raises:
            ScheduleError: for a NaN or infinite x.
        """
        x = float(x_mm)
        xs = self._xl
        e, p, i_, d = self._cols
        if x <= xs[0]:
            return ControllerGains(e[0], p[0], i_[0], d[0])
        if x >= xs[-1]:
            return ControllerGains(e[-1], p[-1], i_[-1], d[-1])
        if x != x:  # NaN fails both comparisons above
            raise ScheduleError("x_mm", "query position is NaN; pass the controller's x_d [mm]")
        k = bisect.bisect_right(xs, x)
        j = k - 1
        t = (x - xs[j]) / (xs[k] - xs[j])
        return ControllerGains(
            e[j] + t * (e[k] - e[j]),
            p[j] + t * (p[k] - p[j]),
            i_[j] + t * (i_[k] - i_[j]),
            d[j] + t * (d[k] - d[j]),
        )

    def __len__(self) -> int:
        return len(self._xl)

    # -- files -----------------------------------------------------------------------------------

    def to_dict(self, table_csv: str | None = None) -> dict[str, Any]:
        """The JSON document (see the module docstring)."""
        b = self.base_gains
        profile: dict[str, Any] = {"name": self.profile_name, "sha256": self.profile_sha256}
        if self.contact_mm is not None:
            profile["contact_start_mm"], profile["contact_end_mm"] = self.contact_mm
        doc: dict[str, Any] = {
            "schema": SCHEDULE_SCHEMA,
            "units": dict(UNITS),
            "interpolation": INTERPOLATION,
            "profile": profile,
            "controller": {
                "force_d_n": self.force_d_n,
                "dx_mm": self.dx_mm,
                "dt_s": self.dt_s,
                "decision_interval": self.decision_interval,
                "action_mode": self.action_mode,
                "tuning_limits": {k: list(v) for k, v in asdict(self.limits).items()},
                "base_gains": {"kp": b.kp, "ki": b.ki, "kd": b.kd},
            },
            "processing": self.processing,
            "source": {
                **self.source,
                "model_sha256": self.source_model_sha256,
                "export_command": self.export_command,
            },
        }
        if table_csv is not None:
            doc["table_csv"] = table_csv
        doc["table"] = {c: getattr(self, c).tolist() for c in COLUMNS}
        return doc

    def to_csv_text(self) -> str:
        """The table as CSV text (header ``x_mm,eps,kp,ki,kd``, shortest round-trip floats)."""
        rows = zip(*(getattr(self, c).tolist() for c in COLUMNS), strict=True)
        return ",".join(COLUMNS) + "\n" + "".join(",".join(map(repr, r)) + "\n" for r in rows)

    def save(self, path: str | Path) -> tuple[Path, Path]:
        """Write the JSON document to ``path`` and the table to ``path`` with suffix ``.csv``.

        Both files are written atomically. Returns (json path, csv path).
        """
        path = Path(path)
        if path.suffix.lower() != ".json":
            raise ScheduleError("path", f"a schedule file ends in .json, got {path.name!r}")
        csv_path = path.with_suffix(".csv")
        atomic_write_text(csv_path, self.to_csv_text())
        doc = self.to_dict(table_csv=csv_path.name)
        atomic_write_text(path, json.dumps(doc, indent=2, allow_nan=False) + "\n")
        log.info("wrote gain schedule %s (%d points) and %s", path, len(self), csv_path.name)
        return path, csv_path

    @classmethod
    def from_dict(cls, doc: Any) -> GainSchedule:
        """Validate a JSON document and build the schedule (:class:`ScheduleError` naming the field)."""
        if not isinstance(doc, dict):
            raise ScheduleError("(document)", "must be a JSON object")
        schema = _req(doc, "schema", str)
        if schema != SCHEDULE_SCHEMA:
            raise ScheduleError(
                "schema",
                f"is {schema!r} but this reader understands {SCHEDULE_SCHEMA!r}; re-export the "
                "schedule with this version of surftrack-export",
            )
        units = _req(doc, "units", dict)
        for k, u in UNITS.items():
            if units.get(k) != u:
                raise ScheduleError(
                    f"units.{k}",
                    f"must be {u!r}, got {units.get(k)!r}; convert the table to the project's "
                    "units (docs/conventions.md)",
                )
        prof = _req(doc, "profile", dict)
        ctrl = _req(doc, "controller", dict)
        src = _req(doc, "source", dict)
        table = _req(doc, "table", dict)
        for c in COLUMNS:
            _req(table, c, list, "table")
        lim_doc = _req(ctrl, "tuning_limits", dict, "controller")
        try:
            limits = recorded_limits(lim_doc)  # a key missing: the legacy limits
        except (TypeError, ValueError) as exc:
            raise ScheduleError(
                "controller.tuning_limits",
                f"{exc}; expected {{'eps': [lo, hi], 'kp_scale': [lo, hi], ...}}",
            ) from None
        base_doc = _req(ctrl, "base_gains", dict, "controller")
        base_vals = {}
        for g in GAIN_COLUMNS:
            v = _req(base_doc, g, (int, float), "controller.base_gains")
            if not (math.isfinite(v) and v >= 0):
                raise ScheduleError(f"controller.base_gains.{g}", f"must be finite ≥ 0, got {v}")
            base_vals[g] = float(v)
        contact = None
        if "contact_start_mm" in prof or "contact_end_mm" in prof:
            contact = (
                _req(prof, "contact_start_mm", (int, float), "profile"),
                _req(prof, "contact_end_mm", (int, float), "profile"),
            )
        di = ctrl.get("decision_interval")
        extra_src = {k: v for k, v in src.items() if k not in ("model_sha256", "export_command")}
        return cls(
            x_mm=_numbers(table["x_mm"], "table.x_mm"),
            eps=_numbers(table["eps"], "table.eps"),
            kp=_numbers(table["kp"], "table.kp"),
            ki=_numbers(table["ki"], "table.ki"),
            kd=_numbers(table["kd"], "table.kd"),
            action_mode=_req(ctrl, "action_mode", str, "controller"),
            base_gains=ControllerGains(0.0, **base_vals),
            limits=limits,
            profile_name=_req(prof, "name", str, "profile"),
            profile_sha256=_req(prof, "sha256", str, "profile"),
            force_d_n=_req(ctrl, "force_d_n", (int, float), "controller"),
            dx_mm=_req(ctrl, "dx_mm", (int, float), "controller"),
            dt_s=_req(ctrl, "dt_s", (int, float), "controller"),
            source_model_sha256=_req(src, "model_sha256", str, "source"),
            export_command=_req(src, "export_command", str, "source"),
            decision_interval=di,
            contact_mm=contact,
            processing=dict(doc.get("processing") or {}),
            source=extra_src,
        )

    @classmethod
    def load(cls, path: str | Path, profile: Profile | str | None = None) -> GainSchedule:
        """Read and validate a schedule file.

        Args:
            path: the ``.json`` file written by :meth:`save`.
            profile: the profile in use (a :class:`Profile` or a spec for
                :func:`~surftrack_env.profiles.get_profile`); when given its :attr:`Profile.sha256`
                must equal the schedule's (a schedule is made for one CAD).

        Raises:
            ScheduleError: naming the field and the fix — unreadable file, wrong schema or units,
                missing key, NaN, non-increasing x, ε outside [0, 1], a gain negative or outside
                the declared limits × base, a profile checksum mismatch, or a CSV copy that
                disagrees with the JSON table.
        """
        path = Path(path)
        try:
            sched, doc = read_document(path, cls.from_dict, ScheduleError)
        except ScheduleError as exc:
            hint = csv_table_hint(path) if exc.field == "(file)" else ""
            if not hint:
                raise
            raise ScheduleError(exc.field, exc.detail + hint) from None
        csv_name = doc.get("table_csv")
        if csv_name:
            sched._check_csv(path.parent / str(csv_name))
        if profile is not None:
            sched.check_profile(profile)
        return sched

    def _check_csv(self, csv_path: Path) -> None:
        if not csv_path.exists():
            log.warning("schedule CSV copy %s is missing (the JSON table is used)", csv_path)
            return
        try:
            lines = csv_path.read_text(encoding="utf-8").strip().splitlines()
            header = lines[0].split(",")
            data = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
        except (OSError, ValueError, IndexError) as exc:
            raise ScheduleError("table_csv", f"cannot read {csv_path}: {exc}") from None
        want = np.column_stack([getattr(self, c) for c in COLUMNS])
        if (
            header != list(COLUMNS)
            or data.shape != want.shape
            or not np.allclose(data, want, rtol=1e-12, atol=0.0)
        ):
            raise ScheduleError(
                "table_csv",
                f"{csv_path.name} differs from the JSON table; the JSON is authoritative — "
                "re-export, or delete the CSV if it was edited by hand",
            )

    def check_profile(self, profile: Profile | str) -> None:
        """Raise :class:`ScheduleError` unless ``profile`` has this schedule's checksum."""
        prof = profile if isinstance(profile, Profile) else get_profile(str(profile))
        if prof.sha256 != self.profile_sha256:
            raise ScheduleError(
                "profile.sha256",
                f"the schedule was made for profile {self.profile_name!r} "
                f"(sha256 {self.profile_sha256[:12]}…) but the profile in use, {prof.name!r}, "
                f"has sha256 {prof.sha256[:12]}…; export a schedule for this profile "
                f"(surftrack-export RUN --profile <its spec>)",
            )


def _req(d: dict, key: str, typ: type | tuple[type, ...], where: str = "") -> Any:
    return json_field(d, key, typ, where, ScheduleError, "re-export the schedule")


def _numbers(values: list, name: str) -> np.ndarray:
    for i, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ScheduleError(f"{name}[{i}]", f"must be a number, got {v!r}")
    return np.asarray(values, dtype=np.float64)


# ---------------------------------------------------------------------------------------------
# the Tuner for evaluate.py
# ---------------------------------------------------------------------------------------------


class ScheduleTuner:
    """Runs a :class:`GainSchedule` in ``SurfTrack-v0`` (the Tuner protocol of docs/interfaces.md).

    At each decision it reads x_d from the controller (``env.x_d_mm``; from the
    observation's path progress if the env has none and observation version 1) and returns
    ``env.tuning.action_for(schedule.at(x + lead_mm))``.

    Args:
        schedule: the schedule.
        name: shown in reports (default ``"schedule:<profile>"``).
        lead_mm: look-ahead [mm]. The gains chosen at a decision are held for the next
            ``decision_interval`` cycles, i.e. over [x, x + N·Δx]; ``None`` (default) uses the
            middle of that interval, N·Δx/2, so a schedule exported from a tuner with the same
            interval replays it without a half-interval lag. ``0`` = the literal current x.
        check_profile: refuse (at :meth:`reset`) an env whose profile checksum differs.
    """

    kind = "schedule"

    def __init__(
        self,
        schedule: GainSchedule,
        name: str | None = None,
        lead_mm: float | None = None,
        check_profile: bool = True,
    ) -> None:
        self.schedule = schedule
        self.name = name or f"schedule:{schedule.profile_name}"
        self.action_mode = schedule.action_mode
        self.action_dim = 1 if schedule.action_mode == "eps" else 4
        # what defines the scheduled gains' meaning in the env: set-points, limits, interval, and
        # the settings that give the base gains (checked again at reset)
        kw: dict[str, Any] = {
            "force_d_n": schedule.force_d_n,
            "dx_mm": schedule.dx_mm,
            "tuning_limits": {k: list(v) for k, v in asdict(schedule.limits).items()},
        }
        if schedule.decision_interval is not None:
            kw["decision_interval"] = schedule.decision_interval
        settings = schedule.source.get("env_kwargs", {}).get("settings")
        if settings is not None:
            kw["settings"] = settings
        self.env_kwargs: dict[str, Any] = kw
        self.lead_mm = lead_mm
        self.check_profile = check_profile
        self._env: Any = None
        self._lead = 0.0

    @classmethod
    def load(
        cls, path: str | Path, profile: Profile | str | None = None, **kw: Any
    ) -> ScheduleTuner:
        """:meth:`GainSchedule.load` then wrap (``kw`` go to the constructor)."""
        sched = GainSchedule.load(path, profile=profile)
        kw.setdefault("name", f"schedule:{path}")  # as given, like the models' labels
        return cls(sched, **kw)

    def reset(self, env: Any) -> None:
        """Check that ``env`` (the unwrapped SurfTrackEnv, after reset) is the schedule's cell."""
        s = self.schedule
        tuning = env.tuning
        if tuning.mode != s.action_mode:
            raise ScheduleError(
                "controller.action_mode",
                f"schedule is for mode {s.action_mode!r}, env runs {tuning.mode!r}; make the env "
                f"with action_mode={s.action_mode!r}",
            )
        if tuning.limits != s.limits:
            raise ScheduleError(
                "controller.tuning_limits",
                f"env limits {tuning.limits} differ from the schedule's {s.limits}; pass "
                "tuner.env_kwargs to gym.make",
            )
        b = tuning.base
        if not all(math.isclose(getattr(b, g), getattr(s.base_gains, g)) for g in GAIN_COLUMNS):
            raise ScheduleError(
                "controller.base_gains",
                f"env base gains {b} differ from the schedule's {s.base_gains}; use the same "
                "'settings' as the export",
            )
        if not math.isclose(env.force_d_n, s.force_d_n):
            log.warning(
                "env F_d %.3g N differs from the schedule's %.3g N", env.force_d_n, s.force_d_n
            )
        if self.check_profile:
            s.check_profile(env.profile)
        self._env = env
        feed_mm = getattr(env, "feed_mm", None)
        if self.lead_mm is not None:
            self._lead = float(self.lead_mm)
        elif feed_mm is not None:
            self._lead = 0.5 * env.decision_interval * feed_mm
        else:
            self._lead = 0.5 * (s.decision_interval or 1) * s.dx_mm

    def x_mm(self, obs: np.ndarray) -> float:
        """Current path position x_d [mm] (the controller's, or a version-1 observation's progress)."""
        x_d_mm = getattr(self._env, "x_d_mm", None)
        if x_d_mm is not None:
            return float(x_d_mm)
        if getattr(self._env, "observation_version", 1) != 1:
            raise ScheduleError(
                "env.x_d_mm",
                "the env has no x_d_mm and its observation (version ≥ 2) no longer holds the "
                "path progress; run the schedule in SurfTrack-v0 (env.unwrapped)",
            )
        if self.schedule.contact_mm is None:
            raise ScheduleError(
                "profile.contact_start_mm",
                "x from the observation needs the profile's contact range in the schedule",
            )
        c0, c1 = self.schedule.contact_mm
        return c0 + float(np.asarray(obs).reshape(-1)[5]) * (c1 - c0)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Action in [−1, 1] giving the scheduled gains at the current x (+ look-ahead)."""
        if self._env is None:
            raise ScheduleError("reset", "call reset(env) before act()")
        gains = self.schedule.at(self.x_mm(obs) + self._lead)
        a = self._env.tuning.action_for(gains)
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    def cell_policy(self, base: ControllerGains) -> GainSchedule:
        """What a cell without the env runs (``surftrack-drive``): the schedule itself, looked up
        at the controller's x_d [mm] every cycle; ``base`` is unused (the table holds absolute
        gains)."""
        return self.schedule
