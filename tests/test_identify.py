"""surftrack-identify (agents/identify/, train/identify.py): the prior, the summaries' physics,
the simulation store (reuse, Ctrl-C), the go/no-go and the bad inputs; a slow end-to-end
identification of a simulated pass of a known cell."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agents.identify import prior as P  # noqa: N812  (the prior, as in the papers)
from agents.identify.inference import decide, misfit
from agents.identify.pipeline import IdentifyInputError, read_logs
from agents.identify.store import HOLDOUT_BASE, PassSpec, SimStore
from agents.identify.summaries import SUMMARY_NAMES, SummaryError, pass_summaries
from agents.pools import open_executor
from surftrack_env.cells import CellDraw, draw_cells
from surftrack_env.ident_pass import IdentPassConfig
from surftrack_env.pass_log import read_pass_log, write_pass_log
from surftrack_env.sim.ident import simulate_identification_pass
from train.identify import BAD_INPUT, NO_FIT, main


def _pass(scale: float = 1.0, latency: int = 1, seed: int = 1, path: Path | None = None, **kw):
    cell = CellDraw(index=0, stiffness_scale=scale, cmd_latency_cycles=latency, **kw)
    return simulate_identification_pass(cell.options("exp1"), settings="exp1", seed=seed, path=path)


@pytest.fixture(scope="module")
def log_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("ident") / "pass.csv"
    _pass(1.2, 2, seed=3, path=p)
    return p


# ------------------------------------------------------------------------------ the prior


def test_prior_draws_are_the_cells_tables_draws_and_round_trip():
    assert P._check_same_as_draw_cells()
    cells = draw_cells(5, 11)
    th = P.draw_theta(range(5), 11)
    for c, row in zip(cells, th, strict=True):
        assert np.allclose(P.theta_of_cell(c), row)
        back = P.cell_of_theta(row, index=c.index)
        assert back == c
    assert P.NAMES[: len(P.CONTINUOUS)] == P.CONTINUOUS  # MNPE: continuous first
    assert set(P.NAMES) == set(P.prior_ranges())
    assert P.choices_of("cmd_latency_cycles") == (1, 2, 3)


def test_sbi_prior_samples_lie_in_the_table():
    import torch

    torch.manual_seed(0)
    s = P.sbi_prior().sample((500,)).numpy()
    for j, k in enumerate(P.NAMES):
        if k in P.CONTINUOUS:
            lo, hi = P.prior_ranges()[k]
            assert lo <= s[:, j].min() and s[:, j].max() <= hi
        else:
            assert set(np.unique(s[:, j]).astype(int)) == set(range(len(P.choices_of(k))))


# ------------------------------------------------------------------------------ the summaries


def _s(lg) -> dict[str, float]:
    return dict(zip(SUMMARY_NAMES, pass_summaries(lg), strict=True))


def test_summaries_read_the_physics():
    """The relay's period and the read's lag grow with the loop delay; the static stiffness and
    the relay's swing with the series stiffness (ident_pass.py's triangle-wave model)."""
    lat1, lat3 = _s(_pass(1.0, 1)), _s(_pass(1.0, 3))
    soft, stiff = _s(_pass(0.6, 2)), _s(_pass(1.8, 2))
    assert lat3["relay0_half_period_s"] > lat1["relay0_half_period_s"]
    assert lat3["relay_delay_s"] > lat1["relay_delay_s"] + 0.01  # ≥ 1 cycle per 2 cycles
    assert lat3["q_lag_cycles"] == pytest.approx(lat1["q_lag_cycles"] + 2, abs=0.3)
    assert stiff["relay1_swing_n"] > soft["relay1_swing_n"]
    assert stiff["k_static_n_mm"] > 2.5 * soft["k_static_n_mm"]
    # the force per mm of command is the series stiffness (19 N/mm × scale) within 15 %
    assert soft["k_static_n_mm"] == pytest.approx(0.6 * 19.0, rel=0.15)
    assert stiff["step_up_t50_s"] < soft["step_up_t50_s"]
    # the CS8's 4 ms ramp delays the servo within a cycle: q_lag's fractional part moves
    ramp = _s(_pass(1.0, 1, cmd_interpolation="cs8_4ms"))
    assert 0.3 < ramp["q_lag_cycles"] - lat1["q_lag_cycles"] < 0.9
    assert ramp["q_lag_cos"] < lat1["q_lag_cos"] - 0.5
    # the softest cells, whose first relay levels cycle slower than a level lasts, are
    # summarised too (a cell of the prior the pass could not summarise could not be identified)
    softest = _s(_pass(0.5, 2, friction=0.7, damping_n_s_mm=0.04))
    assert softest["relay0_half_period_s"] >= lat1["relay0_half_period_s"]


def test_summaries_refuse_a_pass_without_its_segments():
    lg = _pass(1.0, 1)
    c = dict(lg.columns)
    n = int(np.flatnonzero(np.asarray(lg.segment) == 5)[0])  # the relay's first cycle
    cut = {k: v[:n] for k, v in c.items()}
    short = type(lg)(path=None, header=lg.header, columns=cut, summary=None, truncated=True)
    with pytest.raises(SummaryError, match="relay"):
        pass_summaries(short)


# ------------------------------------------------------------------------------ the store


def _toy(cell_options, spec, seed):
    """A toy of the summaries (not the pass): fast, for the store's mechanics."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=len(SUMMARY_NAMES))
    x[0] = cell_options["stiffness_n_mm"]
    return x


class _Boom:
    """A toy that raises KeyboardInterrupt at its n-th call (Ctrl-C mid-way)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.calls = 0

    def __call__(self, cell_options, spec, seed):
        self.calls += 1
        if self.calls >= self.n:
            raise KeyboardInterrupt
        return _toy(cell_options, spec, seed)


def _spec() -> PassSpec:
    return PassSpec(settings="exp1", profile="exp1", identification=IdentPassConfig().to_dict())


def test_store_reuses_its_simulations_and_keeps_them_on_ctrl_c(tmp_path):
    st = SimStore(tmp_path, _spec(), seed=0, simulator_id="toy")
    boom = _Boom(26)
    with open_executor(1) as ex, pytest.raises(KeyboardInterrupt):
        st.ensure(range(60), ex, chunk=10, simulator=boom)
    kept = st.load()
    assert len(kept["index"]) == 25  # two whole chunks and the five finished after them
    assert sorted(kept["index"].tolist()) == list(range(25))
    with open_executor(1) as ex:
        assert st.ensure(range(60), ex, chunk=10, simulator=_toy) == 35
        assert st.ensure(range(60), ex, chunk=10, simulator=_toy) == 0  # reused
    d = st.load()
    assert len(d["index"]) == 60 and np.all(d["ok"])
    # the cell of simulation i is the plausible draw i, whichever run simulated it
    assert np.allclose(d["theta"], P.draw_theta(range(60), 0))
    # another pass configuration is another store
    other = PassSpec("exp1", "exp1", IdentPassConfig(relay_level_s=1.0).to_dict())
    assert SimStore(tmp_path, other, seed=0, simulator_id="toy").path != st.path


# ------------------------------------------------------------------------------ go / no-go


@pytest.fixture(scope="module")
def prior_sims(tmp_path_factory):
    """Real simulated passes of 40 plausible cells (training) and 20 held out."""
    st = SimStore(tmp_path_factory.mktemp("sims"), _spec(), seed=0)
    with open_executor(1) as ex:
        st.ensure([*range(40), *range(HOLDOUT_BASE, HOLDOUT_BASE + 20)], ex, chunk=20)
    d = st.load()
    tr = d["index"] < HOLDOUT_BASE
    return d["x"][tr & d["ok"]], d["x"][~tr & d["ok"]]


def test_a_log_outside_the_prior_is_a_no_go(prior_sims):
    """A cell 4× the nominal stiffness (twice the table's top) fits no cell of the prior; a cell
    of the table does."""
    x_tr, x_ho = prior_sims
    far = pass_summaries(_pass(4.0, 1, seed=5))
    m = misfit(far, x_tr, x_ho)
    assert not m.fits and "k_static_n_mm" in m.outside
    d = decide(m, np.column_stack([np.full((50, 1), 1.0), np.zeros((50, len(P.NAMES) - 1))]))
    assert not d.go and "no cell of the prior fits" in d.verdict
    inside = pass_summaries(_pass(1.1, 2, seed=6))
    assert misfit(inside, x_tr, x_ho).fits


def test_a_wide_posterior_is_a_no_go_with_the_safe_setting():
    n = len(SUMMARY_NAMES)
    m = misfit(
        np.zeros(n),
        np.random.default_rng(0).normal(size=(400, n)),
        np.random.default_rng(1).normal(size=(50, n)),
    )
    assert m.fits
    rng = np.random.default_rng(2)
    wide = np.column_stack(
        [
            rng.uniform(0.5, 2.0, 500),
            np.zeros((500, 4)),
            rng.integers(0, 3, 500),
            np.zeros((500, 2)),
        ]
    )
    d = decide(m, wide)
    assert not d.go and "too wide" in d.verdict and "safe setting" in d.verdict
    narrow = wide.copy()
    narrow[:, 0] = rng.normal(1.2, 0.02, 500)
    narrow[:, 5] = 1
    assert decide(m, narrow).go


# ------------------------------------------------------------------------------ bad input


def _rewrite(src: Path, dst: Path, edit) -> Path:
    lines = src.read_text(encoding="utf-8").split("\n")
    dst.write_text("\n".join(edit(lines)), encoding="utf-8")
    return dst


def _run_bad(tmp_path: Path, log: Path, *extra: str) -> tuple[int, str]:
    out = tmp_path / "out"
    rc = main(
        [
            str(log),
            "--out",
            str(out),
            "--sims",
            str(tmp_path / "sims"),
            "--simulations",
            "50",
            "--holdout",
            "0",
            *extra,
        ]
    )
    assert not (out / "posterior.json").exists()  # nothing half-written
    return rc, str(out)


@pytest.mark.parametrize(
    "name, edit, message",
    [
        ("truncated", lambda ls: ls[:-30], "truncated"),
        (
            "corrupt",
            lambda ls: [*ls[:100], ls[100].replace(",", ",abc,", 1), *ls[101:]],
            "corrupt row",
        ),
        ("gap", lambda ls: ls[:100] + ls[101:], "gap in the cycle count"),
    ],
)
def test_broken_logs_are_refused(tmp_path, capsys, log_file, name, edit, message):
    bad = _rewrite(log_file, tmp_path / f"{name}.csv", edit)
    rc, _ = _run_bad(tmp_path, bad)
    assert rc == BAD_INPUT
    assert message in capsys.readouterr().err


def test_a_log_without_contact_or_of_other_settings_is_refused(tmp_path, capsys, log_file):
    lg = read_pass_log(log_file)
    cols = dict(lg.columns)
    cols["force_n"] = np.zeros_like(cols["force_n"])  # the ball never touched
    meta = {
        k: v
        for k, v in lg.header.items()
        if k not in ("schema", "source", "columns", "text_columns")
    }
    cols["segment"] = np.asarray(lg.segment)
    p = write_pass_log(tmp_path / "nocontact.csv", cols, "sim", meta, lg.summary)
    assert _run_bad(tmp_path, p)[0] == BAD_INPUT
    assert "no contact" in capsys.readouterr().err
    # another set-point than the settings' (a pass driven with --force-d-n)
    meta2 = json.loads(json.dumps(meta))
    meta2["config"]["force_d_n"] = 9.0
    p2 = write_pass_log(
        tmp_path / "fd.csv",
        dict(lg.columns, segment=np.asarray(lg.segment)),
        "sim",
        meta2,
        lg.summary,
    )
    assert _run_bad(tmp_path, p2)[0] == BAD_INPUT
    assert "F_d = 9 N" in capsys.readouterr().err
    # no identification pass at all
    meta3 = {k: v for k, v in meta.items() if k != "identification"}
    p3 = write_pass_log(
        tmp_path / "plain.csv",
        dict(lg.columns, segment=np.asarray(lg.segment)),
        "sim",
        meta3,
        lg.summary,
    )
    with pytest.raises(IdentifyInputError, match="not an identification pass"):
        read_logs([p3])
    # two logs of different passes
    meta4 = json.loads(json.dumps(meta))
    meta4["identification"]["relay_level_s"] = 1.0
    p4 = write_pass_log(
        tmp_path / "other.csv",
        dict(lg.columns, segment=np.asarray(lg.segment)),
        "sim",
        meta4,
        lg.summary,
    )
    with pytest.raises(IdentifyInputError, match="identify logs of one pass"):
        read_logs([log_file, p4])


def test_a_log_of_another_pass_than_the_store_is_refused(tmp_path, capsys, log_file):
    other = PassSpec("exp1", "exp1", IdentPassConfig(relay_level_s=1.0).to_dict())
    st = SimStore(tmp_path / "sims", other, seed=0)
    rc, _ = _run_bad(tmp_path, log_file, "--store", str(st.path))
    assert rc == BAD_INPUT
    assert "a log of another cell set-up or settings" in capsys.readouterr().err


# ------------------------------------------------------------------------------ end to end


@pytest.mark.slow
def test_identifies_a_known_cell_end_to_end(tmp_path):
    """A simulated pass of a known cell (1.3× the nominal stiffness, 2 cycles of latency):
    the posterior's stiffness median within ±15 %, the latency's MAP right, a go; a further log
    reuses the store (nothing simulated, no training)."""
    from agents.identify.pipeline import IdentifyConfig, identify

    p = tmp_path / "pass.csv"
    _pass(1.3, 2, seed=21, path=p, friction=0.4)
    cfg = IdentifyConfig(simulations=800, holdout=100, root=tmp_path / "sims", ppc=2)
    ident = identify([p], cfg, lambda: open_executor(2))
    j = P.NAMES.index("stiffness_scale")
    med = float(np.median(ident.combined.samples[:, j]))
    assert med == pytest.approx(1.3, rel=0.15)
    assert P.values_of_theta(ident.combined.map_theta)["cmd_latency_cycles"] == 2
    p2 = tmp_path / "pass2.csv"
    _pass(1.3, 2, seed=22, path=p2, friction=0.4)
    again = identify([p2], cfg, lambda: pytest.fail("a further log simulated again"))
    assert again.simulated == 0 and again.timings["train_s"] < 5.0
    rc = main(
        [
            str(p),
            "--out",
            str(tmp_path / "out"),
            "--sims",
            str(tmp_path / "sims"),
            "--simulations",
            "800",
            "--holdout",
            "100",
            "--ppc",
            "2",
        ]
    )
    assert rc in (0, 1)  # go, or a posterior too wide — never "no cell fits" on a prior cell
    assert rc != NO_FIT
    doc = json.loads((tmp_path / "out" / "posterior.json").read_text())
    assert doc["go"] is (rc == 0)


def test_two_logs_are_combined_and_a_further_run_reuses_store_and_training(tmp_path, log_file):
    """The pipeline on a toy of the summaries (seconds): two logs of one pass give each log's
    result and a combined one; the outputs are whole and readable; a second run simulates and
    trains nothing."""
    from agents.identify.inference import TrainSettings
    from agents.identify.pipeline import IdentifyConfig, identify
    from agents.identify.report import write_outputs
    from surftrack_env.posterior_file import read_posterior_file

    x_ref = pass_summaries(read_pass_log(log_file))

    def toy(cell_options, spec, seed):
        rng = np.random.default_rng(seed)
        k = cell_options["stiffness_n_mm"] / 19.0
        return x_ref * (1.0 + 0.3 * (k - 1.2)) * (1.0 + 0.01 * rng.normal(size=len(x_ref)))

    second = tmp_path / "second.csv"
    second.write_bytes(log_file.read_bytes())
    cfg = IdentifyConfig(
        simulations=150,
        holdout=30,
        root=tmp_path / "sims",
        n_samples=300,
        train=TrainSettings(max_epochs=40, ensemble=1, hidden=16),
    )
    ident = identify(
        [log_file, second], cfg, lambda: open_executor(1), simulator=toy, simulator_id="toy"
    )
    assert ident.simulated == 180 and len(ident.results) == 3
    assert ident.combined.path.startswith("combined") and ident.combined.ess is not None
    paths = write_outputs(ident, tmp_path / "out", command="test", ppc=0)
    post = read_posterior_file(paths["posterior"])
    assert post.go is ident.combined.decision.go and post.verdict
    assert len(post.samples) == 300 and paths["report"].read_text().startswith(
        "# Cell identification"
    )
    # an unknown the toy does not see keeps its prior: its samples spread over the range
    for k, seen in ident.calibration.seen.items():
        if not seen and k in P.CONTINUOUS:
            v = np.array([s[k] for s in post.samples])
            lo, hi = P.prior_ranges()[k]
            assert v.min() < lo + 0.1 * (hi - lo) and v.max() > hi - 0.1 * (hi - lo)
    again = identify(
        [second], cfg, lambda: pytest.fail("simulated again"), simulator=toy, simulator_id="toy"
    )
    assert again.simulated == 0 and again.fitted.epochs == ident.fitted.epochs


def test_the_command_line_follows_the_projects_convention(capsys):
    from surftrack_env.common.cli import DefaultsHelpFormatter
    from train.identify import build_parser

    p = build_parser()
    assert p.formatter_class is DefaultsHelpFormatter and p.prog == "surftrack-identify"
    text = p.format_help()
    for flag in ("--jobs", "--ray", "--log-level", "--truth", "--store", "--simulations"):
        assert flag in text
    with pytest.raises(SystemExit) as exc:
        p.parse_args(["log.csv", "--out", "o", "--simulations", "3"])
    assert exc.value.code == 2 and "--simulations" in capsys.readouterr().err
