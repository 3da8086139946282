"""Demonstrations files, format ``demos/1`` (layout: ``schemas/demos-1.schema.json``).

One group per primitive under ``/primitives``; the robot MJCF, the scene and the preset
are embedded under ``/robot``, so a file alone is enough to fit and to evaluate.  Writers
go through :func:`prioctl.io.atomic.atomic_path`: a file appears complete or not at all,
and appending copies the old file byte for byte (after checking its checksums) before
adding a group.  Every write ends with the checksum manifest of the whole file
(:mod:`prioctl.io.integrity`).

Reading (:func:`load_demos`) is lazy and checked: at open, a forked child reads the whole
file once (a crash of the HDF5 library on corrupt bytes ends the child, not this process),
then the manifest, every attribute and the embedded texts are checked; each array is
checked (declared size before, SHA-256 after) when it is first read.  The costs are in
:mod:`prioctl.io.integrity`.
"""

from __future__ import annotations

import datetime as _dt
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from prioctl.errors import PrioctlError, UnknownNameError
from prioctl.io import integrity

if TYPE_CHECKING:
    import h5py
    from numpy.typing import NDArray

    from prioctl.preset import Preset

    FloatArray = NDArray[np.float64]

FORMAT = "demos/1"

ADVICE = "record it again or restore it"
"""The end of a message about a damaged demonstrations file."""

_UNITS = {"t": "s", "q": "rad", "qd": "rad/s", "u": "rad/s^2", "u0": "rad/s^2", "tau": "N m"}


class DemosFileError(PrioctlError):
    """A demonstrations file that cannot be read, or one that does not fit the request."""


@dataclass
class TaskTrace:
    """One primitive's task quantities over another primitive's samples."""

    components: tuple[str, ...]
    x: FloatArray  # (T, m)
    xd: FloatArray  # (T, m)
    xdd: FloatArray  # (T, m) desired task acceleration π_j
    z: FloatArray  # (T,) DMP phase


@dataclass
class Recording:
    """Everything recorded for one primitive, in memory (what the writer stores).

    Arrays have T rows (samples) and V rows (variants).
    """

    name: str
    seconds: float
    seed: int
    noise_sigma: float
    noise_band: tuple[float, float]
    priority: tuple[str, ...]
    t: FloatArray  # (T,) [s]
    q: FloatArray  # (T, nq) [rad]
    qd: FloatArray  # (T, nq) [rad/s]
    u: FloatArray  # (T, nq) [rad/s²]
    u0: FloatArray  # (T, nq) [rad/s²]
    tau: FloatArray  # (T, nq) [N m]
    clipped: NDArray[np.bool_]  # (T,)
    variant: NDArray[np.int64]  # (T,)
    tasks: dict[str, TaskTrace]
    variants: dict[
        str, NDArray[Any]
    ]  # start, stop (V,), seed (V, 4) int; duration (V,); y0, g, gd, yd0 (V, m)
    # attributes ``import_*`` of an imported primitive (prioctl.importing); empty if recorded
    provenance: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class TeacherSettings:
    """The teacher's settings, shared by every primitive of a file."""

    metric: str
    rcond: float
    control_rate: float
    physics_timestep: float
    q0: FloatArray
    kp_null: FloatArray
    kd_null: FloatArray


def _utc_now() -> str:
    return _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _h5() -> Any:
    import h5py

    return h5py


def _write_header(f: h5py.File, preset: Preset, teacher: TeacherSettings) -> None:
    import prioctl

    h5py = _h5()
    from prioctl.robot import mjcf_sha256

    str_dt = h5py.string_dtype()
    f.attrs["prioctl_format"] = FORMAT
    f.attrs["prioctl_version"] = prioctl.__version__
    f.attrs["created_utc"] = _utc_now()
    f.attrs["robot_sha256"] = mjcf_sha256(preset.mjcf_text)
    f.attrs["preset_name"] = preset.name
    g = f.create_group("robot")
    g.create_dataset("mjcf", data=preset.mjcf_text, dtype=str_dt)
    g.create_dataset("scene", data=preset.scene_text, dtype=str_dt)
    g.create_dataset("preset", data=preset.text, dtype=str_dt)
    g.attrs["mjcf_name"] = preset.mjcf_path.name
    g.attrs.create("joint_names", data=list(preset.joints), dtype=str_dt)
    t = f.create_group("teacher")
    t.attrs["metric"] = teacher.metric
    t.attrs["rcond"] = float(teacher.rcond)
    t.attrs["control_rate"] = float(teacher.control_rate)
    t.attrs["physics_timestep"] = float(teacher.physics_timestep)
    t.attrs["q0"] = np.asarray(teacher.q0, dtype=np.float64)
    t.attrs["kp_null"] = np.asarray(teacher.kp_null, dtype=np.float64)
    t.attrs["kd_null"] = np.asarray(teacher.kd_null, dtype=np.float64)
    f.create_group("primitives")


def _write_recording(parent: h5py.Group, rec: Recording) -> None:
    h5py = _h5()
    str_dt = h5py.string_dtype()
    g = parent.create_group(rec.name)
    g.attrs["seconds"] = float(rec.seconds)
    g.attrs["seed"] = np.int64(rec.seed)
    g.attrs["noise_sigma"] = float(rec.noise_sigma)
    g.attrs["noise_band"] = np.asarray(rec.noise_band, dtype=np.float64)
    g.attrs.create("priority", data=list(rec.priority), dtype=str_dt)
    for key, val in rec.provenance.items():
        g.attrs[key] = val

    def put(grp: Any, name: str, data: NDArray[Any], unit: str | None = None) -> None:
        ds = grp.create_dataset(name, data=data, chunks=True if data.ndim and data.size else None)
        if unit is not None:
            ds.attrs["unit"] = unit

    for name in ("t", "q", "qd", "u", "u0", "tau"):
        put(g, name, np.asarray(getattr(rec, name), dtype=np.float64), _UNITS[name])
    put(g, "clipped", np.asarray(rec.clipped, dtype=bool))
    put(g, "variant", np.asarray(rec.variant, dtype=np.int64))
    tasks = g.create_group("tasks")
    for name, trace in rec.tasks.items():
        tg = tasks.create_group(name)
        tg.attrs.create("components", data=list(trace.components), dtype=str_dt)
        for key in ("x", "xd", "xdd", "z"):
            put(tg, key, np.asarray(getattr(trace, key), dtype=np.float64))
    vg = g.create_group("variants")
    for key in ("start", "stop", "seed"):
        put(vg, key, np.asarray(rec.variants[key], dtype=np.int64))
    put(vg, "duration", np.asarray(rec.variants["duration"], dtype=np.float64), "s")
    for key in ("y0", "g", "gd", "yd0"):
        put(vg, key, np.asarray(rec.variants[key], dtype=np.float64))


def check_append_target(
    path: Path,
    preset: Preset,
    names: tuple[str, ...],
    overwrite: bool,
    teacher: TeacherSettings | None = None,
) -> None:
    """Raise unless ``path`` is a demos file of the same robot and teacher settings that can
    take ``names`` (every primitive of a file shares one u₀, rate and metric, which the fit
    reads from the file's ``/teacher``)."""
    from prioctl.robot import mjcf_sha256

    if not integrity.verify_file(path, error=DemosFileError, advice=ADVICE):
        integrity.warn_unverified(path, "demonstrations")
    with open_demos_file(path) as f:
        fmt = f.attrs.get("prioctl_format")
        if fmt != FORMAT:
            raise DemosFileError(f"Cannot append to {path}: its format is {fmt!r}, not {FORMAT!r}")
        have = str(f.attrs.get("robot_sha256", ""))
        want = mjcf_sha256(preset.mjcf_text)
        if have != want:
            raise DemosFileError(
                f"Cannot append to {path}: it was recorded with another robot "
                f"(robot_sha256 {have[:12]}…, this preset's is {want[:12]}…); "
                "write a new file or use --force to replace it"
            )
        if teacher is not None and "teacher" in f:
            t = f["teacher"].attrs
            have_t: dict[str, Any] = {
                "metric": str(t.get("metric")),
                "control_rate": float(t.get("control_rate", np.nan)),
                "physics_timestep": float(t.get("physics_timestep", np.nan)),
                "q0": np.asarray(t.get("q0")),
                "kp_null": np.asarray(t.get("kp_null")),
                "kd_null": np.asarray(t.get("kd_null")),
            }
            want_t: dict[str, Any] = {
                "metric": teacher.metric,
                "control_rate": teacher.control_rate,
                "physics_timestep": teacher.physics_timestep,
                "q0": teacher.q0,
                "kp_null": teacher.kp_null,
                "kd_null": teacher.kd_null,
            }
            for key, want_v in want_t.items():
                have_v = have_t[key]
                same = (
                    have_v == want_v
                    if isinstance(want_v, str)
                    else np.shape(have_v) == np.shape(want_v) and np.allclose(have_v, want_v)
                )
                if not same:
                    raise DemosFileError(
                        f"Cannot append to {path}: its teacher's {key} is {have_v}, this "
                        f"recording's is {want_v}; record with the same settings or a new file"
                    )
        present = sorted(set(f["primitives"].keys()) & set(names)) if "primitives" in f else []
    if present and not overwrite:
        raise DemosFileError(
            f"{path} already holds primitive(s) {', '.join(present)}; "
            "use --overwrite to record them again"
        )


_HEADER_BYTES = 256_000
"""What a demos file holds besides its samples and embedded texts, about [B] (the teacher,
the manifest, chunk indices and partly filled chunks: 117–267 kB in the default files)."""


def estimated_bytes(
    preset: Preset, primitives: tuple[str, ...], seconds: float, rate: float
) -> int:
    """About how large a recording of ``primitives`` for ``seconds`` each at ``rate`` is
    [B]: seconds × rate samples, each of t and the variant index, q, q̇, u, u₀ and τ, and
    x, ẋ, ẍ and z of every primitive's task (float64), and the ``clipped`` flag; then the
    embedded robot and preset texts.  Within 2 % of the written size for the default
    recording (19.96 MB)."""
    nq = len(preset.joints)
    task_dims = sum(3 * len(spec.task.components) + 1 for spec in preset.primitives.values())
    per_sample = 8 * (2 + 5 * nq + task_dims) + 1
    samples = len(primitives) * round(seconds * rate)
    texts = len(preset.text) + len(preset.mjcf_text) + len(preset.scene_text)
    return samples * per_sample + texts + _HEADER_BYTES


def write_demos(
    path: str | os.PathLike[str],
    recordings: Mapping[str, Recording],
    *,
    preset: Preset,
    teacher: TeacherSettings,
    append: bool = False,
) -> Path:
    """Write (or append) recordings atomically.

    With ``append`` the existing file is copied byte for byte, its checksums are checked
    (:class:`DemosFileError` when they fail: its data would be kept), its groups of the
    recorded primitives are replaced and the others are left as they were.  Every
    primitive's ``tasks`` group names every primitive of the file, so appending a
    primitive the other groups have no trace of is refused by :func:`record` before any
    work is done.  The file's checksum manifest is computed anew over everything it holds,
    so an appended-to file written before prioctl had checksums has them afterwards.

    The file is built in memory and written whole (:func:`prioctl.io.atomic.atomic_h5`): a
    full disk is one :class:`~prioctl.io.atomic.DiskFullError` and leaves ``path`` as it
    was.
    """
    from prioctl.io.atomic import atomic_h5

    final = Path(path)
    with atomic_h5(final, append=append, libver=integrity.WRITE_LIBVER) as f:
        if append:
            _check_kept(f, final)
        else:
            _write_header(f, preset, teacher)
        prims = f["primitives"]
        for name, rec in recordings.items():
            if name in prims:
                del prims[name]
            _write_recording(prims, rec)
        integrity.write_manifest(f)  # last: over whatever the file holds
    return final


def _check_kept(f: Any, final: Path) -> None:
    """Refuse to append to a file whose checksums fail (its data would be kept).  ``f`` is
    the file in memory, unchanged yet: its image is the file's bytes (a copy, held while
    the check runs), which the checker reads string lengths from."""
    try:
        checker = integrity.Checker(f, data=f.id.get_file_image())
        problems = checker.problems()
    except integrity._BadFileError as exc:
        problems = [exc.problem]
    if problems:
        integrity.raise_as(problems[0], DemosFileError, final, ADVICE)


# -- reading --------------------------------------------------------------------------------


class _Open:
    """Context manager opening an HDF5 file read-only, with one-line errors."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.file: h5py.File | None = None

    def __enter__(self) -> h5py.File:
        self.file = _open_h5(self.path)
        return self.file

    def __exit__(self, *exc: object) -> None:
        if self.file is not None:
            self.file.close()


def open_demos_file(path: Path) -> _Open:
    return _Open(path)


def _open_h5(path: Path) -> h5py.File:
    from prioctl.io.h5open import open_readonly

    return open_readonly(path, DemosFileError)


def _text(v: Any, where: str) -> str:
    try:
        if isinstance(v, bytes):
            return v.decode("utf-8")
    except UnicodeDecodeError:
        raise DemosFileError(f"{where}: not valid UTF-8 text") from None
    if isinstance(v, str):
        return v
    raise DemosFileError(f"{where}: expected a string, got {type(v).__name__}")


class PrimitiveDemos:
    """The demonstrations of one primitive, read lazily (each array on first access)."""

    def __init__(self, demos: Demos, name: str) -> None:
        self._demos = demos
        self.name = name
        self._where = f"{demos.path}:/primitives/{name}"
        self._cache: dict[str, NDArray[Any]] = {}

    def _get(self, rel: str) -> NDArray[Any]:
        if rel not in self._cache:
            grp = self._demos._group(f"primitives/{self.name}")
            try:
                ds = grp[rel]
            except KeyError:
                raise DemosFileError(f"{self._where}/{rel} is missing") from None
            arr = np.asarray(self._demos._data(ds, f"/primitives/{self.name}/{rel}"))
            arr.flags.writeable = False
            self._cache[rel] = arr
        return self._cache[rel]

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])

    @property
    def t(self) -> FloatArray:
        return self._get("t")

    @property
    def q(self) -> FloatArray:
        return self._get("q")

    @property
    def qd(self) -> FloatArray:
        return self._get("qd")

    @property
    def u(self) -> FloatArray:
        return self._get("u")

    @property
    def u0(self) -> FloatArray:
        return self._get("u0")

    @property
    def tau(self) -> FloatArray:
        return self._get("tau")

    @property
    def clipped(self) -> NDArray[np.bool_]:
        return self._get("clipped")

    @property
    def variant(self) -> NDArray[np.int64]:
        return self._get("variant")

    @cached_property
    def traced(self) -> tuple[str, ...]:
        """Primitives whose task quantities are stored on these samples (the preset's)."""
        return tuple(self._demos._group(f"primitives/{self.name}/tasks").keys())

    def _task_map(self, key: str) -> Mapping[str, FloatArray]:
        return _LazyMap(self, key, self.traced)

    @property
    def x(self) -> Mapping[str, FloatArray]:
        """Task positions of every primitive j on these samples, (T, m_j)."""
        return self._task_map("x")

    @property
    def xd(self) -> Mapping[str, FloatArray]:
        return self._task_map("xd")

    @property
    def xdd(self) -> Mapping[str, FloatArray]:
        """Desired task accelerations π_j of every primitive j on these samples, (T, m_j)."""
        return self._task_map("xdd")

    @property
    def z(self) -> Mapping[str, FloatArray]:
        return self._task_map("z")

    @property
    def variants(self) -> dict[str, NDArray[Any]]:
        return {
            k: self._get(f"variants/{k}")
            for k in ("start", "stop", "duration", "y0", "g", "gd", "yd0", "seed")
        }

    @property
    def attrs(self) -> dict[str, Any]:
        grp = self._demos._group(f"primitives/{self.name}")
        return {k: grp.attrs[k] for k in grp.attrs}

    @property
    def imported(self) -> bool:
        """True when these demonstrations were imported from a log (``prioctl import``),
        not recorded from the simulated teacher."""
        return "import_source" in self._demos._group(f"primitives/{self.name}").attrs


@dataclass
class _LazyMap(Mapping[str, Any]):
    owner: PrimitiveDemos
    key: str
    names: tuple[str, ...]
    _seen: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, name: str) -> Any:
        if name not in self.names:
            raise UnknownNameError("primitive", name, self.names, where=self.owner._where)
        return self.owner._get(f"tasks/{name}/{self.key}")

    def __iter__(self) -> Iterator[str]:
        return iter(self.names)

    def __len__(self) -> int:
        return len(self.names)


class Demos:
    """An open demonstrations file.  Use as a context manager, or call :meth:`close`.

    Attributes:
        path: the file.
        primitives: names of the recorded primitives, in the file's order.
        robot_mjcf, scene_mjcf, preset_text: the embedded texts.
        robot_sha256: hash of ``robot_mjcf``.
    """

    def __init__(self, path: str | os.PathLike[str], *, isolate: bool = True) -> None:
        self.path = Path(path)
        if isolate:
            where = self.path
            integrity.crash_test_file(
                lambda: _open_h5(where),
                where=where,
                error=DemosFileError,
                advice=ADVICE,
                path=where,
            )
        self._f = _open_h5(self.path)
        try:
            fmt = self._f.attrs.get("prioctl_format")
            if isinstance(fmt, bytes):
                fmt = fmt.decode()
            if fmt != FORMAT:
                if isinstance(fmt, str) and fmt.startswith("demos/"):
                    raise DemosFileError(
                        f"{self.path}: format {fmt!r} is newer than this prioctl,"
                        f" which reads {FORMAT!r}"
                    )
                raise DemosFileError(
                    f"{self.path}: not a demonstrations file (prioctl_format {fmt!r})"
                )
            try:
                self._checker = integrity.Checker(self._f)
                problems = self._checker.structure() + self._checker.attributes()
            except integrity._BadFileError as exc:
                problems = [exc.problem]
            if problems:
                integrity.raise_as(problems[0], DemosFileError, self.path, ADVICE)
            if self._checker.manifest is None:
                integrity.warn_unverified(self.path, "demonstrations", stacklevel=4)
            self.robot_sha256 = str(self._f.attrs.get("robot_sha256", ""))
            prims = self._group("primitives")
            self.primitives: tuple[str, ...] = tuple(prims.keys())
            if not self.primitives:
                raise DemosFileError(f"{self.path}:/primitives holds no primitive")
            robot = self._group("robot")
            texts = {}
            for key in ("mjcf", "scene", "preset"):
                if key not in robot:
                    raise DemosFileError(f"{self.path}:/robot/{key} is missing")
                value = self._data(robot[key], f"/robot/{key}")
                texts[key] = _text(value, f"{self.path}:/robot/{key}")
            self.robot_mjcf, self.scene_mjcf = texts["mjcf"], texts["scene"]
            self.preset_text = texts["preset"]
            self.mjcf_name = str(robot.attrs.get("mjcf_name", "robot.xml"))
        except PrioctlError:
            self._f.close()
            raise
        except Exception as exc:
            self._f.close()
            msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise DemosFileError(f"Cannot read {self.path}: {msg}") from None

    def _group(self, rel: str) -> Any:
        try:
            return self._f[rel]
        except Exception:
            raise DemosFileError(f"{self.path}:/{rel} is missing or unreadable") from None

    def _data(self, ds: Any, path: str) -> Any:
        """A dataset's value: its declared size checked before reading, its checksum after."""
        try:
            return self._checker.dataset(ds, path)
        except integrity._BadFileError as exc:
            integrity.raise_as(exc.problem, DemosFileError, self.path, ADVICE)

    @cached_property
    def preset(self) -> Preset:
        """The embedded preset, with the embedded robot and scene."""
        from prioctl.preset import load_preset_text

        return load_preset_text(
            self.preset_text,
            source=f"{self.path}:/robot/preset",
            mjcf_text=self.robot_mjcf,
            scene_text=self.scene_mjcf,
        )

    @property
    def teacher(self) -> dict[str, Any]:
        t = self._group("teacher")
        return {k: t.attrs[k] for k in t.attrs}

    def __getitem__(self, name: str) -> PrimitiveDemos:
        if name not in self.primitives:
            raise UnknownNameError("primitive", name, self.primitives, where=str(self.path))
        return PrimitiveDemos(self, name)

    def __contains__(self, name: object) -> bool:
        return name in self.primitives

    def teacher_settings(self) -> TeacherSettings:
        """The teacher's settings as a value (for writing them again)."""
        t = self.teacher
        return TeacherSettings(
            metric=str(t["metric"]),
            rcond=float(t["rcond"]),
            control_rate=float(t["control_rate"]),
            physics_timestep=float(t["physics_timestep"]),
            q0=np.asarray(t["q0"], dtype=np.float64),
            kp_null=np.asarray(t["kp_null"], dtype=np.float64),
            kd_null=np.asarray(t["kd_null"], dtype=np.float64),
        )

    def recording(self, name: str) -> Recording:
        """Everything stored for one primitive, read into memory."""
        p = self[name]
        a = p.attrs
        grp = self._group(f"primitives/{name}/tasks")
        tasks = {
            j: TaskTrace(
                components=tuple(str(c) for c in grp[j].attrs["components"]),
                x=np.array(p.x[j]),
                xd=np.array(p.xd[j]),
                xdd=np.array(p.xdd[j]),
                z=np.array(p.z[j]),
            )
            for j in p.traced
        }
        return Recording(
            name=name,
            seconds=float(a["seconds"]),
            seed=int(a["seed"]),
            noise_sigma=float(a["noise_sigma"]),
            noise_band=(float(a["noise_band"][0]), float(a["noise_band"][1])),
            priority=tuple(str(x) for x in a["priority"]),
            t=np.array(p.t),
            q=np.array(p.q),
            qd=np.array(p.qd),
            u=np.array(p.u),
            u0=np.array(p.u0),
            tau=np.array(p.tau),
            clipped=np.array(p.clipped),
            variant=np.array(p.variant),
            tasks=tasks,
            variants={k: np.array(v) for k, v in p.variants.items()},
            provenance={k: v for k, v in a.items() if k.startswith("import_")},
        )

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> Demos:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def load_demos(path: str | os.PathLike[str], *, isolate: bool = True) -> Demos:
    """Open a demonstrations file lazily: arrays are read (and their checksums checked)
    when first accessed.

    Args:
        path: the file.
        isolate: read the whole file once in a forked child first (where forking is safe:
            Linux, no other Python threads), so that a crash or hang of the HDF5 library on
            corrupt bytes is a :class:`DemosFileError` instead of the end of this process.

    Raises:
        DemosFileError: missing, not HDF5, truncated, another format or a newer version;
            a checksum that fails (of an array: when it is read) or a declared size the
            file cannot hold.  A file without checksums (written before prioctl had them)
            opens with an :class:`~prioctl.io.integrity.UnverifiedFileWarning`.
    """
    return Demos(path, isolate=isolate)
