"""``batch``: the graph's factors over the whole log, optimised at once (Levenberg–Marquardt).

What users run to re-optimise a log after the fact. The stream is consumed exactly as by
``graph`` (the run's shared front end and the ekf beside it, the same
``KeyframeBuilder``), but nothing is marginalised and every keyframe is initialised from
the ekf's state at its time:

    stream    1. the front end's sample and the ekf's output for every measurement
              2. keyframes and their factors are collected (IMU, contact, slip, leg velocity,
                 LiDAR and tag poses; priors from the ekf at the first keyframe)
              an IMU gap, or a stall the legs bridge, ends a segment: the next starts at the
              IMU's return with priors from the ekf (nothing is integrated across it)
    finish    3. Levenberg–Marquardt over the whole graph
              4. output: the smoothed keyframes and, between them, the IMU propagation from
                 each smoothed keyframe (so the output rate is the IMU's); over a stall, the
                 ekf's outputs
"""

from __future__ import annotations

import logging
from collections import Counter
from typing import TYPE_CHECKING, Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from fgquad.estimators.base import StateEstimate, register
from fgquad.estimators.graph import make_keyframe_builder
from fgquad.estimators.graph_builder import (
    Keyframe,
    KeyframeBuilder,
    base_estimate,
    guess_from_ekf,
    prior_from_ekf,
)
from fgquad.frontend.samples import (
    ImageArrived,
    ImuGap,
    LegSample,
    LidarScan,
    StaticInit,
)
from fgquad.measurements import ImuSample, Measurement

if TYPE_CHECKING:
    from fgquad.config import FgquadConfig
    from fgquad.estimators.context import BuildContext, SharedFrontEnd
    from fgquad.estimators.ekf import EkfView
    from fgquad.robot import RobotModel

log = logging.getLogger(__name__)


class BatchGraph:
    """Full-batch smoothing of one log.

    Args:
        robot: kinematics and the IMU mount.
        shared: the run's front end and the ekf beside it (the initial values).
        builder: keyframes and factors (the same as the online graph's).
        max_iterations, relative_error_tol: Levenberg–Marquardt stopping rules.
        imu_rate_output: also output every IMU sample between keyframes.
    """

    name = "batch"

    def __init__(
        self,
        robot: RobotModel,
        shared: SharedFrontEnd,
        builder: KeyframeBuilder,
        max_iterations: int = 50,
        relative_error_tol: float = 1.0e-6,
        imu_rate_output: bool = True,
    ) -> None:
        self.robot = robot
        self.shared = shared
        self.ekf = shared.ekf  # its start (initial_state, gyro_bias_prior_sigma); its state through the steps' views
        shared.want_views()
        self._ekf_now: EkfView | None = None  # the ekf as it was at the latest measurement processed
        self.builder = builder
        self.max_iterations = max_iterations
        self.relative_error_tol = relative_error_tol
        self.imu_rate_output = imu_rate_output
        self.imu_R_base = np.asarray(robot.base_R_imu, float).T
        self.imu_p_base = -self.imu_R_base @ np.asarray(robot.base_p_imu, float)
        self.graph = gtsam.NonlinearFactorGraph()
        self.initial = gtsam.Values()
        self.keyframes: list[tuple[int, float]] = []  # (index, stamp)
        self._prev: ImuSample | None = None
        self._imu: list[tuple[float, np.ndarray, np.ndarray]] = []  # (stamp, omega, f) from the first keyframe on
        self._info: dict[str, Any] = {}
        self._counters: Counter[str] = Counter()
        self._late = gtsam.NonlinearFactorGraph()  # LiDAR factors of keyframes already collected
        self._bridging = False  # the IMU has stalled and the front end bridges it on the legs
        self._bridged: list[StateEstimate] = []  # the ekf's outputs over the stalls (no covariance: the batch has none)

    # ------------------------------------------------------------------ 1.-2. the stream

    def process(self, m: Measurement) -> StateEstimate | None:
        step = self.shared.step(m)
        if step.ekf_view is not None:
            self._ekf_now = step.ekf_view
        sample = step.sample
        for result in (*step.lidar, *step.tags):
            late = self.builder.pose_factors(result)
            if late is not None:
                self._late.push_back(late)
        if isinstance(sample, LidarScan):
            self.builder.on_scan(sample.end_s)
        elif isinstance(sample, ImageArrived):
            self.builder.request_keyframe(sample.stamp_s)
        elif isinstance(sample, (ImuSample, StaticInit, ImuGap)):
            if step.ekf_output is not None:
                self._on_imu(sample)
        elif isinstance(sample, LegSample) and self._prev is not None:
            if sample.bridge is not None:  # the IMU stalled: the legs bridge it in the ekf; no keyframe closes
                self._on_bridge(step.ekf_output)
            self.builder.on_leg(sample, step.slipping_feet, self._ekf_now.leg_noise_factor, step.leg_rejected)
            self._collect(sample.stamp_s)
        return None  # nothing until the end

    def _on_bridge(self, ekf_out: StateEstimate | None) -> None:
        """A joint sample while the IMU has stalled: the output there is the ekf's.

        As in ``graph``: the legs' virtual IMU sample is not preintegrated (it has no acceleration,
        and with the IMU's noise it made the leg factors explain the trot's accelerations as
        heading). The leg samples still reach the keyframes that wait for their delayed leg
        velocities; the segment after the stall starts from the ekf, as after an :class:`ImuGap`.
        """
        if not self._bridging:
            self._bridging = True
            self._counters["imu_gaps"] += 1
        if ekf_out is not None and self.imu_rate_output:
            self._bridged.append(StateEstimate(ekf_out.stamp_s, ekf_out.world_p_base, ekf_out.world_q_base_xyzw, ekf_out.world_v_base))

    def _on_imu(self, item: ImuSample | StaticInit | ImuGap) -> None:
        sample = item if isinstance(item, ImuSample) else item.imu
        bridged, self._bridging = self._bridging, False
        gap = isinstance(item, ImuGap)
        if self._prev is None or bridged or gap:
            # the start, or a new segment after an IMU gap or stall (never integrated across): priors from the ekf
            if self._prev is None:
                guess, prior = self.builder.start_prior(self._ekf_now.nav_state(), self.ekf.initial_state(), self.ekf.gyro_bias_prior_sigma())
            else:
                self._counters["imu_gaps"] += gap  # a stall was counted where it began
                self._collect(float("inf"))
                guess, prior = prior_from_ekf(self._ekf_now.nav_state())
            self.builder.restart(sample.stamp_s, guess, prior, sample.imu_omega - guess.bias.gyroscope())
        else:
            prev = self._prev
            dt = sample.stamp_s - prev.stamp_s
            self.builder.integrate(sample.stamp_s, 0.5 * (prev.imu_omega + sample.imu_omega), 0.5 * (prev.imu_f + sample.imu_f), dt, sample.imu_omega)
            if self.builder.keyframe_due(sample.stamp_s):
                guess = guess_from_ekf(self._ekf_now.nav_state())
                self.builder.close_keyframe(sample.stamp_s, guess, sample.imu_omega - guess.bias.gyroscope())
        self._prev = sample
        if self.imu_rate_output:
            self._imu.append((sample.stamp_s, sample.imu_omega, sample.imu_f))
        self._collect(sample.stamp_s)

    def _collect(self, now_s: float) -> None:
        for kf in self.builder.ready(now_s):
            self._add(kf)

    def _add(self, kf: Keyframe) -> None:
        self.graph.push_back(kf.factors)
        self.initial.insert(kf.values)
        self.keyframes.append((kf.index, kf.stamp_s))

    # ------------------------------------------------------------------ 3.-4. the end

    def finish(self) -> dict[str, list[StateEstimate]]:
        self._collect(float("inf"))
        self.graph.push_back(self._late)
        if not self.keyframes:
            return {}
        result = self._optimise()
        return {self.name: self._outputs(result)}

    def _optimise(self) -> gtsam.Values:
        """Levenberg–Marquardt, driven from Python.

        GTSAM's ``LevenbergMarquardtOptimizer`` linearises with TBB worker threads, and
        every Python ``CustomFactor`` (the leg factors) then waits for the GIL: on this
        graph it spent 1.5 s per iteration against 0.03 s for the same
        ``NonlinearFactorGraph.linearize`` called here. So the loop is ours and the
        elimination GTSAM's: each iteration solves the (damped) linear system with
        ``GaussianFactorGraph.optimize``; a step that raises the error is retried with
        10x the damping, an accepted one lowers it 10x (λ = 0 is the Gauss–Newton step). A
        Gauss–Newton system too poorly conditioned to eliminate (GTSAM's indeterminate linear
        system: on a 10-minute simulated log, near its end, with every variable constrained) is
        retried damped the same way, and counted (``indeterminate_steps``).
        """
        values = gtsam.Values(self.initial)
        e0 = error = self.graph.error(values)
        lam, floor, iterations = 0.0, 0.0, 0
        for iterations in range(1, self.max_iterations + 1):
            linear = self.graph.linearize(values)
            accepted = False
            for _ in range(10):
                try:
                    delta = self._damped(linear, values, lam).optimize()
                except RuntimeError as e:  # gtsam::IndeterminantLinearSystemException, wrapped
                    if "Indeterminate linear system" not in str(e):
                        raise
                    self._counters["indeterminate_steps"] += 1
                    floor, lam = 1e-6, max(1e-6, 10.0 * lam)  # and no Gauss–Newton step after it
                    continue
                trial = values.retract(delta)
                trial_error = self.graph.error(trial)
                if np.isfinite(trial_error) and trial_error <= error:
                    accepted = True
                    break
                lam = max(1e-6, 10.0 * lam)
            if not accepted:
                break
            decrease = error - trial_error
            values, error = trial, trial_error
            lam = lam / 10.0 if lam > max(1e-6, floor) else floor
            if decrease <= self.relative_error_tol * max(error, 1e-12):
                break
        self._info = {
            "keyframes": len(self.keyframes),
            "factors": self.graph.size(),
            "variables": self.initial.size(),
            "iterations": iterations,
            "error_initial": e0,
            "error_final": error,
        }
        log.info("batch: %d keyframes, error %.4g -> %.4g in %d iterations", len(self.keyframes), e0, error, iterations)
        return values

    @staticmethod
    def _damped(linear: gtsam.GaussianFactorGraph, values: gtsam.Values, lam: float) -> gtsam.GaussianFactorGraph:
        """The linear system with λ I added on every variable (Levenberg's damping)."""
        if lam <= 0.0:
            return linear
        damped = linear.clone()
        root = float(np.sqrt(lam))
        for key in values.keys():
            d = _dim(values, key)
            damped.push_back(gtsam.JacobianFactor(key, root * np.eye(d), np.zeros(d), gtsam.noiseModel.Unit.Create(d)))
        return damped

    def _outputs(self, result: gtsam.Values) -> list[StateEstimate]:
        states = [
            (t, gtsam.NavState(result.atPose3(X(k)), result.atVector(V(k))), result.atConstantBias(B(k)))
            for k, t in self.keyframes
        ]
        if not self.imu_rate_output:
            return [base_estimate(t, nav, np.zeros(3), self.imu_R_base, self.imu_p_base, None, None) for t, nav, _ in states]
        out = self._imu_rate(states)
        if self._bridged:
            out = sorted(out + self._bridged, key=lambda e: e.stamp_s)
        return out

    def _imu_rate(self, states: list[tuple[float, gtsam.NavState, gtsam.imuBias.ConstantBias]]) -> list[StateEstimate]:
        """Every IMU sample: the preceding smoothed keyframe propagated by the IMU (mean-value samples)."""
        out: list[StateEstimate] = []
        params = self.builder.pim_params
        j = 0
        pim = nav0 = bias = None
        prev_t = prev_omega = prev_f = None
        for stamp, omega, f in self._imu:
            if j < len(states) and stamp >= states[j][0] - 1e-9:  # keyframes sit on IMU samples
                _, nav0, bias = states[j]
                pim = gtsam.PreintegratedCombinedMeasurements(params, bias)
                j += 1
            elif pim is not None:
                pim.integrateMeasurement(0.5 * (prev_f + f), 0.5 * (prev_omega + omega), stamp - prev_t)
            prev_t, prev_omega, prev_f = stamp, omega, f
            if pim is not None:
                nav = pim.predict(nav0, bias)
                out.append(base_estimate(stamp, nav, omega - bias.gyroscope(), self.imu_R_base, self.imu_p_base, None, None))
        return out

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(self._counters)
        out.update(self._info)
        out.update(self.builder.counters)
        return out


def _dim(values: gtsam.Values, key: int) -> int:
    """Tangent dimension of a variable: Pose3 (keyframes, tag landmarks) 6, bias 6, velocity and foothold points 3."""
    return {ord("x"): 6, ord("b"): 6, ord("v"): 3, ord("l"): 3, ord("t"): 6}[gtsam.Symbol(key).chr()]


@register("batch", online=False, order=20)
def make_batch(config: FgquadConfig, robot: RobotModel, context: BuildContext) -> BatchGraph:
    """Factory: the shared front end and ekf, the graph's keyframe builder, the LM settings."""
    c = config.estimators.batch
    return BatchGraph(
        robot, context.shared_front_end(), make_keyframe_builder(config, robot, c.leg_odometry_substeps),
        max_iterations=c.max_iterations,
        relative_error_tol=c.relative_error_tol,
        imu_rate_output=c.imu_rate_output,
    )
