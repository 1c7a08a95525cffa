"""pupil-apriltags against cv2.aruco on the real AprilTag images and on renders with known corners.

For each detector configuration: the tags found in ``test_image.png``, the rotation series' detection
rate of tag 76 (and the angles it misses), the median time per image, the corners' offset from the
true corners of synthetic renders (OpenCV's pixel convention) and from pupil-apriltags' on the real
images, and the pose quality on the rotation series (turn about the tag's vertical axis against the
file name, spread of the distances, RMS reprojection error and the corner noise it implies). Then the half-pixel check on pupil's own
pose: its ``estimate_tag_pose`` translation against our IPPE with and without the +0.5 shift of cx, cy.

    python benchmarks/tag_detection.py [--repeat 5]

Numbers: docs/camera.md.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from fgquad.camera.detect import APRILTAG_PIXEL_OFFSET_PX, make_detector
from fgquad.camera.pose import solve_tag_pose
from fgquad.camera.projection import project_corners
from fgquad.datasets import shared_data_dir
from fgquad.geometry import pose_matrix, rot_x, rot_y

DATA = shared_data_dir() / "apriltag"
ANGLES = [-70, -60, -50, -40, -30, -20, -10, 0, 10, 20, 30, 40, 50, 60, 70]
K_ROTATION = np.array([329.8729619143081, 0.0, 528.0, 0.0, 332.94611303946357, 396.0, 0.0, 0.0, 1.0]).reshape(3, 3)
K_SYNTH = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
FACING = np.diag([1.0, -1.0, -1.0])
TAG_M = 0.065
CONFIGS = {  # name: (backend, options)
    "pupil-apriltags (decimate 2)": ("apriltag", {}),
    "pupil-apriltags (decimate 1)": ("apriltag", {"quad_decimate": 1.0}),
    "cv2.aruco 36h11, subpix": ("aruco", {"refinement": "subpix"}),
    "cv2.aruco 36h11, apriltag refine": ("aruco", {"refinement": "apriltag"}),
    "cv2.aruco 36h11, no refine": ("aruco", {"refinement": "none"}),
}


def _read(name: str) -> np.ndarray:
    return cv2.imread(str(DATA / name), cv2.IMREAD_GRAYSCALE)


def _render(camera_T_tag: np.ndarray, size_m: float = 0.1, px_per_bit: int = 20) -> tuple[np.ndarray, np.ndarray]:
    n, pad = 8 * px_per_bit, 2 * px_per_bit
    marker = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11), 7, n)
    source = cv2.copyMakeBorder(marker, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
    lo, hi = pad - 0.5, pad + n - 0.5
    corners = project_corners(camera_T_tag, size_m, K_SYNTH)
    H = cv2.getPerspectiveTransform(np.array([[lo, lo], [hi, lo], [hi, hi], [lo, hi]], np.float32), corners.astype(np.float32))
    return cv2.warpPerspective(source, H, (640, 480), flags=cv2.INTER_LINEAR, borderValue=255), corners


RENDERS = [pose_matrix(rot_y(np.radians(a)) @ rot_x(np.radians(b)) @ FACING, [x, y, z])
           for a, b, x, y, z in [(0, 0, 0, 0, 0.45), (30, 10, 0.05, -0.03, 0.5), (50, -20, -0.02, 0.02, 0.6),
                                 (-60, 15, 0.03, 0.04, 0.7), (20, 40, -0.05, 0.0, 0.9), (-35, -30, 0.0, 0.05, 1.2)]]


def _tag_yaw_deg(reference_R: np.ndarray, R: np.ndarray) -> float:
    x = (reference_R.T @ R)[:, 0]
    return float(np.degrees(np.arctan2(-x[2], x[0])))


def measure(name: str, backend: str, options: dict, repeat: int, reference: dict[int, np.ndarray] | None) -> dict:
    detector = make_detector("tag36h11", backend=backend, **options)
    sample = sorted(d.tag_id for d in detector.detect(_read("test_image.png")))
    corners, times = {}, []
    for angle in ANGLES:
        image = _read(f"test_image_rotation_{angle}.png")
        for _ in range(repeat):
            t0 = time.perf_counter()
            found = [d for d in detector.detect(image) if d.tag_id == 76]
            times.append(time.perf_counter() - t0)
        if found:
            corners[angle] = found[0].corners_px
    synth = []
    for T in RENDERS:
        image, truth = _render(T)
        found = detector.detect(image)
        synth.append((found[0].corners_px - truth) if found else np.full((4, 2), np.nan))
    synth = np.array(synth)
    poses = {a: solve_tag_pose(c, TAG_M, K_ROTATION) for a, c in corners.items()}
    row = {"name": name, "sample_ids": sample, "found": len(corners), "missed": sorted(set(ANGLES) - set(corners)),
           "ms_per_image": 1000 * float(np.median(times)),
           "synth_offset_px": np.nanmean(synth, axis=(0, 1)), "synth_max_px": float(np.nanmax(np.abs(synth)))}
    if 0 in poses:
        yaw_err = [abs(_tag_yaw_deg(poses[0].camera_T_tag[:3, :3], p.camera_T_tag[:3, :3]) + a) for a, p in poses.items()]
        dist = np.array([np.linalg.norm(p.camera_T_tag[:3, 3]) for p in poses.values()])
        row.update(yaw_err_max_deg=max(yaw_err), yaw_err_mean_deg=float(np.mean(yaw_err)), dist_spread_mm=1000 * float(np.ptp(dist)),
                   reproj_rms_px=float(np.sqrt(np.mean([p.reprojection_error_px**2 for p in poses.values()]))))
        # the corner noise per coordinate the residuals imply: 8 coordinates, 6 pose parameters
        row["sigma_hat_px"] = float(np.sqrt(4 * row["reproj_rms_px"] ** 2 / 2))
    if reference is not None:
        common = sorted(set(reference) & set(corners))
        diff = np.array([corners[a] - reference[a] for a in common])
        row.update(vs_pupil_offset_px=diff.mean(axis=(0, 1)), vs_pupil_rms_px=float(np.sqrt(np.mean(np.sum(diff**2, axis=2)))))
    row["corners"] = corners
    return row


def pupil_pose_shift() -> list[tuple[int, float, float]]:
    """Per angle: |t_pupil - t_ippe| in x, y [mm] with pupil's cx, cy as given and shifted by +0.5."""
    from fgquad.camera.detect import pupil_detector

    ours = make_detector("tag36h11")
    fx, fy, cx, cy = K_ROTATION[0, 0], K_ROTATION[1, 1], K_ROTATION[0, 2], K_ROTATION[1, 2]
    out = []
    with pupil_detector(families="tag36h11") as detector:
        for angle in ANGLES:
            image = _read(f"test_image_rotation_{angle}.png")
            t = solve_tag_pose(ours.detect(image)[0].corners_px, TAG_M, K_ROTATION).camera_T_tag[:3, 3]
            plain = detector.detect(image, True, (fx, fy, cx, cy), TAG_M)[0].pose_t.ravel()
            shifted = detector.detect(image, True, (fx, fy, cx + APRILTAG_PIXEL_OFFSET_PX, cy + APRILTAG_PIXEL_OFFSET_PX),
                                      TAG_M)[0].pose_t.ravel()
            out.append((angle, 1000 * float(np.linalg.norm((plain - t)[:2])), 1000 * float(np.linalg.norm((shifted - t)[:2]))))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="detections of each image for the timing")
    args = parser.parse_args()
    print(f"cv2 {cv2.__version__}; data {DATA}; median time per 1056x792 image, one thread")
    rows, reference = [], None
    for name, (backend, options) in CONFIGS.items():
        row = measure(name, backend, options, args.repeat, reference)
        if reference is None:
            reference = row["corners"]
        rows.append(row)
    print("| detector | test_image.png ids | rotation: found (missed) | ms/image | render offset x, y [px] | render max [px] "
          "| vs pupil offset x, y [px] | vs pupil RMS [px] | turn error mean/max [deg] | distance spread [mm] | reprojection RMS [px] | implied sigma [px] |")
    print("|" + "---|" * 12)
    for r in rows:
        vs = (f"{r['vs_pupil_offset_px'][0]:+.2f}, {r['vs_pupil_offset_px'][1]:+.2f} | {r['vs_pupil_rms_px']:.2f}"
              if "vs_pupil_rms_px" in r and r is not rows[0] else "- | -")
        print(f"| {r['name']} | {' '.join(map(str, r['sample_ids']))} | {r['found']}/15 ({' '.join(map(str, r['missed'])) or '-'}) "
              f"| {r['ms_per_image']:.1f} | {r['synth_offset_px'][0]:+.2f}, {r['synth_offset_px'][1]:+.2f} | {r['synth_max_px']:.2f} "
              f"| {vs} | {r.get('yaw_err_mean_deg', np.nan):.1f}/{r.get('yaw_err_max_deg', np.nan):.1f} "
              f"| {r.get('dist_spread_mm', np.nan):.1f} | {r.get('reproj_rms_px', np.nan):.2f} | {r.get('sigma_hat_px', np.nan):.2f} |")
    print("\npupil-apriltags' own pose against our IPPE (on its converted corners): |t difference| in x, y [mm]")
    print("| angle | cx, cy as given | cx, cy + 0.5 |\n|---|---|---|")
    for angle, plain, shifted in pupil_pose_shift():
        print(f"| {angle} | {plain:.3f} | {shifted:.3f} |")


if __name__ == "__main__":
    main()
