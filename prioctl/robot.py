"""The robot model on Pinocchio, loaded from the one MJCF file that MuJoCo simulates.

Everything the learning and the teacher need from the robot comes from here: forward
kinematics of the task site, its Jacobian and drift term J̇q̇, the joint-space inertia
M(q) (CRBA) and inverse dynamics (RNEA).  Pinocchio is imported lazily so that
``import prioctl`` stays light.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from prioctl.errors import ModelError, UnknownNameError

if TYPE_CHECKING:
    from numpy.typing import NDArray

    FloatArray = NDArray[np.float64]


def mjcf_sha256(text: str) -> str:
    """Hash of a robot description, as stored in every file (``robot_sha256``)."""
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _build_pinocchio(mjcf_text: str, where: str) -> Any:
    import pinocchio as pin

    # Pinocchio parses MJCF from a path only; write the text to a private temp file.
    fd, tmp = tempfile.mkstemp(suffix=".xml", prefix="prioctl-")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(mjcf_text)
        try:
            return pin.buildModelFromMJCF(tmp)
        except Exception as exc:  # Pinocchio raises bare RuntimeError/ValueError
            msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ModelError(f"Cannot load MJCF {where} with Pinocchio: {msg}") from None
    finally:
        os.unlink(tmp)


class SiteKinematics(NamedTuple):
    """Kinematic quantities of one site at one state (q, q̇), world-aligned.

    Attributes:
        pose: homogeneous transform of the site in the world frame, shape (4, 4)
            (rotation columns = site axes in world, translation in [m]).
        velocity: site twist [linear m/s; angular rad/s], shape (6,).
        jacobian: rows 0-2 linear, 3-5 angular (LOCAL_WORLD_ALIGNED), shape (6, nv).
        drift: J̇q̇, the site's classical acceleration at q̈ = 0 (linear [m/s²],
            angular [rad/s²]), shape (6,).
    """

    pose: FloatArray
    velocity: FloatArray
    jacobian: FloatArray
    drift: FloatArray

    @property
    def position(self) -> FloatArray:
        """Site origin in the world frame [m], shape (3,)."""
        return self.pose[:3, 3]

    @property
    def rotation(self) -> FloatArray:
        """Site orientation, shape (3, 3)."""
        return self.pose[:3, :3]

    @property
    def linear_velocity(self) -> FloatArray:
        return self.velocity[:3]

    @property
    def angular_velocity(self) -> FloatArray:
        return self.velocity[3:]


class Robot:
    """A serial robot from MJCF on Pinocchio, with one task site.

    Args:
        mjcf_text: the robot's MJCF document (the same text MuJoCo loads).
        site: name of the task site (an MJCF ``<site>``, a Pinocchio frame).
        source: where the text came from, used in error messages.
    """

    def __init__(self, mjcf_text: str, site: str, *, source: str = "<string>") -> None:
        import pinocchio as pin

        self._pin = pin
        self.mjcf_text = mjcf_text
        self.source = source
        self.sha256 = mjcf_sha256(mjcf_text)
        self.model = _build_pinocchio(mjcf_text, source)
        self.data = self.model.createData()
        if not self.model.existFrame(site):
            sites = [f.name for f in self.model.frames if f.type == pin.FrameType.OP_FRAME]
            raise UnknownNameError("site", site, sites, where=source)
        self.site = site
        self.frame_id = int(self.model.getFrameId(site))
        self.joint_names: tuple[str, ...] = tuple(self.model.names[1:])
        self.nq = int(self.model.nq)
        self.nv = int(self.model.nv)
        if self.nq != self.nv:
            raise ModelError(
                f"{source}: only revolute/prismatic joints are supported"
                f" (nq={self.nq}, nv={self.nv})"
            )
        self.lower = np.array(self.model.lowerPositionLimit, dtype=float)  # (nq,) [rad]
        self.upper = np.array(self.model.upperPositionLimit, dtype=float)  # (nq,) [rad]
        self._zero = np.zeros(self.nv)
        self._lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        self._site_views: tuple[FloatArray, ...] | None = None
        self._site_views_built = False

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], site: str) -> Robot:
        """Load the robot from an MJCF file."""
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise ModelError(f"Cannot read MJCF {p}: {exc.strerror}") from None
        return cls(text, site, source=str(p))

    # -- kinematics -----------------------------------------------------------------------
    def site_kinematics(self, q: FloatArray, qd: FloatArray) -> SiteKinematics:
        """Position, velocity, Jacobian and J̇q̇ of the task site at (q, q̇).

        This runs every control tick: one forward pass with q̈ = 0 gives placements,
        velocities and the bias accelerations from which J̇q̇ is read.
        """
        pin = self._pin
        m, d, f, lwa = self.model, self.data, self.frame_id, self._lwa
        pin.forwardKinematics(m, d, q, qd, self._zero)
        pin.computeJointJacobians(m, d)
        pose = pin.updateFramePlacement(m, d, f).homogeneous
        return SiteKinematics(
            pose=pose,
            velocity=pin.getFrameVelocity(m, d, f, lwa).vector,
            jacobian=pin.getFrameJacobian(m, d, f, lwa),
            drift=pin.getFrameClassicalAcceleration(m, d, f, lwa).vector,
        )

    def joint_kinematics(self, q: FloatArray, qd: FloatArray) -> None:
        """Pinocchio's forward pass at (q, q̇, q̈ = 0) and its joint Jacobians, into the data
        that :attr:`site_joint_views` look at (the first half of :meth:`site_kinematics`)."""
        pin = self._pin
        pin.forwardKinematics(self.model, self.data, q, qd, self._zero)
        pin.computeJointJacobians(self.model, self.data)

    @property
    def site_joint_views(self) -> tuple[FloatArray, ...] | None:
        """What the compiled kernel ``site_rows_from_joint`` reads after
        :meth:`joint_kinematics`: views of the Pinocchio data (the site's parent joint
        rotation (3, 3), translation (3,), velocity and acceleration (6,), the world joint
        Jacobians (6, nv)) and the site constants (its placement in the joint, rotation
        row-major (9,) and translation (3,), then the (nv,) mask of the columns that move it).

        None when the model has joints the kernel does not cover (mimic joints); the
        callers then use :meth:`site_kinematics`.
        """
        if not self._site_views_built:
            self._site_views = self._build_site_views()
            self._site_views_built = True
        return self._site_views

    def _build_site_views(self) -> tuple[FloatArray, ...] | None:
        m, d = self.model, self.data
        if int(getattr(m, "nvExtended", m.nv)) != m.nv:
            return None
        frame = m.frames[self.frame_id]
        joint = int(frame.parentJoint)
        support = np.zeros(self.nv)
        for j in list(m.supports[joint])[1:]:
            support[int(m.idx_vs[j]) : int(m.idx_vs[j]) + int(m.nvs[j])] = 1.0
        consts = np.concatenate(
            (
                np.asarray(frame.placement.rotation, dtype=float).ravel(),  # row-major
                np.asarray(frame.placement.translation, dtype=float),
                support,
            )
        )
        # views into self.data (Pinocchio writes these arrays in place)
        placement, velocity, acceleration = d.oMi[joint], d.v[joint], d.a[joint]
        views = (
            placement.rotation,
            placement.translation,
            velocity.vector,
            acceleration.vector,
            d.J,
        )
        probe = np.linspace(0.1, 0.7, self.nv)
        self.joint_kinematics(probe, probe)
        live = (
            np.array(d.oMi[joint].rotation),
            np.array(d.oMi[joint].translation),
            np.array(d.v[joint].vector),
            np.array(d.a[joint].vector),
            np.array(d.J),
        )
        if any(
            v.dtype != np.float64 or v.shape != w.shape or not np.array_equal(v, w)
            for v, w in zip(views, live, strict=True)
        ):
            return None  # this Pinocchio hands out copies, not views
        return (*views, consts)

    def site_pose(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Site position (3,) [m] and rotation (3, 3) at q."""
        pin = self._pin
        pin.forwardKinematics(self.model, self.data, q)
        pose: FloatArray = pin.updateFramePlacement(
            self.model, self.data, self.frame_id
        ).homogeneous
        return pose[:3, 3], pose[:3, :3]

    # -- dynamics -------------------------------------------------------------------------
    def mass_matrix(self, q: FloatArray) -> FloatArray:
        """Joint-space inertia M(q) (nv, nv), symmetric, by CRBA."""
        m: FloatArray = self._pin.crba(self.model, self.data, q)
        return np.triu(m) + np.triu(m, 1).T

    def inverse_dynamics(self, q: FloatArray, qd: FloatArray, qdd: FloatArray) -> FloatArray:
        """Torques τ = M(q) q̈ + C(q, q̇) q̇ + g(q) (nv,) [N m], by RNEA."""
        tau: FloatArray = self._pin.rnea(self.model, self.data, q, qd, qdd)
        return tau

    def forward_dynamics(self, q: FloatArray, qd: FloatArray, tau: FloatArray) -> FloatArray:
        """Accelerations q̈ = M(q)⁻¹ (τ − C(q, q̇) q̇ − g(q)) (nv,) [rad/s²], by ABA (the
        inverse of :meth:`inverse_dynamics`)."""
        qdd: FloatArray = self._pin.aba(self.model, self.data, q, qd, tau)
        return qdd

    def limit_margin(self, q: FloatArray) -> FloatArray:
        """Distance of each joint to its nearer limit (nq,) [rad]; negative outside."""
        margin: FloatArray = np.minimum(q - self.lower, self.upper - q)
        return margin
