"""Law files, format ``law/2`` (layout: ``schemas/law-2.schema.json``); ``law/1`` is read.

Everything needed to reproduce the commands is stored as arrays and attributes: the
order, each level's θ or dual coefficients with its support features, kernel and scaler,
the null-space gains and q₀, the hyperparameters and how they were chosen, the held-out
task-space diagnostics, and the embedded robot, scene and preset with their hashes.
Reading needs numpy and h5py only.

``law/2`` adds to ``law/1``: ``/law@scaling`` (the feature scaling; every level still
stores its own scaler_mean/scale, and a kernel level of a whitened law also its
``scaler_whitening`` R: z = ((φ − mean)/scale) R), ``/law@rule`` and ``/law@folds``, the
optional ``/diagnostics`` group and the per-rule grids of ``/selection``.  A ``law/1`` file
(prioctl 0.1, per-level scaling) loads unchanged, with ``meta["scaling"] = "per-level"`` and
no diagnostics.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from prioctl.environment import KEYS as ENV_KEYS
from prioctl.environment import environment
from prioctl.errors import PrioctlError
from prioctl.io import integrity
from prioctl.laws.law import (
    BlendWeightsError,
    Level,
    NystroemMap,
    PrioritizedLaw,
    register_writer,
)

FORMAT = "law/2"
SOFT_FORMAT = "law/3"
"""A soft-priority law (:class:`~prioctl.laws.law.Blend`): ``law/2`` plus ``/soft`` and each
level's ``component``.  A reader of ``law/2`` alone refuses it as a newer format rather than
run its levels unweighted."""
READS = ("law/1", "law/2", "law/3")


class LawFileError(PrioctlError):
    """A law file that cannot be read."""


def _attr_value(v: Any) -> Any:
    if isinstance(v, bool | np.bool_):
        return np.bool_(v)
    if isinstance(v, int | np.integer):
        return np.int64(v)
    if isinstance(v, float | np.floating):
        return np.float64(v)
    return v


def save_law(law: PrioritizedLaw, path: str | os.PathLike[str]) -> Path:
    """Write ``law`` atomically to ``path`` (also ``law.save(path)``), with the checksum
    manifest of :mod:`prioctl.io.integrity` over everything the file holds.  Built in
    memory and written whole (:func:`prioctl.io.atomic.atomic_h5`): a full disk is one
    :class:`~prioctl.io.atomic.DiskFullError`."""
    import h5py

    import prioctl
    from prioctl.io.atomic import atomic_h5
    from prioctl.laws.settings import RULES, SCALINGS

    str_dt = h5py.string_dtype()
    meta = law.meta
    for key, valid in (("scaling", SCALINGS), ("rule", RULES)):
        if key in meta and meta[key] not in valid:
            from prioctl.errors import UnknownNameError

            raise UnknownNameError(key, meta[key], valid, where="the law's meta")
    final = Path(path)
    blend = law.blend
    with atomic_h5(final, track_order=True, libver=integrity.WRITE_LIBVER) as f:
        f.attrs["prioctl_format"] = FORMAT if blend is None else SOFT_FORMAT
        f.attrs["prioctl_version"] = prioctl.__version__
        f.attrs["created_utc"] = str(meta.get("created_utc", ""))
        f.attrs["robot_sha256"] = law.robot_sha256
        f.attrs["demos_sha256"] = str(meta.get("demos_sha256", ""))
        f.attrs["preset_name"] = str(meta.get("preset_name", ""))
        r = f.create_group("robot")
        for key in ("mjcf", "scene", "preset"):
            r.create_dataset(key, data=str(meta.get(f"robot_{key}", "")), dtype=str_dt)
        r.attrs["mjcf_name"] = str(meta.get("mjcf_name", "robot.xml"))
        g = f.create_group("law")
        g.attrs.create("order", data=list(law.order), dtype=str_dt)
        g.attrs.create("primitives", data=list(law.primitives), dtype=str_dt)
        g.attrs["primitive_dims"] = np.asarray(list(law.primitives.values()), dtype=np.int64)
        for key in ("model", "kernel", "regularizer", "metric", "alpha_mode", "lam_rule"):
            g.attrs[key] = str(meta.get(key, ""))
        g.attrs["scaling"] = str(meta.get("scaling", "shared"))
        g.attrs["rule"] = str(meta.get("rule", "task"))
        g.attrs["folds"] = np.int64(meta.get("folds", 5))
        g.attrs["single"] = np.bool_(meta.get("single", False))
        g.attrs["lam"] = np.float64(meta.get("lam", np.nan))
        g.attrs["alpha"] = np.float64(meta.get("alpha", np.nan))
        if law.command_range is not None:  # what check_output() trusts the law with
            g.attrs["command_min"] = law.command_range[0]
            g.attrs["command_max"] = law.command_range[1]
        # what the law was fitted with (prioctl.environment); a loaded law keeps its own
        # a law loaded from a file without them (environment None) stays without them
        env = meta["environment"] if "environment" in meta else environment()
        for key in ENV_KEYS if env else ():
            g.attrs[f"env_{key}"] = str(env.get(key, "unknown"))
        g.attrs["feature_layout"] = (
            "phi = [xdd of the level's inputs..., qd, q, 1]; linear level: "
            "du = ((phi - scaler_mean) / scaler_scale) @ theta; kernel level: "
            "z = ((phi - scaler_mean) / scaler_scale) [@ scaler_whitening when present], "
            "du = k(z, support) @ dual_coef"
        )
        n = f.create_group("nullspace")
        n.attrs["q0"] = law.q0
        n.attrs["kp"] = law.kp
        n.attrs["kd"] = law.kd
        lv = f.create_group("levels", track_order=True)
        for k, level in enumerate(law.levels):
            lg = lv.create_group(f"{k}_{level.name}")
            lg.attrs["name"] = level.name
            lg.attrs["priority"] = np.int64(k)
            if blend is not None:
                lg.attrs["component"] = np.int64(blend.component[k])
            lg.attrs.create("inputs", data=list(level.inputs), dtype=str_dt)
            lg.attrs["input_dims"] = np.asarray(level.input_dims, dtype=np.int64)
            lg.attrs["kernel"] = level.kernel if level.is_kernel else "none"
            lg.attrs["bandwidth"] = np.float64(level.bandwidth)
            for key, val in level.info.items():
                lg.attrs[f"info_{key}"] = _attr_value(val)
            lg.create_dataset("scaler_mean", data=level.mean)
            lg.create_dataset("scaler_scale", data=level.scale)
            if level.whitening is not None:
                lg.create_dataset("scaler_whitening", data=level.whitening)
            if level.theta is not None:
                lg.create_dataset("theta", data=level.theta)
            else:
                lg.create_dataset("support", data=level.support)
                lg.create_dataset("dual_coef", data=level.dual_coef)
                if level.nystroem is not None:
                    ny = lg.create_group("nystroem")
                    ny.attrs["method"] = (
                        "weighted ridge on the Nystroem features k(z, support) @ projection; "
                        "dual_coef = projection @ weights"
                    )
                    ny.create_dataset("projection", data=level.nystroem.projection)
                    ny.create_dataset("weights", data=level.nystroem.weights)
                    ny.create_dataset("landmark_index", data=level.nystroem.landmark_index)
        if blend is not None:
            _write_blend(f.create_group("soft"), blend)
        diag = meta.get("diagnostics")
        if diag is not None:
            _write_diagnostics(f.create_group("diagnostics"), diag, int(meta.get("folds", 5)))
        sel = meta.get("selection")
        if sel:
            s = f.create_group("selection")
            for key, val in sel.items():
                if isinstance(val, str):
                    s.attrs[key] = val
                else:
                    s.create_dataset(key, data=np.asarray(val, dtype=np.float64))
        integrity.write_manifest(f)  # last: over whatever the file holds
    return final


register_writer(save_law)  # law.save(path); the law module never imports this one


TUNED_KEYS = {
    "level": str,
    "episodes": int,
    "episode_seed": int,
    "cap": int,
    "trials": int,
    "sampler": str,
    "seed": int,
    "objective": str,
    "best_trial": int,
}
"""What a soft law's weights were tuned on (``/soft@tuned_*``), with their types."""


def _write_blend(g: Any, blend: Any) -> None:
    import h5py

    g.attrs.create("orders", data=[",".join(o) for o in blend.orders], dtype=h5py.string_dtype())
    g.create_dataset("weights", data=np.asarray(blend.weights, dtype=np.float64))
    for key, kind in TUNED_KEYS.items():
        if blend.tuned.get(key) is not None:
            val = blend.tuned[key]
            g.attrs[f"tuned_{key}"] = np.int64(val) if kind is int else str(val)
    for key in ("trial_weights", "trial_mean_hits"):
        if blend.tuned.get(key) is not None:
            g.create_dataset(key, data=np.asarray(blend.tuned[key], dtype=np.float64))


def _read_blend(f: Any, p: Path, data: Any) -> Any:
    """The :class:`~prioctl.laws.law.Blend` of a ``law/3`` file, its weights checked."""
    from prioctl.laws.law import Blend, BlendWeightsError, check_weights

    if "soft" not in f:
        raise LawFileError(f"{p}: a law/3 file needs the group /soft; the file is damaged")
    g = f["soft"]
    try:
        weights = check_weights(data(g, "weights"), f"{p}:/soft/weights")
    except BlendWeightsError as exc:
        raise LawFileError(str(exc)) from None
    orders = tuple(tuple(str(o).split(",")) for o in g.attrs["orders"])
    if len(orders) != weights.shape[0]:
        raise LawFileError(
            f"{p}:/soft: {len(orders)} orders (@orders) for {weights.shape[0]} weights; "
            "the file is damaged: retune the law"
        )
    component = []
    for key in f["levels"]:
        lg = f["levels"][key]
        c = int(lg.attrs.get("component", -1))
        if not 0 <= c < len(orders):
            raise LawFileError(
                f"{p}:/levels/{key}@component: {c} is not one of the {len(orders)} blended "
                f"orders (0…{len(orders) - 1}); the file is damaged: retune the law"
            )
        component.append((int(lg.attrs["priority"]), c))
    tuned: dict[str, Any] = {}
    for key, kind in TUNED_KEYS.items():
        if f"tuned_{key}" in g.attrs:
            tuned[key] = kind(_plain(g.attrs[f"tuned_{key}"]))
    for key in ("trial_weights", "trial_mean_hits"):
        if key in g:
            tuned[key] = data(g, key)
    return Blend(orders, weights, tuple(c for _, c in sorted(component)), tuned)


def _write_diagnostics(g: Any, diag: Any, folds: int) -> None:
    import h5py

    g.attrs.create("primitives", data=list(diag.primitives), dtype=h5py.string_dtype())
    g.attrs["folds"] = np.int64(folds)
    g.attrs["task_error_mean"] = np.float64(diag.mean)
    g.attrs["task_error_priority_weighted"] = np.float64(diag.priority_weighted)
    g.attrs["joint_error_mean"] = np.float64(diag.joint_mean)
    g.create_dataset("task_error", data=np.asarray(diag.relative, dtype=np.float64))
    g.create_dataset("task_error_absolute", data=np.asarray(diag.absolute, dtype=np.float64))
    g.create_dataset("xdd_rms", data=np.asarray(diag.xdd_rms, dtype=np.float64))
    g.create_dataset("joint_error", data=np.asarray(diag.joint, dtype=np.float64))
    g.create_dataset("samples", data=np.asarray(diag.samples, dtype=np.int64))


def _read_diagnostics(g: Any, data: Any) -> Any:
    from prioctl.laws.diagnostics import TaskSpaceErrors

    return TaskSpaceErrors(
        primitives=tuple(str(_plain(x)) for x in g.attrs["primitives"]),
        relative=data(g, "task_error"),
        absolute=data(g, "task_error_absolute"),
        xdd_rms=data(g, "xdd_rms"),
        joint=data(g, "joint_error"),
        samples=data(g, "samples"),
    )


ADVICE = "refit or restore it"
"""The end of a message about a damaged law file."""


def load_law(
    path: str | os.PathLike[str] | bytes,
    *,
    robot_sha256: str | None = None,
    allow_robot_mismatch: bool = False,
    validate: bool = True,
    kernel_dtype: Any = None,
    source: str | None = None,
    isolate: bool = True,
) -> PrioritizedLaw:
    """Load a law file, checking every checksum of it (:mod:`prioctl.io.integrity`).

    In order: the format; the checksum manifest and every member's declared size (a
    member the file cannot hold is refused before anything is read); the layout
    (``validate``); the levels' structure and the Nyström consistency; then every
    checksum.  The first problem is the message (an earlier check's message also names
    the first member whose checksum differs).  A file without checksums (written before
    prioctl had them) loads with an :class:`~prioctl.io.integrity.UnverifiedFileWarning`.

    Args:
        path: a ``law/2`` (or ``law/1``) file, a soft-priority ``law/3`` file, or the
            bytes of one
            (:func:`read_law_bytes`; what a worker on another machine receives).
        robot_sha256: when given, the law must have been fitted for this robot.
        allow_robot_mismatch: accept a law of another robot anyway.
        validate: check the file against its layout first.
        kernel_dtype: precision of the RBF part of ``control()``.  None (default): float32
            for exact kernel levels (half the memory read per call, rounding error growing
            with the dual coefficients, ~1e-6 relative for well-regularized laws) and
            float64 for Nyström levels (whose coefficients cancel: float32 was off by 4e-2
            of the offsets); a dtype given applies to every level.  ``control_batch`` is
            always float64.
        source: the name of the file the bytes came from, for messages (with bytes).
        isolate: read the file once in a forked child first (where forking is safe: Linux,
            no other Python threads), so that a crash or hang of the HDF5 library on corrupt
            bytes is a :class:`LawFileError` instead of the end of this process.  It costs
            about 40 ms per load (measured in :mod:`prioctl.io.integrity`);
            ``isolate=False`` skips it.

    Raises:
        LawFileError: a file that is missing, not HDF5, of another format or a newer version,
            that fails validation, or that is damaged (a checksum, a declared size).
        RobotMismatchError: ``robot_sha256`` differs and no override.
    """
    data = path if isinstance(path, bytes) else None
    p = Path(source or "<law bytes>") if isinstance(path, bytes) else Path(path)

    def open_file() -> Any:
        return _open(p) if data is None else _open_bytes(data, p)

    if isolate:
        integrity.crash_test_file(
            open_file,
            data,
            where=p,
            error=LawFileError,
            advice=ADVICE,
            path=None if data is not None else p,
        )
    law = _read_law(open_file(), p, validate, kernel_dtype, data)
    if robot_sha256 is not None:
        law.check_robot(robot_sha256, allow_mismatch=allow_robot_mismatch)
    return law


def _read_law(
    f: Any, p: Path, validate: bool, kernel_dtype: Any, file_bytes: bytes | None = None
) -> PrioritizedLaw:
    """The law in an open file (closed on return), every check of :func:`load_law` done."""
    with f:
        try:
            fmt = _plain(f.attrs.get("prioctl_format"))
        except (KeyError, ValueError, TypeError, OSError, RuntimeError) as exc:
            msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise LawFileError(f"Cannot read law {p} (corrupted?): {msg}") from None
        if fmt not in READS:
            if isinstance(fmt, str) and fmt.startswith("law/"):
                raise LawFileError(
                    f"{p}: format {fmt!r} is newer than this prioctl, which reads "
                    f"{', '.join(repr(x) for x in READS)}; upgrade prioctl"
                )
            raise LawFileError(f"{p}: not a law file (prioctl_format {fmt!r})")
        try:
            checker = integrity.Checker(f, data=file_bytes)
            problems = checker.problems()
        except integrity._BadFileError as exc:
            integrity.raise_as(exc.problem, LawFileError, p, ADVICE)
        if checker.manifest is None:
            integrity.warn_unverified(p, "law", stacklevel=4)
        for problem in problems:  # sizes, unreadable members: nothing more is read
            if problem.message not in integrity.CHECKSUM_MESSAGES:
                integrity.raise_as(problem, LawFileError, p, ADVICE)

        def data(grp: Any, name: str) -> Any:
            """A dataset's value as read and checked above (never read twice)."""
            return checker.dataset(grp[name], f"{grp.name}/{name}")

        try:
            law = _parse(f, p, fmt, validate, kernel_dtype, data)
        except PrioctlError as exc:
            if not problems:
                raise
            first = problems[0]
            raise LawFileError(f"{exc}; and {first.path}: {first.message}") from None
        if problems:
            integrity.raise_as(problems[0], LawFileError, p, ADVICE)
    return law


def _parse(
    f: Any, p: Path, fmt: str, validate: bool, kernel_dtype: Any, data: Any
) -> PrioritizedLaw:
    """Build the law from an open file whose members' declared sizes were checked;
    ``data(group, name)`` is a dataset's value as the checks read it."""
    if validate:
        from prioctl.io.layout import InvalidFileError, load_layout, require_valid

        try:
            require_valid(f, load_layout(fmt), where=str(p), isolate=False)
        except InvalidFileError as exc:
            raise LawFileError(str(exc)) from None
    try:
        g = f["law"]
        order = [str(x) for x in g.attrs["order"]]
        names = [str(x) for x in g.attrs["primitives"]]
        dims = [int(x) for x in g.attrs["primitive_dims"]]
        ranked = []
        for key in f["levels"]:
            lg = f["levels"][key]
            kernel = str(lg.attrs["kernel"])
            info = {k[5:]: _plain(v) for k, v in lg.attrs.items() if k.startswith("info_")}
            if "theta" not in lg and not ("support" in lg and "dual_coef" in lg):
                raise LawFileError(
                    f"{p}:/levels/{key}: a level needs theta (linear) or support and "
                    "dual_coef (kernel); the file is damaged: refit the law"
                )
            nystroem = _read_nystroem(lg, p, key, data) if "nystroem" in lg else None
            ranked.append(
                (
                    int(lg.attrs["priority"]),
                    Level(
                        name=str(lg.attrs["name"]),
                        inputs=tuple(str(x) for x in lg.attrs["inputs"]),
                        input_dims=tuple(int(x) for x in lg.attrs["input_dims"]),
                        mean=data(lg, "scaler_mean"),
                        scale=data(lg, "scaler_scale"),
                        theta=data(lg, "theta") if "theta" in lg else None,
                        support=data(lg, "support") if "support" in lg else None,
                        dual_coef=data(lg, "dual_coef") if "dual_coef" in lg else None,
                        kernel=kernel if kernel != "none" else "linear",
                        bandwidth=float(lg.attrs["bandwidth"]),
                        info=info,
                        whitening=(
                            data(lg, "scaler_whitening") if "scaler_whitening" in lg else None
                        ),
                        nystroem=nystroem,
                    ),
                )
            )
        levels = [lv for _, lv in sorted(ranked, key=lambda pair: pair[0])]
        nul = f["nullspace"]
        meta: dict[str, Any] = {k: _plain(v) for k, v in g.attrs.items()}
        meta["format"] = fmt
        env = {k[4:]: str(meta.pop(k)) for k in list(meta) if k.startswith("env_")}
        pos = {k: i for i, k in enumerate(ENV_KEYS)}
        env = dict(sorted(env.items(), key=lambda kv: (pos.get(kv[0], len(pos)), kv[0])))
        meta["environment"] = env or None  # None: a file from before the environment
        if fmt == "law/1":  # prioctl 0.1: per-level scaling, the joint-space rule
            meta["scaling"] = "per-level"
            meta["rule"] = "joint"
        meta["diagnostics"] = (
            _read_diagnostics(f["diagnostics"], data) if "diagnostics" in f else None
        )
        for key in ("created_utc", "demos_sha256", "preset_name"):
            meta[key] = _plain(f.attrs.get(key, ""))
        for key in ("mjcf", "scene", "preset"):
            val = data(f["robot"], key)
            meta[f"robot_{key}"] = val.decode() if isinstance(val, bytes) else str(val)
        meta["mjcf_name"] = _plain(f["robot"].attrs.get("mjcf_name", "robot.xml"))
        if "selection" in f:
            s = f["selection"]
            meta["selection"] = {k: data(s, k) for k in s} | {
                k: _plain(v) for k, v in s.attrs.items()
            }
        command_range = (
            np.stack([g.attrs["command_min"], g.attrs["command_max"]])
            if "command_min" in g.attrs and "command_max" in g.attrs
            else None
        )
        blend = _read_blend(f, p, data) if fmt == SOFT_FORMAT else None
        law = PrioritizedLaw(
            order=order,
            primitives=dict(zip(names, dims, strict=True)),
            levels=levels,
            q0=nul.attrs["q0"],
            kp=nul.attrs["kp"],
            kd=nul.attrs["kd"],
            robot_sha256=str(f.attrs["robot_sha256"]),
            meta=meta,
            kernel_dtype=kernel_dtype,
            command_range=command_range,
            blend=blend,
        )
    except BlendWeightsError as exc:  # a blend that disagrees with the levels
        raise LawFileError(f"{p}:/soft: {exc}; the file is damaged: retune the law") from None
    except PrioctlError:
        raise
    except (KeyError, ValueError, TypeError, OSError, RuntimeError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise LawFileError(f"Cannot read law {p}: {msg}") from None
    return law


NYSTROEM_RTOL = 1e-9
"""Relative tolerance of ``dual_coef = projection @ weights`` in a Nyström level."""


def _read_nystroem(lg: Any, p: Path, key: str, data: Any) -> NystroemMap:
    """A Nyström level's map, checked against the level's dual coefficients (the law runs
    on ``dual_coef``; a file whose parts disagree with it is refused)."""
    g = lg["nystroem"]
    where = f"{p}:/levels/{key}/nystroem"
    nm = NystroemMap(
        projection=np.asarray(data(g, "projection"), dtype=np.float64),
        weights=np.asarray(data(g, "weights"), dtype=np.float64),
        landmark_index=np.asarray(data(g, "landmark_index"), dtype=np.int64),
    )
    dual = data(lg, "dual_coef") if "dual_coef" in lg else None
    P, w = nm.projection, nm.weights
    if dual is None or P.ndim != 2 or w.ndim != 2 or P.shape[1] != w.shape[0]:
        raise LawFileError(
            f"{where}: projection {P.shape} and weights {w.shape} do not compose to "
            f"dual_coef {None if dual is None else dual.shape}"
        )
    beta = P @ w
    if beta.shape != dual.shape:
        raise LawFileError(
            f"{where}: projection @ weights has shape {beta.shape}, dual_coef {dual.shape}"
        )
    err = float(np.max(np.abs(beta - dual), initial=0.0))
    ref = float(np.max(np.abs(dual), initial=0.0))
    if not err <= NYSTROEM_RTOL * max(ref, 1e-300):
        raise LawFileError(
            f"{where}: dual_coef differs from projection @ weights by {err:.3g} "
            f"(relative {err / max(ref, 1e-300):.3g} > {NYSTROEM_RTOL:g}); the file is "
            "corrupted or was edited: refit the law"
        )
    return nm


def _plain(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode("utf-8")
    if isinstance(v, np.generic):
        return v.item()
    return v


def _open(p: Path) -> Any:
    from prioctl.io.h5open import open_readonly

    return open_readonly(p, LawFileError)


def read_law_bytes(path: str | os.PathLike[str]) -> bytes:
    """The bytes of a law file (for :func:`load_law`), with its one-line errors."""
    p = Path(path)
    if not p.exists():
        raise LawFileError(f"{p} does not exist")
    from prioctl.io.h5open import read_regular_file

    return read_regular_file(p, LawFileError)


_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"  # at 0, 512, 1024, 2048, ... (after a user block)


def _open_bytes(data: bytes, p: Path) -> Any:
    """``h5py.File`` over the bytes of a file named ``p`` (in messages), read-only."""
    import io

    import h5py

    offsets = [0, *(512 << k for k in range(max(len(data).bit_length() - 9, 0)))]
    if not any(data[o : o + 8] == _HDF5_SIGNATURE for o in offsets):
        raise LawFileError(f"{p} is not an HDF5 file")
    try:
        return h5py.File(io.BytesIO(data), "r")
    except Exception as exc:  # truncated or corrupted: h5py raises OSError and others
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise LawFileError(f"Cannot open {p} (truncated or corrupted?): {msg}") from None
