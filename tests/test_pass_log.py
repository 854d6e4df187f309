"""The pass log (surftrack_env/pass_log.py): one format written by the driver and the simulated
cell, and its reader's checks (schema, columns, rows, the cycle count, truncation)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _driver_fixtures import GAINS, make_driver, run_driver, short_profile, virtual_cell

from surftrack_env.driver.gains import FixedGains
from surftrack_env.driver.log import DriveLog, drive_log_columns, read_drive_log
from surftrack_env.episode import Phase
from surftrack_env.pass_log import (
    PASS_LOG_COLUMNS,
    PASS_LOG_SCHEMA,
    Q_CMD_COLUMNS,
    PassLogError,
    read_pass_log,
    write_pass_log,
)


@pytest.fixture(scope="module")
def profile():
    return short_profile(4.0)


@pytest.fixture(scope="module")
def sim_pass(profile, tmp_path_factory):
    """The in-process simulator's fixed-gain pass on the short profile, as a pass log."""
    from surftrack_env.sim.cell import PolishingCell

    cell = PolishingCell(profile, gains=GAINS, controller={"force_d_n": 15.0})
    try:
        cell.reset(seed=0)
        cell.run()
        path = cell.write_pass_log(tmp_path_factory.mktemp("sim") / "sim.csv")
    finally:
        cell.close()
    return read_pass_log(path)


def _track(log):
    return log.columns["phase"] == Phase.TRACK


def test_driver_and_simulator_write_one_format(profile, sim_pass, tmp_path):
    log_path = tmp_path / "drive.csv"
    with virtual_cell(profile) as cell:
        q_start = cell.q_start
        driver = make_driver(profile, cell, FixedGains(GAINS), log_path)
        res = run_driver(driver)
    assert res.completed, (res.reason, res.detail)
    drive = read_pass_log(log_path)
    sim = sim_pass
    assert drive.source == "driver" and sim.source == "sim"
    for lg in (drive, sim):
        assert lg.header["schema"] == PASS_LOG_SCHEMA and not lg.truncated
        assert set(PASS_LOG_COLUMNS) <= set(lg.names)
        assert lg.header["profile"]["sha256"] == profile.sha256
        c = lg.columns
        assert np.array_equal(c["cycle"], np.arange(1, lg.n_cycles + 1))
        assert np.all(c["force_d_n"] == 15.0)  # F_d in every cycle
        assert c["phase"][0] == Phase.APPROACH and c["phase"][-1] == Phase.DONE
        tr = _track(lg)
        # no guard intervened: the factor is exactly 1 and the gains the tuner's
        assert np.all(c["guard_kp_factor"][tr] == 1.0)
        fed = np.flatnonzero(tr)[1:]  # the first track cycle still ran the approach's gains
        assert np.allclose(c["kp"][fed], GAINS.kp) and np.allclose(c["eps"][fed], GAINS.eps)
        assert abs(np.mean(c["force_n"][tr]) - 15.0) < 0.5
        # the joints: the first command is near the start pose, the read follows the command
        assert np.allclose(lg.q_cmd_rad()[0], q_start, atol=2e-3)
        assert np.all(np.isfinite(lg.q_meas_rad()[tr]))
        lag = np.abs(lg.q_meas_rad()[tr] - lg.q_cmd_rad()[tr]).max()
        assert lag < 5e-3, lag
    # comparable values: the same pass on the same cell, over the wire and in process
    n_d, n_s = int(_track(drive).sum()), int(_track(sim).sum())
    assert abs(n_d - n_s) <= 3, (n_d, n_s)
    q_d = drive.q_cmd_rad()[_track(drive)]
    q_s = sim.q_cmd_rad()[_track(sim)]
    n = min(len(q_d), len(q_s))
    assert np.abs(q_d[:n] - q_s[:n]).max() < 2e-3
    assert "force_true_n" in sim.names and "force_true_n" not in drive.names  # optional
    # the old readers read the new log
    header, rows, summary = read_drive_log(log_path)
    assert header["schema"] == PASS_LOG_SCHEMA and summary["rows"] == len(rows)
    assert np.all(drive_log_columns(rows)["force_d_n"] == 15.0)


# ------------------------------------------------------------------------- bad input


def _small_log(path: Path, n: int = 5, **kw) -> Path:
    cols = {
        "cycle": np.arange(1, n + 1),
        "t_s": 0.01 * np.arange(1, n + 1),
        "phase": np.array([0] * (n - 2) + [1, 3]),
        "force_d_n": np.full(n, 15.0),
        "force_n": np.linspace(0.0, 15.0, n),
        "x_d_mm": np.full(n, 2.0),
        "eps": np.full(n, 0.12),
        "kp": np.full(n, 1.88),
        "ki": np.full(n, 0.1),
        "kd": np.full(n, 0.0),
        "guard_kp_factor": np.ones(n),
        **{c: np.zeros(n) for c in PASS_LOG_COLUMNS if c.startswith("q_")},
        **kw,
    }
    return write_pass_log(path, cols, "sim", {"profile": {"name": "x"}})


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines(keepends=True)


def test_a_whole_small_log_reads_back(tmp_path):
    lg = read_pass_log(_small_log(tmp_path / "a.csv", force_true_n=np.arange(5.0)))
    assert lg.n_cycles == 5 and lg.summary == {"rows": 5} and not lg.truncated
    assert list(lg.columns["phase"]) == [0, 0, 0, 1, 3]
    assert lg.names[: len(PASS_LOG_COLUMNS)] == PASS_LOG_COLUMNS
    assert lg.columns["force_true_n"][-1] == 4.0 and lg.q_cmd_rad().shape == (5, 6)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda ls: ["cycle,t_s\n", *ls[1:]], "not a pass log"),
        (lambda ls: [ls[0].replace(PASS_LOG_SCHEMA, "surftrack-pass-log/9"), *ls[1:]],
         "unknown schema"),
        (lambda ls: [ls[0].replace(PASS_LOG_SCHEMA, "surftrack-drive-log/1"), *ls[1:]],
         "read_drive_log"),
        (lambda ls: [ls[0].replace('"force_d_n", ', ""), *ls[1:]], r"missing columns \['force_d_n'\]"),
        (lambda ls: [ls[0], ls[1].replace("force_d_n", "f_d"), *ls[2:]], "column line"),
        (lambda ls: [*ls[:3], ls[3].replace(",15,", ",abc,", 1), *ls[4:]],
         "line 4: corrupt row: column 'force_d_n' holds 'abc'"),
        (lambda ls: [*ls[:3], ls[3].rstrip("\n") + ",7\n", *ls[4:]], "line 4: corrupt row: 2[0-9] cells"),
        (lambda ls: [*ls[:3], ls[3].replace("approach", "polish"), *ls[4:]], "unknown phase 'polish'"),
        (lambda ls: [*ls[:3], ",".join(["", *ls[3].split(",")[1:]]), *ls[4:]], "no value in column 'cycle'"),
        (lambda ls: [*ls[:3], *ls[4:]], "line 4: a gap in the cycle count: cycle 3 follows 1"),
        (lambda ls: [*ls[:4], ls[3], *ls[4:]], "cycle 2 where 3 belongs"),
        (lambda ls: ls[:-1], "truncated: no summary line"),
        (lambda ls: [*ls[:-2], ls[-2][:9]], r"truncated: line 7 is cut short"),
        (lambda ls: [*ls[:-1], ls[-1].replace('"rows": 5', '"rows": 6')], "summary counts 6 rows"),
        (lambda ls: [*ls, ls[3]], "after the summary"),
    ],
)  # fmt: skip
def test_bad_logs_get_their_error(tmp_path, edit, match):
    path = _small_log(tmp_path / "bad.csv")
    path.write_text("".join(edit(_lines(path))))
    with pytest.raises(PassLogError, match=match) as info:
        read_pass_log(path)
    assert str(path) in str(info.value)


def test_a_truncated_log_reads_with_allow_truncated(tmp_path):
    path = _small_log(tmp_path / "cut.csv")
    ls = _lines(path)
    path.write_text("".join([*ls[:-2], ls[-2][:5]]))  # the last row cut short, no summary
    lg = read_pass_log(path, allow_truncated=True)
    assert lg.truncated and lg.summary is None and lg.n_cycles == 4
    with pytest.raises(PassLogError, match="allow_truncated=True"):
        read_pass_log(path)
    with pytest.raises(PassLogError, match="cannot read"):
        read_pass_log(tmp_path / "none.csv")


def test_the_driver_log_is_a_pass_log_in_either_format(tmp_path):
    """DriveLog (CSV and JSON lines) without a network: a crash (no summary) is truncated."""
    for name in ("d.csv", "d.jsonl"):
        lg = DriveLog(tmp_path / name)
        lg.header({"profile": {"name": "x"}})
        for i in range(1, 4):
            lg.row({"cycle": i, "t_s": 0.01 * i, "phase": "approach", "force_d_n": 15.0,
                    "kp": 1.0, "guard_kp_factor": 1.0, "event": None})  # fmt: skip
        with pytest.raises(PassLogError, match="no summary line"):
            read_pass_log(tmp_path / name)
        lg.summary({"reason": "completed"})
        lg.close()
        got = read_pass_log(tmp_path / name)
        assert got.n_cycles == 3 and got.summary["rows"] == 3
        assert np.all(got.columns["force_d_n"] == 15.0) and np.isnan(got.columns["q_cmd_1"]).all()
        assert got.columns["event"].tolist() == ["", "", ""]
    # a JSON-lines gap is found as a CSV one is
    p = tmp_path / "d.jsonl"
    recs = [json.loads(x) for x in p.read_text().splitlines()]
    recs[2]["cycle"] = 5
    p.write_text("".join(json.dumps(r) + "\n" for r in recs))
    with pytest.raises(PassLogError, match="a gap in the cycle count: cycle 5 follows 1"):
        read_pass_log(p)


def test_an_old_drive_log_still_reads_with_read_drive_log(tmp_path):
    p = tmp_path / "old.csv"
    p.write_text(
        '# header {"schema": "surftrack-drive-log/1"}\ncycle,t_s,phase,force_n\n'
        '1,0.01,approach,0.5\n# summary {"reason": "completed"}\n'
    )
    header, rows, summary = read_drive_log(p)
    assert header["schema"] == "surftrack-drive-log/1" and rows[0]["force_n"] == 0.5
    assert summary == {"reason": "completed"}
    assert np.isnan(drive_log_columns(rows)["force_d_n"]).all()
    with pytest.raises(PassLogError, match="read_drive_log"):
        read_pass_log(p)


def test_writer_refuses_a_log_that_is_no_pass(tmp_path):
    with pytest.raises(PassLogError, match="needs the columns"):
        write_pass_log(tmp_path / "x.csv", {"cycle": [1], "t_s": [0.0]}, "sim")
    with pytest.raises(PassLogError, match="count 1"):
        _small_log(tmp_path / "y.csv", cycle=np.array([1, 2, 4, 5, 6]))
    assert not (tmp_path / "y.csv").exists()
    assert Q_CMD_COLUMNS[0] == "q_cmd_1"


def test_the_env_writes_its_episode_as_a_pass_log(profile, tmp_path):
    from surftrack_env.env import SurfTrackEnv

    env = SurfTrackEnv(profile=profile)
    try:
        env.reset(seed=0)
        done = False
        while not done:
            _, _, term, trunc, _ = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
            done = term or trunc
        lg = read_pass_log(env.write_pass_log(tmp_path / "env.csv"))
        log = env.episode_log()
    finally:
        env.close()
    assert lg.source == "sim" and lg.header["env"]["settings"] == env.settings
    assert lg.n_cycles == len(log["t_s"]) and "guard_interventions" in lg.summary
    # 9 significant digits in the file (the measured force is the sim's force_meas_n)
    assert np.allclose(lg.columns["force_n"], log["force_meas_n"], rtol=1e-8, atol=1e-12)
    assert np.all(lg.columns["force_d_n"] == env.force_d_n)
    assert np.allclose(lg.q_cmd_rad()[:, 0], log["q_cmd_1"], atol=1e-9)
