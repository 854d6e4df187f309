"""A shipped tuner (agents/ship.py, train/ship_tuner.py, assets/tuners/): the folder a user
evaluates and drives without training — its files, its provenance, and that both the
evaluation and the driver take it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from _driver_fixtures import virtual_cell
from conftest import REPO
from test_export import make_run

from agents.export import load_model
from agents.ship import PROVENANCE, ShipError, ship_tuner
from surftrack_env.common.files import sha256_file
from surftrack_env.driver.cli import main as drive_main
from surftrack_env.driver.loop import read_drive_log
from surftrack_env.profiles import get_profile
from surftrack_env.tuners import load_tuner
from train.ship_tuner import main as ship_main

SHIPPED = sorted((REPO / "assets" / "tuners").glob("*/" + PROVENANCE))


def _check_provenance(folder: Path, trained: bool = True) -> dict:
    doc = json.loads((folder / PROVENANCE).read_text())
    assert doc["kind"] == "shipped_tuner" and doc["name"] == folder.name
    assert set(doc["files"]) == {p.name for p in folder.iterdir() if p.name != PROVENANCE}
    for name, digest in doc["files"].items():
        assert sha256_file(folder / name) == digest, f"{folder / name} changed since shipping"
    t = doc["training"]
    assert t["command"] and t["model"] in ("best_model.zip", "model.zip")
    if trained:  # a real training run records its budget, seed, env and commit
        assert t["n_timesteps"] and t["seed"] is not None and t["env_kwargs"]
        assert t["git"].get("commit") and t["created"]
    return doc


def test_a_run_ships_into_a_folder_that_loads_as_a_run_and_as_an_onnx_tuner(tmp_path) -> None:
    run = make_run(tmp_path / "ppo_1")
    (run / "command.txt").write_text("python train/train.py --algo ppo\n")
    out = ship_tuner(run, tmp_path / "tuners" / "mine", command="python train/ship_tuner.py x")
    _check_provenance(out, trained=False)
    assert load_model(out) is not None  # the folder is a run folder
    tuner = load_tuner(out / "policy.onnx")
    assert tuner is not None
    # shipping again replaces the folder whole
    (out / "stray.txt").write_text("left from before")
    ship_tuner(run, out, command="again")
    assert not (out / "stray.txt").exists()
    assert not list(out.parent.glob(".*"))  # no partial or old folder left behind


def test_shipping_a_folder_without_a_model_is_a_clear_error(tmp_path, capsys) -> None:
    run = make_run(tmp_path / "ppo_1")
    (run / "model.zip").unlink()
    with pytest.raises(ShipError, match=r"no best_model\.zip or model\.zip"):
        ship_tuner(run, tmp_path / "out", command="x")
    assert not (tmp_path / "out").exists()
    assert ship_main([str(run), "--name", "x", "--out", str(tmp_path)]) == 2
    assert "no best_model.zip or model.zip" in capsys.readouterr().err


def test_a_tuner_ships_with_the_package() -> None:
    """A user can evaluate and drive a tuner without training (issue: a shipped tuner)."""
    assert SHIPPED, "no tuner under assets/tuners: ship one with train/ship_tuner.py"


@pytest.mark.parametrize("prov", SHIPPED, ids=lambda p: p.parent.name)
def test_the_shipped_tuner_is_whole_and_drives_the_virtual_cell(prov: Path, tmp_path) -> None:
    """What a user does without training: the files are those shipped (SHA-256), the run folder
    loads for an evaluation, and the driver's dry run takes its ONNX policy, guard on."""
    folder = prov.parent
    _check_provenance(folder)
    assert load_model(folder) is not None
    log = tmp_path / "dry.csv"
    with virtual_cell(get_profile("exp1"), reset_on_disconnect=True) as cell:
        p = cell.ports
        argv = ["--profile", "exp1", "--host", p.host, "--sensor-port", str(p.sensor),
                "--motion-port", str(p.motion), "--state-port", str(p.state),
                "--onnx", str(folder / "policy.onnx"), "--dry-run", "--max-duration", "1",
                "--log", str(log)]  # fmt: skip
        assert drive_main(argv) == 0
    _, rows, summary = read_drive_log(log)
    assert summary is not None and summary["reason"] == "completed", summary
    assert len(rows) >= 50
