"""Presets: a robot, its task site, task spaces, gains and DMP constants, declared in TOML.

A preset is the one place a user declares their robot and tasks; nothing about the WAM or
ball bouncing is hard-coded elsewhere.  ``load_preset("bouncing")`` loads the shipped
default; ``load_preset("path/to/my.toml")`` a user's own.  Paths inside a preset are
relative to the preset file.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field, replace
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from prioctl.errors import PresetError, UnknownNameError
from prioctl.tasks import TaskSpace

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from prioctl.robot import Robot

    FloatArray = NDArray[np.float64]

DEFAULT_PRESET = "bouncing"


def data_dir() -> Path:
    """The folder of shipped robot/scene descriptions and presets (``data/``)."""
    return Path(str(resources.files("prioctl_data")))


def shipped_presets() -> tuple[str, ...]:
    """Names of the presets shipped in ``data/``."""
    return tuple(sorted(p.stem for p in data_dir().glob("*.toml")))


@dataclass(frozen=True)
class VariantRanges:
    """How ``record`` varies a primitive: uniform ranges, one row per task component.

    Attributes:
        goal_offset: g − x(q₀) [task units], shape (m, 2) of (low, high).
        goal_velocity: ġ [task units/s], shape (m, 2).
        duration: T [s], (low, high).
    """

    goal_offset: FloatArray
    goal_velocity: FloatArray
    duration: tuple[float, float]


@dataclass(frozen=True)
class PrimitiveSpec:
    """A primitive as declared in a preset: its task space, DMP feedback gains and how
    ``record`` varies it."""

    task: TaskSpace
    kp: float  # [1/s²] PD feedback on the DMP state
    kd: float  # [1/s]
    variants: VariantRanges

    @property
    def name(self) -> str:
        return self.task.name


@dataclass(frozen=True)
class DMPConstants:
    """Constants shared by every primitive's DMP (paper Sect. II)."""

    n_basis: int
    alpha_z: float
    alpha_g: float
    beta_g: float


@dataclass(frozen=True)
class RecordDefaults:
    """Defaults of ``record`` declared by the preset's ``[record]`` table."""

    seconds: float  # [s] per primitive
    noise: float  # [rad/s²] RMS of the null-space exploration
    noise_band: tuple[float, float]  # [Hz]
    metric: str  # the teacher's metric
    # where the primitives that are not being demonstrated regulate: "home" (their task
    # position at q0) or "drawn" (a goal drawn per variant from their own record ranges);
    # see HOLD_MODES and prioctl.recorder
    hold: str = "home"


HOLD_MODES = ("home", "drawn")
"""Valid values of ``[record].hold``: what the held (not demonstrated) primitives do.

``"home"`` (the default): every held primitive's DMP regulates at its task position at q₀
while another primitive is demonstrated, so the demonstrations of primitive i are all
recorded with the others near home.  ``"drawn"``: for each variant every held primitive
goes to and regulates at a goal drawn uniformly from its *own* ``[primitives.NAME].record``
goal_offset range around home (goal velocity 0, over a duration from its own duration
range), so the demonstrations of one primitive are spread over the postures the others
reach (:func:`prioctl.recorder.held_target`).  Each level of the learned law is fitted
on its own primitive's data (the paper's Sect. III), so which postures the held primitives
put the robot in decides where each level is interpolated and where it extrapolates.
"""


@dataclass(frozen=True)
class DisturbanceLevel:
    """A named level of difficulty of the evaluation (a ``[eval.levels.NAME]`` table).

    Every field left out keeps the ``[eval]`` value or means "no such disturbance".  Each
    per-hit disturbance is applied when the ball leaves the racket, to the simulated
    outgoing velocity, through the strategy's frictionless impact model: the incoming
    relative velocity is recovered with the nominal restitution and reflected again about a
    tilted normal with a drawn restitution.

    Attributes:
        name: the level's name.
        description: one line for ``--help`` and reports.
        camera_noise: per-axis observation noise [m] (None: the ``[eval]`` value).
        tilt: standard deviation of the per-hit tilt of the effective contact normal [rad]
            (a random horizontal direction in the racket's plane).
        restitution: per-hit restitution drawn uniformly from (low, high); None: the
            simulation's own (≈ the ``[eval]`` restitution).
        latency: age of every ball observation when it reaches the filter [s]; a whole
            number of control periods (checked by the episode).
        mass_error: the simulated robot's link masses off by a relative error drawn
            uniformly from (low, high) with a random sign, per link and episode (None: exact).
        inertia_error: the same for the links' rotational inertias.
        damping: viscous joint damping of the simulated robot, as the deceleration it causes
            per unit joint velocity [1/s]: joint k gets damping × M_kk(q₀) N m s/rad.
        friction: Coulomb joint friction of the simulated robot, as the deceleration it
            causes [rad/s²]: joint k gets friction × M_kk(q₀) N m.  (Stated in
            accelerations so that a light wrist joint and a heavy shoulder joint are
            disturbed alike.)
        delay: actuation delay [control periods]: the torque computed at tick k acts at
            tick k + delay.
        encoder_resolution: the joint encoders' counts per joint revolution, one per joint
            (None: the controller reads exact joint positions).  The controller sees
            q̂ = Δ·round(q / Δ), Δ = 2π / counts (:func:`prioctl.sim.sensing.quantize`).
        velocity_filter: the corner frequency ω_p [rad/s] of the first-order low-pass
            filter on the backward difference of the measured positions that estimates the
            joint velocities the controller sees (None: it reads the simulation's exact
            q̇).  Its lag is part of the effect (:class:`prioctl.sim.sensing.JointSensor`).
        torque_noise: the standard deviation of a Gaussian torque added to every joint's
            applied torque, held for one control period, stated as the acceleration it
            causes [rad/s²]: joint k gets torque_noise × M_kk(q₀) N m.
        effects: the robot-side effects switched on (names of :data:`EFFECTS`); None:
            every effect whose size is given.  An effect whose size is declared but whose
            name is left out is off, so one switch turns an effect off and keeps its size.
    """

    name: str
    description: str = ""
    camera_noise: float | None = None
    tilt: float = 0.0
    restitution: tuple[float, float] | None = None
    latency: float = 0.0
    mass_error: tuple[float, float] | None = None
    inertia_error: tuple[float, float] | None = None
    damping: float = 0.0
    friction: float = 0.0
    delay: int = 0
    encoder_resolution: tuple[float, ...] | None = None
    velocity_filter: float | None = None
    torque_noise: float = 0.0
    effects: frozenset[str] | None = None

    @property
    def per_hit(self) -> bool:
        """Whether the level disturbs each hit."""
        return self.tilt > 0 or self.restitution is not None

    def declared(self, effect: str) -> bool:
        """Whether the level gives a size for ``effect`` (one of :data:`EFFECTS`)."""
        if effect not in EFFECTS:
            raise UnknownNameError("effect", effect, EFFECTS)
        value = getattr(self, EFFECTS[effect])
        return value is not None and value is not False and value != 0

    def on(self, effect: str) -> bool:
        """Whether ``effect`` (one of :data:`EFFECTS`) acts in this level: its size is
        given and, when the level lists its ``effects``, its name is listed."""
        if effect not in EFFECTS:
            raise UnknownNameError("effect", effect, EFFECTS)
        return self.declared(effect) and (self.effects is None or effect in self.effects)

    def with_effects(
        self, effects: set[str] | frozenset[str] | tuple[str, ...]
    ) -> DisturbanceLevel:
        """This level with only ``effects`` switched on (their sizes as declared), e.g. one
        effect alone for an ablation, named ``NAME[effect+effect]`` (``NAME[none]`` for
        none).  An effect without a declared size is refused."""
        for e in effects:
            if e not in EFFECTS:
                raise UnknownNameError("effect", e, EFFECTS, where=f"level {self.name!r}")
            if not self.declared(e):
                raise PresetError(
                    f"level {self.name!r}: effect {e!r} has no size ({EFFECTS[e]} is not given)"
                )
        tag = "+".join(sorted(effects)) or "none"
        return replace(self, name=f"{self.name}[{tag}]", effects=frozenset(effects))

    @property
    def mismatch(self) -> bool:
        """Whether the simulated robot or its actuation differs from the controller's model
        (model error, damping, friction, delay, torque noise)."""
        return any(self.on(e) for e in _ROBOT_EFFECTS)

    @property
    def sensing(self) -> bool:
        """Whether the controller reads estimated joint states (encoder quantization, a
        velocity filter) instead of the simulation's exact ones."""
        return self.on("encoder") or self.on("velocity_filter")


EFFECTS: dict[str, str] = {
    "mass_error": "mass_error",
    "inertia_error": "inertia_error",
    "damping": "damping",
    "friction": "friction",
    "delay": "delay",
    "torque_noise": "torque_noise",
    "encoder": "encoder_resolution",
    "velocity_filter": "velocity_filter",
}
"""The robot-side effects a level can switch on (``effects = [...]``), each with the level
key that gives its size."""
_ROBOT_EFFECTS = ("mass_error", "inertia_error", "damping", "friction", "delay", "torque_noise")


CALM = DisturbanceLevel("calm", "the [eval] settings as they are: no disturbance")


@dataclass(frozen=True)
class EvalSettings:
    """The ball-bouncing evaluation declared by the preset's ``[eval]`` table."""

    apex_height: float  # [m] target above the hitting plane
    restitution: float  # of the strategy's impact model
    camera_rate: float  # [Hz]
    camera_noise: float  # [m]
    throw_height: tuple[float, float]  # [m] above the plane
    throw_distance: tuple[float, float]  # [m] horizontal, from the target, random direction
    throw_velocity: tuple[float, float]  # [m/s] horizontal
    miss_margin: float  # [m]
    workspace_radius: float  # [m]
    cap: int  # hits
    levels: dict[str, DisturbanceLevel] = field(default_factory=lambda: {"calm": CALM})
    ladder: tuple[str, ...] = ("calm",)  # levels from easiest to hardest
    default_level: str = "calm"

    def level(self, name: str | None = None, *, where: str = "") -> DisturbanceLevel:
        """The named level (None: the default), or a one-line error listing the valid ones
        (``where``: the preset, for the message)."""
        key = self.default_level if name is None else name
        try:
            return self.levels[key]
        except KeyError:
            raise UnknownNameError("evaluation level", key, self.levels, where=where) from None


@dataclass(frozen=True)
class Preset:
    """A loaded, validated preset.  Build with :func:`load_preset`."""

    name: str
    path: Path
    text: str  # the TOML text, embedded in every file written with this preset
    mjcf_path: Path
    scene_path: Path
    site: str
    joints: tuple[str, ...]  # the controlled joints, in the MJCF's order
    q0: FloatArray  # (nq,) [rad]
    kp_null: FloatArray  # (nq,) [1/s²]
    kd_null: FloatArray  # (nq,) [1/s]
    control_rate: float  # [Hz]
    physics_timestep: float  # [s]
    dmp: DMPConstants
    primitives: dict[str, PrimitiveSpec]  # in declared order
    ball_body: str
    ball_radius: float  # [m]
    record: RecordDefaults
    evaluation: EvalSettings
    embedded_mjcf: str | None = None  # robot MJCF text when loaded from a file's copy
    embedded_scene: str | None = None  # scene MJCF text when loaded from a file's copy

    @property
    def primitive_names(self) -> tuple[str, ...]:
        return tuple(self.primitives)

    @cached_property
    def mjcf_text(self) -> str:
        """The robot MJCF text (the embedded copy, else the file)."""
        if self.embedded_mjcf is not None:
            return self.embedded_mjcf
        return self.mjcf_path.read_text(encoding="utf-8")

    @cached_property
    def scene_text(self) -> str:
        """The scene MJCF text (the embedded copy, else the file; the robot's own text when
        the preset names no scene)."""
        if self.embedded_scene is not None:
            return self.embedded_scene
        if self.scene_path == self.mjcf_path:
            return self.mjcf_text
        return self.scene_path.read_text(encoding="utf-8")

    def robot(self) -> Robot:
        """The Pinocchio robot of this preset (checked against q0's length)."""
        from prioctl.robot import Robot

        robot = Robot(self.mjcf_text, self.site, source=str(self.mjcf_path))
        for name in self.joints:
            if name not in robot.joint_names:
                raise UnknownNameError(
                    "joint", name, robot.joint_names, where=f"{self.path} [robot].joints"
                )
        if tuple(self.joints) != robot.joint_names:
            raise PresetError(
                f"{self.path} [robot].joints: must list every joint of {self.mjcf_path.name} "
                f"in order {list(robot.joint_names)}, got {list(self.joints)}"
            )
        if robot.nq != self.q0.shape[0]:
            raise PresetError(
                f"{self.path}: [robot] q0 has {self.q0.shape[0]} entries but "
                f"{self.mjcf_path.name} has {robot.nq} joints {list(robot.joint_names)}"
            )
        return robot

    def primitive(self, name: str) -> PrimitiveSpec:
        try:
            return self.primitives[name]
        except KeyError:
            raise UnknownNameError(
                "primitive", name, self.primitives, where=str(self.path)
            ) from None


def _get(table: dict[str, Any], key: str, where: str, kind: type | tuple[type, ...]) -> Any:
    if key not in table:
        raise PresetError(f"{where}: missing key {key!r}")
    value = table[key]
    if not isinstance(value, kind) or isinstance(value, bool):
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise PresetError(f"{where}.{key}: expected {names}, got {value!r}")
    return value


def _per_joint(value: Any, n: int, where: str) -> FloatArray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise PresetError(
            f"{where}: expected one non-negative number or {n} of them, got {value!r}"
        )
    return arr


def _positive(value: float, where: str) -> float:
    if not (np.isfinite(value) and value > 0):
        raise PresetError(f"{where}: must be a finite number > 0, got {value!r}")
    return float(value)


def _resolve(name_or_path: str | os.PathLike[str]) -> Path:
    s = str(name_or_path)
    if s.endswith(".toml") or os.sep in s or "/" in s:
        p = Path(s)
        if not p.is_file():
            raise PresetError(f"Preset file {p} does not exist")
        return p
    p = data_dir() / f"{s}.toml"
    if not p.is_file():
        raise UnknownNameError("preset", s, shipped_presets())
    return p


def load_preset(name_or_path: str | os.PathLike[str] = DEFAULT_PRESET) -> Preset:
    """Load a shipped preset by name or a user's preset by path.

    Raises:
        UnknownNameError: an unknown preset name (lists the shipped ones).
        PresetError: a missing file, a TOML syntax error, a missing or ill-typed key.
    """
    path = _resolve(name_or_path)
    text = path.read_text(encoding="utf-8")
    return _parse(_toml(text, str(path)), path, text)


def load_preset_text(text: str, *, source: str, mjcf_text: str, scene_text: str) -> Preset:
    """A preset from its TOML text and the robot/scene texts it names (a file's copies).

    Args:
        text: the preset TOML (parsed as data: TOML has no code).
        source: where it came from, for messages (e.g. ``demos.h5:/robot/preset``).
        mjcf_text, scene_text: the robot and scene MJCF the preset's paths refer to.

    Raises:
        PresetError: the TOML is not a valid preset.
        UnsafeMJCFError: the robot MJCF names any file, or the scene any file but the
            robot's (:func:`prioctl.mjcf.check_embedded`): nothing outside the file that
            embeds them is ever opened.
    """
    from prioctl.mjcf import check_embedded

    preset = _parse(
        _toml(text, source), Path(source), text, mjcf_text=mjcf_text, scene_text=scene_text
    )
    # the texts come from someone else's file: they may name no file but each other
    base = source.rsplit(":", 1)[0] if ":" in source else source
    robot_name = preset.mjcf_path.name
    check_embedded(mjcf_text, {}, where=f"{base} (embedded robot MJCF)")
    if scene_text != mjcf_text:
        check_embedded(scene_text, {robot_name: mjcf_text}, where=f"{base} (embedded scene MJCF)")
    return preset


def _toml(text: str, where: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PresetError(f"{where}: not valid TOML: {exc}") from None


def _ranges(value: Any, rows: int, where: str) -> FloatArray:
    arr = np.asarray(value, dtype=float)
    if arr.shape == (2,):
        arr = np.tile(arr, (rows, 1))
    if arr.shape != (rows, 2) or not np.all(np.isfinite(arr)) or np.any(arr[:, 0] > arr[:, 1]):
        raise PresetError(
            f"{where}: expected [low, high] or {rows} of them with low <= high, got {value!r}"
        )
    return arr


def _parse_variants(table: dict[str, Any], dim: int, where: str) -> VariantRanges:
    w = f"{where}.record"
    rec = table.get("record", {})
    if not isinstance(rec, dict):
        raise PresetError(f"{w}: expected a table")
    duration = _ranges(rec.get("duration", [0.5, 1.0]), 1, f"{w}.duration")[0]
    if duration[0] <= 0:
        raise PresetError(f"{w}.duration: must be > 0, got {rec.get('duration')!r}")
    return VariantRanges(
        goal_offset=_ranges(rec.get("goal_offset", [-0.05, 0.05]), dim, f"{w}.goal_offset"),
        goal_velocity=_ranges(rec.get("goal_velocity", [0.0, 0.0]), dim, f"{w}.goal_velocity"),
        duration=(float(duration[0]), float(duration[1])),
    )


def _parse_record(doc: dict[str, Any], where: str) -> RecordDefaults:
    w = f"{where} [record]"
    rec = doc.get("record", {})
    if not isinstance(rec, dict):
        raise PresetError(f"{w}: expected a table")
    band = _ranges(rec.get("noise_band", [0.2, 2.0]), 1, f"{w}.noise_band")[0]
    noise = float(rec.get("noise", 0.5))
    if not (np.isfinite(noise) and noise >= 0) or band[0] <= 0:
        raise PresetError(f"{w}: noise must be >= 0 and noise_band > 0, got {noise}, {band}")
    metric = str(rec.get("metric", "identity"))
    valid = ("identity", "inertia", "inverse-inertia")
    if metric not in valid:
        raise UnknownNameError("metric", metric, valid, where=w)
    hold = rec.get("hold", "home")
    if not isinstance(hold, str) or hold not in HOLD_MODES:
        raise UnknownNameError("hold mode", hold, HOLD_MODES, where=f"{w}.hold")
    return RecordDefaults(
        seconds=_positive(float(rec.get("seconds", 30.0)), f"{w}.seconds"),
        noise=noise,
        noise_band=(float(band[0]), float(band[1])),
        metric=metric,
        hold=hold,
    )


def _parse_eval(doc: dict[str, Any], where: str, period: float, nq: int = 0) -> EvalSettings:
    w = f"{where} [eval]"
    ev = doc.get("eval", {})
    if not isinstance(ev, dict):
        raise PresetError(f"{w}: expected a table")

    def pair(key: str, default: list[float]) -> tuple[float, float]:
        a = _ranges(ev.get(key, default), 1, f"{w}.{key}")[0]
        return float(a[0]), float(a[1])

    cap = ev.get("cap", 100)
    if not isinstance(cap, int) or cap < 1:
        raise PresetError(f"{w}.cap: must be an integer ≥ 1, got {cap!r}")
    rest = float(ev.get("restitution", 0.855))
    if not 0 < rest <= 1:
        raise PresetError(f"{w}.restitution: must be in (0, 1], got {rest}")
    levels = _parse_levels(ev, where, period, nq)
    raw_ladder = ev.get("ladder", ["calm"])
    if not (
        isinstance(raw_ladder, list) and raw_ladder and all(isinstance(x, str) for x in raw_ladder)
    ):
        raise PresetError(
            f"{w}.ladder: expected a non-empty list of level names, got {raw_ladder!r}"
        )
    ladder = tuple(raw_ladder)
    for n in ladder:
        if n not in levels:
            raise UnknownNameError("evaluation level", n, levels, where=f"{w}.ladder")
    default_level = ev.get("level", "calm")
    if not isinstance(default_level, str):
        raise PresetError(f"{w}.level: expected a level name, got {default_level!r}")
    if default_level not in levels:
        raise UnknownNameError("evaluation level", default_level, levels, where=f"{w}.level")
    return EvalSettings(
        apex_height=_positive(float(ev.get("apex_height", 0.3)), f"{w}.apex_height"),
        restitution=rest,
        camera_rate=_positive(float(ev.get("camera_rate", 100.0)), f"{w}.camera_rate"),
        camera_noise=_positive(float(ev.get("camera_noise", 0.003)), f"{w}.camera_noise"),
        throw_height=pair("throw_height", [0.35, 0.55]),
        throw_distance=pair("throw_distance", [0.10, 0.13]),
        throw_velocity=pair("throw_velocity", [-0.08, 0.08]),
        miss_margin=_positive(float(ev.get("miss_margin", 0.1)), f"{w}.miss_margin"),
        workspace_radius=_positive(
            float(ev.get("workspace_radius", 0.25)), f"{w}.workspace_radius"
        ),
        cap=cap,
        levels=levels,
        ladder=ladder,
        default_level=default_level,
    )


_LEVEL_KEYS = (
    "description",
    "camera_noise",
    "tilt",
    "restitution",
    "latency",
    "mass_error",
    "inertia_error",
    "damping",
    "friction",
    "delay",
    "encoder_resolution",
    "velocity_filter",
    "torque_noise",
    "effects",
    "base",
)


def _level_number(t: dict[str, Any], key: str, w: str, *, strict: bool = False) -> float | None:
    """A number ≥ 0 (> 0 with ``strict``) of a level table, or None when absent."""
    if key not in t:
        return None
    v = t[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
        raise PresetError(f"{w}.{key}: expected a finite number, got {v!r}")
    if v < 0 or (strict and v == 0):
        raise PresetError(f"{w}.{key}: must be {'>' if strict else '≥'} 0, got {v!r}")
    return float(v)


def _level_range(
    t: dict[str, Any], key: str, w: str, low: float, high: float
) -> tuple[float, float] | None:
    """A range [a, b] with low ≤ a ≤ b ≤ high of a level table, or None when absent."""
    if key not in t:
        return None
    v = t[key]
    if isinstance(v, list) and not v:
        raise PresetError(f"{w}.{key}: the range [] is empty; give [low, high]")
    ok = (
        isinstance(v, list)
        and len(v) == 2
        and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
    )
    if not ok:
        raise PresetError(f"{w}.{key}: expected a range [low, high], got {v!r}")
    a, b = float(v[0]), float(v[1])
    if not (np.isfinite(a) and np.isfinite(b)) or a > b:
        raise PresetError(
            f"{w}.{key}: the range [{a:g}, {b:g}] is empty; give [low, high] with low <= high"
        )
    if a < low or b > high:
        raise PresetError(
            f"{w}.{key}: the range [{a:g}, {b:g}] must lie within [{low:g}, {high:g}]"
        )
    return a, b


def _encoder(t: dict[str, Any], w: str, nq: int) -> tuple[float, ...] | None:
    """``encoder_resolution``: counts per joint revolution, one number or one per joint."""
    if "encoder_resolution" not in t:
        return None
    v = t["encoder_resolution"]
    items = v if isinstance(v, list) else [v]
    ok = items and all(isinstance(x, int | float) and not isinstance(x, bool) for x in items)
    if not ok or len(items) not in (1, nq):
        raise PresetError(
            f"{w}.encoder_resolution: expected one number or {nq} of them (counts per joint "
            f"revolution), got {v!r}"
        )
    counts = [float(x) for x in items]
    if not all(np.isfinite(c) and c > 0 for c in counts):
        raise PresetError(
            f"{w}.encoder_resolution: counts per joint revolution must be finite and > 0, got {v!r}"
        )
    return tuple(counts * nq if len(counts) == 1 else counts)


def _effects(t: dict[str, Any], w: str) -> frozenset[str] | None:
    """``effects``: the names of the robot-side effects switched on (None: not given)."""
    if "effects" not in t:
        return None
    v = t["effects"]
    if not (isinstance(v, list) and all(isinstance(x, str) for x in v)):
        raise PresetError(f"{w}.effects: expected a list of effect names, got {v!r}")
    for e in v:
        if e not in EFFECTS:
            raise UnknownNameError("effect", e, EFFECTS, where=f"{w}.effects")
    return frozenset(v)


def _parse_level(name: str, t: Any, where: str, period: float, nq: int = 0) -> DisturbanceLevel:
    w = f"{where} [eval.levels.{name}]"
    if not isinstance(t, dict):
        raise PresetError(f"{w}: expected a table")
    for key in t:
        if key not in _LEVEL_KEYS:
            raise UnknownNameError("level setting", key, _LEVEL_KEYS, where=w)
    delay = t.get("delay", 0)
    if isinstance(delay, bool) or not isinstance(delay, int) or delay < 0:
        raise PresetError(f"{w}.delay: must be an integer ≥ 0 [control periods], got {delay!r}")
    desc = t.get("description", "")
    if not isinstance(desc, str):
        raise PresetError(f"{w}.description: expected a string, got {desc!r}")
    latency = _level_number(t, "latency", w) or 0.0
    ticks = latency / period
    if abs(ticks - round(ticks)) > 1e-6:
        raise PresetError(
            f"{w}.latency: {latency:g} s is not a whole number of control periods; use a "
            f"multiple of {period:g} s"
        )
    level = DisturbanceLevel(
        name=name,
        description=desc,
        camera_noise=_level_number(t, "camera_noise", w, strict=True),
        tilt=_level_number(t, "tilt", w) or 0.0,  # a standard deviation
        restitution=_level_range(t, "restitution", w, 1e-9, 1.0),
        latency=latency,
        mass_error=_level_range(t, "mass_error", w, 0.0, 0.9),
        inertia_error=_level_range(t, "inertia_error", w, 0.0, 0.9),
        damping=_level_number(t, "damping", w) or 0.0,
        friction=_level_number(t, "friction", w) or 0.0,
        delay=delay,
        encoder_resolution=_encoder(t, w, nq),
        velocity_filter=_level_number(t, "velocity_filter", w, strict=True),
        torque_noise=_level_number(t, "torque_noise", w) or 0.0,
        effects=_effects(t, w),
    )
    if level.effects is not None:
        for e in sorted(level.effects):
            if not level.declared(e):
                raise PresetError(
                    f"{w}.effects: effect {e!r} is switched on but has no size: give {EFFECTS[e]}"
                )
    return level


def _parse_levels(
    ev: dict[str, Any], where: str, period: float, nq: int = 0
) -> dict[str, DisturbanceLevel]:
    """The ``[eval.levels.NAME]`` tables; ``calm`` (no disturbance) is always there.

    A level with ``base = "NAME"`` takes every key it leaves out from that level (which may
    have a base of its own; ``calm`` is an empty one), but its description.  A base is
    checked on its own first, so an error in a key a level inherits names the base's
    table.  Inherited ``effects`` leave out the effects whose size the level sets to 0.
    """
    tables = ev.get("levels", {})
    if not isinstance(tables, dict):
        raise PresetError(f"{where} [eval.levels]: expected a table of levels")
    parsed: dict[str, DisturbanceLevel] = {}
    merged: dict[str, dict[str, Any]] = {}

    def table(name: str, seen: tuple[str, ...]) -> dict[str, Any]:
        if name in merged:
            return merged[name]
        t = tables[name]
        w = f"{where} [eval.levels.{name}]"
        if not isinstance(t, dict):
            raise PresetError(f"{w}: expected a table")
        if "base" not in t:
            merged[name] = t
            return t
        base = t["base"]
        if not isinstance(base, str):
            raise PresetError(f"{w}.base: expected a level name, got {base!r}")
        if base == name or base in seen:
            raise PresetError(
                f"{w}.base: the levels {' -> '.join((*seen, name, base))} form a cycle"
            )
        if base == "calm" and base not in tables:
            parent: dict[str, Any] = {}
        elif base not in tables:
            raise UnknownNameError("evaluation level", base, ["calm", *tables], where=f"{w}.base")
        else:
            parent = table(base, (*seen, name))
            if base not in parsed:  # the base's own errors name the base's table
                parsed[base] = _parse_level(base, parent, where, period, nq)
        out = {k: v for k, v in parent.items() if k != "description"}
        own = {k: v for k, v in t.items() if k != "base"}
        inherited = out.get("effects")
        if "effects" not in own and isinstance(inherited, list):
            out["effects"] = [
                e
                for e in inherited
                if not (e in EFFECTS and EFFECTS[e] in own and own[EFFECTS[e]] in (0, 0.0))
            ]
        out.update(own)
        merged[name] = out
        return out

    for name in tables:
        if str(name) not in parsed:
            parsed[str(name)] = _parse_level(str(name), table(str(name), ()), where, period, nq)
    return {"calm": CALM, **{str(n): parsed[str(n)] for n in tables}}


def _parse(
    doc: dict[str, Any],
    path: Path,
    text: str,
    *,
    mjcf_text: str | None = None,
    scene_text: str | None = None,
) -> Preset:
    w = str(path)
    robot = _get(doc, "robot", w, dict)
    mjcf_name = _get(robot, "mjcf", f"{w} [robot]", str)
    mjcf_path = path.parent / mjcf_name
    # the scene is optional: without one, MuJoCo simulates the robot file itself
    scene_path = path.parent / (
        _get(robot, "scene", f"{w} [robot]", str) if "scene" in robot else mjcf_name
    )
    for p, key, given in ((mjcf_path, "mjcf", mjcf_text), (scene_path, "scene", scene_text)):
        if given is None and not p.is_file():
            raise PresetError(f"{w} [robot].{key}: file {p} does not exist")
    q0 = np.asarray(_get(robot, "q0", f"{w} [robot]", list), dtype=float)
    if q0.ndim != 1 or not np.all(np.isfinite(q0)):
        raise PresetError(f"{w} [robot].q0: expected a list of finite numbers, got {robot['q0']!r}")
    n = q0.shape[0]
    control = _get(doc, "control", w, dict)
    rate = _positive(_get(control, "rate", f"{w} [control]", (int, float)), f"{w} [control].rate")
    dt = _positive(
        _get(control, "physics_timestep", f"{w} [control]", (int, float)),
        f"{w} [control].physics_timestep",
    )
    substeps = 1.0 / (rate * dt)
    if abs(substeps - round(substeps)) > 1e-9 * substeps:
        raise PresetError(
            f"{w} [control]: rate {rate} Hz does not divide the physics rate {1 / dt:g} Hz"
        )
    null = _get(doc, "nullspace", w, dict)
    kp_null = _per_joint(
        _get(null, "kp", f"{w} [nullspace]", (int, float, list)), n, f"{w} [nullspace].kp"
    )
    kd_null = _per_joint(
        _get(null, "kd", f"{w} [nullspace]", (int, float, list)), n, f"{w} [nullspace].kd"
    )
    dmp_t = _get(doc, "dmp", w, dict)
    n_basis = _get(dmp_t, "n_basis", f"{w} [dmp]", int)
    if n_basis < 1:
        raise PresetError(f"{w} [dmp].n_basis: must be ≥ 1, got {n_basis}")
    dmp = DMPConstants(
        n_basis=n_basis,
        alpha_z=_positive(_get(dmp_t, "alpha_z", f"{w} [dmp]", (int, float)), f"{w} [dmp].alpha_z"),
        alpha_g=_positive(_get(dmp_t, "alpha_g", f"{w} [dmp]", (int, float)), f"{w} [dmp].alpha_g"),
        beta_g=_positive(_get(dmp_t, "beta_g", f"{w} [dmp]", (int, float)), f"{w} [dmp].beta_g"),
    )
    prims_t = _get(doc, "primitives", w, dict)
    if not prims_t:
        raise PresetError(f"{w} [primitives]: declare at least one primitive")
    prims: dict[str, PrimitiveSpec] = {}
    for name, table in prims_t.items():
        pw = f"{w} [primitives.{name}]"
        if not isinstance(table, dict):
            raise PresetError(f"{pw}: expected a table")
        comps = _get(table, "components", pw, list)
        task = TaskSpace(name, tuple(str(c) for c in comps))
        prims[name] = PrimitiveSpec(
            task=task,
            kp=float(_get(table, "kp", pw, (int, float))),
            kd=float(_get(table, "kd", pw, (int, float))),
            variants=_parse_variants(table, task.dim, pw),
        )
    ball = doc.get("ball", {})
    return Preset(
        name=str(doc.get("name", path.stem)),
        path=path,
        text=text,
        mjcf_path=mjcf_path,
        scene_path=scene_path,
        site=_get(robot, "site", f"{w} [robot]", str),
        joints=tuple(str(j) for j in _get(robot, "joints", f"{w} [robot]", list)),
        q0=q0,
        kp_null=kp_null,
        kd_null=kd_null,
        control_rate=rate,
        physics_timestep=dt,
        dmp=dmp,
        primitives=prims,
        ball_body=str(ball.get("body", "ball")),
        ball_radius=float(ball.get("radius", 0.02)),
        record=_parse_record(doc, w),
        evaluation=_parse_eval(doc, w, 1.0 / rate, n),
        embedded_mjcf=mjcf_text,
        embedded_scene=scene_text,
    )
