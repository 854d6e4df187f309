"""Tests of surftrack_env.profiles: eqs. (1)/(2), contact geometry, layer steps, files, sets."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from surftrack_env.profiles import (
    HELDOUT_SEEDS,
    VALIDATION_SEEDS,
    GeneratorConfig,
    Profile,
    ProfileError,
    ProfileGenerator,
    Region,
    SegmentBuilder,
    builtin_names,
    get_profile,
    load_profile_set,
    reserved_seeds,
)
from surftrack_env.profiles import reserved as reserved_mod
from surftrack_env.profiles import sets as prof_mod

R_BALL = 7.0


def make(x, z, **kw) -> Profile:
    x = np.asarray(x, float)
    defaults = dict(
        name="t",
        contact_start_mm=float(x[0]),
        contact_end_mm=float(x[-1]),
        trim_windows_mm=(),
        regions=(),
    )
    defaults.update(kw)
    return Profile(x_mm=x, z_mm=np.asarray(z, float), **defaults)


def ramp(phi_rad: float, length: float = 100.0, **kw) -> Profile:
    x = np.arange(0.0, length + 0.25, 0.5)
    return make(x, math.tan(phi_rad) * x, **kw)


# --------------------------------------------------------------------------------- eqs. (1)/(2)


def test_eq1_eq2_hand_values_three_points():
    p = make([0.0, 1.0, 3.0], [0.0, 1.0, 2.0])
    phi1, phi2 = math.pi / 4, math.atan(0.5)
    assert p.phi_nodes_rad.tolist() == pytest.approx([phi1, phi2, phi2])
    assert p.phi_at(0.0) == pytest.approx(phi1)
    assert p.phi_at(0.5) == pytest.approx((phi1 + phi2) / 2)
    assert p.phi_at(0.25) == pytest.approx(0.75 * phi1 + 0.25 * phi2)
    assert p.phi_at(2.0) == pytest.approx(phi2)
    # clamped outside [x_0, x_n]
    assert p.phi_at(-5.0) == pytest.approx(phi1)
    assert p.phi_at(9.0) == pytest.approx(phi2)
    # scalar in -> float out; array in -> array out, same values
    assert type(p.phi_at(0.5)) is float
    assert type(p.phi_at(np.float64(0.5))) is float
    arr = p.phi_at(np.array([-5.0, 0.25, 0.5, 2.0, 9.0]))
    assert isinstance(arr, np.ndarray)
    assert arr == pytest.approx([phi1, 0.75 * phi1 + 0.25 * phi2, (phi1 + phi2) / 2, phi2, phi2])
    # heights: linear, continued along the end chords outside
    assert p.height_at(2.0) == pytest.approx(1.5)
    assert p.height_at(-1.0) == pytest.approx(-1.0)
    assert p.height_at(5.0) == pytest.approx(3.0)
    # curvature: dφ/ds on chord 0 = (φ2 − φ1)/1 · cos φ1 (convex, < 0); 0 on the last chord
    assert p.curvature_at(0.5) == pytest.approx((phi2 - phi1) * math.cos(phi1))
    assert p.curvature_at(0.5) < 0
    assert p.curvature_at(2.0) == 0.0
    assert p.curvature_at(-1.0) == 0.0


def test_arrays_are_read_only_and_validated():
    p = make([0.0, 1.0, 2.0], [0.0, 0.0, 0.0])
    for a in (p.x_mm, p.z_mm, p.phi_nodes_rad):
        with pytest.raises(ValueError):
            a[0] = 1.0
    with pytest.raises(ProfileError, match="strictly increasing"):
        make([0.0, 1.0, 1.0], [0.0, 0.0, 0.0])
    with pytest.raises(ProfileError, match="at least 2"):
        make([0.0], [0.0])
    with pytest.raises(ProfileError, match="contact_start_mm"):
        make([0.0, 1.0], [0.0, 0.0], contact_start_mm=2.0)


@pytest.mark.parametrize("kind", ["convex", "concave"])
def test_delta_phi_and_curvature_sign_on_arcs(kind):
    b = SegmentBuilder().flat(10.0)
    target = math.radians(-20.0 if kind == "convex" else 20.0)
    b.arc(target, radius_mm=30.0).ramp(10.0)
    p = b.build("arc", contact_start_mm=1.0, contact_end_mm=30.0, trim_windows_mm=())
    (reg,) = p.regions
    assert reg.kind == kind
    assert reg.x0_mm == pytest.approx(10.0)
    assert reg.x1_mm == pytest.approx(10.0 + 30.0 * math.sin(math.radians(20.0)))
    xs = np.arange(reg.x0_mm, reg.x1_mm, 0.012)  # the paper's Δx per cycle
    dphi = np.diff(p.phi_at(xs))
    kap = p.curvature_at(xs[1:-1])
    if kind == "convex":
        assert (dphi <= 1e-12).all() and dphi.sum() < 0
        assert (kap[5:-60] < 0).all()  # interior chords (the ends straddle the tangent points)
    else:
        assert (dphi >= -1e-12).all() and dphi.sum() > 0
        assert (kap[5:-60] > 0).all()
    assert np.abs(kap[60:-60]).mean() == pytest.approx(1 / 30.0, rel=0.02)
    assert p.region_at(15.0) == kind
    assert p.region_at(5.0) == "other"
    assert p.curvature_at(5.0) == 0.0


# ---------------------------------------------------------------------------- ball contact


@pytest.mark.parametrize("phi_deg", [-30.0, -12.5, 0.0, 17.0, 30.0])
def test_contact_on_ramp_hand_value(phi_deg):
    phi = math.radians(phi_deg)
    p = ramp(phi)
    for xc in (20.0, 50.3, 80.0):
        m = p.contact_x_for_centre(xc, R_BALL)
        assert m == pytest.approx(xc + R_BALL * math.sin(phi), abs=1e-9)
        # the centre sits r above the ramp along its normal: z = tanφ·x_c + r / cos φ
        zc = p.centre_height_at(xc, R_BALL)
        assert zc == pytest.approx(math.tan(phi) * xc + R_BALL / math.cos(phi), abs=1e-9)
    xs = np.array([20.0, 50.3, 80.0])
    assert p.contact_x_for_centre(xs, R_BALL) == pytest.approx(xs + R_BALL * math.sin(phi))


@pytest.mark.parametrize("name", ["exp1", "exp2"])
def test_contact_round_trip_and_monotone(name):
    p = get_profile(name)
    m = np.linspace(p.x_mm[0] + 1.0, p.x_mm[-1] - 1.0, 2001)
    phi = p.phi_at(m)
    cx = m - R_BALL * np.sin(phi)
    cz = p.height_at(m) + R_BALL * np.cos(phi)
    assert p.contact_x_for_centre(cx, R_BALL) == pytest.approx(m, abs=1e-4)
    assert p.centre_height_at(cx, R_BALL) == pytest.approx(cz, abs=1e-4)
    assert (np.diff(p.contact_x_for_centre(cx, R_BALL)) > 0).all()
    # scalar path agrees with the vector path
    assert p.contact_x_for_centre(float(cx[700]), R_BALL) == pytest.approx(m[700], abs=1e-4)
    # ball centre height equals the true resting height of a ball on the CAD polyline (µm level)
    xd = np.arange(p.x_mm[0] - 10, p.x_mm[-1] + 10, 0.002)
    zd = p.height_at(xd)
    for xc in np.linspace(p.contact_start_mm, p.contact_end_mm, 25):
        sel = np.abs(xd - xc) < R_BALL
        true = np.max(zd[sel] + np.sqrt(R_BALL**2 - (xd[sel] - xc) ** 2))
        assert p.centre_height_at(xc, R_BALL) == pytest.approx(true, abs=5e-3)


def test_too_concave_for_ball_raises():
    b = SegmentBuilder().flat(10.0).concave_arc(math.radians(25.0), radius_mm=5.0).ramp(10.0)
    p = b.build("tight", contact_start_mm=1.0, contact_end_mm=20.0, trim_windows_mm=())
    assert p.contact_x_for_centre(12.0, 2.0) > 0  # a small ball fits
    with pytest.raises(ProfileError, match="too concave"):
        p.contact_x_for_centre(12.0, R_BALL)
    with pytest.raises(ProfileError, match="ball_radius_mm"):
        p.contact_x_for_centre(12.0, -1.0)


# ----------------------------------------------------------------------------- layer steps


def test_layer_steps_exp2():
    p = get_profile("exp2")
    h = p.layer_height_mm
    assert h == pytest.approx(0.2)
    x, z = p.physical_polyline(0.1)
    assert x[0] == p.x_mm[0] and x[-1] == p.x_mm[-1]
    assert (np.diff(x) >= 0).all()
    assert np.diff(x).max() <= 0.1 + 1e-9
    riser = np.flatnonzero(np.diff(x) == 0)
    tread = np.flatnonzero(np.diff(x) > 0)
    assert riser.size > 100
    assert np.abs(np.diff(z)[riser]) == pytest.approx(h, abs=1e-9)  # each step one layer tall
    assert np.abs(np.diff(z)[tread]).max() < 1e-12  # flat treads
    assert np.allclose(z / h, np.round(z / h), atol=1e-9)  # on the layer grid
    # surface within half a layer of the CAD, and consistent with the polyline between risers
    xs = np.linspace(p.x_mm[0], p.x_mm[-1], 20001)
    assert np.abs(p.surface_height_at(xs) - p.height_at(xs)).max() <= h / 2 + 1e-9
    mid = 0.5 * (x[tread] + x[tread + 1])
    assert p.surface_height_at(mid) == pytest.approx(z[tread], abs=1e-9)
    # a 10° ramp rises 125·tan10° ≈ 22 mm: one riser per layer
    n_up = int(np.sum(np.diff(z)[riser] > 0))
    assert abs(n_up - p.z_mm.max() / h) <= 1.5
    assert type(p.surface_height_at(50.0)) is float


def test_smooth_physical_polyline_is_the_cad():
    p = get_profile("exp1")
    assert p.layer_height_mm == 0.0
    x, z = p.physical_polyline(0.2)
    assert (np.diff(x) > 0).all() and np.diff(x).max() <= 0.2 + 1e-9
    assert np.isin(p.x_mm, x).all()
    assert z == pytest.approx(p.height_at(x))
    assert p.surface_height_at(33.3) == p.height_at(33.3)
    with pytest.raises(ProfileError):
        p.physical_polyline(0.0)


# ------------------------------------------------------------------------------ files, sha


def test_sha256_is_pinned():
    # canonical text of a fixed tiny profile: guards the checksum format against drift
    p = make([0.0, 1.0, 3.0], [0.0, 1.0, 2.0], trim_windows_mm=((0.0, 0.5),), layer_height_mm=0.2)
    assert p.sha256 == "f18d814d6acd4380ecbad8e6c554e576abd718643664e332904e0440e8bdf85c"
    q = make([0.0, 1.0, 3.0], [0.0, 1.0, 2.0 + 1e-9], trim_windows_mm=((0.0, 0.5),))
    assert q.sha256 != p.sha256  # layer height is part of it
    r = make([0.0, 1.0, 3.0], [0.0, 1.0, 2.0 + 1e-9], trim_windows_mm=((0.0, 0.5),))
    assert r.sha256 == q.sha256  # below the 6-decimal grid
    s = make([0.0, 1.0, 3.0], [0.0, 1.0, 2.001], trim_windows_mm=((0.0, 0.5),))
    assert s.sha256 != q.sha256


def test_csv_round_trip(tmp_path):
    for name in builtin_names():
        p = get_profile(name)
        path = tmp_path / f"{name}.csv"
        p.to_csv(path)
        assert path.read_text().splitlines()[0] == "x_mm,z_mm"
        assert path.with_suffix(".json").exists()
        assert sorted(f.name for f in tmp_path.iterdir() if f.stem == name) == [
            f"{name}.csv",
            f"{name}.json",
        ]  # no temp files left behind
        q = Profile.from_csv(path)
        assert q.name == name
        assert q.sha256 == p.sha256
        np.testing.assert_array_equal(q.x_mm, p.x_mm)
        np.testing.assert_array_equal(q.z_mm, p.z_mm)
        assert q.regions == p.regions
        assert q.trim_windows_mm == p.trim_windows_mm
        assert q.layer_height_mm == p.layer_height_mm
        assert (q.contact_start_mm, q.contact_end_mm) == (p.contact_start_mm, p.contact_end_mm)
        assert Profile.from_csv(path, name="other").name == "other"
        assert get_profile(str(path)).sha256 == p.sha256


def test_csv_without_sidecar_gets_defaults(tmp_path):
    p = get_profile("exp1")
    path = tmp_path / "bare.csv"
    p.to_csv(path)
    path.with_suffix(".json").unlink()
    q = Profile.from_csv(path)
    assert q.name == "bare"
    assert q.layer_height_mm == 0.0
    assert q.contact_start_mm == pytest.approx(2.5)
    assert q.contact_end_mm == pytest.approx(117.5)
    assert np.array(q.trim_windows_mm) == pytest.approx(np.array([[2.5, 3.1], [116.9, 117.5]]))
    kinds = [(r.kind, r.x0_mm, r.x1_mm) for r in q.regions]
    assert [k for k, _, _ in kinds] == ["convex", "concave"]
    assert kinds[0][1] == pytest.approx(5.0, abs=1.0) and kinds[0][2] == pytest.approx(12, abs=1)
    assert kinds[1][1] == pytest.approx(65.0, abs=1.0) and kinds[1][2] == pytest.approx(85, abs=1)


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("text", "line", "words"),
    [
        ("", 1, ["empty", "x_mm,z_mm"]),
        ("\n\n", 1, ["empty"]),
        ("x_mm,z_mm\n0,0\n1,0\n1,1\n", 4, ["duplicates", "strictly increasing", "sort"]),
        ("x_mm,z_mm\n0,0\n2,0\n1,1\n", 4, ["smaller", "strictly increasing", "sort"]),
        ("x_mm,z_mm\n0,0\n1,nan\n", 3, ["z_mm", "not finite", "replace"]),
        ("x_mm,z_mm\n0,0\ninf,1\n", 3, ["x_mm", "not finite"]),
        ("x_mm,z_mm\n0,0\n1,abc\n", 3, ["'abc'", "not a number", "decimal"]),
        ("x_mm,z_mm\n0,0\n", 2, ["at least 2"]),
        ("x_mm,z_mm\n", 1, ["at least 2"]),
        ("x,z\n0,0\n1,0\n", 1, ["header", "x_mm,z_mm", "columns"]),
        ("x_mm,y_mm,z_mm\n0,0,0\n1,0,0\n", 1, ["header", "two columns"]),
        ("0,0\n1,0\n", 1, ["header", "missing", "insert"]),
        ("x_mm,z_mm\n0,0\n1,0,5\n", 3, ["expected 2 values", "remove extra"]),
        ("x_mm,z_mm\n0,0\n1\n", 3, ["expected 2 values"]),
    ],
)
def test_csv_bad_inputs(tmp_path, text, line, words):
    path = _write(tmp_path, text)
    with pytest.raises(ProfileError) as exc:
        Profile.from_csv(path)
    msg = str(exc.value)
    assert str(path) in msg
    assert f"line {line}:" in msg, msg
    for w in words:
        assert w in msg, (w, msg)


def test_csv_comments_blank_lines_and_missing_file(tmp_path):
    path = _write(tmp_path, "x_mm,z_mm\n# comment\n0,0\n\n1, 0.5\n")
    p = Profile.from_csv(path)
    assert p.z_mm.tolist() == [0.0, 0.5]
    with pytest.raises(ProfileError, match="not found"):
        Profile.from_csv(tmp_path / "nope.csv")


@pytest.mark.parametrize(
    ("meta", "key"),
    [
        ({"contact_start_mm": "2.4"}, "contact_start_mm"),
        ({"contact_end_mm": 500.0}, "contact_end_mm"),
        ({"trim_windows_mm": [[3.0, 2.0]]}, "trim_windows_mm"),
        ({"trim_windows_mm": [1.0, 2.0]}, "trim_windows_mm"),
        ({"regions": [{"kind": "bumpy", "x0_mm": 1, "x1_mm": 2}]}, "regions"),
        ({"regions": [{"kind": "convex", "x0_mm": 1}]}, "regions"),
        ({"layer_height_mm": -0.2}, "layer_height_mm"),
        ({"layer_height_mm": None}, "layer_height_mm"),
        ({"trim_window_mm": []}, "trim_window_mm"),
        ({"name": 5}, "name"),
    ],
)
def test_malformed_sidecar_names_the_key(tmp_path, meta, key):
    path = _write(tmp_path, "x_mm,z_mm\n0,0\n10,0\n20,1\n")
    path.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(ProfileError) as exc:
        Profile.from_csv(path)
    assert repr(key) in str(exc.value) or key in str(exc.value)
    assert "bad.json" in str(exc.value)


def test_sidecar_invalid_json(tmp_path):
    path = _write(tmp_path, "x_mm,z_mm\n0,0\n10,0\n")
    path.with_suffix(".json").write_text('{\n"name": "a",\n}')
    with pytest.raises(ProfileError, match=r"line 3: sidecar is not valid JSON"):
        Profile.from_csv(path)


# -------------------------------------------------------------------------------- built-ins


def test_builtins_regions_windows_and_shape():
    assert builtin_names() == ("exp1", "exp2")
    e1, e2 = get_profile("exp1"), get_profile("exp2")
    assert (e1.contact_start_mm, e1.contact_end_mm) == (2.4, 117.3)
    assert e1.trim_windows_mm == ((2.4, 3.0), (116.7, 117.3))
    assert [(r.kind, r.x0_mm, r.x1_mm) for r in e1.regions] == [
        ("convex", 5.0, 12.0),
        ("concave", 65.0, 85.0),
    ]
    assert e1.layer_height_mm == 0.0
    assert math.degrees(e1.phi_at(0.0)) == pytest.approx(0.0, abs=1e-6)
    assert math.degrees(e1.phi_at(40.0)) == pytest.approx(-25.0, abs=1e-3)
    assert math.degrees(e1.phi_at(100.0)) == pytest.approx(20.0, abs=1e-3)
    assert e1.region_at(8.0) == "convex" and e1.region_at(75.0) == "concave"
    assert e1.region_at(40.0) == "other"

    assert (e2.contact_start_mm, e2.contact_end_mm) == (12.6, 160.4)
    assert e2.trim_windows_mm == ((12.6, 12.8), (160.0, 160.4))
    assert [(r.kind, r.x0_mm, r.x1_mm) for r in e2.regions] == [("convex", 125.0, 145.0)]
    assert e2.layer_height_mm == pytest.approx(0.2)
    assert e2.region_at(135.0) == "convex"
    for p in (e1, e2):
        assert np.diff(p.x_mm) == pytest.approx(0.5)
        assert np.abs(p.z_mm).max() <= 30.0
        assert np.abs(np.degrees(p.phi_nodes_rad)).max() <= 30.0
        assert np.abs(p.curvature_at(p.x_mm)).max() * R_BALL < 1.0
    assert get_profile("exp1") is get_profile("exp1")  # cached


def test_get_profile_specs():
    with pytest.raises(ProfileError) as exc:
        get_profile("exp3")
    for w in ("exp1", "exp2", "heldout:", "validation:", ".csv"):
        assert w in str(exc.value)
    assert get_profile("heldout:0").name == "heldout_00"
    assert get_profile("validation:3").name == "validation_03"
    with pytest.raises(ProfileError, match="index"):
        get_profile("heldout:999")
    with pytest.raises(ProfileError, match="index"):
        get_profile("heldout:x")
    with pytest.raises(ProfileError, match="not found"):
        get_profile("/nonexistent/profile.csv")


# ------------------------------------------------------------------------------- generator


def test_generator_deterministic():
    g = ProfileGenerator()
    a, b = g.generate(123), ProfileGenerator().generate(123)
    assert a.sha256 == b.sha256 and a.regions == b.regions and a.description == b.description
    assert g.generate(124).sha256 != a.sha256
    with pytest.raises(ProfileError):
        g.generate(-1)


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(min_value=0, max_value=2**40))
def test_generator_bounds(seed):
    c = GeneratorConfig()
    p = ProfileGenerator(c).generate(seed)
    assert c.length_mm[0] <= p.length_mm <= c.length_mm[1]
    assert p.x_mm[0] == 0.0 and p.z_mm[0] == 0.0
    assert np.diff(p.x_mm) == pytest.approx(c.spacing_mm)
    assert np.abs(p.z_mm).max() <= c.max_abs_height_mm
    assert np.abs(p.phi_nodes_rad).max() <= math.radians(c.max_slope_deg) + 1e-5
    kappa = p.curvature_at(p.x_mm)
    assert kappa.max() * c.ball_radius_mm <= c.ball_radius_mm / c.concave_radius_mm[0] + 0.01
    assert np.abs(kappa).max() * c.ball_radius_mm < 1.0
    # contact and trim windows like the paper's
    assert c.contact_start_margin_mm[0] - 0.05 <= p.contact_start_mm
    assert p.contact_start_mm <= c.contact_start_margin_mm[1] + 0.05
    end_margin = p.x_mm[-1] - p.contact_end_mm
    assert c.contact_end_margin_mm[0] - 0.05 <= end_margin <= c.contact_end_margin_mm[1] + 0.05
    (a0, a1), (s0, s1) = p.trim_windows_mm
    assert a0 == p.contact_start_mm and s1 == p.contact_end_mm
    assert 0.15 <= a1 - a0 <= 0.65 and 0.35 <= s1 - s0 <= 0.65
    # touchdown and lift-off lie on straight stretches
    for x in (a0, a1, s0, s1):
        assert p.region_at(x) == "other"
        assert abs(p.curvature_at(x)) < 1e-4  # 6-decimal rounding noise only
    assert p.layer_height_mm == 0.0 or p.layer_height_mm in c.layer_heights_mm
    # regions come from the arcs: curvature sign inside agrees with the label (κ of eq. (1)'s
    # forward chords describes the bend up to one 0.5 mm spacing ahead, hence the 1.1 mm margin)
    for r in p.regions:
        xs = np.linspace(r.x0_mm + 1.1, r.x1_mm - 1.1, 50)
        if r.x1_mm - r.x0_mm > 2.5:
            k = p.curvature_at(xs)
            assert ((k < 0) if r.kind == "convex" else (k > 0)).all()
    # the ball contact map is monotone
    m = p.contact_x_for_centre(np.linspace(0, p.x_mm[-1], 3000), c.ball_radius_mm)
    assert (np.diff(m) > 0).all()


def test_generator_config_validation():
    with pytest.raises(ProfileError, match="concave_radius_mm"):
        GeneratorConfig(concave_radius_mm=(5.0, 100.0))
    with pytest.raises(ProfileError, match="length_mm"):
        GeneratorConfig(length_mm=(100.0, 50.0))
    c = GeneratorConfig(length_mm=(100.0, 120.0), p_layered=1.0)
    assert GeneratorConfig.from_dict(c.to_dict()) == c
    p = ProfileGenerator(c).generate(7)
    assert 100.0 <= p.length_mm <= 120.0 and p.layer_height_mm > 0


class _ScriptedRng:
    """Stands in for np.random.Generator: integers() returns scripted values."""

    def __init__(self, values):
        self.values = list(values)

    def integers(self, low, high):
        return self.values.pop(0)


def test_sample_training_skips_reserved_seeds():
    g = ProfileGenerator()
    rng = _ScriptedRng([HELDOUT_SEEDS[0], VALIDATION_SEEDS[3], HELDOUT_SEEDS[-1], 4242])
    p = g.sample_training(rng)
    assert p.name == "train:4242"
    assert p.sha256 == g.generate(4242).sha256


def test_sample_training_skips_reserved_checksums(monkeypatch):
    g = ProfileGenerator()
    clash = g.generate(5).sha256
    monkeypatch.setattr(g, "_reserved_sha", frozenset({clash}))
    p = g.sample_training(_ScriptedRng([5, 6]))
    assert p.name == "train:6"


def test_sample_training_never_reserved():
    g = ProfileGenerator()
    reserved = g.reserved_sha256()
    assert len(reserved) == sum(len(r) for r in reserved_seeds())
    rng = np.random.default_rng(0)
    for _ in range(20):
        p = g.sample_training(rng)
        seed = int(p.name.split(":")[1])
        assert seed not in HELDOUT_SEEDS and seed not in VALIDATION_SEEDS
        assert p.sha256 not in reserved


# ------------------------------------------------------------------------------ committed sets


@pytest.mark.parametrize(
    ("name", "seeds", "n_min"),
    [("heldout", HELDOUT_SEEDS, 20), ("validation", VALIDATION_SEEDS, 10)],
)
def test_committed_sets_match_manifest(name, seeds, n_min):
    profs = load_profile_set(name)
    assert len(profs) >= n_min
    manifest = json.loads((reserved_mod._set_dir(name) / "manifest.json").read_text())
    assert [e["seed"] for e in manifest["profiles"]] == list(seeds)
    assert GeneratorConfig.from_dict(manifest["generator_config"]) == GeneratorConfig()
    layered = [p.layer_height_mm > 0 for p in profs]
    assert any(layered) and not all(layered)  # a mix of smooth and layered
    g = ProfileGenerator()
    for p, e in zip(profs, manifest["profiles"], strict=True):
        assert p.sha256 == e["sha256"]
        assert p.name == e["name"]
        # the generator still reproduces the committed file (else rerun --write-sets)
        # … as one fixed printed part per profile, its part seed in the manifest
        assert e["part_seed"] == e["seed"] == p.part_seed
        part = dataclasses.replace(g.generate(e["seed"]), part_seed=e["seed"])
        assert part.sha256 == e["sha256"]
    assert len({p.sha256 for p in profs}) == len(profs)


def test_set_checksum_mismatch_raises(tmp_path, monkeypatch):
    src = reserved_mod._set_dir("validation")
    dst = tmp_path / "validation"
    shutil.copytree(src, dst)
    csv = dst / "validation_02.csv"
    lines = csv.read_text().splitlines()
    x, z = lines[10].split(",")
    lines[10] = f"{x},{float(z) + 0.001:.6f}"
    csv.write_text("\n".join(lines) + "\n")
    monkeypatch.setattr(prof_mod, "_set_dir", lambda name: tmp_path / name)
    prof_mod._load_set_cached.cache_clear()
    try:
        with pytest.raises(ProfileError, match="does not match the manifest"):
            load_profile_set("validation")
    finally:
        prof_mod._load_set_cached.cache_clear()
    with pytest.raises(ProfileError, match="unknown profile set"):
        load_profile_set("training")  # type: ignore[arg-type]


def test_write_sets_to_folder(tmp_path):
    cfg = GeneratorConfig()
    paths = prof_mod.write_sets(root=tmp_path, config=cfg)
    assert [p.name for p in paths] == ["manifest.json"] * len(prof_mod.set_names())
    for set_name in prof_mod.set_names():
        mine = json.loads((tmp_path / set_name / "manifest.json").read_text())
        committed = json.loads((reserved_mod._set_dir(set_name) / "manifest.json").read_text())
        assert [e["sha256"] for e in mine["profiles"]] == [
            e["sha256"] for e in committed["profiles"]
        ]
        assert not list((tmp_path / set_name).glob("*.tmp"))


def test_region_dataclass_validation():
    with pytest.raises(ProfileError):
        Region("flat", 0.0, 1.0)  # type: ignore[arg-type]
    with pytest.raises(ProfileError):
        Region("convex", 2.0, 1.0)
    with pytest.raises(ProfileError, match="overlap"):
        make([0.0, 10.0], [0.0, 0.0], regions=(Region("convex", 1, 5), Region("concave", 4, 6)))


def test_pickle_keeps_content_and_drops_caches():
    import pickle

    p = get_profile("exp2")
    p.contact_x_for_centre(30.0, R_BALL)  # fill the cache
    blob = pickle.dumps(p)
    assert len(blob) < 20_000
    q = pickle.loads(blob)
    assert q.sha256 == p.sha256 and q.regions == p.regions
    assert q.contact_x_for_centre(30.0, R_BALL) == p.contact_x_for_centre(30.0, R_BALL)
