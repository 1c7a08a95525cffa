"""The batch graph's factors evaluated at the truth, by keyframe phase, on one simulated sweep cell.

Which factor disagrees with the truth, and at which phase of the gait? This simulates one cell of
a sweep grid, builds the ``batch`` graph over it (the same factors as ``graph``), optimises it, and
evaluates every factor on the keyframe poses and velocities at the simulator's truth (the IMU's
pose and velocity, from the base's and the mount; the biases are the solution's, as the simulator
logs none) and at the solution. Per factor type and keyframe phase (index mod ``--phases``: 3 at
10 Hz keyframes for a gait switching pairs every 0.3 s) it prints the count, the mean of twice
the factor's error (the squared whitened residual, its dof on average when the factor is honest),
and the mean of the unwhitened residual's last three entries in mm (mm/s for a velocity), where a
bias the gait phase sets would show; last, the leg odometry's measured and solved relative translations
summed over the log against the truth's (what the leg odometry gets wrong in all, and what the
solution adds to it). Contact factors tie a keyframe to a foothold, which has no
truth here: they are evaluated at the solution's footholds, so their "truth" row means little.
Run from the repository root::

    python benchmarks/factor_residuals_at_truth.py [--grid configs/sweeps/good_gyro.yaml]
        [--cell go1-trot-fast-seed0] [--phases 3] [--set '{"estimators": {"graph": {...}}}']

Takes ~20 s.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from collections import defaultdict
from pathlib import Path

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X
from scipy.spatial.transform import Rotation, Slerp

from fgquad.config import deep_merge, load_config, write_resolved
from fgquad.estimators.base import load_all, make_estimator
from fgquad.io.reader import LogReader
from fgquad.measurements import GroundTruthContact, GroundTruthPose, GroundTruthTwist
from fgquad.robot import load_robot
from fgquad.sim import simulate
from fgquad.sweep.cell import cell_config
from fgquad.sweep.grid import load_grid

ROOT = Path(__file__).resolve().parents[1]


def simulate_cell(grid_path: Path, name: str, out: Path) -> Path:
    """The cell's log and resolved config in ``out``."""
    grid = load_grid(grid_path)
    spec = next((c for c in grid.cells if c.name == name), None)
    if spec is None:
        raise SystemExit(f"{grid_path.name} has no cell {name!r} (it has {', '.join(c.name for c in grid.cells[:4])}, ...)")
    config = cell_config(spec, grid.config.duration.tail_s)
    write_resolved(config, out)
    simulate(config, out / "log.mcap")
    return out


def batch_and_truth(log: Path, config_path: Path, overrides: dict) -> tuple:
    """(the batch's graph, its solution, the truth values, keyframe index by X key)."""
    import fgquad.estimators.batch as batch_module

    config = load_config(config_path, overrides)
    robot = load_robot(config.robot)
    load_all()
    batch = make_estimator("batch", config, robot)
    solved: dict[str, gtsam.Values] = {}
    optimise = batch_module.BatchGraph._optimise

    def keep(self: batch_module.BatchGraph) -> gtsam.Values:
        solved["values"] = optimise(self)
        return solved["values"]

    batch_module.BatchGraph._optimise = keep
    poses, twists = [], []
    for m in LogReader(log, config.topics, robot.foot_names, required=("imu", "joint_states"), ground_truth=True):
        if isinstance(m, GroundTruthPose):
            poses.append(m)
        elif isinstance(m, GroundTruthTwist):
            twists.append(m)
        elif not isinstance(m, GroundTruthContact):
            batch.process(m)
    batch.finish()
    batch_module.BatchGraph._optimise = optimise
    solution = solved["values"]

    t_pose = np.array([m.stamp_s for m in poses])
    p = np.array([m.world_p_body for m in poses])
    slerp = Slerp(t_pose, Rotation.from_quat([m.world_q_body_xyzw for m in poses]))
    t_twist = np.array([m.stamp_s for m in twists])
    v = np.array([m.linear for m in twists])  # world frame (the simulator's)
    w = np.array([m.angular for m in twists])
    base_p_imu, base_R_imu = np.asarray(robot.base_p_imu, float), np.asarray(robot.base_R_imu, float)

    def at(t: float, ts: np.ndarray, a: np.ndarray) -> np.ndarray:
        return np.array([np.interp(t, ts, a[:, i]) for i in range(3)])

    truth = gtsam.Values()
    for k, t in batch.keyframes:
        R = slerp([t]).as_matrix()[0]
        lever = R @ base_p_imu
        truth.insert(X(k), gtsam.Pose3(gtsam.Rot3(R @ base_R_imu), at(t, t_pose, p) + lever))
        truth.insert(V(k), at(t, t_twist, v) + np.cross(at(t, t_twist, w), lever))
        truth.insert(B(k), solution.atConstantBias(B(k)))
    for key in solution.keys():  # noqa: SIM118 - gtsam.Values, not a dict. Footholds (and anything else): the solution's
        if not truth.exists(key):
            truth.insert(key, solution.atPoint3(key) if gtsam.Symbol(key).chr() == ord("l") else solution.atPose3(key))
    return batch.graph, solution, truth, {X(k): k for k, _ in batch.keyframes}


def residuals(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, index: dict[int, int], phases: int) -> dict:
    """factor type -> phase -> [(unwhitened residual, squared whitened residual)]."""
    out: dict = defaultdict(lambda: defaultdict(list))
    for i in range(graph.size()):
        factor = graph.at(i)
        if factor is None:
            continue
        keys = list(factor.keys())
        frames = [index[key] for key in keys if key in index]
        if not frames:
            continue
        kind = type(factor).__name__ + ":" + "".join(chr(gtsam.Symbol(key).chr()) for key in keys)
        out[kind][max(frames) % phases].append((np.asarray(factor.unwhitenedError(values)), 2.0 * factor.error(values)))
    return out


def leg_odometry_sums(graph: gtsam.NonlinearFactorGraph, solution: gtsam.Values, truth: gtsam.Values,
                      index: dict[int, int]) -> tuple[int, np.ndarray, np.ndarray]:
    """Over the leg-odometry factors (pose-between factors): their count, the sum of (measured − true)
    relative translations and of (solution's − true) ones [m], each in its interval's first IMU frame."""
    measured, solved = np.zeros(3), np.zeros(3)
    n = 0
    for i in range(graph.size()):
        factor = graph.at(i)
        if not isinstance(factor, gtsam.BetweenFactorPose3) or not all(key in index for key in factor.keys()):
            continue
        a, b = factor.keys()
        true = truth.atPose3(a).between(truth.atPose3(b)).translation()
        measured += factor.measured().translation() - true
        solved += solution.atPose3(a).between(solution.atPose3(b)).translation() - true
        n += 1
    return n, measured, solved


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--grid", default=str(ROOT / "configs" / "sweeps" / "good_gyro.yaml"))
    parser.add_argument("--cell", default="go1-trot-fast-seed0")
    parser.add_argument("--phases", type=int, default=3)
    parser.add_argument("--set", default="{}", help="JSON config overrides over the cell's (e.g. the keyframe rate)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = simulate_cell(Path(args.grid), args.cell, Path(tmp))
        graph, solution, truth, index = batch_and_truth(folder / "log.mcap", folder / "config.yaml",
                                                        deep_merge({}, json.loads(args.set)))
    print(f"{args.cell}: {len(index)} keyframes; per phase: n, mean squared whitened residual, mean residual (last 3) [mm]")
    at_truth, at_solution = residuals(graph, truth, index, args.phases), residuals(graph, solution, index, args.phases)
    for kind in sorted(at_truth):
        for label, table in (("truth", at_truth), ("solution", at_solution)):
            cells = []
            for phase in range(args.phases):
                items = table[kind].get(phase, [])
                if items:
                    mean = np.mean([e for e, _ in items], axis=0)[-3:] * 1e3
                    chi2 = np.mean([c for _, c in items])
                    cells.append(f"ph{phase} n {len(items):3d} {chi2:6.2f} [{' '.join(f'{x:+.2f}' for x in mean)}]")
            print(f"{kind:24s} {label:8s} " + " | ".join(cells))
    n, measured, solved = leg_odometry_sums(graph, solution, truth, index)
    print(f"{n} leg-odometry factors (IMU frame x, y, z [mm]): sum of measured - true {np.round(measured * 1e3, 2)}, "
          f"of solution - true {np.round(solved * 1e3, 2)}")


if __name__ == "__main__":
    main()
