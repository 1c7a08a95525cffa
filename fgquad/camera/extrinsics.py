"""Camera-to-base extrinsic ``base_T_camera``: from a laser tracker session, or hand-eye from a mocap log.

Tracker (Yao, Jia et al., eq. 1): the tracker measures target balls on the robot's base and on a tag
board; each body's pose ``tracker_T_body`` is the rigid fit of its balls' CAD coordinates to their
measurements (:func:`frame_from_points`). Each board posture k, seen by the camera as
``camera_T_board_k`` (PnP, :func:`board_pose`), then measures
``base_T_camera = tracker_T_base_k^-1 tracker_T_board_k camera_T_board_k^-1``; :func:`solve_base_T_camera`
fuses them by least squares on SE(3): one ``gtsam.Pose3`` unknown, one ``PriorFactorPose3`` per posture
with that posture's covariance propagated from the tracker noise and the PnP covariance.

Hand-eye from a log with motion capture and static tags (read by
:func:`fgquad.camera.calibrate_cli.read_handeye_samples`): each image's ``camera_T_tag`` is paired with
``world_T_base`` interpolated at its stamp; :func:`handeye_opencv` solves ``cv2.calibrateHandEye``
(OpenCV's gripper is our base, its base our world, its target our tag), and
:func:`handeye_least_squares` solves ``base_T_camera`` and each tag's ``world_T_tag`` by least squares on
the residual ``Log(camera_T_tag^-1 base_T_camera^-1 world_T_base^-1 world_T_tag)`` of every image.

Conventions: 4x4 poses ``a_T_b`` map b coordinates into a; 6x6 covariances in GTSAM's Pose3 order
[rotation, translation], a right perturbation ``T Exp(xi)``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from fgquad.camera.detect import TagDetection
from fgquad.errors import CameraError
from fgquad.geometry import (
    DegenerateFitError,
    invert_pose,
    pose_adjoint,
    pose_matrix,
    rigid_fit,
    skew,
    so3_log,
)

TRACKER_SIGMA_M = 30e-6  # a laser tracker's point noise per axis [m] (tens of micrometres)
MIN_POINTS = 3  # target balls that fix a frame (a "three-point frame")
MIN_SIGMA_PX = 0.05  # floor of a corner noise estimated from a few residuals [px]


@dataclass(frozen=True)
class TrackedFrame:
    """A body's pose fitted to its target balls.

    Attributes:
        tracker_T_body: 4x4 pose of the body frame in the tracker frame [m].
        covariance: 6x6 covariance of ``tracker_T_body`` (right perturbation) from the point noise.
        rms_m: RMS distance of the measured balls from the fitted ones [m].
        names: the balls used (those both nominal and measured).
    """

    tracker_T_body: np.ndarray
    covariance: np.ndarray
    rms_m: float
    names: tuple[str, ...]


def frame_from_points(body_points: Mapping[str, Sequence[float]], tracker_points: Mapping[str, Sequence[float]],
                      sigma_m: float = TRACKER_SIGMA_M, what: str = "body") -> TrackedFrame:
    """``tracker_T_body`` from >= 3 balls by Kabsch/Umeyama (:func:`fgquad.geometry.rigid_fit`).

    Args:
        body_points: ball name -> nominal position in the body frame (CAD) [m].
        tracker_points: ball name -> measured position in the tracker frame [m]; names absent from
            ``body_points`` are ignored.
        sigma_m: point noise per axis [m], for the covariance sigma^2 (J^T J)^-1.
        what: the body's name in error messages.

    Raises:
        CameraError: fewer than 3 shared balls, or balls on one line.
    """
    names = tuple(n for n in tracker_points if n in body_points)
    if len(names) < MIN_POINTS:
        raise CameraError(f"{what}: {len(names)} target ball(s) shared with the nominal ones, need >= {MIN_POINTS}")
    body_xyz = np.array([body_points[n] for n in names], float)
    tracker_xyz = np.array([tracker_points[n] for n in names], float)
    try:
        R, t = rigid_fit(body_xyz, tracker_xyz)
    except DegenerateFitError:
        raise CameraError(f"{what}: the target balls lie on one line (they do not fix a frame)") from None
    residuals = tracker_xyz - (body_xyz @ R.T + t)
    # a ball moves by d p_tracker = R [-[p]x, I] [w, v] under T Exp([w, v]); R drops out of J^T J
    information = sum(np.hstack([-skew(p), np.eye(3)]).T @ np.hstack([-skew(p), np.eye(3)]) for p in body_xyz)
    if np.linalg.cond(information) > 1e12:
        raise CameraError(f"{what}: the target balls lie on one line (they do not fix a frame)")
    return TrackedFrame(pose_matrix(R, t), sigma_m**2 * np.linalg.inv(information),
                        float(np.sqrt(np.mean(np.sum(residuals**2, axis=1)))), names)


# ----------------------------------------------------------------------------- the board seen by the camera


@dataclass(frozen=True)
class TagBoard:
    """Coplanar tags of one family on a board, each turned as the board frame.

    Attributes:
        family: tag family (``tag36h11``, ...).
        size_m: edge of each tag's black square [m].
        board_p_tags: tag id -> centre of the tag in the board frame [m] (a single tag: ``{id: 0}``).
    """

    family: str
    size_m: float
    board_p_tags: dict[int, np.ndarray]

    def corners(self, tag_id: int) -> np.ndarray:
        """(4, 3) corners of a tag in the board frame, detection order (:mod:`fgquad.camera`)."""
        h = 0.5 * self.size_m
        return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]]) + self.board_p_tags[tag_id]


@dataclass(frozen=True)
class BoardPose:
    """``camera_T_board`` by PnP on the corners of the board's tags that were found."""

    camera_T_board: np.ndarray
    covariance: np.ndarray
    reprojection_error_px: float
    tag_ids: tuple[int, ...]


def board_pose(detections: Sequence[TagDetection], board: TagBoard, K: np.ndarray, D: np.ndarray | None,
               sigma_px: float | None = None) -> BoardPose | None:
    """The board's pose from the detections of its tags, None when none of them is found.

    IPPE on all corners (planar, both solutions; the smaller reprojection error wins), refined by
    Levenberg-Marquardt; covariance sigma^2 (J^T J)^-1 with J the corners' Jacobian in a right
    perturbation of ``camera_T_board``.

    Args:
        detections: the image's tags (others than the board's are ignored).
        board: the board.
        K, D: camera matrix and distortion (OpenCV's order, or None).
        sigma_px: corner noise per axis [px]; None: estimated from the residuals, sum r^2 / (2N - 6)
            over the N corners (not below :data:`MIN_SIGMA_PX`).
    """
    import cv2

    found = [d for d in detections if d.tag_id in board.board_p_tags]
    if not found:
        return None
    obj = np.vstack([board.corners(d.tag_id) for d in found])
    img = np.vstack([d.corners_px for d in found]).astype(np.float64)
    K, D = np.asarray(K, float), None if D is None or np.size(D) == 0 else np.asarray(D, float).ravel()
    n, rvecs, tvecs, errors = cv2.solvePnPGeneric(obj, img, K, D, flags=cv2.SOLVEPNP_IPPE)
    if n == 0:
        raise CameraError("PnP found no pose for the board")
    best = int(np.argmin(np.ravel(errors)[:n]))
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, D, rvecs[best].copy(), tvecs[best].copy())
    T = pose_matrix(cv2.Rodrigues(rvec)[0], np.ravel(tvec))
    J = _corner_jacobian(T, obj, K, D)
    information = J.T @ J
    if np.linalg.cond(information) > 1e14:
        raise CameraError("the board's corners do not determine its pose")
    residual = (_project(T, obj, K, D) - img).ravel()
    if sigma_px is None:
        sigma_px = max(float(np.sqrt(residual @ residual / max(residual.size - 6, 1))), MIN_SIGMA_PX)
    return BoardPose(T, sigma_px**2 * np.linalg.inv(information), float(np.sqrt(np.mean(residual**2) * 2)),
                     tuple(d.tag_id for d in found))


def _project(T: np.ndarray, obj: np.ndarray, K: np.ndarray, D: np.ndarray | None) -> np.ndarray:
    import cv2

    uv, _ = cv2.projectPoints(obj, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], K, D)
    return uv.reshape(-1, 2)


def _corner_jacobian(T: np.ndarray, obj: np.ndarray, K: np.ndarray, D: np.ndarray | None, h: float = 1e-6) -> np.ndarray:
    """(2N, 6) d pixels / d xi of ``T Exp(xi)``, central differences."""
    import gtsam

    columns = []
    for i in range(6):
        step = np.zeros(6)
        step[i] = h
        plus, minus = (T @ gtsam.Pose3.Expmap(s).matrix() for s in (step, -step))
        columns.append((_project(plus, obj, K, D) - _project(minus, obj, K, D)).ravel() / (2 * h))
    return np.stack(columns, axis=1)


# ----------------------------------------------------------------------------- least squares over postures


@dataclass(frozen=True)
class Posture:
    """One board posture: both bodies' tracker frames and the board seen by the camera."""

    tracker_T_base: TrackedFrame
    tracker_T_board: TrackedFrame
    camera_T_board: np.ndarray
    camera_T_board_covariance: np.ndarray
    name: str = ""


@dataclass(frozen=True)
class ExtrinsicSolution:
    """``base_T_camera`` by least squares on SE(3) and how each measurement of it fits.

    Attributes:
        base_T_camera: 4x4 pose of the camera (optical) frame in the base frame [m].
        covariance: its 6x6 marginal covariance (right perturbation, [rotation, translation]).
        residual_mm, residual_deg: per measurement, the translation [mm] and angle [deg] of
            ``base_T_camera^-1 measured_k``.
        mahalanobis: per measurement, the squared Mahalanobis norm of that residual under its covariance
            (chi-square with 6 degrees of freedom when the covariances are right).
    """

    base_T_camera: np.ndarray
    covariance: np.ndarray
    residual_mm: np.ndarray
    residual_deg: np.ndarray
    mahalanobis: np.ndarray


def pose_cov_of_product(base_T_camera: np.ndarray, posture: Posture) -> np.ndarray:
    """Covariance of ``Z = A^-1 B C^-1`` (A = tracker_T_base, B = tracker_T_board, C = camera_T_board).

    With right perturbations, ``Z Exp(d)`` has d = -Ad(Z^-1) a + Ad(C) (b - c), so
    cov d = Ad(Z^-1) cov a Ad(Z^-1)^T + Ad(C) (cov b + cov c) Ad(C)^T.
    """
    ad_z = pose_adjoint(invert_pose(base_T_camera))
    ad_c = pose_adjoint(posture.camera_T_board)
    cov = (ad_z @ posture.tracker_T_base.covariance @ ad_z.T
           + ad_c @ (posture.tracker_T_board.covariance + posture.camera_T_board_covariance) @ ad_c.T)
    return 0.5 * (cov + cov.T)


def measured_base_T_camera(posture: Posture) -> np.ndarray:
    """Eq. (1): ``tracker_T_base^-1 tracker_T_board camera_T_board^-1`` of one posture."""
    return invert_pose(posture.tracker_T_base.tracker_T_body) @ posture.tracker_T_board.tracker_T_body @ invert_pose(posture.camera_T_board)


def solve_base_T_camera(postures: Sequence[Posture]) -> ExtrinsicSolution:
    """``base_T_camera`` from all postures at once by least squares on SE(3) (module docstring).

    Args:
        postures: at least one; each posture's covariance weights it.

    Raises:
        CameraError: no posture.
    """
    if not postures:
        raise CameraError("no posture to calibrate from")
    measured = [measured_base_T_camera(p) for p in postures]
    covariances = [pose_cov_of_product(Z, p) for Z, p in zip(measured, postures)]
    return fuse_poses(measured, covariances)


def fuse_poses(measured: Sequence[np.ndarray], covariances: Sequence[np.ndarray]) -> ExtrinsicSolution:
    """The pose X minimising sum_k |Log(X^-1 Z_k)|^2 under cov_k: one Pose3, a PriorFactorPose3 per Z_k."""
    import gtsam

    key = gtsam.symbol("x", 0)
    graph = gtsam.NonlinearFactorGraph()
    for Z, cov in zip(measured, covariances):
        graph.add(gtsam.PriorFactorPose3(key, gtsam.Pose3(Z), gtsam.noiseModel.Gaussian.Covariance(cov)))
    initial = gtsam.Values()
    initial.insert(key, gtsam.Pose3(measured[0]))
    result = gtsam.LevenbergMarquardtOptimizer(graph, initial).optimize()
    X = result.atPose3(key)
    covariance = gtsam.Marginals(graph, result).marginalCovariance(key)
    errors = [X.between(gtsam.Pose3(Z)) for Z in measured]
    xi = [gtsam.Pose3.Logmap(e) for e in errors]
    return ExtrinsicSolution(
        X.matrix(), covariance,
        np.array([1000.0 * np.linalg.norm(e.translation()) for e in errors]),
        np.array([np.degrees(np.linalg.norm(x[:3])) for x in xi]),
        np.array([float(x @ np.linalg.solve(c, x)) for x, c in zip(xi, covariances)]))


# ----------------------------------------------------------------------------- hand-eye from a mocap log


@dataclass(frozen=True)
class HandEyeSample:
    """One static tag in one image: the mocap pose at the image's stamp and the tag's observation.

    Attributes:
        stamp_s: image stamp [s].
        world_T_base: 4x4 ground-truth base pose at the stamp (interpolated).
        solutions: every IPPE solution as (4x4 ``camera_T_tag``, its 6x6 covariance), the detector's
            choice first (the least squares re-choose against their prediction).
        tag_id: the tag (one ``world_T_tag`` unknown per tag).
    """

    stamp_s: float
    world_T_base: np.ndarray
    solutions: tuple[tuple[np.ndarray, np.ndarray], ...]
    tag_id: int = 0

    @property
    def camera_T_tag(self) -> np.ndarray:
        return self.solutions[0][0]


@dataclass(frozen=True)
class HandEyeSolution:
    """Least-squares hand-eye: the extrinsic, the tags' world poses, fit and conditioning.

    Attributes:
        base_T_camera, covariance: as :class:`ExtrinsicSolution`; the covariance is scaled by
            ``variance_factor``.
        world_T_tags: tag id -> the tag's fitted world pose.
        residual_mm, residual_deg: per sample, of ``camera_T_tag^-1 base_T_camera^-1 world_T_base^-1 world_T_tag``.
        rotation_span_deg: singular values of the base rotations (rotation vectors about their mean,
            RMS) [deg]: a small one leaves ``base_T_camera`` weakly observable about that axis.
        variance_factor: the a-posteriori variance factor, chi^2 / degrees of freedom (1 when the
            tag and mocap noise are as modelled).
        rechosen: samples whose IPPE solution was changed to the one nearer the prediction.
    """

    base_T_camera: np.ndarray
    covariance: np.ndarray
    world_T_tags: dict[int, np.ndarray]
    residual_mm: np.ndarray
    residual_deg: np.ndarray
    rotation_span_deg: np.ndarray
    variance_factor: float
    rechosen: int


def interpolate_poses(stamps_s: np.ndarray, world_T_base: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses (M, 4, 4) at ``t_s`` (slerp and linear), and a mask of the times inside ``stamps_s``."""
    from scipy.spatial.transform import Rotation, Slerp

    inside = (t_s >= stamps_s[0]) & (t_s <= stamps_s[-1])
    t = np.clip(t_s, stamps_s[0], stamps_s[-1])
    out = np.tile(np.eye(4), (len(t), 1, 1))
    out[:, :3, :3] = Slerp(stamps_s, Rotation.from_matrix(world_T_base[:, :3, :3]))(t).as_matrix()
    out[:, :3, 3] = np.stack([np.interp(t, stamps_s, world_T_base[:, i, 3]) for i in range(3)], axis=1)
    return out, inside


def handeye_opencv(samples: Sequence[HandEyeSample], method: int | None = None) -> np.ndarray:
    """``base_T_camera`` by ``cv2.calibrateHandEye`` (Park's method unless given).

    OpenCV's gripper2base is our ``world_T_base``, its target2cam our ``camera_T_tag``, and its
    cam2gripper the result ``base_T_camera``.
    """
    import cv2

    out = cv2.calibrateHandEye([s.world_T_base[:3, :3] for s in samples], [s.world_T_base[:3, 3] for s in samples],
                               [s.camera_T_tag[:3, :3] for s in samples], [s.camera_T_tag[:3, 3] for s in samples],
                               method=cv2.CALIB_HAND_EYE_PARK if method is None else method)
    return pose_matrix(out[0], np.ravel(out[1]))


def handeye_residual(camera_T_tag: np.ndarray, world_T_base: np.ndarray, base_T_camera: np.ndarray,
                     world_T_tag: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """e = Log(E), E = camera_T_tag^-1 base_T_camera^-1 world_T_base^-1 world_T_tag, and de/d(base_T_camera),
    de/d(world_T_tag) for right perturbations: -Jr^-1(e) Ad(world_T_tag^-1 world_T_base base_T_camera), Jr^-1(e)."""
    import gtsam

    E = gtsam.Pose3(invert_pose(camera_T_tag) @ invert_pose(base_T_camera) @ invert_pose(world_T_base) @ world_T_tag)
    jr_inv = gtsam.Pose3.LogmapDerivative(E)
    return (gtsam.Pose3.Logmap(E), -jr_inv @ pose_adjoint(invert_pose(world_T_tag) @ world_T_base @ base_T_camera), jr_inv)


def handeye_least_squares(samples: Sequence[HandEyeSample], starts: Sequence[np.ndarray],
                          mocap_sigma_m: float = 5e-4, mocap_sigma_rad: float = 1e-3) -> HandEyeSolution:
    """``base_T_camera`` and each tag's ``world_T_tag`` from every sample (module docstring).

    Each sample's noise is its tag pose covariance plus the mocap pose's (``mocap_sigma_*`` per axis),
    carried through ``Ad(world_T_tag^-1 world_T_base)``. From each start (e.g. ``cv2.calibrateHandEye``'s
    answers) the problem is solved, each sample then keeps the IPPE solution nearer its predicted
    ``camera_T_tag`` and it is solved again; the start ending at the smallest chi^2 wins.

    Args:
        samples: the observations; at least 3.
        starts: first guesses of ``base_T_camera``.
        mocap_sigma_m, mocap_sigma_rad: the ground-truth pose's noise per axis [m], [rad].

    Raises:
        CameraError: fewer than 3 samples.
    """
    if len(samples) < 3:
        raise CameraError(f"hand-eye: {len(samples)} image(s) with the tag, need >= 3")
    best = min((_solve_from(samples, np.asarray(X, float), mocap_sigma_m, mocap_sigma_rad) for X in starts), key=lambda r: r[0])
    chi2, X, L, covariance, chosen, rechosen = best
    E = [invert_pose(C) @ invert_pose(X) @ invert_pose(s.world_T_base) @ L[s.tag_id] for (C, _), s in zip(chosen, samples)]
    rotvecs = np.array([so3_log(s.world_T_base[:3, :3]) for s in samples])
    span = np.linalg.svd(rotvecs - rotvecs.mean(axis=0), compute_uv=False) / np.sqrt(len(samples))
    factor = chi2 / max(6 * len(samples) - 6 * (1 + len(L)), 1)
    return HandEyeSolution(X, factor * covariance, L, 1000.0 * np.array([np.linalg.norm(e[:3, 3]) for e in E]),
                           np.degrees([np.linalg.norm(so3_log(e[:3, :3])) for e in E]), np.degrees(span), factor, rechosen)


def _solve_from(samples: Sequence[HandEyeSample], X: np.ndarray, mocap_sigma_m: float, mocap_sigma_rad: float) -> tuple:
    """(chi^2, X, world_T_tags, covariance, chosen solutions, rechosen) of the least squares from ``X``."""
    chosen = [s.solutions[0] for s in samples]
    L: dict[int, np.ndarray] = {}
    for s, (C, _) in zip(samples, chosen):
        L.setdefault(s.tag_id, s.world_T_base @ X @ C)
    rechosen = 0
    for _ in range(3):
        chi2, X, L, covariance = _solve_handeye(samples, chosen, X, L, mocap_sigma_m, mocap_sigma_rad)
        nearest = [min(s.solutions, key=lambda c, s=s: _angle(c[0], invert_pose(s.world_T_base @ X) @ L[s.tag_id])) for s in samples]
        changed = sum(a is not b for a, b in zip(nearest, chosen))
        rechosen, chosen = rechosen + changed, nearest
        if not changed:
            break
    return chi2, X, L, covariance, chosen, rechosen


def _solve_handeye(samples: Sequence[HandEyeSample], chosen: list[tuple[np.ndarray, np.ndarray]], X: np.ndarray,
                   L: dict[int, np.ndarray], mocap_sigma_m: float, mocap_sigma_rad: float) -> tuple:
    import gtsam

    kx = gtsam.symbol("x", 0)
    kl = {i: gtsam.symbol("l", i) for i in L}
    mocap = np.diag([mocap_sigma_rad**2] * 3 + [mocap_sigma_m**2] * 3)
    graph = gtsam.NonlinearFactorGraph()
    for s, (C, cov) in zip(samples, chosen):
        ad = pose_adjoint(invert_pose(L[s.tag_id]) @ s.world_T_base)
        noise = gtsam.noiseModel.Gaussian.Covariance(cov + ad @ mocap @ ad.T)
        graph.add(gtsam.CustomFactor(noise, [kx, kl[s.tag_id]], _handeye_error(C, s.world_T_base)))
    values = gtsam.Values()
    values.insert(kx, gtsam.Pose3(X))
    for i, T in L.items():
        values.insert(kl[i], gtsam.Pose3(T))
    result = gtsam.LevenbergMarquardtOptimizer(graph, values).optimize()
    covariance = gtsam.Marginals(graph, result).marginalCovariance(kx)
    return (2.0 * graph.error(result), result.atPose3(kx).matrix(), {i: result.atPose3(k).matrix() for i, k in kl.items()},
            covariance)


def _handeye_error(camera_T_tag: np.ndarray, world_T_base: np.ndarray) -> object:
    """The gtsam.CustomFactor callback of one image (:func:`handeye_residual`)."""

    def error(this: object, values: object, H: list[np.ndarray] | None) -> np.ndarray:
        keys = this.keys()
        e, jx, jl = handeye_residual(camera_T_tag, world_T_base, values.atPose3(keys[0]).matrix(), values.atPose3(keys[1]).matrix())
        if H is not None:
            H[0], H[1] = jx, jl
        return e

    return error


def _angle(a_T_b: np.ndarray, a_T_c: np.ndarray) -> float:
    return float(np.linalg.norm(so3_log(a_T_b[:3, :3].T @ a_T_c[:3, :3])))
