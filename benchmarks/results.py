"""docs/results.md (and the README's results block) from run folders: every measured number with
its command, date and commit, none typed by hand.

    python benchmarks/results.py RUN... --img-dir docs/img --data docs/results_data.json \
        --readme README.md --out docs/results.md          # from the run folders
    python benchmarks/results.py --from docs/results_data.json \
        --readme README.md --out docs/results.md          # the same page again, on a clone

The page opens with **At a glance** (:func:`headline`): the tuners against the baselines over the
evaluated parts, the tuners across cells, the paper's tables beside ours and the speed of the
simulated cell, each with its plot; the per-run sections follow. ``--readme FILE`` rewrites the
block between ``<!-- results:begin -->`` and ``<!-- results:end -->`` in FILE with the same
headline numbers. Without ``--out`` the page goes to stdout.

Each RUN is a folder or a JSON file that one of the project's commands wrote:

- an evaluation folder (``train/evaluate.py --out RUN``, ``train/main_job.py``'s ``eval/``):
  ``results.json`` (:mod:`agents.evaluation.report`: ``meta`` with the command, date, git, platform; one row
  per profile × controller × seed) → the tuners against the baselines, per profile; with
  ``--cells`` (``eval_cells/``) → the tuners across cells;
- a training run folder (``train/train.py``, ``runs/main/train/ppo_1``): its ``config.yml``
  (``training.wall_s``, the decisions and their rate) → how long training took;
- the speed benchmark (``python -m surftrack_env.bench --json FILE``) → cycles per second per
  plant, real-time factor, the engine alone, peak memory;
- the base-install check (``RESULTS_JSON=FILE .ci/base_install_check``, kind ``base_install``);
- any other JSON document with a ``"kind"`` (a cell identification, a cluster benchmark, a soak …):
  rendered by the renderer registered for that kind (:func:`renderer`), else as a table of its
  numbers. A new kind needs no change here to appear; a nicer table is one decorated function.

A folder holding no ``results.json`` contributes every ``*.json`` in it that has a ``"kind"``. The
date is the document's (``meta.created`` / ``created``), else the file's modification time (said
so); the command is the document's (``meta.command`` / ``command``), else the one that writes that
kind of file (said so). Sections come in a fixed order of kinds, then by date.

Reproducible on a clone: ``runs/`` is not in the repository, so ``--data FILE`` also writes what
the page was rendered from (each run's figures with its command, date and commit, paths relative
to the repository: :func:`write_data`), and ``--from FILE`` renders the same page from it. Paths
of the machine that ran a command (``/home/…/repo/assets/x.json``, the venv's python) are written
relative to the repository (:func:`relativise`). ``--img-dir DIR`` copies the plots the page links
from the run folders into DIR (committed, so a clone shows them); without it the page links them
in the run folders.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import logging
import math
import os
import re
import shlex
import shutil
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

log = logging.getLogger("results")

ROOT = Path(__file__).resolve().parents[1]
#: schema of the ``--data`` file
DATA_SCHEMA = "surftrack-results-data/1"
README_BEGIN = "<!-- results:begin -->"
README_END = "<!-- results:end -->"
#: the caption's mark of a plot drawn after its run (from its results.json)
REDRAWN = " (redrawn)"

#: Order of the sections by kind (others follow, by date).
KIND_ORDER = (
    "evaluation",
    "cells_evaluation",
    "training",
    "bench",
    "base_install",
    "identification",
    "cluster_bench",
    "soak",
)
TITLES = {
    "evaluation": "Tuners against the baselines",
    "cells_evaluation": "Tuners across cells, against the engineer's choice",
    "training": "Training",
    "bench": "Speed of the simulated cell",
    "base_install": "The base install (robot PC): driver dry run against the virtual cell",
    "identification": "Cell identification",
    "cluster_bench": "Cluster benchmark",
    "soak": "Soak of the virtual cell",
    "prior_tuner_score": "The prior-trained tuner across the plausible set (issue 32's bar)",
}
#: The command that writes each kind, shown when a document does not record its own.
WRITERS = {
    "bench": "python -m surftrack_env.bench --json {path}",
    "base_install": "RESULTS_JSON={path} .ci/base_install_check",
}
#: Rows of an evaluation that are picked from the episodes run, not run again.
SELECTED_ROLES = ("best_eps", "best_gains")
#: The keys of an evaluation's rows the page reads (the data file keeps only these).
ROW_KEYS = (
    "profile", "controller", "role", "kind", "eps", "seed", "mean_n", "var_n2", "terminated",
    "error",
)  # fmt: skip
#: The keys of an evaluation's ``meta`` the page reads.
META_KEYS = (
    "created", "command", "git", "platform", "seeds", "n_episodes", "wall_s", "env_kwargs",
    "summary", "cells", "cell_set", "schedule_shares", "profiles", "controllers",
)  # fmt: skip


class ResultsError(ValueError):
    """A RUN that is neither a run folder nor a JSON document of a known shape."""


@dataclass(frozen=True)
class Run:
    """One measurement: its kind, its document, where it came from (``path``, relative to the
    repository where it lies in it), its command and date, and the plots the page links
    (``plots``: caption → path relative to the repository, or to the run folder's)."""

    kind: str
    doc: Mapping[str, Any]
    path: Path
    command: str
    command_recorded: bool
    created: str
    created_recorded: bool
    plots: Mapping[str, str] = field(default_factory=dict)
    #: where the plots lie on this machine (not in the data file)
    sources: Mapping[str, str] = field(default_factory=dict, compare=False, repr=False)


_RENDERERS: dict[str, Callable[[Run], list[str]]] = {}


def renderer(kind: str) -> Callable[[Callable[[Run], list[str]]], Callable[[Run], list[str]]]:
    """Register the Markdown lines of a section for documents of ``kind``."""

    def register(fn: Callable[[Run], list[str]]) -> Callable[[Run], list[str]]:
        _RENDERERS[kind] = fn
        return fn

    return register


# ---------------------------------------------------------------------------------------------
# paths of the machine → paths of the repository
# ---------------------------------------------------------------------------------------------

_ABS = re.compile(r"(?<![^\s=:'\"(\[,])/(?:[\w.@+~-]+/)+[\w.@+~-]*")


def _rel_path(p: str, root: Path) -> str:
    path = Path(p)
    parts = path.parts[1:]
    if len(parts) >= 2 and parts[-2] == "bin":  # an interpreter or a venv's console script
        return parts[-1]
    try:
        return str(path.relative_to(root)) or "."
    except ValueError:
        pass
    for i in range(1, len(parts)):  # the longest tail that names a file of this repository
        if (root.joinpath(*parts[i:])).exists():
            return "/".join(parts[i:])
    if "runs" in parts:  # a run folder of another checkout
        i = len(parts) - 1 - parts[::-1].index("runs")
        return "/".join(parts[i:])
    return p


def relativise(value: Any, root: Path = ROOT) -> Any:
    """``value`` with every absolute path in its strings (keys too) written relative to the
    repository: a path inside ``root`` relative to it, an interpreter (``…/bin/python``) by its
    name, a path of another checkout by its tail that names a file here (or from its ``runs/``).
    Other absolute paths (``/tmp/x``) are left as they are."""
    if isinstance(value, str):
        return _ABS.sub(lambda m: _rel_path(m.group(0), root), value)
    if isinstance(value, Mapping):
        return {relativise(k, root): relativise(v, root) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [relativise(v, root) for v in value]
    return value


# ---------------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------------


def _mtime(path: Path) -> str:
    t = dt.datetime.fromtimestamp(path.stat().st_mtime, tz=dt.timezone.utc)
    return t.isoformat(timespec="seconds")


def _read(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ResultsError(f"{path}: cannot read it as JSON ({exc})") from None


def _kind_of(doc: Any, path: Path) -> str | None:
    if not isinstance(doc, Mapping):
        return None
    if isinstance(doc.get("kind"), str):
        return doc["kind"]
    if isinstance(doc.get("meta"), Mapping) and isinstance(doc.get("rows"), list):
        # an evaluation across cells written before it recorded its kind has its draws in meta
        return "cells_evaluation" if "cells" in doc["meta"] else "evaluation"
    if isinstance(doc.get("plants"), Mapping) or "env_cycles_per_s" in doc:
        return "bench"  # a bench --json written before it recorded its kind
    return None


def _slim(kind: str, doc: Mapping[str, Any]) -> dict[str, Any]:
    """What the page reads of a document (the data file keeps this, not the whole run)."""
    if kind not in ("evaluation", "cells_evaluation") or not isinstance(doc.get("meta"), Mapping):
        return dict(doc)
    meta = {k: doc["meta"][k] for k in META_KEYS if k in doc["meta"]}
    if isinstance(meta.get("profiles"), list):
        meta["profiles"] = [
            {"name": p.get("name")} if isinstance(p, Mapping) else p for p in meta["profiles"]
        ]
    if isinstance(meta.get("controllers"), list):
        meta["controllers"] = [
            {k: c.get(k) for k in ("label", "role", "kind")}
            for c in meta["controllers"]
            if isinstance(c, Mapping)
        ]
    out: dict[str, Any] = {"meta": meta}
    if kind == "evaluation":
        out["rows"] = [
            {k: r.get(k) for k in ROW_KEYS if k in r}
            for r in doc.get("rows", [])
            if isinstance(r, Mapping)
        ]
        paper = _paper_numbers(out["rows"])
        if paper:
            out["paper"] = paper
    return out


def _paper_numbers(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The paper's Tables 2 and 5 for the paper's parts among ``rows`` (surftrack_env/paper.py),
    kept in the data file so that a re-render needs no import."""
    profs = {r.get("profile") for r in rows}
    try:
        from surftrack_env.paper import PAPER_EXPERIMENTS
    except ImportError:  # run outside the project's environment
        return {}
    out = {}
    for name, info in PAPER_EXPERIMENTS.items():
        if name not in profs:
            continue
        out[name] = {
            "table": info.table,
            "force_d_n": info.force_d_n,
            "rows": [
                {"eps": r.eps, "var_n2": r.var_n2, "change_pct": r.change_pct}
                for r in info.published
            ],
        }
    return out


def _training_doc(folder: Path) -> dict[str, Any] | None:
    """A training run folder's figures (its ``config.yml``), or None when it is not one."""
    cfg = folder / "config.yml"
    if not cfg.is_file():
        return None
    import yaml

    try:
        c = yaml.safe_load(cfg.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise ResultsError(f"{cfg}: cannot read it as YAML ({exc})") from None
    if not isinstance(c, Mapping) or not isinstance(c.get("training"), Mapping):
        return None
    cmd = folder / "command.txt"
    env = c.get("env_kwargs") if isinstance(c.get("env_kwargs"), Mapping) else {}
    return {
        "kind": "training",
        **({"command": cmd.read_text(encoding="utf-8").strip()} if cmd.is_file() else {}),
        "algo": c.get("algo"),
        "n_envs": c.get("n_envs"),
        "plant": env.get("plant", "pybullet"),
        "observation_version": env.get("observation_version"),
        "training": dict(c["training"]),
        # a run recorded its checkout and start since the provenance record (common/provenance.py)
        **({"git": c["git"]} if isinstance(c.get("git"), Mapping) else {}),
        **({"created": c["created"]} if isinstance(c.get("created"), str) else {}),
        "_created_from": str(cfg),
    }


def _repo_path(p: Path) -> Path:
    try:
        return p.resolve().relative_to(ROOT)
    except ValueError:
        return Path(relativise(str(p.resolve())))


def _run(kind: str, doc: Mapping[str, Any], path: Path, folder: Path | None = None) -> Run:
    meta = doc.get("meta") if isinstance(doc.get("meta"), Mapping) else doc
    command = meta.get("command")
    created = meta.get("created")
    rel = _repo_path(path)
    found = _find_plots(kind, doc, folder) if folder is not None else {}
    stamp = Path(doc["_created_from"]) if "_created_from" in doc else path
    doc = {k: v for k, v in doc.items() if k != "_created_from"}
    return Run(
        kind=kind,
        doc=relativise(_slim(kind, doc)),
        path=rel,
        command=relativise(str(command))
        if command
        else WRITERS.get(kind, "(not recorded)").format(path=rel),
        command_recorded=bool(command),
        created=str(created) if created else _mtime(stamp),
        created_recorded=bool(created),
        plots=_plot_paths(found),
        sources=found,
    )


def load_runs(paths: Iterable[str | Path]) -> list[Run]:
    """The measurements in the given run folders and JSON files (module docstring).

    Raises:
        ResultsError: a path that does not exist, or a file or folder with no measurement.
    """
    runs: list[Run] = []
    for p in map(Path, paths):
        if p.is_dir():
            train = _training_doc(p)
            if train is not None:
                runs.append(_run("training", train, p, p))
                continue
            files = (
                [p / "results.json"] if (p / "results.json").exists() else sorted(p.glob("*.json"))
            )
            found = []
            for f in files:
                doc = _read(f)
                kind = _kind_of(doc, f)
                if kind is not None:
                    found.append(_run(kind, doc, f, p))
            if not found:
                raise ResultsError(
                    f"{p}: no results.json, no *.json with a 'kind' in it and no training "
                    "run's config.yml"
                )
            runs += found
        elif p.is_file():
            doc = _read(p)
            kind = _kind_of(doc, p)
            if kind is None:
                raise ResultsError(
                    f"{p}: not a measurement this page knows (no 'kind', not results.json or "
                    'bench JSON); add "kind": "<name>" to the document'
                )
            runs.append(_run(kind, doc, p, p.parent))
        else:
            raise ResultsError(f"{p}: no such file or folder")
    return runs


# ---------------------------------------------------------------------------------------------
# plots
# ---------------------------------------------------------------------------------------------


def _profiles_of(run_or_doc: Run | Mapping[str, Any]) -> list[str]:
    doc = run_or_doc.doc if isinstance(run_or_doc, Run) else run_or_doc
    meta = doc.get("meta") if isinstance(doc.get("meta"), Mapping) else {}
    names = [
        str(p.get("name") if isinstance(p, Mapping) else p) for p in (meta.get("profiles") or [])
    ]
    if not names:
        names = [str(r.get("profile")) for r in doc.get("rows", []) if isinstance(r, Mapping)]
    return list(dict.fromkeys(names))


def _find_plots(kind: str, doc: Mapping[str, Any], folder: Path) -> dict[str, str]:
    """The plots of a run folder the page links: those about the whole run (a PNG under
    ``plots/`` whose name ends in none of the run's parts) and, for the paper's parts, the force
    along x. Found by name pattern, not by a fixed list, so renamed plots still appear."""
    pdir = folder / "plots"
    if kind not in ("evaluation", "cells_evaluation") or not pdir.is_dir():
        return {}
    profiles = _profiles_of(doc)
    results = folder / "results.json"
    written = results.stat().st_mtime if results.is_file() else math.inf
    out: dict[str, str] = {}
    for png in sorted(pdir.glob("*.png")):
        part = next((p for p in profiles if png.stem.endswith("_" + p)), None)
        if part is None or (part in ("exp1", "exp2") and png.stem.startswith("force")):
            # drawn after the run wrote its results: `python -m agents.evaluation.plots`
            later = png.stat().st_mtime > written + 60.0
            out[png.stem + (REDRAWN if later else "")] = str(png)
    return out


def _plot_paths(plots: Mapping[str, str]) -> dict[str, str]:
    """Plots as the page shows them: relative to the repository (a run folder of another
    checkout from its ``runs/``)."""
    return {cap: str(_repo_path(Path(p))) for cap, p in plots.items()}


def _slug(path: Path) -> str:
    """A run's name for its copied plots: the last two parts of its folder (``main_eval``)."""
    parts = [p for p in path.parts if p not in ("runs", "/")][-2:]
    return re.sub(r"[^\w.-]+", "_", "_".join(parts)).strip("_") or "run"


def _copy_png(src: Path, dst: Path) -> None:
    """Copy a plot, as a 256-colour PNG where Pillow is at hand (a third of the size, for a file
    that is committed)."""
    try:
        from PIL import Image
    except ImportError:
        shutil.copyfile(src, dst)
        return
    with Image.open(src) as im:
        im.convert("RGB").quantize(256).save(dst, optimize=True)


def prune_plots(runs: Sequence[Run]) -> list[Run]:
    """``runs`` with the force-along-x plots kept only for the run the paper's table is taken
    from (:func:`headline`): each is a tall figure, and one pair is what the page shows."""
    paper = headline(runs).get("paper", {}).get("run")
    return [
        r
        if r is paper
        else Run(
            **{
                **r.__dict__,
                "plots": {c: p for c, p in r.plots.items() if not c.startswith("force")},
                "sources": {c: p for c, p in r.sources.items() if not c.startswith("force")},
            }
        )
        for r in runs
    ]


def copy_plots(runs: Sequence[Run], img_dir: Path) -> list[Run]:
    """``runs`` with their plots copied into ``img_dir`` (``<run>__<plot>.png``) and linked
    there (paths relative to the repository); a ``*__*.png`` there that no run links any more is
    removed."""
    img_dir.mkdir(parents=True, exist_ok=True)
    out = []
    for run in runs:
        plots = {}
        for caption, src in run.sources.items():
            dst = (
                img_dir
                / f"{_slug(run.path.parent if run.path.suffix else run.path)}__{Path(src).name}"
            )
            _copy_png(Path(src), dst)
            if dst.stat().st_size > 400_000:
                log.warning("%s: %d kB (a large file to commit)", dst, dst.stat().st_size // 1000)
            plots[caption] = str(_repo_path(dst))
        out.append(Run(**{**run.__dict__, "plots": plots, "sources": {}}))
    kept = {Path(p).name for r in out for p in r.plots.values()}
    for old in img_dir.glob("*__*.png"):  # a plot of an earlier page (renamed, or its run gone)
        if old.name not in kept:
            old.unlink()
    return out


def speed_plots(runs: Sequence[Run], img_dir: Path) -> list[Run]:
    """``runs`` with each speed benchmark's plot drawn into ``img_dir`` (``<run>__speed.png``:
    the real-time factor of each plant, log scale) and linked, as the other runs' copied plots
    are (a bench writes no plot of its own: the base install has no matplotlib)."""
    out = []
    for run in runs:
        rows = _speed_rows(run)[0] if run.kind == "bench" else []
        rows = [r for r in rows if isinstance(r[2], int | float) and r[2] > 0]
        if not rows:
            out.append(run)
            continue
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.0, 0.6 + 0.5 * len(rows)), layout="constrained")
        names = [str(r[0]) for r in rows]
        rtf = [float(r[2]) for r in rows]
        ax.barh(names, rtf, color="tab:blue")
        ax.set_xscale("log")
        ax.axvline(1.0, color="k", lw=0.8, ls="--")
        for y, (v, r) in enumerate(zip(rtf, rows, strict=True)):
            ax.text(v, y, f" {v:.0f}× ({float(r[1]):,.0f} cycles/s)", va="center", fontsize=8)
        ax.set_xlim(0.5, max(rtf) * 60.0)
        ax.set_xlabel("× real time (log; dashed: real time, the robot's own pace)")
        ax.set_title(f"Speed of the simulated cell ({run.created[:10]})", fontsize=10)
        dst = img_dir / f"{_slug(Path(run.path.stem))}__speed.png"
        img_dir.mkdir(parents=True, exist_ok=True)
        fig.savefig(dst, dpi=110)
        plt.close(fig)
        out.append(Run(**{**run.__dict__, "plots": {"speed": str(_repo_path(dst))}}))
    return out


def _link(path: str, base: str) -> str:
    """``path`` (relative to the repository, or absolute) as a link from a file in ``base``."""
    if os.path.isabs(path):
        return path
    return os.path.relpath(path, base) if base else path


# ---------------------------------------------------------------------------------------------
# the data file
# ---------------------------------------------------------------------------------------------


def write_data(runs: Sequence[Run], command: str, path: Path) -> None:
    """Write what the page is rendered from: each run's figures with its command, date, commit,
    source and plots (:func:`read_data` reads it back)."""
    doc = {
        "schema": DATA_SCHEMA,
        "command": command,
        "runs": [
            {
                "kind": r.kind,
                "source": str(r.path),
                "command": r.command,
                "command_recorded": r.command_recorded,
                "created": r.created,
                "created_recorded": r.created_recorded,
                "plots": dict(r.plots),
                "doc": r.doc,
            }
            for r in runs
        ],
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")


def read_data(path: Path) -> tuple[list[Run], str]:
    """The runs and the generating command of a data file of :func:`write_data`."""
    doc = _read(path)
    if not isinstance(doc, Mapping) or doc.get("schema") != DATA_SCHEMA:
        raise ResultsError(f"{path}: not a results data file (schema {DATA_SCHEMA})")
    runs = [
        Run(
            kind=e["kind"],
            doc=e["doc"],
            path=Path(e["source"]),
            command=e["command"],
            command_recorded=e["command_recorded"],
            created=e["created"],
            created_recorded=e["created_recorded"],
            plots=e.get("plots", {}),
        )
        for e in doc["runs"]
    ]
    return runs, str(doc.get("command", ""))


# ---------------------------------------------------------------------------------------------
# formatting
# ---------------------------------------------------------------------------------------------


def _num(v: Any, digits: int = 3) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        if v == 0:
            return "0"
        mag = math.floor(math.log10(abs(v)))
        return f"{v:.{max(0, digits - 1 - mag)}f}" if -4 < mag < 6 else f"{v:.{digits}g}"
    return str(v)


def _table(header: list[str], rows: Iterable[Iterable[Any]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += [
        "| " + " | ".join(_num(c) if not isinstance(c, str) else c for c in r) + " |" for r in rows
    ]
    return out


def _flatten(doc: Any, prefix: str = "") -> Iterable[tuple[str, Any]]:
    if isinstance(doc, Mapping):
        for k, v in doc.items():
            if k in ("kind", "command", "created", "meta", "git"):
                continue
            yield from _flatten(v, f"{prefix}{k}.")
    elif isinstance(doc, int | float | str | bool) and prefix:
        yield prefix.rstrip("."), doc


def _n(n: int, what: str) -> str:
    return f"{n} {what}{'s' if n != 1 else ''}"


def _pct(v: float | None) -> str:
    return "—" if v is None else f"{v:+.1f} %"


def _x(v: float | None) -> str:
    return "—" if v is None else f"{_num(v)}×"


def _meta(run: Run) -> Mapping[str, Any]:
    return run.doc.get("meta") if isinstance(run.doc.get("meta"), Mapping) else run.doc


def _commit(run: Run) -> str:
    git = _meta(run).get("git")
    if isinstance(git, Mapping) and git.get("commit"):
        return f"commit {str(git['commit'])[:7]}" + (
            " with uncommitted changes" if git.get("dirty") else ""
        )
    if isinstance(git, str) and git:
        return f"commit {git[:7]}"
    return "commit not recorded"


def _day(run: Run) -> str:
    return run.created[:10]


def _folder(run: Run) -> str:
    """The run folder (or file) a section came from, relative to the repository."""
    p = run.path
    return str(p.parent if p.name == "results.json" else p)


def _in_repo(path: str) -> bool:
    return not (path.startswith("runs/") or os.path.isabs(path) or path.startswith(".."))


_OUTPUT_FLAGS = ("--out", "--json", "--log-folder", "--log", "--out-dir")


def _inputs(command: str) -> list[str]:
    """The ``runs/…`` paths a command reads (not the ones it writes)."""
    try:
        toks = shlex.split(command)
    except ValueError:
        toks = command.split()
    found = []
    for i, t in enumerate(toks):
        val = t.split("=", 1)[-1] if t.startswith("--") else t
        written = (i and toks[i - 1] in _OUTPUT_FLAGS) or any(
            t.startswith(f + "=") for f in _OUTPUT_FLAGS
        )
        if val.startswith("runs/") and not written:
            found.append(val)
    return list(dict.fromkeys(found))


def _plant(run: Run) -> str:
    meta = _meta(run)
    env = meta.get("env_kwargs") if isinstance(meta.get("env_kwargs"), Mapping) else {}
    if env.get("plant"):
        return str(env["plant"])
    m = re.search(r"--plant[ =](\w+)", run.command)
    return m.group(1) if m else "pybullet"


def _seeds(run: Run) -> list[Any]:
    return list(_meta(run).get("seeds") or [])


def _provenance(run: Run) -> list[str]:
    """A section's record line, the command that measures it again and what that command
    needs."""
    src = _folder(run)
    when = run.created if run.created_recorded else f"{run.created} (the file's time)"
    where = (
        f"`{src}`, not in the repository (`runs/` is not committed)"
        if not _in_repo(src)
        else f"`{src}`"
    )
    lines = [f"- record of {when}, {_commit(run)}; from {where}. Regenerate with:", ""]
    cmd = run.command if run.command_recorded else f"{run.command}  # the command that writes it"
    lines += ["```bash", cmd, "```"]
    needs = _inputs(run.command) if run.command_recorded else []
    if needs:
        made = (
            " (`python train/main_job.py --out runs/main` makes them)"
            if all(n.startswith("runs/main/") for n in needs)
            else " (each made first by the command that wrote it)"
        )
        lines.append("- it reads " + ", ".join(f"`{n}`" for n in needs) + made)
    plat = _meta(run).get("platform")
    if isinstance(plat, Mapping):
        plat = ", ".join(f"{v}" for v in plat.values() if isinstance(v, str | int | float))
    if plat:
        lines.append(f"- platform: {plat}")
    return lines


# ---------------------------------------------------------------------------------------------
# an evaluation's numbers
# ---------------------------------------------------------------------------------------------


def _groups(run: Run) -> dict[tuple[str, str], list[Mapping[str, Any]]]:
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for r in run.doc.get("rows", []):
        if isinstance(r, Mapping):
            groups.setdefault((str(r.get("profile")), str(r.get("controller"))), []).append(r)
    return groups


def _mean(rs: Sequence[Mapping[str, Any]], key: str) -> float | None:
    v = [float(r[key]) for r in rs if not r.get("error") and isinstance(r.get(key), int | float)]
    return sum(v) / len(v) if v else None


def _geo(v: Sequence[float]) -> float | None:
    v = [x for x in v if x > 0]
    return math.exp(sum(map(math.log, v)) / len(v)) if v else None


def _episodes_run(run: Run) -> int:
    """Episodes an evaluation ran: its own count, else its rows less those of a selection (the
    best fixed ε's rows repeat episodes that ran as grid points)."""
    n = _meta(run).get("n_episodes")
    if isinstance(n, int):
        return n
    return sum(1 for r in run.doc.get("rows", []) if r.get("role") not in SELECTED_ROLES)


def _labels(run: Run) -> list[str]:
    ctrl = _meta(run).get("controllers")
    order = [str(c["label"]) for c in ctrl if isinstance(c, Mapping)] if ctrl else []
    seen = list(dict.fromkeys(c for _, c in _groups(run)))
    return [c for c in order if c in seen] + [c for c in seen if c not in order]


def _best_label(groups: Mapping[tuple[str, str], Any]) -> str | None:
    labels = {c for _, c in groups}
    return next((b for b in ("best-eps[oracle]", "best-eps[validation]") if b in labels), None)


def tuners_vs_baselines(run: Run) -> dict[str, Any]:
    """Per controller of an evaluation (the grid points and ε = 0 aside): the parts it ran on,
    the geometric mean of its seed-mean variance over ε = 0's and over the per-part best fixed
    ε's, on how many parts it is below the best fixed ε, and its safety stops."""
    groups = _groups(run)
    profiles = _profiles_of(run)
    best = _best_label(groups)
    roles = {c: str(rs[0].get("role", "")) for (_, c), rs in groups.items()}
    out = []
    for lab in _labels(run):
        if roles.get(lab) == "grid" or lab == "eps=0":
            continue
        r0, rb, wins, n, stops, eps_n = [], [], 0, 0, 0, 0
        for p in profiles:
            rs = groups.get((p, lab))
            if not rs:
                continue
            n += 1
            stops += sum(bool(r.get("terminated")) for r in rs)
            eps_n += len(rs)
            v = _mean(rs, "var_n2")
            v0 = _mean(groups.get((p, "eps=0"), []), "var_n2")
            vb = _mean(groups.get((p, best), []), "var_n2") if best else None
            if v is not None and v0:
                r0.append(v / v0)
            if v is not None and vb:
                rb.append(v / vb)
                wins += v < vb
        out.append(
            {
                "controller": lab,
                "role": roles.get(lab),
                "parts": n,
                "vs_eps0": _geo(r0),
                "vs_best": _geo(rb) if best else None,
                "beats_best": wins if best and lab != best else None,
                "stopped": stops,
                "episodes": eps_n,
            }
        )
    return {"profiles": len(profiles), "best": best, "rows": out}


def paper_vs_ours(run: Run) -> list[dict[str, Any]]:
    """The paper's variance and its change against ε = 0 (its Tables 2 and 5, as the data file
    holds them) beside ours, per paper part and published ε."""
    groups = _groups(run)
    out = []
    for prof, info in (run.doc.get("paper") or {}).items():
        ours: dict[float, float | None] = {}
        for (p, _c), rs in groups.items():
            r = rs[0]
            fixed = r.get("kind") == "fixed" and r.get("role") in ("baseline", "reference")
            if p == prof and fixed and isinstance(r.get("eps"), int | float):
                ours[float(r["eps"])] = _mean(rs, "var_n2")
        paper0 = next((r["var_n2"] for r in info["rows"] if r["eps"] == 0), None)
        ours0 = ours.get(0.0)
        for r in info["rows"]:
            e = float(r["eps"])
            pd = r.get("change_pct")
            if pd is None and e != 0 and paper0:
                pd = 100.0 * (r["var_n2"] / paper0 - 1.0)
            v = ours.get(e)
            out.append(
                {
                    "profile": prof,
                    "table": info.get("table"),
                    "eps": e,
                    "paper_var": r["var_n2"],
                    "paper_change": None if e == 0 else pd,
                    "ours_var": v,
                    "ours_change": (
                        None if e == 0 or v is None or not ours0 else 100.0 * (v / ours0 - 1.0)
                    ),
                }
            )
    return out


# ---------------------------------------------------------------------------------------------
# the sections, one per run
# ---------------------------------------------------------------------------------------------


@renderer("evaluation")
def _evaluation(run: Run) -> list[str]:
    groups = _groups(run)
    profiles = _profiles_of(run)
    selected = sum(1 for r in run.doc.get("rows", []) if r.get("role") in SELECTED_ROLES)
    run_ctrl = {c for (_, c), rs in groups.items() if rs[0].get("role") not in SELECTED_ROLES}
    some_parts = any(sum(1 for p in profiles if (p, c) in groups) < len(profiles) for c in run_ctrl)
    seeds = _seeds(run)
    best = _best_label(groups)
    out = [
        f"{_episodes_run(run)} episodes run: {len(profiles)} profiles, {len(run_ctrl)} "
        "controllers"
        + (" (a schedule on its own part only)" if some_parts else "")
        + f", seeds {', '.join(map(str, seeds)) or '?'}"
        + (
            f"; the {selected} rows of the best fixed ε are picked from those episodes, not run "
            "again"
            if selected
            else ""
        )
        + f"; {_plant(run)} plant. Variance = population variance of the measured normal force "
        "over the track phase outside the trim windows, seed mean; Δ = change of the seed-mean "
        "variance against that of ε = 0 with the paper's gains, or of the part's best fixed ε (the "
        "paper's sign: −60 % = 60 % lower).",
        "",
    ]

    def change(rs: Sequence[Mapping[str, Any]], ref: str | None, prof: str) -> str:
        v = _mean(rs, "var_n2")
        r = _mean(groups.get((prof, ref), []), "var_n2") if ref else None
        return _pct(100.0 * (v / r - 1.0)) if v is not None and r else "—"

    body = []
    for (prof, ctrl), rs in groups.items():
        body.append(
            [
                prof,
                ctrl,
                str(rs[0].get("role", "")),
                len(rs),
                _mean(rs, "mean_n"),
                _mean(rs, "var_n2"),
                change(rs, "eps=0", prof),
                change(rs, best, prof),
                sum(bool(r.get("terminated")) for r in rs),
            ]
        )
    out += _table(
        [
            "profile",
            "controller",
            "role",
            "seeds",
            "mean F_n [N]",
            "var [N²]",
            "Δvar vs ε=0",
            "Δvar vs best fixed",
            "stopped",
        ],
        body,
    )
    return out


@renderer("training")
def _training(run: Run) -> list[str]:
    d = run.doc
    t = d.get("training") or {}
    wall = t.get("wall_s")
    return [
        f"{d.get('algo', '?')} on the {d.get('plant', '?')} plant, {d.get('n_envs', '?')} envs, "
        f"observation version {d.get('observation_version', '?')} (`config.yml` of the run "
        "folder; the wall time includes the evaluations during training).",
        "",
        *_table(
            ["status", "decisions", "wall [min]", "of it evaluation [s]", "decisions/s"],
            [
                [
                    str(t.get("status", "—")),
                    t.get("num_timesteps"),
                    wall / 60.0 if isinstance(wall, int | float) else None,
                    t.get("eval_wall_s"),
                    t.get("env_steps_per_s"),
                ]
            ],
        ),
    ]


@renderer("bench")
def _bench(run: Run) -> list[str]:
    d = run.doc
    plants = d.get("plants") if isinstance(d.get("plants"), Mapping) else {"": d}
    out = [
        f"SurfTrack-v0 ({d.get('realism', '?')} cell) on {d.get('profile', '?')}, fastest of "
        f"{d.get('reps', '?')} repetitions; control {_num(d.get('control_hz'))} Hz, physics "
        f"{_num(d.get('physics_hz'))} Hz.",
        "",
    ]
    body = [
        [
            name or "env",
            m.get("env_cycles_per_s"),
            m.get("env_us_per_cycle"),
            m.get("real_time_factor"),
            m.get("reset_wall_s"),
        ]
        for name, m in plants.items()
        if isinstance(m, Mapping)
    ]
    out += _table(["plant", "cycles/s", "µs/cycle", "real-time factor", "reset [s]"], body)
    rest = [
        (k, v)
        for k, v in _flatten({k: v for k, v in d.items() if k != "plants"})
        if not isinstance(v, str)
    ]
    if rest:
        out += ["", *_table(["figure", "value"], rest)]
    return out


@renderer("base_install")
def _base_install(run: Run) -> list[str]:
    d = run.doc
    runs = ", ".join(str(x) for x in d.get("dry_runs", [])) or "—"
    return [
        "`pip install .` (no extras) into a fresh venv, then `surftrack-virtual-cell --free-ports` "
        "and `surftrack-drive --dry-run --max-duration 1` against it with each gain source; the "
        "check fails if torch, Stable-Baselines3, optuna, tensorboard, cma, matplotlib or tqdm is "
        "installed, or if the driver imports agents/.",
        "",
        *_table(
            ["install [s]", "whole check [s]", "dry runs", "platform"],
            [[d.get("install_s"), d.get("total_s"), runs, str(d.get("platform", "—"))]],
        ),
    ]


@renderer("identification")
def _identification(run: Run) -> list[str]:
    d = run.doc
    best = d.get("best") or {}
    sim, res = best.get("sim", {}), best.get("residuals", {})
    fixed = d.get("fixed") or {}
    out = [
        f"The cell's unknowns fitted to the paper's 15 numbers (benchmarks/identify.py; "
        f"{d.get('n_trials', '?')} candidates on the {d.get('plant', '?')} plant, "
        f"{d.get('seeds', '?')} seeds each, the best re-run with {d.get('confirm_seeds', '?')}"
        + (f"; fixed: {', '.join(f'{k}={v}' for k, v in fixed.items())}" if fixed else "")
        + f"). Best cost {_num(best.get('cost'))}; plausible cells (≤ "
        f"{_num(d.get('plausible_margin'))} × the best): {len(d.get('plausible', []))}.",
        "",
    ]
    rows = []
    for name in sorted({k.rsplit("_", 1)[0] for k in sim}):
        rows.append(
            [
                name,
                sim.get(f"{name}_var"),
                res.get(f"{name}_lnvar"),
                sim.get(f"{name}_min"),
                sim.get(f"{name}_max"),
            ]
        )
    out += _table(["run", "var [N²]", "ln(var/paper)", "min [N]", "max [N]"], rows)
    params = best.get("params", {})
    if params:
        out += ["", *_table(["unknown", "best fit"], sorted(params.items()))]
    return out


@renderer("cells_evaluation")
def _cells_evaluation(run: Run) -> list[str]:
    meta = run.doc.get("meta") or {}
    summ = meta.get("summary") or {}
    cells = meta.get("cells") or []
    seeds = meta.get("seeds") or []
    n_parts = len(meta.get("profiles") or [])
    out = [
        f"{n_parts} parts × seeds {', '.join(map(str, seeds))} × the nominal cell and "
        f"{len(cells)} drawn cells ({meta.get('cell_set', '')}; "
        f"`train/evaluate.py --cells`, agents/evaluation/cells.py). Ratios: the controller's "
        "seed-mean variance over the reference's on the same part and cell, geo-mean (p95) over "
        "the drawn (part, cell) pairs; the last column on the nominal cell alone.",
        "",
    ]
    body = [
        [
            lab,
            m.get("geo_vs_engineer"),
            m.get("p95_vs_engineer"),
            m.get("geo_vs_oracle"),
            f"{m.get('terminated')}/{m.get('n_episodes')}",
            m.get("terminates_where_engineer_survives"),
            m.get("nominal_vs_best_eps"),
        ]
        for lab, m in summ.items()
        if m.get("n_pairs")
    ]
    out += _table(
        [
            "controller",
            "× engineer's choice",
            "p95 × engineer's",
            "× oracle[part,cell]",
            "stopped",
            "stops where the engineer's does not",
            "nominal × best-eps",
        ],
        body,
    )
    shares = meta.get("schedule_shares") or []
    if shares:
        out += ["", "Exported schedules against the policy they came from (share = ln(schedule "
                "ratio) / ln(policy ratio), both × the engineer's choice on the schedule's part):",
                ""]  # fmt: skip
        out += _table(
            ["schedule", "policy", "cells", "schedule ×", "policy ×", "share"],
            [
                [e.get("schedule"), e.get("policy"), where, *(
                    (e.get(where) or {}).get(k)
                    for k in ("schedule_vs_engineer", "policy_vs_engineer", "share"))]
                for e in shares
                for where in ("drawn", "nominal")
            ],
        )  # fmt: skip
    if cells:
        keys = ["label", "stiffness_scale", "cmd_latency_cycles", "friction", "damping_n_s_mm"]
        out += ["", *_table(["cell", "k × nominal", "latency", "μ", "damping"],
                            [[c.get(k) for k in keys] for c in cells])]  # fmt: skip
    return out


def _score_rows(block: Mapping[str, Any]) -> list[list[Any]]:
    return [
        [
            lab,
            m.get("pairs"),
            m.get("geo_vs_oracle"),
            m.get("p95_vs_oracle"),
            m.get("geo_vs_fair_robust"),
            m.get("stops_where_oracle_survives"),
            f"{m.get('episodes_stopped')}/{m.get('episodes')}",
        ]
        for lab, m in block.items()
        if m.get("pairs")
    ]


_SCORE_HEAD = [
    "controller",
    "pairs",
    "× oracle (geo)",
    "p95 × oracle",
    "× fair robust",
    "stops where the oracle survives",
    "episodes stopped",
]


@renderer("prior_tuner_score")
def _prior_tuner_score(run: Run) -> list[str]:
    d = run.doc
    cells = d.get("cells") or []
    pc = d.get("paper_consistent") or []
    ev = (d.get("meta") or {}).get("evaluation_command")
    out = [
        f"The evaluation across cells scored as the issue scores (`benchmarks/prior_tuner.py`): "
        f"{len(cells)} cells drawn from the plausible set with the seed {d.get('cell_seed')}; a "
        "(part, cell) pair finishes when no seed stopped, ratios are geo-means over the pairs "
        "where both finish, the oracle is the best finishing ε × K_p grid point of the pair, "
        "stops are counted apart. Pairs with no surviving grid point: "
        f"{len(d.get('pairs_without_survivor') or [])}.",
        "",
    ]
    if ev:
        out += ["The evaluation it reads:", "", "```bash", str(ev), "```", ""]
    out += ["**All drawn cells**", "", *_table(_SCORE_HEAD, _score_rows(d.get("drawn") or {}))]
    out += [
        "",
        f"**The paper-consistent cells** ({len(pc)}: {', '.join(pc) or 'none'})",
        "",
        *_table(_SCORE_HEAD, _score_rows(d.get("paper_consistent_cells") or {})),
    ]
    nom = d.get("nominal_vs_best_eps") or {}
    if nom:
        out += ["", "**The nominal cell, × the per-part best fixed ε (the paper's gains)**", ""]
        out += _table(
            ["controller", "parts", "× best fixed ε (geo)", "worst part", "stops"],
            [
                [
                    c,
                    m.get("parts"),
                    m.get("geo_vs_best_eps"),
                    "—" if not m.get("worst") else f"{m['worst'][0]} {m['worst'][1]:.2f}",
                    m.get("stops"),
                ]
                for c, m in nom.items()
            ],
        )
    g = d.get("guard_cost_nominal")
    if g:
        out += [
            "",
            f"The guard's cost on the nominal cell (fixed ε, guarded / unguarded variance): "
            f"geo-mean {_num(g.get('geo'), 4)}, worst {_num(g.get('max'), 4)}.",
        ]
    pa = d.get("plant_agreement") or {}
    if pa:
        out += ["", "**PyBullet against the servo plant** (the same cells and seeds)", ""]
        out += _table(
            ["controller", "pairs", "PyBullet / servo (geo)", "seed spread (median)"],
            [
                [c, m.get("pairs"), m.get("geo_other_over_this"), m.get("seed_spread_median")]
                for c, m in pa.items()
            ],
        )
    return out


@renderer("plant_agreement")
def _plant_agreement(run: Run) -> list[str]:
    table = run.doc.get("table", [])
    ok = sum(bool(r.get("ok")) for r in table)
    out = [
        "The servo plant against the PyBullet plant, the same seeds (variance seed means; ok ="
        " within 1 % or the seed-to-seed spread, means within 1e-3 N): "
        f"{ok}/{len(table)} settings ok.",
        "",
    ]
    body = [
        [
            r.get("group"),
            r.get("profile"),
            r.get("controller"),
            r.get("var_pybullet_n2"),
            r.get("var_servo_n2"),
            _pct(100.0 * r["var_rel_diff"]) if r.get("var_rel_diff") is not None else "—",
            _pct(100.0 * r["seed_spread"]) if r.get("seed_spread") is not None else "—",
            "yes" if r.get("ok") else "no",
        ]
        for r in table
    ]
    return out + _table(
        ["set", "profile", "controller", "var PyBullet", "var servo", "Δ", "seed spread", "ok"],
        body,
    )


def _generic(run: Run) -> list[str]:
    items = list(_flatten(run.doc))
    if not items:
        return ["(no numbers in the document)"]
    return _table(["figure", "value"], items)


def _subject(run: Run) -> str:
    """What a section measured, for its title: the profiles, plant and seeds of an evaluation,
    the bench's part, the training's plant."""
    if run.kind in ("evaluation", "cells_evaluation"):
        profs = _profiles_of(run)
        what = ", ".join(profs[:2]) + (f" and {len(profs) - 2} more" if len(profs) > 2 else "")
        n = len(_seeds(run))
        cells = len(_meta(run).get("cells") or [])
        return (
            what
            + (f" × {cells} drawn cells" if run.kind == "cells_evaluation" else "")
            + f" — {_plant(run)} plant, {n} seed{'s' if n != 1 else ''}"
        )
    if run.kind == "bench":
        return str(run.doc.get("profile", ""))
    if run.kind == "training":
        return f"{run.doc.get('algo', '')}, {run.doc.get('plant', '')} plant"
    return ""


def _title(run: Run) -> str:
    title = TITLES.get(run.kind, run.kind.replace("_", " ").capitalize())
    what = _subject(run)
    return f"{title}{': ' + what if what else ''} (`{_folder(run)}`, {_day(run)})"


def _anchor(heading: str) -> str:
    """GitHub's anchor of a heading."""
    s = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return "#" + s.replace(" ", "-")


# ---------------------------------------------------------------------------------------------
# at a glance
# ---------------------------------------------------------------------------------------------


def _latest(runs: Iterable[Run], key: Callable[[Run], Any] = lambda r: 0) -> Run | None:
    runs = list(runs)
    return max(runs, key=lambda r: (key(r), r.created)) if runs else None


def headline(runs: Sequence[Run]) -> dict[str, Any]:
    """The figures a reader wants first, each from the run that measures it best: the
    evaluation over the most parts, the evaluation across the most (part, cell) pairs, the
    evaluation of the paper's parts with the most seeds, the newest bench and training run."""
    evals = [r for r in runs if r.kind == "evaluation" and r.doc.get("rows")]
    main = _latest(evals, lambda r: len(_profiles_of(r)))
    cells = _latest(
        (r for r in runs if r.kind == "cells_evaluation"),
        lambda r: len(_profiles_of(r)) * (1 + len(_meta(r).get("cells") or [])),
    )
    paper = _latest(
        (r for r in evals if r.doc.get("paper")),
        lambda r: (sum(x["ours_var"] is not None for x in paper_vs_ours(r)), len(_seeds(r))),
    )
    bench = _latest(r for r in runs if r.kind == "bench")
    train = _latest(r for r in runs if r.kind == "training")
    out: dict[str, Any] = {}
    if main is not None:
        out["tuners"] = {"run": main, **tuners_vs_baselines(main)}
    if cells is not None:
        summ = _meta(cells).get("summary") or {}
        out["cells"] = {
            "run": cells,
            "rows": [
                {
                    "controller": lab,
                    "vs_oracle": m.get("geo_vs_oracle"),
                    "vs_engineer": m.get("geo_vs_engineer"),
                    "stopped": m.get("terminated"),
                    "episodes": m.get("n_episodes"),
                    "stops_where_engineer_does_not": m.get("terminates_where_engineer_survives"),
                }
                for lab, m in summ.items()
                if isinstance(m, Mapping) and m.get("n_pairs")
            ],
        }
    if paper is not None:
        out["paper"] = {"run": paper, "rows": paper_vs_ours(paper)}
    if bench is not None or train is not None:
        out["speed"] = {"bench": bench, "train": train, "main": main}
    return out


def _speed_rows(bench: Run) -> tuple[list[list[Any]], float | None]:
    d = bench.doc
    plants = d.get("plants") if isinstance(d.get("plants"), Mapping) else {"": d}
    rows = [
        [name or "env", m.get("env_cycles_per_s"), m.get("real_time_factor")]
        for name, m in plants.items()
        if isinstance(m, Mapping)
    ]
    speedup = d.get("servo_speedup")
    if speedup is None and {"servo", "pybullet"} <= set(plants):
        a, b = plants["servo"].get("env_cycles_per_s"), plants["pybullet"].get("env_cycles_per_s")
        speedup = a / b if a and b else None
    return rows, speedup


def _plot_links(run: Run, base: str, only: Callable[[str], bool] = lambda s: True) -> str:
    shown = {cap: p for cap, p in run.plots.items() if only(cap)}
    links = [f"[{cap}]({_link(p, base)})" for cap, p in shown.items()]
    if not links:
        return "Plots: none in the run folder."
    where = "" if all(_in_repo(p) for p in run.plots.values()) else " (in the run folder)"
    note = (
        f" Redrawn: drawn from the run's results.json after the run, by `python -m "
        f"agents.evaluation.plots {_folder(run)}/results.json` (today's plots of the run's "
        "numbers)."
        if any(cap.endswith(REDRAWN) for cap in shown)
        else ""
    )
    return "Plots" + where + ": " + ", ".join(links) + "." + note


def _record(run: Run, sections: Mapping[int, str]) -> str:
    title = sections.get(id(run), "")
    return (
        f"Record of {_day(run)}, {_commit(run)} (`{_folder(run)}`); its command and every row: "
        f"[its section]({_anchor(title)})."
    )


def _glance(h: Mapping[str, Any], sections: Mapping[int, str], base: str) -> list[str]:
    lines = ["## At a glance", ""]
    lines += [
        "Records, not live numbers: each item names its run, its date and commit, and links the "
        "section below that gives the command measuring it again. Variance is that of the "
        "measured normal force over the track; a ratio is a controller's seed-mean variance over "
        "the reference's on the same part, geometric mean over the parts.",
        "",
    ]
    t = h.get("tuners")
    if t:
        run = t["run"]
        lines += [f"### The tuners against the baselines over the {t['profiles']} parts", ""]
        sentences = _tuner_sentences(t)
        lines += [f"- {s}." for s in sentences] + [""] if sentences else []
        lines += _table(
            [
                "controller",
                "parts",
                "× ε = 0",
                "× best fixed ε",
                "below the best fixed ε on",
                "stopped",
            ],
            [
                [
                    r["controller"]
                    + (" (the best fixed ε)" if r["controller"] == t["best"] else ""),
                    r["parts"],
                    _x(r["vs_eps0"]),
                    _x(r["vs_best"]),
                    f"{r['beats_best']}/{r['parts']}" if r["beats_best"] is not None else "—",
                    f"{r['stopped']}/{r['episodes']}",
                ]
                for r in t["rows"]
            ],
        )
        lines += [
            "",
            f"{_plant(run)} plant, seeds {', '.join(map(str, _seeds(run)))}; the best fixed ε is "
            "per part the ε (paper gains) of the grid and the baselines with the lowest variance, "
            "chosen on the episodes it is scored on (an oracle bound for one fixed ε). "
            + _plot_links(run, base, lambda c: not c.startswith("force")),
            "",
            _record(run, sections),
            "",
        ]
    c = h.get("cells")
    if c:
        run = c["run"]
        n_cells = len(_meta(run).get("cells") or [])
        lines += [
            f"### Across cells: {len(_profiles_of(run))} parts × the nominal cell and {n_cells} "
            f"drawn cell{'s' if n_cells != 1 else ''}",
            "",
        ]
        lines += _table(
            [
                "controller",
                "× oracle[part, cell]",
                "× engineer's choice",
                "stopped",
                "stops where the engineer's choice does not",
            ],
            [
                [
                    r["controller"],
                    _x(r["vs_oracle"]),
                    _x(r["vs_engineer"]),
                    f"{r['stopped']}/{r['episodes']}",
                    r["stops_where_engineer_does_not"],
                ]
                for r in c["rows"]
            ],
        )
        lines += [
            "",
            f"{_plant(run)} plant; the cells: {_meta(run).get('cell_set', '?')}. The oracle is "
            "the best grid point per (part, cell), chosen on those episodes; the engineer's "
            "choice is the grid's best ε × K_p per part on the nominal cell, run unchanged. "
            + _plot_links(run, base),
            "",
            _record(run, sections),
            "",
        ]
    p = h.get("paper")
    if p and p["rows"]:
        run = p["run"]
        n = len(_seeds(run))
        lines += ["### The paper's tables beside ours", ""]
        lines += _table(
            ["part", "ε", "paper var [N²]", "ours", "paper Δ vs ε = 0", "ours Δ"],
            [
                [
                    f"{r['profile']} ({r['table']})",
                    f"{r['eps']:g}",
                    r["paper_var"],
                    r["ours_var"],
                    _pct(r["paper_change"]),
                    _pct(r["ours_change"]),
                ]
                for r in p["rows"]
            ],
        )
        lines += [
            "",
            f"Ours: the paper's gains, {_plant(run)} plant, mean of {n} seed{'s' if n != 1 else ''}"
            "; the paper's: surftrack_env/paper.py (its Tables 2 and 5; the Δ the paper did not "
            "print is computed from its variances). "
            + _plot_links(run, base, lambda c: c.startswith("force")),
            "",
            _record(run, sections),
            "",
        ]
    s = h.get("speed")
    if s:
        lines += ["### Speed and times", ""]
        if s["bench"] is not None:
            rows, speedup = _speed_rows(s["bench"])
            lines += _table(["plant", "control cycles/s", "× real time"], rows)
            lines += [
                "",
                f"The servo plant: {_x(speedup)} the cycles/s of the PyBullet plant "
                f"({s['bench'].doc.get('realism', '?')} cell, {s['bench'].doc.get('profile', '?')}"
                "). " + _plot_links(s["bench"], base) + " " + _record(s["bench"], sections),
                "",
            ]
        tr = s["train"]
        if tr is not None:
            tt = tr.doc.get("training") or {}
            lines += [
                f"Training: {_num(tt.get('num_timesteps'))} decisions in "
                f"{_num((tt.get('wall_s') or 0) / 60.0)} min on the {tr.doc.get('plant')} plant "
                f"({tr.doc.get('n_envs')} envs, {_num(tt.get('env_steps_per_s'))} decisions/s). "
                + _record(tr, sections),
                "",
            ]
        m = s["main"]
        if m is not None and isinstance(_meta(m).get("wall_s"), int | float):
            lines += [
                f"Evaluation: {_episodes_run(m)} episodes in {_num(_meta(m)['wall_s'] / 60.0)} "
                f"min on the {_plant(m)} plant (`{_folder(m)}`).",
                "",
            ]
        lines += [
            "Timings depend on the machine and on what else ran on it at the time.",
            "",
        ]
    return lines


def _tuner_sentences(t: Mapping[str, Any], short: bool = False) -> list[str]:
    """One sentence per learned controller that ran on every part (``short``: the README's)."""
    out = []
    for r in t["rows"]:
        if r["role"] != "learned" or r["parts"] != t["profiles"] or r["vs_eps0"] is None:
            continue
        if short:
            s = f"`{r['controller']}` {_x(r['vs_eps0'])} ε = 0"
            if r["vs_best"] is not None:
                s += (
                    f" and {_x(r['vs_best'])} the best fixed ε, below it on {r['beats_best']} "
                    f"of {r['parts']} parts"
                )
        else:
            s = f"`{r['controller']}`: {_x(r['vs_eps0'])} the variance of ε = 0"
            if r["vs_best"] is not None:
                s += (
                    f" and {_x(r['vs_best'])} the per-part best fixed ε; below the best fixed "
                    f"ε on {r['beats_best']} of {r['parts']} parts"
                )
        out.append(s)
    return out


def readme_block(runs: Sequence[Run]) -> str:
    """The README's results block (between the markers): the headline numbers in a few lines."""
    h = headline(runs)
    lines = [
        README_BEGIN,
        "<!-- generated by benchmarks/results.py (see docs/results.md): do not edit by hand -->",
        "",
        "Records, each with its run, date, commit and the command that measures it again, in "
        "[docs/results.md](docs/results.md):",
        "",
    ]
    t = h.get("tuners")
    if t:
        run = t["run"]
        parts = (
            "; ".join(_tuner_sentences(t, short=True)) or "no learned controller ran on every part"
        )
        lines.append(
            f"- **Tuners against the baselines** ({t['profiles']} parts, {_plant(run)} plant, "
            f"{_n(len(_seeds(run)), 'seed')}; `{_folder(run)}`, {_day(run)}, {_commit(run)}; geo-mean "
            f"variance ratios): {parts}."
        )
    c = h.get("cells")
    if c:
        run = c["run"]
        items = [
            f"`{r['controller']}` {_x(r['vs_oracle'])}, {r['stopped']}/{r['episodes']} stopped"
            for r in c["rows"]
            if not r["controller"].startswith("oracle")  # 1× by definition
        ]
        lines.append(
            f"- **Across cells** ({len(_profiles_of(run))} parts × the nominal and "
            f"{len(_meta(run).get('cells') or [])} drawn cells, {_plant(run)} plant; "
            f"`{_folder(run)}`, {_day(run)}, {_commit(run)}), variance × the per-(part, cell) "
            "oracle: " + "; ".join(items) + "."
        )
    p = h.get("paper")
    if p and p["rows"]:
        run = p["run"]
        items = [
            f"{r['profile']} ε {r['eps']:g}: paper {_pct(r['paper_change'])}, ours "
            f"{_pct(r['ours_change'])}"
            for r in p["rows"]
            if r["eps"] != 0
        ]
        lines.append(
            f"- **The paper's tables** (variance change against ε = 0; ours: {_plant(run)} plant, "
            f"{_n(len(_seeds(run)), 'seed')}, `{_folder(run)}`, {_day(run)}): "
            + "; ".join(items)
            + "."
        )
    s = h.get("speed")
    if s:
        items = []
        if s["bench"] is not None:
            rows, speedup = _speed_rows(s["bench"])
            items += [
                f"{name} {_num(cps)} control cycles/s ({_num(rtf)}× real time)"
                for name, cps, rtf in rows
            ]
            items.append(
                f"the servo plant {_x(speedup)} faster (`{_folder(s['bench'])}`, {_day(s['bench'])})"
            )
        tr = s["train"]
        if tr is not None:
            tt = tr.doc.get("training") or {}
            items.append(
                f"training {_num(tt.get('num_timesteps'))} decisions in "
                f"{_num((tt.get('wall_s') or 0) / 60.0)} min on the {tr.doc.get('plant')} plant, "
                f"{tr.doc.get('n_envs')} envs (`{_folder(tr)}`, {_day(tr)})"
            )
        m = s["main"]
        if m is not None and isinstance(_meta(m).get("wall_s"), int | float):
            items.append(
                f"the evaluation {_num(_meta(m)['wall_s'] / 60.0)} min for {_episodes_run(m)} "
                f"episodes on the {_plant(m)} plant"
            )
        lines.append("- **Speed and times** (this project's machine): " + "; ".join(items) + ".")
    lines += ["", README_END]
    return "\n".join(lines) + "\n"


def write_readme(path: Path, block: str) -> None:
    """Replace the block between the markers in ``path`` with ``block``.

    Raises:
        ResultsError: the file has no pair of markers.
    """
    text = path.read_text(encoding="utf-8")
    a, b = text.find(README_BEGIN), text.find(README_END)
    if a < 0 or b < a:
        raise ResultsError(f"{path}: no {README_BEGIN} … {README_END} block to rewrite")
    path.write_text(text[:a] + block.rstrip("\n") + text[b + len(README_END) :], encoding="utf-8")


def readme_block_of(text: str) -> str | None:
    """The results block of a README's text (markers included), or None."""
    a, b = text.find(README_BEGIN), text.find(README_END)
    return text[a : b + len(README_END)] + "\n" if 0 <= a < b else None


# ---------------------------------------------------------------------------------------------
# the page
# ---------------------------------------------------------------------------------------------

REPLAY = "python benchmarks/results.py --from docs/results_data.json --readme README.md --out docs/results.md"


def render(runs: list[Run], command: str | Sequence[str], base: str = "docs") -> str:
    """The page: how it is made, at a glance, then one section per measurement. ``command`` is
    the command that generated it from the run folders (a list: its arguments); ``base`` is
    the folder the page lives in, for its links (relative to the repository)."""
    if not isinstance(command, str):
        command = shlex.join(["python", "benchmarks/results.py", *command])
    order = {k: i for i, k in enumerate(KIND_ORDER)}
    runs = sorted(runs, key=lambda r: (order.get(r.kind, len(order)), r.kind, r.created))
    titles: dict[int, str] = {}
    used: dict[str, int] = {}
    for run in runs:
        t = _title(run)
        used[t] = used.get(t, 0) + 1
        titles[id(run)] = t if used[t] == 1 else f"{t} ({used[t]})"
    lines = [
        "# Results",
        "",
        "<!-- generated by benchmarks/results.py: do not edit by hand; regenerate with the "
        "commands below -->",
        "",
        "Every number on this page is read from a run folder or a measurement file; none is "
        "typed by hand. The run folders are not in the repository (`runs/` is not committed), so "
        "every section is a **record**: it names its date, its commit and the command that "
        "measures it again. The page was made from the run folders by",
        "",
        "```bash",
        command,
        "```",
        "",
        "which also wrote `docs/results_data.json` (what was rendered, with each run's command, "
        "date and commit), copied the plots into `docs/img/` and rewrote the README's results "
        "block. On a clone, the same page and block again from that file:",
        "",
        "```bash",
        REPLAY,
        "```",
        "",
        "To add a measurement, run its command and add its folder or file to the first command. "
        "Measurements whose runs are gone (older ablations) are in "
        "[docs/history.md](history.md), each with its command and date. Unless a section says "
        "otherwise, everything ran on the project's shared 2-core machine: timings depend on what "
        "else ran there at the time.",
        "",
    ]
    lines += _glance(headline(runs), titles, base)
    lines += ["## The runs, section by section", ""]
    for run in runs:
        lines += [f"### {titles[id(run)]}", ""]
        lines += _provenance(run)
        lines += ["", *_RENDERERS.get(run.kind, _generic)(run), ""]
        if run.plots:
            lines += [_plot_links(run, base), ""]
    return "\n".join(lines).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    """Entry point (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="*", help="run folders and measurement JSON files")
    ap.add_argument(
        "--from",
        dest="from_data",
        metavar="FILE",
        help="render from a data file of --data instead of run folders",
    )
    ap.add_argument("--data", metavar="FILE", help="also write what was rendered into FILE")
    ap.add_argument("--img-dir", metavar="DIR", help="copy the linked plots into DIR")
    ap.add_argument("--readme", metavar="FILE", help="rewrite FILE's results block")
    ap.add_argument("--out", metavar="FILE", help="write the page to FILE (default: stdout)")
    args = ap.parse_args(argv)  # fmt: skip
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s", stream=sys.stderr)
    if bool(args.runs) == bool(args.from_data):
        ap.error("give RUN folders or --from FILE (one of the two)")
    out = Path(args.out) if args.out else None
    base = str(_repo_path(out.parent)) if out is not None else "docs"
    base = "" if base == "." else base
    try:
        if args.from_data:
            if args.img_dir or args.data:
                ap.error("--img-dir and --data need RUN folders")
            runs, command = read_data(Path(args.from_data))
        else:
            runs = load_runs(args.runs)
            rel = [str(relativise(str(Path(p).resolve()))) for p in args.runs]
            tail = []
            for flag, v in (("--img-dir", args.img_dir), ("--data", args.data),
                            ("--readme", args.readme), ("--out", args.out)):  # fmt: skip
                if v:
                    tail += [flag, str(relativise(str(Path(v).resolve())))]
            command = shlex.join(["python", "benchmarks/results.py", *rel, *tail])
            runs = prune_plots(runs)
            if args.img_dir:
                runs = speed_plots(copy_plots(runs, Path(args.img_dir)), Path(args.img_dir))
            if args.data:
                write_data(runs, command, Path(args.data))
        page = render(runs, command, base)
        if args.readme:
            write_readme(Path(args.readme), readme_block(runs))
    except ResultsError as exc:
        print(f"results.py: {exc}", file=sys.stderr)
        return 2
    if out is not None:
        out.write_text(page, encoding="utf-8")
    else:
        sys.stdout.write(page)
    return 0


if __name__ == "__main__":
    sys.exit(main())
