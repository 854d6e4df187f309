"""The cell file (surftrack_env/cell_file.py) and the virtual cell serving it
(``surftrack-virtual-cell --cell FILE``): every option of the table of the cell's unknowns
reaches the plant, checked by the cell's own option checks, and a stiff cell is stiffer."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from _driver_fixtures import GAINS, short_profile

from surftrack_env.cell_file import (
    CELL_FILE_SCHEMA,
    CellFileError,
    read_cell_file,
    write_cell_file,
    write_cell_file_for_draw,
)
from surftrack_env.cells import DRAW_KEYS, CellDraw
from surftrack_env.devices.reference import sim_log, track_stats
from surftrack_env.devices.virtual_cell import VirtualCell, _parser, build_cell_config, main
from surftrack_env.episode import Phase
from surftrack_env.experiments import EXPERIMENTS
from surftrack_env.sim.plant import CellConfig

#: a cell with every unknown of the table away from the nominal one
WIDE = CellDraw(
    index=7,
    stiffness_scale=1.8,
    damping_n_s_mm=0.03,
    friction=0.6,
    cmd_latency_cycles=3,
    sensor_noise_scale=1.5,
    cmd_interpolation="cs8_4ms",
    noise_at_output=True,
    roughness_scale=1.5,
)


def _config(*argv: str) -> CellConfig:
    return build_cell_config(_parser().parse_args(list(argv)))


def test_a_drawn_cell_round_trips_and_reaches_the_plant(tmp_path):
    path = write_cell_file_for_draw(tmp_path / "wide.json", WIDE, "exp1")
    doc = json.loads(path.read_text())
    assert doc["schema"] == CELL_FILE_SCHEMA and doc["settings"] == "exp1"
    assert doc["draw"]["index"] == 7
    cf = read_cell_file(path)
    assert cf.options == WIDE.options("exp1") and not cf.outside_plausible
    assert set(DRAW_KEYS[1:]) <= set(cf.options)  # every unknown of the table
    cfg = _config("--cell", str(path))
    # the virtual cell's cell is the env's cell={...} of the same options
    assert cfg == CellConfig.for_experiment("exp1").with_overrides(**WIDE.options("exp1"))
    k1 = EXPERIMENTS["exp1"].series_stiffness_n_mm
    assert cfg.contact.stiffness_n_mm == pytest.approx(1.8 * k1)
    assert cfg.contact.friction == 0.6 and cfg.contact.damping_n_s_mm == 0.03
    assert cfg.robot.cmd_latency_cycles == 3 and cfg.robot.cmd_interpolation == "cs8_4ms"
    assert cfg.sensor.noise_at_output is True
    noisy = CellConfig.for_experiment("exp1").sensor.scaled_noise(1.5)
    assert cfg.sensor == dataclasses.replace(noisy, noise_at_output=True)
    assert cfg.part == CellConfig.for_experiment("exp1").part.with_roughness(1.5)
    # a flag wins over the file
    assert _config("--cell", str(path), "--friction", "0.25").contact.friction == 0.25
    # the ratio in the file is turned into N/mm with its settings
    p2 = write_cell_file(tmp_path / "s.json", {"stiffness_scale": 2.0}, settings="exp2")
    assert read_cell_file(p2).options == {
        "stiffness_n_mm": pytest.approx(2.0 * EXPERIMENTS["exp2"].series_stiffness_n_mm)
    }
    assert _config("--cell", str(p2)).contact.stiffness_n_mm == pytest.approx(
        2.0 * EXPERIMENTS["exp2"].series_stiffness_n_mm
    )


@pytest.mark.parametrize(
    ("doc", "match"),
    [
        ({"schema": "surftrack-cell/0", "cell": {}}, "schema must be 'surftrack-cell/1'"),
        ({"schema": CELL_FILE_SCHEMA, "cell": {}, "colour": 1}, r"unknown key\(s\) \['colour'\]"),
        ({"schema": CELL_FILE_SCHEMA, "cell": {"stifness_n_mm": 30}},
         r"unknown cell option\(s\) \['stifness_n_mm'\]"),
        ({"schema": CELL_FILE_SCHEMA, "cell": {"friction": 5}},
         r"cell option 'friction': friction must be in \[0, 2\], got 5"),
        ({"schema": CELL_FILE_SCHEMA, "cell": {"cmd_latency_cycles": 2.5}},
         "cell option 'cmd_latency_cycles'.*whole number"),
        ({"schema": CELL_FILE_SCHEMA, "cell": {"cmd_interpolation": "spline"}},
         "cell option 'cmd_interpolation'.*one of"),
        ({"schema": CELL_FILE_SCHEMA, "cell": {"stiffness_scale": 2}}, "give 'settings'"),
        ({"schema": CELL_FILE_SCHEMA, "settings": "exp1",
          "cell": {"stiffness_scale": 2, "stiffness_n_mm": 30}}, "give one"),
        ({"schema": CELL_FILE_SCHEMA, "settings": "exp3", "cell": {}}, "'settings' must be one of"),
        ({"schema": CELL_FILE_SCHEMA, "cell": [1]}, "'cell' must be an object"),
        ([1, 2], "must hold a JSON object"),
    ],
)  # fmt: skip
def test_bad_cell_files_name_the_key_and_the_file(tmp_path, doc, match):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(CellFileError, match=match) as info:
        read_cell_file(path)
    assert str(path) in str(info.value)


def test_bad_cell_files_are_refused_by_the_writer_and_the_command(tmp_path, capsys):
    with pytest.raises(CellFileError, match="friction"):
        write_cell_file(tmp_path / "w.json", {"friction": -1})
    assert not (tmp_path / "w.json").exists()  # nothing half-written
    (tmp_path / "nojson.json").write_text("{")
    with pytest.raises(CellFileError, match="not valid JSON"):
        read_cell_file(tmp_path / "nojson.json")
    ctrl = write_cell_file(tmp_path / "c.json", {"state_feedback": "commanded"})
    with pytest.raises(CellFileError, match="configure the controller"):
        _config("--cell", str(ctrl))
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"schema": CELL_FILE_SCHEMA, "cell": {"roughness_scale": 99}}))
    assert main(["--cell", str(bad), "--free-ports"]) == 2
    err = capsys.readouterr().err
    assert "roughness_scale" in err and str(bad) in err


def test_a_cell_outside_the_plausible_set_is_served_with_a_warning(tmp_path, caplog):
    path = write_cell_file(tmp_path / "far.json", {"stiffness_scale": 3.0}, settings="exp1")
    assert read_cell_file(path).outside_plausible == ("stiffness_n_mm",)
    assert "outside the plausible cells" in caplog.text


def _replay(cfg: CellConfig, q_cmd: np.ndarray, profile) -> tuple[np.ndarray, np.ndarray]:
    """The virtual cell's plant (what it serves over the wire) stepped with ``q_cmd``: its true
    normal force [N] and its contact's normal stiffness [N/mm] per cycle."""
    vc = VirtualCell(profile, cfg, freeze_gc=False)
    try:
        plant = vc.cell
        plant.reset(seed=0)
        f, k = [], []
        for q in q_cmd:
            s = plant.step_physics(q)
            f.append(s.force_true_n)
            k.append(plant.contact_stiffness_n_mm)
        return np.array(f), np.array(k)
    finally:
        vc.close()
        plant.close()


def test_a_virtual_cell_served_a_stiff_cell_is_as_stiff_as_the_simulator(tmp_path):
    profile = short_profile(4.0)
    path = write_cell_file(tmp_path / "stiff.json", {"stiffness_scale": 2.0}, settings="exp1")
    stiff_opts = read_cell_file(path).options
    # the in-process simulator on the same cell (devices/reference.py), and on the nominal one
    sim_s = sim_log(profile, GAINS, cell=stiff_opts)
    sim_n = sim_log(profile, GAINS)
    q = np.column_stack([sim_s[f"q_cmd_{i}"] for i in range(1, 7)])
    tr_s = sim_s["phase"] == Phase.TRACK
    k_sim_s = float(np.median(sim_s["contact_k_n_mm"][tr_s]))
    k_sim_n = float(np.median(sim_n["contact_k_n_mm"][sim_n["phase"] == Phase.TRACK]))
    assert k_sim_s > 1.5 * k_sim_n
    # the same commanded approach and track into the virtual cell's plant, served stiff and nominal
    f_s, k_s = _replay(_config("--cell", str(path)), q, profile)
    f_n, k_n = _replay(_config(), q, profile)
    in_contact = tr_s & (f_s > 1.0) & (f_n > 1.0)
    assert in_contact.sum() > 100
    k_vs, k_vn = float(np.median(k_s[in_contact])), float(np.median(k_n[in_contact]))
    assert k_vs == pytest.approx(k_sim_s, rel=0.1)  # the stiff virtual cell is the simulator's
    assert k_vs > 1.5 * k_vn  # and stiffer than the nominal one
    # the force per mm of approach: the same penetration pushes harder on the stiff cell
    assert np.median(f_s[in_contact]) > 1.3 * np.median(f_n[in_contact])


def test_a_drive_over_the_wire_meets_the_cell_of_the_file(tmp_path):
    """The driver against a virtual cell served a soft, slow cell file tracks as the in-process
    simulator does on the same options (the pass logs of both), not as on the nominal cell."""
    from _driver_fixtures import make_driver, run_driver, virtual_cell

    from surftrack_env.driver.gains import FixedGains
    from surftrack_env.pass_log import read_pass_log

    profile = short_profile(4.0)
    opts = {"stiffness_scale": 0.6, "cmd_latency_cycles": 2, "friction": 0.5}
    path = write_cell_file(tmp_path / "soft.json", opts, settings="exp1")
    cfg = _config("--cell", str(path))
    log_path = tmp_path / "drive.csv"
    with virtual_cell(profile, config=cfg) as cell:
        res = run_driver(make_driver(profile, cell, FixedGains(GAINS), log_path))
    assert res.completed, (res.reason, res.detail)
    drive = read_pass_log(log_path)
    sim = sim_log(profile, GAINS, cell=read_cell_file(path).options)
    tr_s = sim["phase"] == Phase.TRACK
    assert abs(res.track["mean_n"] - 15.0) < 0.5
    assert res.track["n"] == pytest.approx(track_stats(sim, profile)["n"], abs=3)
    # the soft cell's approach takes longer to touch down than the nominal one's
    first_track = {
        "drive": int(np.argmax(drive.columns["phase"] == Phase.TRACK)),
        "sim": int(np.argmax(tr_s)),
        "nominal": int(np.argmax(sim_log(profile, GAINS)["phase"] == Phase.TRACK)),
    }
    assert first_track["drive"] == pytest.approx(first_track["sim"], abs=15), first_track
    assert first_track["nominal"] < first_track["sim"] - 30, first_track
