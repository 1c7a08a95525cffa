"""``fgquad register SOURCE TARGET``: register two point-cloud files and print ``target_T_source``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from fgquad.errors import LidarError


def read_matrix(path: str | Path) -> np.ndarray:
    """A 4x4 whitespace-separated matrix from a text file.

    Raises:
        LidarError: a missing file or anything but 16 finite numbers.
    """
    path = Path(path)
    if not path.is_file():
        raise LidarError(f"--init {path}: no such file")
    try:
        matrix = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise LidarError(f"--init {path}: not a 4x4 matrix of numbers ({exc})") from None
    if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
        raise LidarError(f"--init {path}: expected a finite 4x4 matrix, got shape {matrix.shape}")
    return matrix


def format_matrix(matrix: np.ndarray) -> str:
    return "\n".join(" ".join(f"{v: .9f}" for v in row) for row in matrix)


def register_command(args: argparse.Namespace) -> int:
    """Load SOURCE and TARGET, register SOURCE onto TARGET from ``--init`` (identity by default), print
    the 4x4 ``target_T_source``, the fitness and the time; ``--out DIR`` also writes ``registration.json``."""
    from fgquad.cli import _writable_dir
    from fgquad.lidar.config import RegistrationConfig
    from fgquad.lidar.preprocess import voxel_downsample
    from fgquad.lidar.registration import load_map, load_points, register

    out = _writable_dir(args.out) if args.out else None
    init = read_matrix(args.init) if args.init else np.eye(4)
    config = RegistrationConfig(method=args.method)
    source = voxel_downsample(load_points(args.source), args.voxel)
    target = load_map(args.target, config)
    result = register(source, target, init, args.method, config)
    print("target_T_source:")
    print(format_matrix(result.target_T_source))
    print(f"method {args.method}  fitness {result.fitness:.4f}  inlier RMSE {result.inlier_rmse:.4f} m  "
          f"converged {result.converged}  time {result.time_s * 1000:.1f} ms  ({result.n_source_points} source points)")
    if out is not None:
        payload = {
            "source": str(args.source), "target": str(args.target), "method": args.method,
            "init_target_T_source": init.tolist(), "target_T_source": result.target_T_source.tolist(),
            "covariance": result.covariance.tolist(), "covariance_convention": "gtsam Pose3 [rotation, translation], right perturbation",
            "fitness": result.fitness, "inlier_rmse_m": result.inlier_rmse, "converged": result.converged,
            "hessian_eigenvalues": result.hessian_eigenvalues.tolist(), "n_source_points": result.n_source_points,
            "time_s": result.time_s,
        }
        path = out / "registration.json"
        path.write_text(json.dumps(payload, indent=2))
        print(f"wrote {path}")
    return 0
