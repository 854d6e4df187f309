"""The as-printed cell: the part's envelope at the µm scale, the compliant contact, the part's
mechanisms, the datasheet sensor and the realism switch."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from surftrack_env.profiles import SegmentBuilder, get_profile
from surftrack_env.sensor import ForceSensorModel, SensorConfig
from surftrack_env.sim.cell import CellConfig, PolishingCell
from surftrack_env.sim.compliant import CompliantContact
from surftrack_env.sim.contact import ComplianceConfig
from surftrack_env.sim.part import (
    AsPrintedPart,
    BallEnvelope,
    PartConfig,
    PartConfigError,
    PartSpec,
    hertz_contact_radius_mm,
)

R = 7.0
H = 0.01  # envelope grid [mm]


def _grid(x0: float, x1: float) -> np.ndarray:
    return x0 + H * np.arange(round((x1 - x0) / H) + 1)


def _analytic_envelope(z, xc: float) -> float:
    """max over the surface of z(x) + √(R² − (x − xc)²), by bounded 1-D maximisation."""
    best = -math.inf
    # the maximum of a sum of a smooth surface and the cap: search each 0.05 mm window
    for a in np.arange(xc - R, xc + R, 0.05):
        b = min(a + 0.05, xc + R)
        res = minimize_scalar(
            lambda u: -(z(u) + math.sqrt(max(R * R - (u - xc) ** 2, 0.0))),
            bounds=(a, b),
            method="bounded",
            options={"xatol": 1e-9},
        )
        best = max(best, -res.fun)
    return best


# ------------------------------------------------------------------------------------ envelope


def test_envelope_of_a_single_step_is_exact_at_the_micrometre_scale():
    """A ball rolling onto a 0.2 mm step: lower tread, arc about the corner, upper tread."""
    h, xs = 0.2, 10.005  # the corner lies between grid points: the exact corner must be used
    x = _grid(0.0, 20.0)
    z = np.where(x >= xs, h, 0.0)
    env = BallEnvelope(x, z, R, corners=(np.array([xs]), np.array([h])))
    u_touch = math.sqrt(R * R - (R - h) ** 2)  # ≈ 1.66 mm: where the ball first meets the edge
    for xc in (5.0, xs - u_touch - 0.2, xs - 1.2, xs - 0.6, xs - 0.1, xs, xs + 3.0):
        if xc <= xs - u_touch:
            expected = R
        elif xc < xs:
            expected = h + math.sqrt(R * R - (xs - xc) ** 2)
        else:
            expected = h + R
        assert env.centre_height(xc)[0] == pytest.approx(expected, abs=1e-4)  # 0.1 µm
    assert u_touch == pytest.approx(math.sqrt(8 * R * h) / 2, rel=0.02)


@pytest.mark.parametrize("wavelength_mm", [20.0, 1.0])
def test_envelope_of_sinusoids_longer_and_shorter_than_the_bridging_length(wavelength_mm):
    """√(8Rh) = 2.4 mm for h = 0.1 mm p-p: a 20 mm wave is followed, a 1 mm wave is bridged."""
    a = 0.05
    bridging = math.sqrt(8 * R * 2 * a)
    k = 2 * math.pi / wavelength_mm
    x = _grid(0.0, 40.0)
    env = BallEnvelope(x, a * np.sin(k * x), R)
    xc = np.linspace(15.0, 25.0, 9)
    got = np.array([env.centre_height(v)[0] for v in xc])
    want = np.array([_analytic_envelope(lambda u: a * math.sin(k * u), v) for v in xc])
    np.testing.assert_allclose(got, want, atol=1e-4)  # 0.1 µm
    ripple = np.ptp([env.centre_height(v)[0] for v in np.linspace(15, 25, 400)])
    if wavelength_mm > bridging:
        assert ripple == pytest.approx(2 * a, rel=0.1)  # the ball follows the wave
    else:
        assert ripple < 0.2 * 2 * a  # it rides the crests: λ²/8R ≈ 18 µm
        assert ripple == pytest.approx(R - math.sqrt(R * R - (wavelength_mm / 2) ** 2), rel=0.2)


def test_envelope_feature_normal_and_gap():
    x = _grid(0.0, 20.0)
    phi = math.radians(20.0)
    env = BallEnvelope(x, math.tan(phi) * x, R)  # a straight 20° ramp
    f = env.feature(10.0, env.centre_height(10.0)[0] - 0.3)
    assert f.nx == pytest.approx(-math.sin(phi), abs=1e-9)
    assert f.nz == pytest.approx(math.cos(phi), abs=1e-9)
    assert f.gap_mm == pytest.approx(-0.3 * math.cos(phi), abs=1e-9)
    # the touched point is on the ramp
    assert f.pz_mm == pytest.approx(math.tan(phi) * f.px_mm, abs=1e-4)


# ------------------------------------------------------------------------------------ contact


def _ramp_contact(phi_deg: float, mu: float, series: float = 20.0) -> CompliantContact:
    x = _grid(-30.0, 30.0)
    env = BallEnvelope(x, math.tan(math.radians(phi_deg)) * x, R)
    comp = ComplianceConfig()
    return CompliantContact(
        env,
        c_lat_mm_n=comp.lateral_compliance_mm_n(214.0),
        c_ax_mm_n=1.0 / comp.axial_n_mm,
        series_n_mm=series,
        friction=mu,
        friction_scale=1.0,
        damping_n_s_mm=0.0,
        dt_s=0.01,
    )


def test_frictionless_normal_stiffness_follows_the_compliance_matrix():
    """k_n = 1/(nᵀ C n): the sensor's lateral softness shows on a slope (the paper's
    'different stiffness in different directions')."""
    comp = ComplianceConfig()
    c_lat, c_ax = comp.lateral_compliance_mm_n(214.0), 1.0 / comp.axial_n_mm
    for phi in (0.0, 10.0, 25.0):
        c = _ramp_contact(phi, mu=0.0)
        p = math.radians(phi)
        e0 = c.envelope.centre_height(0.0)[0]
        forces = []
        depths = np.array([0.1, 0.2, 0.3, 0.4])
        for d in depths:  # press along the normal
            c.reset()
            st = c.update(0.0 + d * math.sin(p), e0 - d * math.cos(p))
            forces.append(st.normal_n)
        slope = np.polyfit(depths, forces, 1)[0]
        expected = 1.0 / (c_lat * math.sin(p) ** 2 + c_ax * math.cos(p) ** 2 + 1 / 20.0)
        assert slope == pytest.approx(expected, rel=1e-3)
        assert c.state.k_n_mm == pytest.approx(expected, rel=1e-3)
    assert _soft(25.0) < 0.7 * _soft(0.0)


def _soft(phi: float) -> float:
    comp = ComplianceConfig()
    p = math.radians(phi)
    return 1.0 / (
        comp.lateral_compliance_mm_n(214.0) * math.sin(p) ** 2
        + math.cos(p) ** 2 / comp.axial_n_mm
        + 1 / 20.0
    )


def test_sliding_friction_loads_the_lateral_compliance_and_opposes_the_motion():
    mu = 0.3
    c = _ramp_contact(0.0, mu)
    depth = 0.5
    for i in range(400):  # drag the undeflected ball along +x at 1.2 mm/s
        st = c.update(-5.0 + 0.012 * i, R - depth)
    assert st.sliding
    assert st.fx_n == pytest.approx(-mu * st.normal_n, rel=1e-6)  # on the cone, against +x
    c_lat = ComplianceConfig().lateral_compliance_mm_n(214.0)
    assert st.ball_x_mm - (-5.0 + 0.012 * 399) == pytest.approx(c_lat * st.fx_n, rel=1e-4)
    # reverse by less than the stored deflection: the ball sticks
    xb = st.ball_x_mm
    st2 = c.update(-5.0 + 0.012 * 399 - 0.1, R - depth)
    assert not st2.sliding and st2.ball_x_mm == xb
    assert abs(st2.fx_n) < mu * st2.normal_n
    # lifted clear: no force
    assert c.update(0.0, R + 0.1).normal_n == 0.0


def test_friction_direction_changes_the_normal_stiffness_on_a_slope():
    """Sliding up a slope the lateral compliance lets the ball escape down it (softer); sliding
    down, friction wedges it (stiffer): 1/k_n = nᵀ C (n + μ t_f)."""
    ks = {}
    for direction in (+1.0, -1.0):
        c = _ramp_contact(15.0, 0.3)
        e = c.envelope
        x0 = -2.0 * direction
        for i in range(300):
            x = x0 + direction * 0.012 * i
            st = c.update(x, e.centre_height(x)[0] - 0.6)
        assert st.sliding
        ks[direction] = st.k_n_mm
    assert ks[+1.0] < _soft(15.0) < ks[-1.0]


def test_cell_press_on_the_as_printed_part_matches_the_series_stiffness():
    """Through PyBullet and the sensor: the flat part's normal stiffness is 1/(c_ax + 1/k)."""
    prof = (
        SegmentBuilder()
        .flat(30.0)
        .build("flat", contact_start_mm=5.0, contact_end_mm=25.0, trim_windows_mm=())
    )
    cfg = CellConfig(part=PartConfig.ideal(), contact=replace(CellConfig().contact, friction=0.0))
    cell = PolishingCell(prof, cfg)
    cell.reset(seed=0)
    from surftrack_env.sim.cell import _R_DOWN

    q = cell.q_start
    pens, forces = [], []
    for pen in (0.2, 0.4, 0.6):
        q = cell.kin.inverse_kinematics(cell.profile_point_B_m(15.0, -pen), _R_DOWN, q)
        for _ in range(40):
            _, fn, n = cell.advance(q)
        p_ball = cell.kin.tool_pose(cell.q_true_rad)[0]
        pens.append((cell.profile_point_B_m(15.0, 0.0)[2] - p_ball[2]) * 1e3)
        forces.append(fn)
        assert n == 1
    k = 1.0 / (1.0 / cfg.compliance.axial_n_mm + 1.0 / cfg.contact.stiffness_n_mm)
    assert np.polyfit(pens, forces, 1)[0] == pytest.approx(k, rel=0.01)
    cell.close()


# ------------------------------------------------------------------------------------ part


def test_part_is_deterministic_per_seed_and_the_ideal_part_is_the_cad():
    prof = get_profile("exp1")
    a = AsPrintedPart(prof, PartSpec.draw(PartConfig(), 7, layered=False), R)
    b = AsPrintedPart(prof, PartSpec.draw(PartConfig(), 7, layered=False), R)
    c = AsPrintedPart(prof, PartSpec.draw(PartConfig(), 8, layered=False), R)
    np.testing.assert_array_equal(a.z_mm, b.z_mm)
    assert np.abs(a.z_mm - c.z_mm).max() > 1e-3
    ideal = AsPrintedPart(prof, PartSpec.draw(PartConfig.ideal(), 7, layered=False), R)
    np.testing.assert_allclose(ideal.deviation_from_cad(), 0.0, atol=1e-9)
    # the envelope over the ideal part is the CAD's ball-centre curve (offset curve)
    xs = np.linspace(20.0, 100.0, 50)
    want = np.asarray(prof.centre_height_at(xs, R))
    got = np.array([ideal.envelope.centre_height(v)[0] for v in xs])
    np.testing.assert_allclose(got, want, atol=2e-3)  # 2 µm: the CAD chords


def test_nominal_part_sits_mid_range_and_draws_stay_in_range():
    cfg = PartConfig()
    nom = PartSpec.draw(cfg, 0, layered=True)
    assert nom.waviness_rms_mm == pytest.approx(sum(cfg.waviness_rms_mm) / 2)
    assert nom.texture_ra_mm == pytest.approx(sum(cfg.texture_ra_layered_mm) / 2)
    assert nom.tilt_rad == pytest.approx(math.radians(sum(cfg.tilt_deg) / 2))
    for seed in range(1, 30):
        s = PartSpec.draw(cfg, seed, layered=False)
        assert cfg.texture_ra_wall_mm[0] <= s.texture_ra_mm <= cfg.texture_ra_wall_mm[1]
        assert cfg.bow_mm[0] <= abs(s.bow_mm) <= cfg.bow_mm[1]
        assert cfg.offset_x_mm[0] <= abs(s.offset_x_mm) <= cfg.offset_x_mm[1]


def test_each_mechanism_has_its_configured_magnitude():
    prof = get_profile("exp1")
    only = PartConfig.ideal()

    def dev(**kw):
        spec = PartSpec.draw(replace(only, **kw), 3, layered=False)
        return AsPrintedPart(prof, spec, R).deviation_from_cad()

    np.testing.assert_allclose(np.abs(dev(offset_z_mm=(0.2, 0.2))), 0.2, atol=1e-9)
    w = dev(waviness_rms_mm=(0.02, 0.02))
    assert np.sqrt(np.mean(w**2)) == pytest.approx(0.02, rel=0.05)
    bow = dev(bow_mm=(0.2, 0.2))
    assert np.abs(bow).max() == pytest.approx(0.2, rel=0.01)
    tex = AsPrintedPart(
        prof, PartSpec.draw(replace(only, texture_ra_wall_mm=(0.003, 0.003)), 3, False), R
    )
    # the texture is averaged over the Hertz patch: its Ra is below the drawn 3 µm, not zero
    ra = np.mean(np.abs(tex.deviation_from_cad()))
    assert 0.0005 < ra < 0.003


def test_layered_part_keeps_the_staircase_and_hertz_radius():
    prof = get_profile("exp2")
    part = AsPrintedPart(prof, PartSpec.draw(PartConfig.ideal(), 1, layered=True), R)
    levels = np.round(part.z_mm / 0.2, 6)
    assert np.mean(np.abs(levels - np.round(levels)) < 1e-6) > 0.99  # treads on the layer grid
    assert hertz_contact_radius_mm(15.0, R) == pytest.approx(0.27, abs=0.01)
    assert hertz_contact_radius_mm(6.0, R) == pytest.approx(0.20, abs=0.01)


def test_bad_part_configuration_names_the_field():
    with pytest.raises(PartConfigError, match="bow_mm"):
        PartConfig(bow_mm=(0.3, 0.1))
    with pytest.raises(PartConfigError, match="part seed"):
        PartSpec.draw(PartConfig(), -1, layered=False)


# ------------------------------------------------------------------------------------ sensor


def test_datasheet_sensor_noise_per_axis_and_daq_counts():
    zero_bias = dict(bias_force_n=0.0, drift_force_n_per_sqrt_s=0.0)
    w = np.array([0.0, 0.0, 15.0, 0.0, 0.0, 0.0])
    out = ForceSensorModel(
        SensorConfig(noise_at_output=True, **zero_bias), np.random.default_rng(0)
    )
    ys = np.array([out.sample(w) for _ in range(20000)])
    assert ys[:, 2].std() == pytest.approx(0.15, rel=0.05)
    assert ys[:, 0].std() == pytest.approx(0.035, rel=0.05)
    raw = ForceSensorModel(SensorConfig(**zero_bias), np.random.default_rng(0))
    yr = np.array([raw.sample(w)[2] for _ in range(20000)])
    assert yr.std() == pytest.approx(0.15 * raw.filter_noise_gain, rel=0.05)
    assert 0.5 < raw.filter_noise_gain < 0.65  # 2nd-order 15 Hz at 100 Hz
    # the DAQ's step: 10 000 counts/N, not the paper's 0.1 N specification figure
    np.testing.assert_allclose(yr / 1e-4, np.round(yr / 1e-4), atol=1e-6)
    assert len(np.unique(np.round(yr, 4))) > 1000


def test_realism_switch_keeps_the_ideal_cell():
    prof = get_profile("exp1")
    ideal = PolishingCell(prof, CellConfig.ideal())
    printed = PolishingCell(prof, CellConfig())
    ideal.reset(seed=0)
    printed.reset(seed=0)
    assert ideal.part is None and len(ideal.workpiece.boxes) == 2
    assert printed.part is not None and printed.workpiece.boxes == []
    assert printed.part.spec.seed == 0  # the paper's part: the nominal one
    ideal.close()
    printed.close()
