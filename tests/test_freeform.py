"""The generator's free-form families (spline, blend, wave), the held-out family and its set."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from surftrack_env.profiles import (
    FAMILIES,
    HELDOUT_FAMILIES,
    HELDOUT_WAVE_SEEDS,
    TRAINING_FAMILIES,
    GeneratorConfig,
    ProfileError,
    ProfileGenerator,
    committed_checksums,
    get_profile,
    load_profile_set,
)
from surftrack_env.profiles import sets as sets_mod

FREE = [f for f in FAMILIES if f != "segments"]


def family_of(name: str) -> str:
    """The family a generated profile's name records ("train:<seed>" is the segments family)."""
    parts = name.split(":")
    return "segments" if len(parts) == 2 else parts[1]


def test_families_are_deterministic_and_distinct():
    g = ProfileGenerator()
    for fam in FREE:
        a, b = g.generate(11, family=fam), ProfileGenerator().generate(11, family=fam)
        assert a.sha256 == b.sha256 and a.name == f"gen:{fam}:11"
        assert g.generate(12, family=fam).sha256 != a.sha256
    shas = {g.generate(11, family=f).sha256 for f in FAMILIES}
    assert len(shas) == len(FAMILIES)
    # the segments family is what generate(seed) always was
    assert g.generate(11).sha256 == g.generate(11, family="segments").sha256
    with pytest.raises(ProfileError, match="unknown profile family"):
        g.generate(1, family="fractal")


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(min_value=0, max_value=2**40), fam=st.sampled_from(FREE))
def test_freeform_profiles_keep_the_physical_limits(seed, fam):
    c = GeneratorConfig()
    p = ProfileGenerator(c).generate(seed, family=fam)
    r = c.ball_radius_mm
    assert c.length_mm[0] <= p.length_mm <= c.length_mm[1]
    assert p.x_mm[0] == 0.0 and p.z_mm[0] == 0.0
    assert np.abs(p.z_mm).max() <= c.max_abs_height_mm
    assert np.abs(p.phi_nodes_rad).max() <= math.radians(c.max_slope_deg) + 1e-5
    kappa = p.curvature_at(p.x_mm)
    assert kappa.max() <= 1.0 / c.concave_radius_mm[0] + 1e-6  # κ·r ≤ ½: one contact point
    assert kappa.min() >= -1.0 / c.convex_radius_mm[0] - 1e-6
    # touchdown and lift-off on straight stretches, as in the segments family
    (a0, a1), (s0, s1) = p.trim_windows_mm
    assert a0 == p.contact_start_mm and s1 == p.contact_end_mm
    for x in (a0, a1, s0, s1):
        assert abs(p.curvature_at(x)) < 1e-4
        assert p.region_at(x) == "other"
    # regions carry the sign of the curvature inside them
    for reg in p.regions:
        if reg.x1_mm - reg.x0_mm > 2.5:
            k = p.curvature_at(np.linspace(reg.x0_mm + 1.1, reg.x1_mm - 1.1, 30))
            assert (k > 0).all() if reg.kind == "concave" else (k < 0).all()
    m = p.contact_x_for_centre(np.linspace(0, p.x_mm[-1], 2000), r)
    assert (np.diff(m) > 0).all()
    assert p.layer_height_mm == 0.0 or p.layer_height_mm in c.layer_heights_mm


def test_freeform_families_are_curved_and_wave_is_periodic():
    g = ProfileGenerator()
    for fam in FREE:
        sign_changes = []
        for seed in range(10):
            p = g.generate(seed, family=fam)
            k = p.curvature_at(p.x_mm)
            assert np.abs(k).max() * 7.0 > 0.02, (fam, seed)  # not a straight line
            s = np.sign(k[np.abs(k) > 1e-3])
            sign_changes.append(int(np.count_nonzero(np.diff(s))))
        if fam == "wave":  # alternating crests and valleys
            assert np.median(sign_changes) >= 3


def test_training_never_draws_the_heldout_family():
    assert set(HELDOUT_FAMILIES) == {"wave"} and not set(HELDOUT_FAMILIES) & set(TRAINING_FAMILIES)
    g = ProfileGenerator(training_families=TRAINING_FAMILIES)
    rng = np.random.default_rng(0)
    drawn = []
    for _ in range(60):
        p = g.sample_training(rng)
        fam = family_of(p.name)
        seed = int(p.name.split(":")[-1])
        assert fam in TRAINING_FAMILIES
        # it is the named family's profile of that seed, and not the wave profile of it
        assert p.sha256 == g.generate(seed, family=fam).sha256
        assert p.sha256 != g.generate(seed, family="wave").sha256
        drawn.append(fam)
    assert set(drawn) == set(TRAINING_FAMILIES)  # every training family is drawn
    for bad in [("wave",), ("spline", "wave"), ()]:
        with pytest.raises(ProfileError):
            ProfileGenerator(training_families=bad)
    with pytest.raises(ProfileError, match="held out"):
        ProfileGenerator(training_families=("wave",))


def test_segments_only_training_stream_is_unchanged():
    """One rng call per draw when one family: earlier training runs see the same profiles."""
    seed = int(np.random.default_rng(0).integers(0, 2**62))
    p = ProfileGenerator().sample_training(np.random.default_rng(0))
    assert p.name == f"train:{seed}"
    assert p.sha256 == ProfileGenerator().generate(seed).sha256


def test_env_generator_families():
    from surftrack_env.env import EnvError, SurfTrackEnv

    env = SurfTrackEnv(profile="generator:all")
    assert env._generator.training_families == TRAINING_FAMILIES
    assert SurfTrackEnv(profile="generator:spline")._generator.training_families == ("spline",)
    assert SurfTrackEnv(profile="generator")._generator.training_families == ("segments",)
    with pytest.raises(EnvError, match="held out"):
        SurfTrackEnv(profile="generator:wave")


def test_heldout_wave_set():
    profs = load_profile_set("heldout_wave")
    assert len(profs) == len(HELDOUT_WAVE_SEEDS)
    manifest = json.loads((sets_mod._set_dir("heldout_wave") / "manifest.json").read_text())
    assert manifest["family"] == "wave"
    assert GeneratorConfig.from_dict(manifest["generator_config"]) == GeneratorConfig()
    g = ProfileGenerator()
    for p, e in zip(profs, manifest["profiles"], strict=True):
        assert e["part_seed"] == e["seed"] == p.part_seed
        want = dataclasses.replace(g.generate(e["seed"], family="wave"), part_seed=e["seed"])
        assert want.sha256 == e["sha256"] == p.sha256
    assert get_profile("heldout_wave:3").sha256 == profs[3].sha256
    assert {p.sha256 for p in profs} <= committed_checksums()
    # neither training nor model selection may use the set
    from agents.training.sb3_envs import check_profile_use
    from agents.training.sb3_factory import HyperparameterError

    for purpose in ("train", "eval"):
        with pytest.raises(HyperparameterError, match="heldout_wave"):
            check_profile_use("heldout_wave:0", purpose)
    check_profile_use("generator:all", "train")
    from agents.evaluation.pipeline import resolve_profiles

    assert [p.name for p in resolve_profiles(["heldout_wave"])] == [p.name for p in profs]
