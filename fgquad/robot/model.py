"""Leg kinematics of any URDF robot via pinocchio, in the base frame.

The model is built fixed-base with the URDF root (the base link) as pinocchio's
universe, so every placement and Jacobian pinocchio returns in ``WORLD`` /
``LOCAL_WORLD_ALIGNED`` is already in the base frame. Joints and feet are mapped by
name: pinocchio orders joints depth-first through the tree, not as the URDF or a log
lists them.
"""

from __future__ import annotations

import logging
import site
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fgquad.config import RobotConfig
from fgquad.errors import RobotError
from fgquad.geometry import rpy_matrix

log = logging.getLogger(__name__)

# example-robot-data names -> URDF path inside the package's robots/ folder
EXAMPLE_ROBOTS: dict[str, str] = {
    "go1": "go1_description/urdf/go1.urdf",
    "go2": "go2_description/urdf/go2.urdf",
    "a1": "a1_description/urdf/a1.urdf",
    "anymal_c": "anymal_c_simple_description/urdf/anymal.urdf",
    "anymal_b": "anymal_b_simple_description/urdf/anymal.urdf",
    "solo12": "solo_description/robots/solo12.urdf",
    "hyq": "hyq_description/robots/hyq_no_sensors.urdf",
}


def _example_robot_data_dir() -> Path | None:
    roots = [Path(p) for p in site.getsitepackages()] + [Path(sys.prefix) / "lib"]
    user = site.getusersitepackages()
    if user:
        roots.append(Path(user))
    for root in roots:
        cand = root / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
        if cand.is_dir():
            return cand
    try:  # older example-robot-data wheels ship a Python module
        import example_robot_data  # type: ignore[import-not-found]

        cand = Path(example_robot_data.getModelPath("go1_description/urdf/go1.urdf")) / "robots"
        if cand.is_dir():
            return cand
    except Exception:  # noqa: BLE001 - any failure just means "not found here"
        pass
    return None


def resolve_urdf(urdf: str) -> tuple[Path, list[str]]:
    """Resolve an example-robot-data name or a path to (URDF path, package dirs).

    Raises:
        RobotError: unknown name or missing file.
    """
    if urdf in EXAMPLE_ROBOTS:
        robots = _example_robot_data_dir()
        if robots is None:
            raise RobotError("example-robot-data is not installed; cannot resolve robot '" + urdf + "'")
        path = robots / EXAMPLE_ROBOTS[urdf]
        # package://example-robot-data/robots/... resolves against share/
        return path, [str(robots.parent.parent)]
    path = Path(urdf)
    if path.suffix != ".urdf" and not path.exists():
        known = ", ".join(sorted(EXAMPLE_ROBOTS))
        raise RobotError(f"unknown robot '{urdf}' (example-robot-data names: {known}; or give a .urdf path)")
    if not path.is_file():
        raise RobotError(f"URDF not found: {urdf}")
    return path, [str(path.parent), str(path.parent.parent)]


IK_TOLERANCE_M = 1e-3  # the largest foot position error inverse_kinematics accepts [m]


class ReachError(RobotError):
    """Inverse kinematics that leaves a foot off its target.

    Attributes:
        limits: (foot, joint, "lower" | "upper", limit [rad]) of every joint of the feet
            off target that sits at a limit.
    """

    def __init__(self, message: str, limits: list[tuple[str, str, str, float]]) -> None:
        super().__init__(message)
        self.limits = limits


@dataclass(frozen=True)
class FootInfo:
    name: str
    frame: str
    frame_id: int
    joint_names: tuple[str, ...]  # URDF names of the joints between base and foot, root first
    v_indices: np.ndarray  # their columns in the Jacobian
    radius_m: float  # collision-sphere radius of the foot link (0 if none)


@dataclass(frozen=True)
class FootChains:
    """Every foot's joint chain (root first) as arrays, for kinematics outside pinocchio.

    With n joints per leg and F feet, joint k of foot f moves its frame by
    ``joint_R[f, k], joint_t[f, k]`` (the placement in its parent joint's frame) and then by
    a rotation of ``q[q_index[f, k]]`` about ``axis[f, k]`` (``axis_kind``: 0, 1, 2 for the
    x, y, z axis, 3 for another unit axis); the foot frame sits at ``frame_R[f], frame_t[f]``
    in the last joint's frame.
    """

    q_index: np.ndarray  # (F, n) int
    joint_R: np.ndarray  # (F, n, 3, 3)
    joint_t: np.ndarray  # (F, n, 3)
    axis_kind: np.ndarray  # (F, n) int
    axis: np.ndarray  # (F, n, 3)
    frame_R: np.ndarray  # (F, 3, 3)
    frame_t: np.ndarray  # (F, 3)


class RobotModel:
    """Foot kinematics in the base frame for any legged URDF.

    Args:
        urdf_path: path to the URDF.
        package_dirs: folders against which ``package://`` mesh URIs resolve.
        base_frame: name of the base link (the URDF root or a link fixed to it).
        feet: (name, frame) per foot; ``name`` is what the log and config call it.
        joint_map: log joint name -> URDF joint name where they differ.
        base_p_imu, base_R_imu: IMU mount; if None, taken from ``imu_frame``.
        imu_frame: URDF frame of the IMU (used when no explicit mount is given).
        base_T_lidar: LiDAR mount (4x4); if None, taken from ``lidar_frame``, else the identity.
        lidar_frame: URDF frame of the LiDAR (used when no explicit mount is given).
        base_T_camera: camera (optical frame) mount (4x4); if None, taken from ``camera_frame``, else the identity.
        camera_frame: URDF frame of the camera's optical frame (used when no explicit mount is given).
    """

    def __init__(
        self,
        urdf_path: str | Path,
        package_dirs: list[str],
        base_frame: str,
        feet: list[tuple[str, str]],
        joint_map: dict[str, str] | None = None,
        base_p_imu: np.ndarray | None = None,
        base_R_imu: np.ndarray | None = None,
        imu_frame: str | None = None,
        base_T_lidar: np.ndarray | None = None,
        lidar_frame: str | None = None,
        base_T_camera: np.ndarray | None = None,
        camera_frame: str | None = None,
    ) -> None:
        import pinocchio as pin

        self._pin = pin
        try:
            self.model = pin.buildModelFromUrdf(str(urdf_path))
        except Exception as exc:  # noqa: BLE001 - pinocchio raises bare ValueError/RuntimeError
            raise RobotError(f"cannot load URDF {urdf_path}: {exc}") from None
        self.data = self.model.createData()
        self.urdf_path = Path(urdf_path)
        self.package_dirs = package_dirs
        self.joint_map = dict(joint_map or {})
        for joint in self.model.joints[1:]:
            if joint.nq != 1 or joint.nv != 1:
                raise RobotError(f"{urdf_path}: only 1-DoF joints are supported")
        self.joint_names: tuple[str, ...] = tuple(self.model.names[1:])  # URDF names, pinocchio order
        self._q_index = {n: self.model.joints[self.model.getJointId(n)].idx_q for n in self.joint_names}
        unknown = sorted(set(self.joint_map.values()) - set(self.joint_names))
        if unknown:
            raise RobotError(f"joint_map names joint '{unknown[0]}', which {self.urdf_path.name} does not have")
        self.base_frame = base_frame
        self._base_id = self._frame_id(base_frame)
        pin.framesForwardKinematics(self.model, self.data, pin.neutral(self.model))
        base_pose = self.data.oMf[self._base_id]
        if not np.allclose(base_pose.homogeneous, np.eye(4), atol=1e-9):
            raise RobotError(f"base frame '{base_frame}' must be the URDF root or fixed at it")
        self.feet: list[FootInfo] = [self._foot_info(name, frame) for name, frame in feet]
        self.foot_names: tuple[str, ...] = tuple(f.name for f in self.feet)
        if base_p_imu is not None or base_R_imu is not None:
            self.base_p_imu = np.asarray(base_p_imu if base_p_imu is not None else np.zeros(3), float)
            self.base_R_imu = np.asarray(base_R_imu if base_R_imu is not None else np.eye(3), float)
        elif imu_frame is not None:
            pose = self.data.oMf[self._frame_id(imu_frame)]
            self.base_p_imu, self.base_R_imu = pose.translation.copy(), pose.rotation.copy()
        else:
            self.base_p_imu, self.base_R_imu = np.zeros(3), np.eye(3)
        self.base_T_lidar = self._mount(base_T_lidar, lidar_frame)
        self.base_T_camera = self._mount(base_T_camera, camera_frame)
        self._name_cache: dict[tuple[str, ...], np.ndarray] = {}
        self._names_in_order: set[tuple[str, ...]] = set()
        self.q_neutral = pin.neutral(self.model)

    # ------------------------------------------------------------------ construction helpers

    def _mount(self, base_T_sensor: np.ndarray | None, frame: str | None) -> np.ndarray:
        """A sensor's 4x4 base_T_sensor: the explicit pose, else the URDF frame's (at the neutral pose), else identity."""
        if base_T_sensor is not None:
            return np.asarray(base_T_sensor, float).copy()
        if frame is not None:
            return np.asarray(self.data.oMf[self._frame_id(frame)].homogeneous, float).copy()
        return np.eye(4)

    def _frame_id(self, frame: str) -> int:
        if not self.model.existFrame(frame):
            raise RobotError(f"frame '{frame}' not in URDF {self.urdf_path.name}")
        return self.model.getFrameId(frame)

    def _foot_info(self, name: str, frame: str) -> FootInfo:
        fid = self._frame_id(frame)
        chain = []
        jid = self.model.frames[fid].parentJoint
        while jid > 0:
            chain.append(jid)
            jid = self.model.parents[jid]
        chain.reverse()
        names = tuple(self.model.names[j] for j in chain)
        v_idx = np.array([self.model.joints[j].idx_v for j in chain], dtype=int)
        return FootInfo(name, frame, fid, names, v_idx, _foot_sphere_radius(self.urdf_path, frame))

    # ------------------------------------------------------------------ joint mapping

    @property
    def nq(self) -> int:
        return self.model.nq

    def q_from_named(self, names: tuple[str, ...] | list[str], positions: np.ndarray) -> np.ndarray:
        """Pinocchio configuration from joint positions given by (log) name.

        Raises:
            RobotError: a required joint is missing or a name is unknown.
        """
        names = tuple(names)
        take = self._name_cache.get(names)
        if take is None:
            src, dst = [], []
            for i, n in enumerate(names):
                urdf_name = self.joint_map.get(n, n)
                if urdf_name not in self._q_index:
                    raise RobotError(f"joint '{n}' is not a joint of {self.urdf_path.name}")
                src.append(i)
                dst.append(self._q_index[urdf_name])
            missing = set(self.joint_names) - {self.joint_map.get(n, n) for n in names}
            if missing:
                raise RobotError(f"joint state lacks joints: {', '.join(sorted(missing))}")
            take = np.empty(self.model.nq, dtype=int)  # q[dst] = positions[src] as one gather: q = positions[take]
            take[dst] = src
            self._name_cache[names] = take
            if take.tolist() == list(range(len(names))):
                self._names_in_order.add(names)
        if names in self._names_in_order and len(positions) == len(names):  # the log lists the joints in pinocchio's order
            return np.array(positions, dtype=float)
        return np.asarray(positions, dtype=float)[take]

    def named_from_q(self, q: np.ndarray) -> dict[str, float]:
        """URDF joint name -> position, the inverse of :meth:`q_from_named` without the map."""
        return {n: float(q[i]) for n, i in self._q_index.items()}

    # ------------------------------------------------------------------ kinematics

    def base_p_feet(self, q: np.ndarray) -> np.ndarray:
        """Foot positions in the base frame [m], shape (n_feet, 3), in ``foot_names`` order."""
        pin = self._pin
        pin.forwardKinematics(self.model, self.data, q)
        out = np.empty((len(self.feet), 3))
        for i, foot in enumerate(self.feet):
            out[i] = pin.updateFramePlacement(self.model, self.data, foot.frame_id).translation
        return out

    def base_R_feet(self, q: np.ndarray) -> list[np.ndarray]:
        """Foot frame orientations in the base frame, in ``foot_names`` order."""
        pin = self._pin
        pin.forwardKinematics(self.model, self.data, q)
        return [pin.updateFramePlacement(self.model, self.data, foot.frame_id).rotation.copy() for foot in self.feet]

    def foot_jacobians(self, q: np.ndarray) -> np.ndarray:
        """d(base_p_foot)/dq, shape (n_feet, 3, nv), columns in pinocchio velocity order."""
        pin = self._pin
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        out = np.empty((len(self.feet), 3, self.model.nv))
        for i, foot in enumerate(self.feet):
            J = pin.getFrameJacobian(self.model, self.data, foot.frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            out[i] = J[:3]
        return out

    def foot_kinematics(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Both :meth:`base_p_feet` and :meth:`foot_jacobians` from one kinematics pass."""
        pin = self._pin
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        pos = np.empty((len(self.feet), 3))
        jac = np.empty((len(self.feet), 3, self.model.nv))
        for i, foot in enumerate(self.feet):
            pos[i] = self.data.oMf[foot.frame_id].translation
            jac[i] = pin.getFrameJacobian(self.model, self.data, foot.frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
        return pos, jac

    def foot_chains(self) -> FootChains | None:
        """The feet's joint chains as arrays (:class:`FootChains`), or None if some joint is not a
        revolute one pinocchio models as RX, RY, RZ or RevoluteUnaligned, or the legs differ in length."""
        kinds = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2, "JointModelRevoluteUnaligned": 3}
        unit = np.eye(3)
        q_index, joint_R, joint_t, axis_kind, axis = [], [], [], [], []
        for foot in self.feet:
            chain = [self.model.getJointId(name) for name in foot.joint_names]
            kind = [kinds.get(self.model.joints[j].shortname()) for j in chain]
            if None in kind:
                return None
            q_index.append([self.model.joints[j].idx_q for j in chain])
            joint_R.append([self.model.jointPlacements[j].rotation for j in chain])
            joint_t.append([self.model.jointPlacements[j].translation for j in chain])
            axis_kind.append(kind)
            axis.append([unit[k] if k < 3 else np.asarray(self.model.joints[j].extract().axis, float) for j, k in zip(chain, kind)])
        if len({len(c) for c in q_index}) != 1:
            return None
        frames = [self.model.frames[foot.frame_id].placement for foot in self.feet]
        return FootChains(
            np.array(q_index, dtype=np.int64), np.array(joint_R, float), np.array(joint_t, float), np.array(axis_kind, dtype=np.int64),
            np.array(axis, float), np.array([f.rotation for f in frames], float), np.array([f.translation for f in frames], float),
        )

    def inverse_kinematics(
        self, base_p_feet_target: np.ndarray, q0: np.ndarray | None = None, tol: float = 1e-10, max_iter: int = 50
    ) -> np.ndarray:
        """Joint positions that put every foot at its target (base frame), damped Gauss-Newton.

        Raises:
            ReachError: a foot ends more than ``IK_TOLERANCE_M`` off its target; the message
                names the foot, the joints at a limit and the leg's reach.
        """
        q = np.array(self.q_neutral if q0 is None else q0, dtype=float)
        lo, hi = self.model.lowerPositionLimit, self.model.upperPositionLimit
        for _ in range(max_iter):
            pos, jac = self.foot_kinematics(q)
            err = base_p_feet_target - pos
            if np.max(np.abs(err)) < tol:
                break
            for i, foot in enumerate(self.feet):
                J = jac[i][:, foot.v_indices]
                dq = J.T @ np.linalg.solve(J @ J.T + 1e-8 * np.eye(3), err[i])
                q[foot.v_indices] += dq
            q = np.clip(q, lo, hi) if np.all(np.isfinite(lo)) else q
        residual = np.max(np.abs(base_p_feet_target - self.base_p_feet(q)), axis=1)
        if np.max(residual) > IK_TOLERANCE_M:
            raise self._reach_error(base_p_feet_target, q, residual)
        return q

    def _reach_error(self, base_p_feet_target: np.ndarray, q: np.ndarray, residual: np.ndarray) -> ReachError:
        """What stopped the IK, per foot off its target (worst first): the joints at a limit,
        and how far the target is from the leg's first joint against the neutral (stretched) leg."""
        lo, hi = self.model.lowerPositionLimit, self.model.upperPositionLimit
        neutral = self.base_p_feet(self.q_neutral)  # also places every joint (self.data.oMi)
        causes, limits = [], []
        for i in np.argsort(-residual):
            if residual[i] <= IK_TOLERANCE_M:
                break
            foot = self.feet[i]
            at_limit = []
            for name in foot.joint_names:
                k = self.model.joints[self.model.getJointId(name)].idx_q
                for bound, side in ((lo[k], "lower"), (hi[k], "upper")):
                    if np.isfinite(bound) and abs(q[k] - bound) < 1e-9:
                        at_limit.append(f"{name} at its {bound:.3f} rad {side} limit")
                        limits.append((foot.name, name, side, float(bound)))
            hip = self.data.oMi[self.model.getJointId(foot.joint_names[0])].translation
            reach = (
                f"target {np.linalg.norm(base_p_feet_target[i] - hip):.3f} m from {foot.joint_names[0]}, "
                f"{np.linalg.norm(neutral[i] - hip):.3f} m at the neutral pose"
            )
            causes.append(
                f"{foot.name} off its target by {residual[i] * 1e3:.1f} mm > {IK_TOLERANCE_M * 1e3:g} mm: "
                f"{', '.join(at_limit) or 'no joint at a limit'}; {reach}"
            )
        return ReachError("inverse kinematics: " + "; ".join(causes), limits)

    def describe(self) -> dict[str, object]:
        return {
            "urdf": str(self.urdf_path),
            "joints": list(self.joint_names),
            "feet": {f.name: {"frame": f.frame, "joints": list(f.joint_names), "radius_m": f.radius_m} for f in self.feet},
            "base_p_imu": self.base_p_imu.tolist(),
        }


def _foot_sphere_radius(urdf_path: Path, link: str) -> float:
    """Largest collision-sphere radius of ``link`` in the URDF (0 if it has none)."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(urdf_path).getroot()
    except ET.ParseError:
        return 0.0
    radii = [
        float(s.get("radius", 0.0))
        for node in root.iter("link")
        if node.get("name") == link
        for col in node.iter("collision")
        for s in col.iter("sphere")
    ]
    return max(radii, default=0.0)


def _explicit_mount(base_p: list[float] | None, base_rpy: list[float] | None) -> np.ndarray | None:
    """(4, 4) base_T_sensor from a config's explicit position [m] and roll-pitch-yaw [rad] (a missing
    one is zero); None when neither is given (the URDF frame or the identity then)."""
    if base_p is None and base_rpy is None:
        return None
    base_T_sensor = np.eye(4)
    if base_p is not None:
        base_T_sensor[:3, 3] = base_p
    if base_rpy is not None:
        base_T_sensor[:3, :3] = rpy_matrix(np.asarray(base_rpy, float))
    return base_T_sensor


def load_robot(config: RobotConfig) -> RobotModel:
    """Build a :class:`RobotModel` from the robot section of the config."""
    path, package_dirs = resolve_urdf(config.urdf)
    mount = config.imu
    base_p_imu = np.asarray(mount.base_p_imu, float) if mount.base_p_imu is not None else None
    base_R_imu = rpy_matrix(np.asarray(mount.base_rpy_imu, float)) if mount.base_rpy_imu is not None else None
    base_T_lidar = _explicit_mount(config.lidar.base_p_lidar, config.lidar.base_rpy_lidar)
    base_T_camera = _explicit_mount(config.camera.base_p_camera, config.camera.base_rpy_camera)
    return RobotModel(
        path,
        package_dirs,
        base_frame=config.base_frame,
        feet=[(f.name, f.frame) for f in config.feet],
        joint_map=config.joint_map,
        base_p_imu=base_p_imu,
        base_R_imu=base_R_imu,
        imu_frame=mount.frame,
        base_T_lidar=base_T_lidar,
        lidar_frame=config.lidar.frame,
        base_T_camera=base_T_camera,
        camera_frame=config.camera.frame,
    )
