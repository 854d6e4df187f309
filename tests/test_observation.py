"""The tuner's observation: what each version shows, and that a version is chosen explicitly."""

from __future__ import annotations

import numpy as np
import pytest

from surftrack_env.observation import (
    HEIGHT_HIGHPASS_MM,
    OBS_VERSION,
    ObservationBuilder,
    ObservationError,
)
from surftrack_env.profiles import SegmentBuilder

R_MM = 7.0


@pytest.fixture(scope="module")
def flat():
    """A flat 200 mm part, contact from 10 to 190 mm."""
    return (
        SegmentBuilder()
        .flat(200.0)
        .build("flat", contact_start_mm=10.0, contact_end_mm=190.0, trim_windows_mm=())
    )


def _obs(build: ObservationBuilder, profile, x_mm: float, height_mm: float = 0.0) -> np.ndarray:
    z = float(profile.centre_height_at(x_mm, R_MM)) + height_mm
    return build(np.full(25, 15.0), x_mm, z, profile, np.zeros(4), 15.0, 0.012)


def test_the_default_is_the_version_without_position(flat):
    assert ObservationBuilder().version == OBS_VERSION == 2
    v2, v1 = ObservationBuilder(2), ObservationBuilder(1)
    # far along the part, v2 cannot tell 40 mm from 150 mm; v1's progress can
    a, b = _obs(v2, flat, 50.0), _obs(v2, flat, 160.0)
    np.testing.assert_array_equal(a, b)
    assert _obs(v1, flat, 50.0)[5] == pytest.approx(40 / 180)
    assert _obs(v1, flat, 160.0)[5] == pytest.approx(150 / 180)


def test_v2_adds_the_print_layer_height(flat):
    layered = SegmentBuilder().flat(200.0).build(
        "layered", contact_start_mm=10.0, contact_end_mm=190.0, trim_windows_mm=(),
        layer_height_mm=0.15,
    )  # fmt: skip
    v1, v2 = ObservationBuilder(1), ObservationBuilder(2)
    assert _obs(v1, flat, 50.0).shape == (21,) and v1.dim == 21
    assert _obs(v2, flat, 50.0).shape == (22,) and v2.dim == 22
    assert _obs(v2, flat, 50.0)[21] == 0.0  # printed on its side
    assert _obs(v2, layered, 50.0)[21] == pytest.approx(0.5)  # 0.15 mm / 0.3 mm
    # the first 21 entries mean the same in both versions but obs[5] and obs[6]
    same = [i for i in range(21) if i not in (5, 6)]
    np.testing.assert_array_equal(_obs(v1, layered, 50.0)[same], _obs(v2, layered, 50.0)[same])


def test_v2_keeps_the_touchdown_transient(flat):
    v2 = ObservationBuilder(2)
    assert [float(_obs(v2, flat, x)[5]) for x in (8.0, 10.0, 15.0, 20.0, 90.0)] == pytest.approx(
        [0.0, 0.0, 0.5, 1.0, 1.0]
    )


def test_v2_height_shows_local_form_error_not_a_steady_offset(flat):
    v1, v2 = ObservationBuilder(1), ObservationBuilder(2)
    xs = np.arange(10.0, 120.0, 0.3)  # one decision per 0.3 mm, as the default env
    step_at = 60.0
    h = np.where(xs < step_at, 0.4, 0.6)  # a 0.4 mm offset (bow), then a 0.2 mm step (a layer)
    o1 = np.array([_obs(v1, flat, x, hh)[6] for x, hh in zip(xs, h, strict=True)])
    o2 = np.array([_obs(v2, flat, x, hh)[6] for x, hh in zip(xs, h, strict=True)])
    np.testing.assert_allclose(o1, h, atol=1e-6)  # v1: the raw height
    assert o2[0] == pytest.approx(0.0)  # the first sample starts the mean
    i = int(np.searchsorted(xs, step_at))
    w = 1.0 - np.exp(-0.3 / HEIGHT_HIGHPASS_MM)
    assert o2[i] == pytest.approx(0.2 * (1.0 - w), rel=1e-4)  # the step shows at once
    # and fades over the high-pass length: e^-1 after 10 mm, ~0 after 50 mm
    assert o2[i + round(HEIGHT_HIGHPASS_MM / 0.3)] == pytest.approx(o2[i] * np.exp(-1.0), rel=0.05)
    assert abs(o2[-1]) < 0.01 * 0.2


def test_reset_forgets_the_previous_episode(flat):
    v2 = ObservationBuilder(2)
    for x in np.arange(10.0, 60.0, 0.3):
        _obs(v2, flat, x, 1.0)
    v2.reset()
    assert _obs(v2, flat, 12.0, -1.0)[6] == pytest.approx(0.0)


@pytest.mark.parametrize(
    ("version", "match"), [(4, "unknown"), (0, "unknown"), (True, "integer"), ("2", "integer")]
)
def test_unknown_versions_are_refused(version, match):
    with pytest.raises(ObservationError, match=match):
        ObservationBuilder(version)


def test_bad_inputs_are_refused(flat):
    v2 = ObservationBuilder()
    with pytest.raises(ObservationError, match="force sample"):
        v2(np.zeros(0), 20.0, 0.0, flat, np.zeros(1), 15.0, 0.012)
    with pytest.raises(ObservationError, match="1 to 4"):
        v2(np.ones(3), 20.0, 0.0, flat, np.zeros(5), 15.0, 0.012)
