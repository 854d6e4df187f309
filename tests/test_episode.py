"""The episode sequencer on its own (no simulator): phases, settle and retract rules, labels."""

from __future__ import annotations

import subprocess
import sys

import pytest

from surftrack_env.episode import (
    PHASES,
    ApproachTimeoutError,
    EpisodeConfig,
    EpisodeError,
    EpisodeSequencer,
    Phase,
)

DT = 0.125  # binary-exact times, so no rule sits on a rounding boundary
FD = 10.0


def _seq(**kw) -> EpisodeSequencer:
    cfg = dict(force_d_n=FD, contact_end_mm=50.0, settle_s=0.5, settle_timeout_s=1.0)
    cfg.update(kw)
    return EpisodeSequencer(EpisodeConfig(**cfg))


def _run(seq: EpisodeSequencer, forces, x_d_mm: float = 0.0) -> list[Phase]:
    return [seq.update((i + 1) * DT, f, x_d_mm) for i, f in enumerate(forces)]


def test_phase_integers_and_names_match_the_log_convention():
    assert [int(p) for p in Phase] == [0, 1, 2, 3]
    assert PHASES == ("approach", "track", "retract", "done")
    assert PHASES[Phase.TRACK] == Phase.TRACK.label == "track"


def test_the_sequencer_imports_no_simulator():
    code = "import sys, surftrack_env.episode; print('pybullet' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_feed_starts_after_settling_in_band():
    seq = _seq()
    assert seq.phase is Phase.APPROACH and not seq.feed_on
    labels = _run(seq, [0.0, 2.0, 6.0] + [FD] * 10)
    # touchdown at t = 0.375 s (6 N > ½ F_d, out of band); in band from 0.5 s; settled at 1.0 s:
    # that cycle (the 8th) is the first TRACK one
    assert labels == [Phase.APPROACH] * 7 + [Phase.TRACK] * 6
    assert seq.feed_on and seq.t_contact_s == 0.375


def test_leaving_the_band_restarts_the_settle_time():
    seq = _seq(settle_timeout_s=2.0)
    labels = _run(seq, [FD] * 3 + [FD * 1.2] + [FD] * 8)
    # in band again from 0.625 s → settled at 1.125 s, the 9th cycle
    assert labels.index(Phase.TRACK) == 8


def test_settle_timeout_starts_the_feed_without_settling():
    seq = _seq()
    labels = _run(seq, [FD * 1.5] * 12)  # touchdown at 0.125 s, never in band
    assert labels.index(Phase.TRACK) == 8  # 1.125 s: settle_timeout_s after touchdown


def test_no_touchdown_raises_after_the_approach_timeout():
    seq = _seq(approach_timeout_s=1.0)
    assert _run(seq, [0.0] * 8) == [Phase.APPROACH] * 8  # up to t = 1.0 s: not beyond it
    with pytest.raises(ApproachTimeoutError, match=r"approach_timeout_s = 1\.0 s"):
        seq.update(1.125, 0.0, 0.0)


def test_track_retract_done_and_reset():
    seq = _seq(retract_s=0.5)
    _run(seq, [FD] * 8)
    assert seq.phase is Phase.TRACK
    assert seq.update(9 * DT, FD, 49.9) is Phase.TRACK
    # the cycle on which x_d reaches the contact end is the first RETRACT cycle
    assert seq.update(10 * DT, FD, 50.0) is Phase.RETRACT
    labels = [seq.update((11 + i) * DT, 0.0, 50.0) for i in range(4)]
    assert labels == [Phase.RETRACT] * 3 + [Phase.DONE] and seq.done
    with pytest.raises(RuntimeError, match="reset"):
        seq.update(2.0, 0.0, 50.0)
    seq.reset()
    assert seq.phase is Phase.APPROACH and seq.t_contact_s is None


def test_an_early_retract_lifts_off_then_finishes():
    seq = _seq(retract_s=0.25)
    _run(seq, [FD] * 3)
    assert seq.phase is Phase.APPROACH
    assert seq.retract(0.5) is Phase.RETRACT  # e.g. a force limit during the approach
    assert seq.retract(0.625) is Phase.RETRACT  # a second request changes nothing
    assert [seq.update(t, 0.0, 0.0) for t in (0.625, 0.75)] == [Phase.RETRACT, Phase.DONE]
    assert seq.retract(1.0) is Phase.DONE
    seq.reset()
    assert seq.finish() is Phase.DONE and seq.done  # ended at once (a dry run)


@pytest.mark.parametrize(
    "kw",
    [
        {"force_d_n": 0.0},
        {"force_d_n": float("nan")},
        {"settle_s": -1.0},
        {"retract_s": float("inf")},
        {"settle_band_fraction": 1.5},
    ],
)
def test_invalid_config_is_refused(kw):
    with pytest.raises(EpisodeError):
        _seq(**kw)
