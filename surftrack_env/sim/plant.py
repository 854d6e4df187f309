"""The plant: the simulated TX90, the workpiece, the contact and the HEX-70 sensor — no controller.

:class:`Plant` owns one PyBullet world, the robot (:class:`~.robot.SimRobot`), the workpiece
(:class:`~.workpiece.Workpiece`), the as-printed part and its compliant contact
(:class:`~.part.AsPrintedPart`, :class:`~.compliant.CompliantContact`) or the ideal cell's contact
planes, and the sensor model (:class:`~surftrack_env.sensor.ForceSensorModel`). One control period
of physics is :meth:`Plant.advance` (joint target in, true tool wrench out); the sensor model's
reading is the caller's (``plant.sensor.sample(wrench)``).

Two cells build on it: :class:`~.cell.PolishingCell` (plant + the paper's controller + the episode
sequencer) and :class:`~.external.ExternallyDrivenCell` (plant stepped with external targets, for
the virtual cell). ``CellConfig.realism`` chooses the cell: ``"as_printed"`` (default;
docs/physics.md) or ``"ideal"`` (:meth:`CellConfig.ideal`); ``CellConfig.plant`` what integrates
the arm: ``"pybullet"`` (default, the reference) or ``"servo"`` (the servo model integrated
directly, :mod:`.servo`; as-printed only; its speed against the engine: docs/results.md,
"Speed and times").

Units: the configuration in mm, s and N as named; at :meth:`Plant.advance` SI (joints rad, wrench
N and N·m in the sensor frame {S}).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..common.limits import FINITE, Choice, Interval, Limit, LimitedConfig
from ..controller import ControllerConfig
from ..episode import EpisodeConfig, EpisodeRules
from ..kernels import contact as _kc
from ..kinematics import KinematicsError, TX90Kinematics
from ..profiles import Profile
from ..sensor import ForceSensorModel, SensorConfig
from .compliant import CompliantContact
from .contact import ComplianceConfig, ContactConfig
from .part import AsPrintedPart, PartConfig, PartSpec
from .robot import RobotConfig, SimRobot, tool_mass_below_sensor
from .servo import ServoRobot
from .workpiece import Workpiece
from .world import SimConfigError, World, WorldConfig

log = logging.getLogger(__name__)

__all__ = [
    "CELL_CONTROLLER_OPTIONS",
    "CELL_OPTIONS",
    "PLANTS",
    "REALISMS",
    "SENSOR_HALF_HEIGHT_MM",
    "CellConfig",
    "Plant",
    "ReachError",
    "split_cell_options",
]

REALISMS = ("as_printed", "ideal")
#: what integrates the arm: PyBullet (the reference) or the servo model directly (sim/servo.py)
PLANTS = ("pybullet", "servo")
#: HEX-70 body height 31.5 mm: the tilt pivot is taken at its mid-height, 15.75 mm above the
#: measuring frame on its tool-side face (assumption; the datasheet gives no elastic centre)
SENSOR_HALF_HEIGHT_MM = 15.75
_R_DOWN = np.diag([1.0, -1.0, -1.0])  # Rx(π): tool z down, tool x = base x
# Nominal elbow-up, wrist-flipped-down seed for IK at the working height (see docs/physics.md).
_Q_SEED = np.array([0.0, 0.4, 1.8, 0.0, 1.0, math.pi])
_CONTROLLER_DEFAULTS = {f.name: f.default for f in dataclasses.fields(ControllerConfig)}
#: The controller's default ball radius [mm] and force set-point [N] (the plant's defaults).
DEFAULT_BALL_RADIUS_MM: float = _CONTROLLER_DEFAULTS["ball_radius_mm"]
DEFAULT_FORCE_D_N: float = _CONTROLLER_DEFAULTS["force_d_n"]


class ReachError(SimConfigError):
    """The TX90 cannot reach the whole profile with the tool held vertical."""


def _same(value: Any) -> Any:
    return value


def _real(value: Any) -> float:
    """`value` as a float when it is a finite real number (a bool or a numeric string is not)."""
    return FINITE.check("value", value, TypeError)


def _integer(value: Any) -> int:
    """`value` as an int when it is a whole number (2 or 2.0; not 2.5, True or "2")."""
    if isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_):
        return int(value)
    if isinstance(value, float) and value.is_integer():
        return int(value)
    raise TypeError(value)


def _boolean(value: Any) -> bool:
    """`value` when it is a bool (the text "false" is not False)."""
    if isinstance(value, bool | np.bool_):
        return bool(value)
    raise TypeError(value)


def _text(value: Any) -> str:
    """`value` when it is a string."""
    if isinstance(value, str):
        return value
    raise TypeError(value)


def _point(value: Any) -> tuple[float, ...]:
    """`value` as a tuple of floats when it is a sequence of real numbers."""
    if isinstance(value, str | bytes):
        raise TypeError(value)
    return tuple(_real(v) for v in value)


#: what each cast takes, as a message says it
_EXPECTED: dict[Callable[[Any], Any], str] = {
    _real: "a real number",
    _integer: "a whole number",
    _boolean: "true or false",
    _text: "a string",
    _point: "a sequence of real numbers",
}


#: The flat cell options (the env's ``cell={...}``, the virtual cell's flags, hyperparameter
#: files) that set one field: option → (the sub-configuration of :class:`CellConfig` that owns the
#: field of that name, or ``""`` for CellConfig itself; the cast of the given value).
_OPTION_FIELDS: dict[str, tuple[str, Callable[[Any], Any]]] = {
    "stiffness_n_mm": ("contact", _real),
    "damping_n_s_mm": ("contact", _real),
    "friction": ("contact", _real),
    "position_gain": ("robot", _real),
    "cmd_latency_cycles": ("robot", _integer),
    "state_latency_cycles": ("robot", _integer),
    "state_refresh_cycles": ("robot", _integer),
    "state_refresh_jitter_cycles": ("robot", _integer),
    "stale_read": ("robot", _text),
    "cmd_interpolation": ("robot", _text),
    "physics_hz": ("world", _real),
    "solver_iterations": ("world", _integer),
    "batch_substeps": ("world", _boolean),
    "filter_cutoff_hz": ("sensor", _same),
    "noise_at_output": ("sensor", _boolean),
    "sensor_latency_cycles": ("", _integer),
    "approach_gap_mm": ("", _real),
    "settle_s": ("episode", _real),
    "p_B_workpiece_m": ("", _point),
    "part_seed": ("", _same),
}
#: Flat options that scale a sub-configuration as a whole: option → (its range; the scale of
#: the part's roughness, :meth:`~.part.PartConfig.with_roughness`, or of every noise figure of
#: the sensor, :meth:`~surftrack_env.sensor.SensorConfig.scaled_noise`).
_OPTION_SCALES: dict[str, Interval] = {
    "roughness_scale": Interval(0.0, 10.0),
    "sensor_noise_scale": Interval(0.0, 20.0),
}
#: Flat cell options that configure the controller the cell builds (ControllerConfig fields,
#: :class:`~.cell.PolishingCell`'s ``controller=``), not :class:`CellConfig`.
CELL_CONTROLLER_OPTIONS: frozenset[str] = frozenset({"state_feedback", "contact_point"})
#: Every flat cell option: :meth:`CellConfig.with_overrides`' and the controller's.
CELL_OPTIONS: frozenset[str] = (
    frozenset(_OPTION_FIELDS) | frozenset(_OPTION_SCALES) | CELL_CONTROLLER_OPTIONS
)


def split_cell_options(options: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Flat cell options split into (:meth:`CellConfig.with_overrides`' options, the
    controller's overrides).

    Raises:
        SimConfigError: an option that is not one of :data:`CELL_OPTIONS`.
    """
    unknown = set(options) - CELL_OPTIONS
    if unknown:
        raise SimConfigError(
            f"unknown cell option(s) {sorted(unknown)}; valid: {sorted(CELL_OPTIONS)}"
        )
    cell = {k: v for k, v in options.items() if k not in CELL_CONTROLLER_OPTIONS}
    controller = {k: v for k, v in options.items() if k in CELL_CONTROLLER_OPTIONS}
    return cell, controller


@dataclass(frozen=True)
class CellConfig(LimitedConfig, error=SimConfigError):
    """Everything that defines the simulated cell (units in the names; defaults = calibrated preset).

    Attributes:
        realism: ``"as_printed"`` (default): the part as printed (sim/part.py: roughness, form
            error, registration, friction variation), the sensor as its datasheet (per-axis
            noise, the DAQ's counts) and its per-axis compliance; ``"ideal"``: the part is its
            CAD (plus layer steps), one constant stiffness, the earlier cleaner sensor — use
            :meth:`ideal` for that whole preset.
        plant: ``"pybullet"`` (default): the arm in the engine under its position motors;
            ``"servo"``: the same servo, link and torque limits integrated directly
            (:class:`~.servo.ServoRobot`, no engine; as-printed cell only — the ideal cell's
            contact is the engine's). docs/physics.md measures both on the same episodes.
        part: ranges of the as-printed mechanisms (a part seed draws one part from them).
        part_seed: the printed part; None: the profile's ``part_seed`` (or one derived from its
            checksum).
        compliance: the sensor's datasheet compliance (as-printed cell).
        world, robot, contact, sensor: sub-configurations (see their modules).
        control_hz: controller rate (the paper: 100 Hz, Δt = 10 ms).
        sensor_latency_cycles: age of the force sample a cycle reads (UDP, DAQ buffering).
        p_B_workpiece_m: origin of the workpiece frame {P} in the base frame.
        approach_gap_mm: initial gap between the ball and the part at the contact start.
        episode: the episode's rules (:class:`~surftrack_env.episode.EpisodeRules`, the
            driver's type; :meth:`episode_config`): the feed starts once the measured force has
            stayed within the settle band of F_d for ``settle_s`` after touchdown, or at the
            latest ``settle_timeout_s`` after it; no contact within ``approach_timeout_s`` →
            an approach timeout; the lift-off at the end.

    Flat options (the env's ``cell={...}``): :meth:`with_overrides`.
    """

    LIMITS: ClassVar[dict[str, Limit]] = {
        "realism": Choice(REALISMS),
        "plant": Choice(PLANTS),
        "control_hz": Interval(1.0, 1000.0),
        "sensor_latency_cycles": Interval(0, 20, integer=True),
        "approach_gap_mm": Interval(0.0, 20.0),
        "part_seed": Interval(0, math.inf, hi_open=True, integer=True, optional=True),
    }

    realism: str = "as_printed"
    plant: str = "pybullet"
    part: PartConfig = field(default_factory=PartConfig)
    part_seed: int | None = None
    compliance: ComplianceConfig = field(default_factory=ComplianceConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    control_hz: float = 100.0
    sensor_latency_cycles: int = 1
    p_B_workpiece_m: tuple[float, float, float] = (0.46, 0.05, 0.30)
    approach_gap_mm: float = 0.5
    episode: EpisodeRules = field(default_factory=EpisodeRules)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.plant == "servo" and self.realism != "as_printed":
            raise SimConfigError(
                "plant='servo' needs realism='as_printed': the ideal cell's contact is PyBullet's"
                " own (use plant='pybullet' for it)"
            )
        ratio = self.world.physics_hz / self.control_hz
        if abs(ratio - round(ratio)) > 1e-9 or ratio < 1:
            raise SimConfigError(
                f"physics_hz ({self.world.physics_hz}) must be an integer multiple of control_hz "
                f"({self.control_hz})"
            )
        if abs(self.sensor.rate_hz - self.control_hz) > 1e-9:
            raise SimConfigError(
                f"sensor.rate_hz ({self.sensor.rate_hz}) must equal control_hz ({self.control_hz}):"
                " the cell samples the sensor once per control cycle"
            )

    @classmethod
    def ideal(cls, **overrides: Any) -> CellConfig:
        """The ideal cell: the part is its CAD, one constant stiffness k = 19 N/mm, μ = 0.3, the
        earlier sensor model (0.03 N noise, 0.1 N step), a 0.1 mm approach gap."""
        kw: dict[str, Any] = dict(
            realism="ideal",
            contact=ContactConfig(stiffness_n_mm=19.0, friction=0.3),
            sensor=SensorConfig.ideal(),
            approach_gap_mm=0.1,
        )
        kw.update(overrides)
        return cls(**kw)

    @classmethod
    def for_experiment(cls, name: str, realism: str = "as_printed", **overrides: Any) -> CellConfig:
        """The cell of the paper's experiment `name` ("exp1" or "exp2"): as-printed, with that
        experiment's calibrated series stiffness (surftrack_env/experiments.py); ideal: the ideal
        cell (one stiffness for both)."""
        from ..experiments import experiment

        exp = experiment(name)
        if realism == "ideal":
            return cls.ideal(**overrides)
        if realism != "as_printed":
            raise SimConfigError(f"realism must be one of {REALISMS}, got {realism!r}")
        base = cls(**overrides)
        if "contact" in overrides:
            return base
        contact = dataclasses.replace(base.contact, stiffness_n_mm=exp.series_stiffness_n_mm)
        return dataclasses.replace(base, contact=contact)

    def with_overrides(self, **options: Any) -> CellConfig:
        """This cell with flat options applied, each to the sub-configuration that owns it: the
        contact's ``stiffness_n_mm``, ``damping_n_s_mm``, ``friction``; the robot's
        ``position_gain``, ``cmd_latency_cycles``, ``state_latency_cycles``,
        ``state_refresh_cycles``, ``state_refresh_jitter_cycles``, ``stale_read``,
        ``cmd_interpolation``; the world's ``physics_hz``, ``solver_iterations``,
        ``batch_substeps``; the sensor's ``filter_cutoff_hz``, ``noise_at_output`` and
        ``sensor_noise_scale`` (every noise figure × it, [0, 20]); the part's
        ``roughness_scale`` ([0, 10]); the episode's ``settle_s``; and the cell's own
        ``sensor_latency_cycles``, ``approach_gap_mm``, ``p_B_workpiece_m``, ``part_seed``.
        Every result is validated by its configuration.

        Raises:
            SimConfigError: an unknown option, a controller option (``state_feedback``,
                ``contact_point``: :func:`split_cell_options`), or a value of the wrong kind;
                the sub-configurations raise their own errors (ValueError) for a value out of
                range.
        """
        cell, controller = split_cell_options(options)
        if controller:
            raise SimConfigError(
                f"{sorted(controller)} configure the controller, not the cell: pass them to "
                "PolishingCell(controller=...) (split_cell_options separates them)"
            )
        changes: dict[str, Any] = {}
        subs: dict[str, dict[str, Any]] = {
            owner: {} for owner in ("contact", "robot", "world", "sensor", "episode")
        }
        scales: dict[str, float] = {}
        for key, value in cell.items():
            owner, cast = _OPTION_FIELDS.get(key, ("scale", _real))
            try:
                v = cast(value)
            except (TypeError, ValueError):
                raise SimConfigError(
                    f"cell option {key}={value!r}: expected {_EXPECTED.get(cast, cast.__name__)}"
                ) from None
            if owner == "scale":
                scales[key] = _OPTION_SCALES[key].check(key, v, SimConfigError)
            else:
                (subs[owner] if owner else changes)[key] = v
        if "roughness_scale" in scales:
            changes["part"] = self.part.with_roughness(scales["roughness_scale"])
        sensor = self.sensor
        if "sensor_noise_scale" in scales:
            sensor = sensor.scaled_noise(scales["sensor_noise_scale"])
        if subs["sensor"] or sensor is not self.sensor:
            changes["sensor"] = dataclasses.replace(sensor, **subs.pop("sensor"))
        for owner, kw in subs.items():
            if kw and owner != "sensor":
                changes[owner] = dataclasses.replace(getattr(self, owner), **kw)
        return dataclasses.replace(self, **changes) if changes else self

    def episode_config(self, force_d_n: float, contact_end_mm: float) -> EpisodeConfig:
        """The episode's rules on this cell at F_d `force_d_n` [N], tracking to x_d =
        `contact_end_mm` [mm in {P}]."""
        return EpisodeConfig.for_run(
            self.episode, force_d_n=force_d_n, contact_end_mm=contact_end_mm
        )

    @property
    def substeps(self) -> int:
        """Physics steps per control cycle."""
        return round(self.world.physics_hz / self.control_hz)

    @property
    def dt_s(self) -> float:
        """Control period [s]."""
        return 1.0 / self.control_hz


class Plant:
    """The simulated cell's physics and sensor on one profile, without a controller.

    Args:
        profile: the workpiece's CAD profile.
        config: cell configuration.
        gui: open the PyBullet GUI.
        kinematics: a shared :class:`~surftrack_env.kinematics.TX90Kinematics` (built if None).
        controller: the controller's ControllerConfig overrides, of which the plant reads
            ``ball_radius_mm`` (the tool ball: the contact geometry and the start pose) and
            ``force_d_n`` (the force the as-printed part's envelope is made for), each the
            controller's default when not given; the other keys are the controller's alone.

    Raises:
        ReachError: the TX90 cannot reach the whole profile with the tool vertical.
    """

    def __init__(
        self,
        profile: Profile,
        config: CellConfig | None = None,
        *,
        gui: bool = False,
        kinematics: TX90Kinematics | None = None,
        controller: Mapping[str, Any] | None = None,
    ) -> None:
        ctrl = controller or {}
        self.config = config or CellConfig()
        self._dt_s = self.config.dt_s  # the control period [s] (read every cycle)
        self.profile = profile
        self.kin = kinematics or TX90Kinematics()
        self.ball_radius_mm = float(ctrl.get("ball_radius_mm", DEFAULT_BALL_RADIUS_MM))
        part_contact_force_n = float(ctrl.get("force_d_n", DEFAULT_FORCE_D_N))
        self.gui = gui
        #: the PyBullet world (pybullet plant; the servo plant builds one only to render)
        self.world: World | None = None
        if self.config.plant == "pybullet":
            self.world = World(self.config.world, gui=gui)
        elif gui:
            raise SimConfigError("the GUI needs plant='pybullet' (the servo plant has no engine)")
        self._render_world: World | None = None
        self._render_robot: SimRobot | None = None
        self._tool_mass_kg, self._tool_com_S_m = tool_mass_below_sensor(self._urdf_path())
        self._R_tool_sensor = self.kin.sensor_rotation_in_tool()
        self.part: AsPrintedPart | None = None
        if self.config.realism == "as_printed":
            seed = self.config.part_seed
            if seed is None:
                seed = profile.part_seed
            if seed is None:
                seed = int(profile.sha256[:12], 16)
            spec = PartSpec.draw(self.config.part, seed, layered=profile.layer_height_mm > 0)
            self.part = AsPrintedPart(
                profile,
                spec,
                self.ball_radius_mm,
                contact_force_n=part_contact_force_n,
            )
        p_S = self.kin.frame_pose(np.zeros(6), "ft_sensor")[0]
        p_ball = self.kin.tool_pose(np.zeros(6))[0]
        #: lever from the sensor's elastic centre to the ball centre [mm]
        self.lever_mm = float(np.linalg.norm(p_ball - p_S)) * 1e3 + SENSOR_HALF_HEIGHT_MM
        self.q_start = self._solve_start_pose()
        self.t_s = 0.0
        self.force_true_n = 0.0
        self.n_contacts = 0

    @staticmethod
    def _urdf_path():
        from assets import asset_path

        from .robot import URDF_NAME

        return asset_path("urdf", URDF_NAME)

    # ------------------------------------------------------------------ geometry / placement
    def profile_point_B_m(self, x_mm: float, height_above_mm: float) -> np.ndarray:
        """Ball-centre position in {B} [m] at profile x with the ball `height_above_mm` over the
        CAD surface (0 = touching)."""
        r = self.ball_radius_mm
        xc = x_mm  # the ball centre's x; its height is the CAD offset curve's at that x
        zc = float(self.profile.centre_height_at(xc, r)) + height_above_mm
        o = self.config.p_B_workpiece_m
        return np.array([o[0] + xc * 1e-3, o[1], o[2] + zc * 1e-3])

    def _solve_start_pose(self) -> np.ndarray:
        """IK at the contact start; also checks the whole path is reachable (ReachError)."""
        prof = self.profile
        q = _Q_SEED.copy()
        xs = np.linspace(prof.contact_start_mm, prof.contact_end_mm, 9)
        q_start = None
        for x in xs:
            target = self.profile_point_B_m(float(x), self.config.approach_gap_mm)
            try:
                q = self.kin.inverse_kinematics(target, _R_DOWN, q)
            except KinematicsError as exc:
                raise ReachError(
                    f"profile {prof.name!r}: the TX90 cannot reach x = {x:.1f} mm with the tool "
                    f"vertical (ball centre at {np.round(target, 4).tolist()} m in the base frame):"
                    f" {exc}. Move the workpiece (CellConfig.p_B_workpiece_m) or shorten/flatten "
                    "the profile."
                ) from exc
            if not self.kin.within_limits(q, margin_rad=0.05):
                raise ReachError(
                    f"profile {prof.name!r}: reaching x = {x:.1f} mm needs joints within 0.05 rad "
                    f"of their limits (q = {np.round(np.degrees(q), 1).tolist()} deg)"
                )
            sv = self.kin.min_singular_value(q)
            if sv < 0.08:
                raise ReachError(
                    f"profile {prof.name!r}: x = {x:.1f} mm is near a singularity (σ_min = {sv:.3f})"
                )
            if q_start is None:
                q_start = q.copy()
        assert q_start is not None
        return q_start

    # ------------------------------------------------------------------ physics
    def reset(self, seed: int | None = None) -> None:
        """Rebuild the world deterministically, the arm at rest at :attr:`q_start`, and a fresh,
        untared sensor model seeded with `seed` (taring is the caller's, as the DAQ's bias)."""
        cfg = self.config
        self.robot: SimRobot | ServoRobot
        self.workpiece: Workpiece | None = None
        if self.world is None:  # the servo plant: no engine, no contact bodies
            self.robot = ServoRobot(
                cfg.robot,
                self.kin,
                physics_dt_s=1.0 / cfg.world.physics_hz,
                substeps=cfg.substeps,
                gravity_m_s2=cfg.world.gravity_m_s2,
            )
        else:
            # as-printed: one engine call per control period (the contact force is held over
            # it); ideal: the contact planes are engine contacts, read per step, one call a step
            batch = (
                self.part is not None
                and cfg.world.batch_substeps
                and not cfg.robot.interpolated  # the CS8's: a target per step
            )
            self.world.reset(engine_substeps=cfg.substeps if batch else 1)
            self.robot = SimRobot(self.world, cfg.robot, self._urdf_path())
            self.workpiece = Workpiece(
                self.world,
                self.profile,
                np.array(cfg.p_B_workpiece_m),
                cfg.contact,
                part=self.part,
            )
        self.contact_model: CompliantContact | None = None
        if self.part is not None:
            comp = cfg.compliance
            self.contact_model = CompliantContact(
                self.part.envelope,
                c_lat_mm_n=comp.lateral_compliance_mm_n(self.lever_mm),
                c_ax_mm_n=1.0 / comp.axial_n_mm,
                series_n_mm=cfg.contact.stiffness_n_mm,
                friction=cfg.contact.friction,
                friction_scale=self.part.friction_scale,
                damping_n_s_mm=cfg.contact.damping_n_s_mm,
                dt_s=cfg.dt_s,
            )
        self._sensor_rng = np.random.default_rng(seed)
        self.sensor = ForceSensorModel(cfg.sensor, rng=self._sensor_rng)
        self.robot.reset(self.q_start, seed=None if seed is None else [int(seed), 0x4C494E4B])
        self._q_true = self.q_start.copy()
        self._f_ext_B = None
        # the as-printed per-cycle path's fixed inputs (kernels/contact.py)
        self._tool_chain = self.kin.chain("tool")
        R_j, p_j, axis, _, p_ball = self._tool_chain
        self._chains = ((R_j, p_j, axis), p_ball, *self.kin.chain("sensor")[3:])
        self._p_B_workpiece = np.array(cfg.p_B_workpiece_m, dtype=float)
        self._tool_weight_n = self._tool_mass_kg * cfg.world.gravity_m_s2
        self._p_ball_B = np.zeros(3)
        self._f_ext_buf = np.zeros(6)
        self.t_s = 0.0
        self.force_true_n = 0.0
        self.n_contacts = 0

    @property
    def contact_stiffness_n_mm(self) -> float:
        """The contact's current normal stiffness [N/mm] (as-printed: the compliant contact's
        tangent stiffness; ideal: the configured constant)."""
        if self.contact_model is not None:
            return float(self.contact_model.row[_kc.R_KN])
        return self.config.contact.stiffness_n_mm

    def true_wrench_S(self) -> tuple[np.ndarray, float, int]:
        """(wrench on the tool in {S} [N, N·m], true normal force [N], contact count) now.

        Contact forces from the engine's contact points (normal + both friction directions) plus
        the weight of the tool below the sensor; the tool's inertia is neglected (accelerations of
        a 1.2 mm/s feed are ~1e-3 m/s², 1e-3 N on 1.2 kg).
        """
        if self.contact_model is not None:  # as-printed: the last contact update's force
            w = np.empty(6)
            p_S, R_S = self.kin.frame_pose(self._q_true, "ft_sensor")
            fe = self._f_ext_buf  # force on the tool, touched point ({B}); zeros off the part
            _kc.tool_wrench_S(
                p_S, R_S, fe[3:].copy(), fe[:3].copy(), self._tool_weight_n, self._tool_com_S_m, w
            )
            fn = self.contact_model.normal_n
            return w, fn, 1 if fn > 0.0 else 0
        get = self.world.client.getContactPoints
        body = self.robot.body
        p_S, R_S = self.kin.frame_pose(self._q_true, "ft_sensor")
        sx, sy, sz = float(p_S[0]), float(p_S[1]), float(p_S[2])
        fx = fy = fz = tx = ty = tz = 0.0
        fn_sum = 0.0
        n = 0
        for box in self.workpiece.boxes:
            for pt in get(bodyA=body, bodyB=box):
                fn = pt[9]
                if fn == 0.0:
                    continue
                n += 1
                fn_sum += fn
                # Force on A (robot) = fn·normalOnB + f1·d1 + f2·d2. PyBullet flips the normal to
                # the query order but not the friction directions, whose sign follows the internal
                # pair order (robot created before the contact boxes). Checked physically in
                # tests/test_sim.py (friction opposes sliding; joint-torque balance).
                nb, f1, d1, f2, d2 = pt[7], pt[10], pt[11], pt[12], pt[13]
                ax = fn * nb[0] + f1 * d1[0] + f2 * d2[0]
                ay = fn * nb[1] + f1 * d1[1] + f2 * d2[1]
                az = fn * nb[2] + f1 * d1[2] + f2 * d2[2]
                rx, ry, rz = pt[5][0] - sx, pt[5][1] - sy, pt[5][2] - sz
                fx += ax
                fy += ay
                fz += az
                tx += ry * az - rz * ay
                ty += rz * ax - rx * az
                tz += rx * ay - ry * ax
        # tool weight at its centre of mass
        wz = -self._tool_mass_kg * self.config.world.gravity_m_s2
        c = R_S @ self._tool_com_S_m
        fz += wz
        tx += c[1] * wz
        ty -= c[0] * wz
        f_S = R_S.T @ np.array([fx, fy, fz])
        t_S = R_S.T @ np.array([tx, ty, tz])
        return np.concatenate([f_S, t_S]), fn_sum, n

    def advance(self, q_target_rad: np.ndarray) -> tuple[np.ndarray, float, int]:
        """One control period of the plant: send `q_target_rad` through the robot link, run
        ``substeps`` physics steps (ideal: contact planes re-posed at the ball first; as-printed:
        last cycle's contact force on the arm), then sample the joints, solve the as-printed
        contact, and return the true tool wrench.

        Returns:
            (wrench on the tool in {S} [N, N·m], true normal force [N], contact count).
        """
        self.robot.send(q_target_rad)
        cm = self.contact_model
        if cm is None:
            assert self.world is not None and self.workpiece is not None  # ideal: pybullet plant
            p_ball, _ = self.kin.tool_pose(self._q_true)
            self.workpiece.update_contacts(p_ball, self.ball_radius_mm)
            self._engine_period(None)
            self.robot.sample_state()
            self._q_true = self.robot.latest_q
            wrench, fn_true, n_c = self.true_wrench_S()
            self.force_true_n, self.n_contacts = fn_true, n_c
            return wrench, fn_true, n_c
        # as-printed: the arm carries last cycle's contact force while it moves (the servo
        # plant's motors absorb it whole: sim/servo.py)
        if self.world is None:
            self.robot.step_period()  # type: ignore[union-attr]
        else:
            self._engine_period(self._f_ext_B)
        self.robot.sample_state()
        q = self._q_true = self.robot.latest_q
        wrench = np.empty(6)
        cm.step_from_joints(
            q,
            self._chains,
            self._p_B_workpiece,
            self._tool_weight_n,
            self._tool_com_S_m,
            wrench,
            self._p_ball_B,
            self._f_ext_buf,
        )
        fn = float(cm.row[_kc.R_NORMAL])
        if fn > 0.0:
            if self.world is not None:
                fe = self._f_ext_buf.tolist()
                self._f_ext_B = (self.robot.body, self.robot.ball_link, fe[:3], fe[3:])
            n_c = 1
        else:
            self._f_ext_B = None
            n_c = 0
        self.force_true_n, self.n_contacts = fn, n_c
        return wrench, fn, n_c

    def _engine_period(self, external_force: tuple | None) -> None:
        """The PyBullet plant's physics steps of one control period: in one engine call with the
        target held, or one step per target under the CS8's interpolator."""
        assert self.world is not None
        n = self.config.substeps
        if not self.config.robot.interpolated:
            self.world.step(n, external_force)
            return
        targets = self.robot.servo_targets(n, 1.0 / self.config.world.physics_hz)
        assert targets is not None
        robot: SimRobot = self.robot  # type: ignore[assignment]
        for k in range(n):
            robot._apply_target(targets[k])
            self.world.step(1, external_force)

    @property
    def q_true_rad(self) -> np.ndarray:
        """True joint angles at the end of the last cycle [rad] (simulator truth)."""
        return self._q_true.copy()

    def render_rgb_at(self, target_m: np.ndarray) -> np.ndarray:
        """An RGB image (H, W, 3) uint8 of the cell looking at `target_m` [m in {B}]
        (:meth:`~.world.World.render_rgb`). The servo plant builds a PyBullet world for the
        picture alone (the robot and the part's visual), posed at the true joints."""
        if self.world is not None:
            assert self.workpiece is not None
            self.workpiece.ensure_visual()  # built only when something renders (see Workpiece)
            return self.world.render_rgb(target_m)
        if self._render_world is None:
            world = World(self.config.world)
            robot = SimRobot(world, self.config.robot, self._urdf_path())
            Workpiece(
                world,
                self.profile,
                np.array(self.config.p_B_workpiece_m),
                self.config.contact,
                part=self.part,
            ).ensure_visual()
            self._render_world, self._render_robot = world, robot
        self._render_robot.reset(self._q_true)
        return self._render_world.render_rgb(target_m)

    def close(self) -> None:
        """Disconnect the physics client(s)."""
        if self.world is not None:
            self.world.close()
        if self._render_world is not None:
            self._render_world.close()
            self._render_world = None
