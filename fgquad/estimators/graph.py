"""``graph``: an iSAM2 fixed-lag smoother over keyframes, with the ``ekf`` beside it.

The run's shared front end (:class:`fgquad.estimators.context.SharedFrontEnd`) turns
every measurement into a typed sample, and the ekf beside it consumes the sample first:
the graph reads the sample (contacts, kinematics, leg velocity, standstill), the ekf's
slip verdict and output, and the ekf's state only as its source of initial values and
priors and as the fallback output. Per measurement:

    every        1. the front end's sample and the ekf's output for it
    IMU sample   2. (at the start) a first keyframe with priors from the ekf's state and covariance
                 3. the mean-value IMU interval into the open preintegration
                 4. keyframe due (1/rate of IMU time): close it, guessed from the graph's own output
                 5. ready keyframes (leg measurements in) → one smoother update each:
                    IncrementalFixedLagSmoother (QR, fixed lag), marginals of the newest keyframe
                 6. output: the newest smoothed keyframe propagated by the IMU through the
                    keyframes still waiting and the open interval (``output_motion`` "imu",
                    the default), or by the IMU to the sample at which the update landed and
                    by the ekf's motion since that sample ("ekf": the ekf uses every leg
                    velocity as it comes); the output never waits for an update, an update
                    only moves the base of the next outputs
    leg sample   5. as above, once the front end has produced the sample's kinematics
    IMU gap      the output is the ekf's (which bridges it on the legs) and the smoother is
                 rebuilt from the ekf when the IMU is back (never integrated across); the
                 heading the gap lost is the ekf's consider term (``EkfView.heading``), added to
                 the output covariance
    LiDAR        a scan announced: a keyframe at its sweep end; a scan result (available
                 after its processing time): its factor on that keyframe, with the keyframe's
                 update if it is still waiting, else with the next update while the keyframe
                 is in the window (counted and dropped once it has left)
    camera       the same for an image the tag stage uses: a keyframe at its stamp, and its
                 tag pose's factor on it

Fallback: an update that throws, yields a non-finite state, a body-frame velocity far
from the ekf's or a keyframe far from its prediction (diverged), or takes longer than ``max_update_s``, switches the output to
the ekf's (same sample, no gap); the smoother is rebuilt from the ekf's state and
covariance at the next keyframe, and its output is used again after ``recover_updates``
good updates. Every fallback is counted by reason.
"""

from __future__ import annotations

import logging
import time
from array import array
from collections import Counter
from typing import TYPE_CHECKING, Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

import factors
from fgquad.estimators.base import StateEstimate, register
from fgquad.estimators.calibration_consider import calibration_apply_packed_kernel
from fgquad.estimators.graph_builder import (
    Keyframe,
    KeyframeBuilder,
    NavGuess,
    NavPriorCovariance,
    base_estimate,
    guess_from_ekf,
    is_finite_nav,
    prior_from_ekf,
)
from fgquad.estimators.heading_consider import heading_variance, shrink_along
from fgquad.frontend.samples import (
    ImageArrived,
    ImuGap,
    LegSample,
    LidarDelta,
    LidarResult,
    LidarScan,
    StaticInit,
    TagResult,
)
from fgquad.geometry import skew
from fgquad.measurements import ImuSample, Measurement

if TYPE_CHECKING:
    from fgquad.config import FgquadConfig
    from fgquad.estimators.context import BuildContext, SharedFrontEnd
    from fgquad.estimators.ekf import EkfView
    from fgquad.robot import RobotModel

log = logging.getLogger(__name__)


class SmootherFailure(RuntimeError):
    """The smoother produced no usable estimate."""


class Diverged(SmootherFailure):
    """The smoother's estimate is finite but implausible."""


class FixedLagGraph:
    """The online fixed-lag smoother.

    Args:
        robot: kinematics and the IMU mount.
        shared: the run's front end and the ekf beside it (the ekf's outputs are this
            estimator's when the graph is not healthy).
        builder: keyframes and factors from the front end.
        lag_s: smoother lag [s].
        isam_params: iSAM2 parameters (factorisation, relinearisation, findUnusedFactorSlots).
        covariance: output covariance from the marginals of the newest keyframe.
        max_update_s: an update taking longer (wall time) counts as falling behind.
        recover_updates: good updates after a rebuild before the output is the graph's again.
        max_velocity_disagreement_mps: a newest keyframe whose body-frame velocity is further
            than this from the ekf's counts as diverged (a finite but broken smoother).
        max_jump_m: ... and so does one that an update moves further than this from its
            prediction (a healthy update corrects it by millimetres to centimetres).
        eliminate_light: the builder's light keyframes (``leg_odometry_substeps`` above 1) are
            eliminated before they reach the smoother (:meth:`_eliminated`); False: they are
            states of the smoother.
        light_lag_s: as states, how long after their time the smoother keeps them before it
            marginalises them (None: ``lag_s``, as the keyframes). Eliminated, they are fixed at
            their first linearisation point, beside keyframes the smoother relinearises, and that
            mismatch gave the gyro bias about the vertical information the data do not hold (it
            drifted while the robot walked, and turned the heading); marginalised a few keyframe
            intervals after their time, they are relinearised with the keyframes meanwhile.
    """

    name = "graph"

    def __init__(
        self,
        robot: RobotModel,
        shared: SharedFrontEnd,
        builder: KeyframeBuilder,
        lag_s: float,
        isam_params: gtsam.ISAM2Params,
        covariance: bool = True,
        max_update_s: float = 0.5,
        recover_updates: int = 3,
        max_velocity_disagreement_mps: float = 0.5,
        max_jump_m: float = 0.3,
        eliminate_light: bool = True,
        light_lag_s: float | None = None,
        output_motion: str = "imu",
    ) -> None:
        self.robot = robot
        self.shared = shared
        self.ekf = shared.ekf  # its start (initial_state, gyro_bias_prior_sigma); its state through the steps' views
        shared.want_views()
        self._ekf_now: EkfView | None = None  # the ekf as it was at the latest measurement processed
        self.builder = builder
        self.lag_s = lag_s
        self.isam_params = isam_params
        self.covariance = covariance
        self.max_update_s = max_update_s
        self.recover_updates = recover_updates
        self.max_velocity_disagreement_mps = max_velocity_disagreement_mps
        self.max_jump_m = max_jump_m
        self.eliminate_light = eliminate_light
        self.light_lag_s = lag_s if light_lag_s is None else min(light_lag_s, lag_s)
        self.output_motion = output_motion
        self._ekf_at_imu: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # the ekf's (R, p, v) at the latest IMU sample
        # (R, p, v) of the graph and of the ekf at the latest IMU sample before the newest update: output_motion "ekf"
        # carries the first by the ekf's motion since the second (None: the IMU carries the graph's)
        self._carry: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self.base_R_imu = np.asarray(robot.base_R_imu, float)
        self.imu_R_base = self.base_R_imu.T
        self.base_p_imu = np.asarray(robot.base_p_imu, float)
        self.imu_p_base = -self.imu_R_base @ self.base_p_imu
        self._imu_lever = self.imu_R_base @ skew(self.base_p_imu) @ self.base_R_imu
        self._out_J = np.zeros((6, 6))
        self._out_J[3:6, 0:3] = self.base_R_imu
        self.smoother: gtsam.IncrementalFixedLagSmoother | None = None
        self._prev: ImuSample | None = None
        self._rebuild_pending = False
        self._good_updates = 0
        self._healthy = False
        self._smoothed_index: int | None = None  # newest keyframe the smoother has estimated
        self._bias = gtsam.imuBias.ConstantBias()
        self._anchor: gtsam.NavState | None = None  # the graph's state at the last closed keyframe
        self._kf_cov: tuple[np.ndarray, np.ndarray] | None = None  # (pose (δθ, δt), velocity) of the newest smoothed keyframe
        self._window: dict[int, float] = {}  # keyframes in the smoother: index -> stamp
        self._smoothed: dict[int, tuple[float, gtsam.Pose3, np.ndarray, np.ndarray]] = {}  # in the window: index -> (t, pose, v, gyro bias)
        self._final = array("d")  # keyframes that left the window: (index, t, p (3), R (9), v (3)) each, 17 floats
        self.update_times_s = array("d")
        self._counters: Counter[str] = Counter()
        self._fallbacks: Counter[str] = Counter()
        self._late = gtsam.NonlinearFactorGraph()  # LiDAR factors for keyframes already in the smoother
        self._held: list[Keyframe] = []  # ready light keyframes, for the next keyframe's update
        self._bridging = False  # the IMU has stalled and the front end bridges it on the legs
        self._heading_var_before_gap: float | None = None  # the smoother's, when the IMU stalled [rad²]

    # ------------------------------------------------------------------ the stream

    def process(self, m: Measurement) -> StateEstimate | None:
        step = self.shared.step(m)  # 1.
        if step.ekf_view is not None:
            self._ekf_now = step.ekf_view
        sample = step.sample
        for result in step.lidar:  # scan results that became available now, for keyframes at their scan times
            self._on_result(result)
        for result in step.tags:  # the same for images
            self._on_result(result)
        if isinstance(sample, LidarScan):
            self.builder.on_scan(sample.end_s)
            return None
        if isinstance(sample, ImageArrived):
            self.builder.request_keyframe(sample.stamp_s)
            return None
        if isinstance(sample, ImuSample):
            if self._bridging:  # the IMU is back after the legs bridged a stall
                return self._after_gap(sample, step.ekf_output)
            return self._on_imu(sample, step.ekf_output)
        if isinstance(sample, LegSample):
            if sample.bridge is not None:  # the IMU stalled: the ekf's output while the legs bridge it
                return self._on_bridge(step.ekf_output)
            if self._prev is not None:
                self.builder.on_leg(sample, step.slipping_feet, self._ekf_now.leg_noise_factor, step.leg_rejected)
                self._update_ready(sample.stamp_s)
            return None
        elif isinstance(sample, StaticInit):
            return self._on_imu(sample.imu, step.ekf_output)
        elif isinstance(sample, ImuGap):
            return self._on_gap(sample, step.ekf_output)
        return None

    def _on_result(self, result: LidarResult | TagResult) -> None:
        late = self.builder.pose_factors(result)
        if late is None:
            return
        k = self.builder.keyframe_index_of(result.stamp_s)
        if k in self._window and (not isinstance(result, LidarDelta) or self.builder.keyframe_index_of(result.previous_s) in self._window):
            self._late.push_back(late)
        else:
            self._counters["lidar_factors_outside_window" if isinstance(result, LidarResult) else "tag_factors_outside_window"] += 1

    def summary(self) -> dict[str, Any]:
        times = np.asarray(self.update_times_s) * 1e3
        out: dict[str, Any] = dict(self._counters)
        out["fallbacks"] = sum(self._fallbacks.values())
        out["fallbacks_by_reason"] = dict(self._fallbacks)
        out["smoother_updates"] = len(times)
        if len(times):
            out["smoother_update_ms_p50"] = float(np.percentile(times, 50))
            out["smoother_update_ms_p99"] = float(np.percentile(times, 99))
            out["smoother_update_ms_max"] = float(times.max())
        out["healthy_at_end"] = self._healthy
        out.update(self.builder.counters)
        out["ekf"] = self.shared.summary()
        return out

    def finish(self) -> dict[str, list[StateEstimate]]:
        """The keyframe-rate smoothed trajectory (each keyframe as last estimated, up to ``lag_s`` after it)."""
        self._record_window()
        self._finalize(list(self._smoothed))
        rows = np.frombuffer(self._final, dtype=float).reshape(-1, 17)
        rows = rows[np.argsort(rows[:, 0], kind="stable")]
        return {f"{self.name}_keyframes": [self._keyframe_estimate(row) for row in rows]}

    # ------------------------------------------------------------------ IMU: 2.-6.

    def _on_bridge(self, ekf_out: StateEstimate | None) -> StateEstimate | None:
        """A joint sample while the IMU has stalled: the ekf's output, the smoother paused.

        The legs' virtual IMU sample has no acceleration; integrated with the IMU's noise, the
        leg factors would explain the trot's accelerations as heading (on the simulated
        square a 2 s stall turned the graph's heading 1.8° more than the ekf's).
        """
        if ekf_out is None or self._prev is None:
            return ekf_out
        if not self._bridging:
            self._bridging = True
            self._start_gap()
        return self._fallback_output(ekf_out, "fallback")

    def _after_gap(self, sample: ImuSample, ekf_out: StateEstimate | None) -> StateEstimate | None:
        """The first IMU sample after a bridged stall: the smoother restarts from the ekf here."""
        self._bridging = False
        if ekf_out is None:
            return None
        self._prev = sample
        self._rebuild(sample)
        return self._fallback_output(ekf_out, "fallback")

    def _on_gap(self, gap: ImuGap, ekf_out: StateEstimate | None) -> StateEstimate | None:
        """No IMU (and no joints) over the gap: the smoother restarts from the ekf at the sample after it."""
        if ekf_out is None or self._prev is None:
            return ekf_out
        self._start_gap()
        self._bridging = False  # a stall that ended in this gap: restarted here, not again at the next sample
        self._prev = gap.imu
        self._rebuild(gap.imu)
        return self._fallback_output(ekf_out, "fallback")

    def _start_gap(self) -> None:
        self._counters["imu_gaps"] += 1
        if self._healthy and self._kf_cov is not None and self._anchor is not None:  # the heading's variance before the gap
            self._heading_var_before_gap = heading_variance(self._kf_cov[0][0:3, 0:3], self._anchor.attitude().matrix())
        self._fail("imu_gap")

    def _on_imu(self, sample: ImuSample, ekf_out: StateEstimate | None) -> StateEstimate | None:
        if ekf_out is None:
            return None  # the ekf has not started
        t = sample.stamp_s
        if self._prev is None:
            self._start(sample)  # 2.
            return self._fallback_output(ekf_out, "warmup")
        prev, self._prev = self._prev, sample
        dt = t - prev.stamp_s
        if self.output_motion == "ekf":  # the ekf's state as it was now (the views hold its arrays, never written into)
            e = self._ekf_now
            self._ekf_at_imu = (e.R, e.p, e.v)
        self.builder.integrate(sample.stamp_s, 0.5 * (prev.imu_omega + sample.imu_omega), 0.5 * (prev.imu_f + sample.imu_f), dt, sample.imu_omega)  # 3.
        if self._rebuild_pending:
            self._rebuild(sample)
        elif self.builder.keyframe_due(t):  # 4.
            closing = self.builder.pim
            if self._anchor is not None:
                self._anchor = closing.predict(self._anchor, self._bias)
            if self._healthy:
                guess = NavGuess(self._anchor.pose(), np.asarray(self._anchor.velocity(), float), self._bias)
            else:
                guess = guess_from_ekf(self._ekf_now.nav_state())
            self.builder.close_keyframe(t, guess, sample.imu_omega - guess.bias.gyroscope())
        self._update_ready(t)  # 5.
        if not self._healthy or self._anchor is None:
            return self._fallback_output(ekf_out, "warmup" if not self._fallbacks else "fallback")
        return self._output(sample)  # 6.

    def _start(self, sample: ImuSample) -> None:
        self._prev = sample
        self._new_smoother()
        guess, prior = self.builder.start_prior(self._ekf_now.nav_state(), self.ekf.initial_state(), self.ekf.gyro_bias_prior_sigma())
        self.builder.restart(sample.stamp_s, guess, prior, sample.imu_omega - guess.bias.gyroscope())

    def _new_smoother(self) -> None:
        self.smoother = gtsam.IncrementalFixedLagSmoother(self.lag_s, self.isam_params)
        self._finalize(list(self._window))  # as last estimated by the smoother being replaced
        self._window.clear()
        self._late = gtsam.NonlinearFactorGraph()
        self._held = []
        self._smoothed_index = None
        self._anchor = None
        self._kf_cov = None
        self._good_updates = 0

    def _rebuild(self, sample: ImuSample) -> None:
        """Start a new smoother at this sample from the ekf's state and marginals."""
        self._rebuild_pending = False
        self._counters["rebuilds"] += 1
        self._new_smoother()
        guess, prior = prior_from_ekf(self._ekf_now.nav_state())
        before, self._heading_var_before_gap = self._heading_var_before_gap, None
        if before is not None and self._ekf_now.heading.variance > 0.0:
            # after an IMU gap the ekf's heading is back at its own pre-gap variance (the gap's is its consider term);
            # the smoother's heading was known better than that (a loose heading prior lets it turn the heading to
            # absorb the other factors' residuals: 0.27° at the first update after a 2 s stall on the simulated square)
            e = np.zeros(6)
            e[0:3] = guess.pose.rotation().matrix()[2]
            ev = np.cross([0.0, 0.0, 1.0], guess.velocity)
            vel = prior.velocity + self._ekf_now.heading.variance * np.outer(ev, ev)
            prior = NavPriorCovariance(shrink_along(prior.pose, e, before)[0], vel, prior.bias)
        self.builder.restart(sample.stamp_s, guess, prior, sample.imu_omega - guess.bias.gyroscope())

    # ------------------------------------------------------------------ 5. smoother updates

    def _update_ready(self, now_s: float) -> None:
        nav = None
        for kf in self.builder.ready(now_s):
            if self._rebuild_pending:
                self._held.clear()
                continue  # the failed smoother's keyframes are dropped
            if kf.light:  # a leg-odometry sub-keyframe: into the smoother with the next keyframe, one update for both
                self._held.append(kf)
                continue
            nav = self._update(kf)
        if nav is not None and self._held and not self._rebuild_pending:  # light keyframes ready after the update
            self._anchor = self._propagate_to_open(nav)
        if nav is not None and self._healthy and self._ekf_at_imu is not None:
            self._carry_from_now()

    def _carry_from_now(self) -> None:
        """After an update: the output the IMU carries to the latest IMU sample, and the ekf's state then, the two
        ends of the carry by the ekf's motion (everything the smoother has was in the ekf by that sample, so the
        ekf's motion from there on is only what the smoother has not seen yet)."""
        R_e, p_e, v_e = self._ekf_at_imu
        nav = self.builder.pim.predict(self._anchor, self._bias)
        self._carry = (nav.attitude().matrix(), np.asarray(nav.position(), float), np.asarray(nav.velocity(), float), R_e, p_e, v_e)

    def _update(self, kf: Keyframe) -> NavGuess | None:
        """One smoother update with ``kf`` (and the light keyframes held before it); its estimate, or None
        when the update failed."""
        held, self._held = self._held, []
        timestamps = gtsam.FixedLagSmootherKeyTimestampMap()
        factors_, values = kf.factors, kf.values
        t0 = time.perf_counter()
        if held and self.eliminate_light:
            factors_ = self._eliminated(held, kf)
            held = []
        elif held:
            factors_, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
            for part in (*held, kf):
                factors_.push_back(part.factors)
                values.insert(part.values)
        for part in (*held, kf):
            # a light keyframe's own states marginalised light_lag_s after its time (the landmarks it holds keep theirs)
            shift = self.lag_s - self.light_lag_s if part.light else 0.0
            own = (X(part.index), V(part.index), B(part.index))
            for key, t in part.timestamps.items():
                timestamps.insert((key, t - shift if key in own else t))
        try:
            self._record_leaving(kf.stamp_s)
            if self._late.size():  # results of scans whose keyframes are already in the smoother
                factors_.push_back(self._late)
                self._late = gtsam.NonlinearFactorGraph()
            self.smoother.update(factors_, values, timestamps)
            k = kf.index
            pose = self.smoother.calculateEstimatePose3(X(k))
            vel = np.asarray(self.smoother.calculateEstimateVector(V(k)), float)
            bias = self.smoother.calculateEstimateConstantBias(B(k))
            nav = NavGuess(pose, vel, bias)
            if not is_finite_nav(nav):
                raise SmootherFailure("non-finite estimate")
            disagreement = self._velocity_disagreement(nav)
            if disagreement > self.max_velocity_disagreement_mps:
                raise Diverged(f"body-frame velocity {disagreement:.2f} m/s away from the ekf's")
            jump = float(np.linalg.norm(np.asarray(pose.translation()) - np.asarray(kf.guess.pose.translation())))
            if jump > self.max_jump_m:
                raise Diverged(f"the newest keyframe moved {jump:.2f} m from its prediction")
            cov = None
            if self.covariance:
                cov = (self.smoother.marginalCovariance(X(k)), self.smoother.marginalCovariance(V(k)))
                if not (np.all(np.isfinite(cov[0])) and np.all(np.isfinite(cov[1]))):
                    raise SmootherFailure("non-finite marginals")
        except (RuntimeError, ValueError, IndexError) as e:
            reason = "diverged" if isinstance(e, Diverged) else "nonfinite" if isinstance(e, SmootherFailure) else "exception"
            log.warning("graph: smoother update at keyframe %d (t=%.3f) failed (%s): %s", kf.index, kf.stamp_s, reason, e)
            self._fail(reason)
            return None
        elapsed = time.perf_counter() - t0
        self.update_times_s.append(elapsed)
        # the keyframe as first estimated (re-read from the smoother when it leaves the window); the light ones
        # between are not in the keyframe trajectory (graph_keyframes): the smoother marginalises them sooner
        self._window[kf.index] = kf.stamp_s
        self._smoothed[kf.index] = (kf.stamp_s, pose, vel, np.asarray(bias.gyroscope(), float))
        if elapsed > self.max_update_s:
            log.warning("graph: smoother update took %.3f s (limit %.3f s)", elapsed, self.max_update_s)
            self._fail("behind")
            return None
        self._smoothed_index, self._bias, self._kf_cov = kf.index, bias, cov
        self._anchor = self._propagate_to_open(nav)
        self._good_updates += 1
        if not self._healthy and self._good_updates >= (self.recover_updates if self._fallbacks else 1):
            self._healthy = True
        return nav

    def _eliminated(self, held: list[Keyframe], kf: Keyframe) -> gtsam.NonlinearFactorGraph:
        """``kf``'s factors with the light keyframes before it eliminated: the factors on their states
        (the IMU and the leg odometry from the previous keyframe through them to ``kf``, their standstill
        factors) linearised at the guesses (the previous keyframe at the smoother's estimate), the light
        states eliminated, and what is left on the two keyframes' states kept as one linear factor
        (``LinearContainerFactor``, fixed at that point as the smoother's own marginals are). To first
        order the keyframes get what the light states would have given them, and the smoother keeps
        one state per keyframe interval."""
        light = {key for part in held for key in part.values.keys()}
        local, out = gtsam.NonlinearFactorGraph(), gtsam.NonlinearFactorGraph()
        for part in (*held, kf):
            graph = part.factors
            for i in range(graph.size()):
                if graph.exists(i):
                    factor = graph.at(i)
                    (local if any(key in light for key in factor.keys()) else out).push_back(factor)
        point = gtsam.Values()
        for part in held:
            point.insert(part.values)
        for key in {key for i in range(local.size()) for key in local.at(i).keys()} - light:
            if kf.values.exists(key):
                continue
            kind = chr(gtsam.Symbol(key).chr())
            if kind == "x":
                point.insert(key, self.smoother.calculateEstimatePose3(key))
            elif kind == "v":
                point.insert(key, np.asarray(self.smoother.calculateEstimateVector(key), float))
            else:
                point.insert(key, self.smoother.calculateEstimateConstantBias(key))
        point.insert(kf.values)
        ordering = gtsam.Ordering()
        for key in sorted(light):
            ordering.push_back(key)
        # QR: the marginal is a relative one (rank-deficient: no absolute position or yaw in it), which a
        # Cholesky (a HessianFactor's, the default) cannot hand to the smoother as rows
        _, marginal = local.linearize(point).eliminatePartialSequential(ordering, gtsam.EliminateQR)
        for i in range(marginal.size()):
            if marginal.exists(i):
                out.push_back(gtsam.LinearContainerFactor(marginal.at(i), point))
        self._counters["light_keyframes_eliminated"] += len(held)
        return out

    def _velocity_disagreement(self, nav: NavGuess) -> float:
        """|body-frame velocity of the newest keyframe − the ekf's now| [m/s].

        Body-frame, so that the two estimators' different (unobservable) heading drift does
        not count; the ekf's velocity is observed by the legs at every joint sample. The
        keyframe is a few tens of ms older than the ekf's state, which a trot's velocity
        ripple (~0.1 m/s) does not come near the threshold in.
        """
        f = self._ekf_now.nav_state()
        ours = nav.pose.rotation().unrotate(nav.velocity)
        theirs = f.world_R_imu.T @ f.world_v_imu
        return float(np.linalg.norm(np.asarray(ours, float) - theirs))

    def _propagate_to_open(self, nav: NavGuess) -> gtsam.NavState:
        """The smoothed keyframe's state carried through the keyframes after it (light ones held for the next
        update, then those still waiting), to the open interval's start."""
        state = nav.nav_state()
        for waiting in (*self._held, *self.builder.pending):
            state = waiting.pim.predict(state, nav.bias)
        return state

    def _fail(self, reason: str) -> None:
        self._fallbacks[reason] += 1
        self._healthy = False
        self._rebuild_pending = True
        self._carry = None  # the IMU carries the rebuilt smoother's start until its first update

    def _record_leaving(self, t_new: float) -> None:
        """Keep the last estimate of keyframes the next update marginalises."""
        leaving = [i for i, t in self._window.items() if t < t_new - self.lag_s]
        for i in leaving:
            del self._window[i]
        self._record(leaving)
        self._finalize(leaving)

    def _finalize(self, indices: list[int]) -> None:
        """Move keyframes out of the window's store into the compact one (flat memory over long runs)."""
        for i in indices:
            entry = self._smoothed.pop(i, None)
            if entry is None:
                continue
            t, pose, vel, _ = entry
            self._final.extend([float(i), t, *np.asarray(pose.translation(), float), *pose.rotation().matrix().ravel(), *vel])

    def _record_window(self) -> None:
        self._record(list(self._window))

    def _record(self, indices: list[int]) -> None:
        if not indices or self.smoother is None:
            return
        try:
            est = self.smoother.calculateEstimate()
        except RuntimeError:
            return
        for i in indices:
            if est.exists(X(i)):
                t = self._smoothed[i][0]
                self._smoothed[i] = (t, est.atPose3(X(i)), np.asarray(est.atVector(V(i)), float),
                                     np.asarray(est.atConstantBias(B(i)).gyroscope(), float))

    # ------------------------------------------------------------------ 6. output

    def _fallback_output(self, ekf_out: StateEstimate, kind: str) -> StateEstimate:
        self._counters[f"ekf_outputs_{kind}"] += 1
        return ekf_out

    def _output(self, sample: ImuSample) -> StateEstimate:
        pim = self.builder.pim
        if self._carry is not None:  # carried by the ekf's motion since the latest update (C: graph from ekf)
            R_g, p_g, v_g, R_0, p_0, v_0 = self._carry
            e = self._ekf_now
            C = R_g @ R_0.T
            nav = gtsam.NavState(gtsam.Pose3(gtsam.Rot3(C @ e.R), p_g + C @ (e.p - p_0)), v_g + C @ (e.v - v_0))
        else:
            nav = pim.predict(self._anchor, self._bias)
        omega_imu = sample.imu_omega - self._bias.gyroscope()
        pose_cov = vel_cov = None
        if self._kf_cov is not None:
            pose_cov, vel_cov = self._output_covariance(nav, pim)
        return base_estimate(sample.stamp_s, nav, omega_imu, self.imu_R_base, self.imu_p_base, pose_cov, vel_cov)

    def _output_covariance(self, nav: gtsam.NavState, pim: gtsam.PreintegratedCombinedMeasurements) -> tuple[np.ndarray, np.ndarray]:
        """Keyframe marginals plus the open interval's preintegration covariance, in fgquad's (δp, δθ) base convention.

        First order and without cross terms: the preintegrated rotation/position/velocity
        noise is added to the keyframe's marginal, both mapped at the current attitude.
        """
        pose_kf, vel_kf = self._kf_cov
        R = nav.attitude().matrix()
        C = pim.preintMeasCov()  # (δR, δp, δv, δb_a, δb_g), keyframe body frame
        J = self._out_J  # (δθ_imu, δt_imu) -> (δp_base, δθ_base); the rows of δθ_base are constant
        J[0:3, 3:6] = R
        J[0:3, 0:3] = R @ self._imu_lever
        pose = J @ (pose_kf + _block_diag_rot_pos(C)) @ J.T
        vel = vel_kf + R @ C[6:9, 6:9] @ R.T
        if (heading := self._ekf_now.heading).variance > 0.0:  # the heading IMU gaps lost (the ekf took it out of the covariance)
            world_R_base = R @ self.imu_R_base
            p = np.asarray(nav.position(), float) + R @ self.imu_p_base
            v = np.asarray(nav.velocity(), float)  # the lever arm's velocity is left out
            pose, vel = heading.apply(pose, vel, p, world_R_base, v)
        if (calibration := self._ekf_now.calibration) is not None:  # what the calibration leaves unknown (the ekf's path)
            pose, vel = calibration_apply_packed_kernel(calibration, pose, vel, R @ self.imu_R_base, np.asarray(nav.velocity(), float),
                                                        *self._ekf_now.calibration_vars)
        return pose, vel

    def _keyframe_estimate(self, row: np.ndarray) -> StateEstimate:
        pose = gtsam.Pose3(gtsam.Rot3(row[5:14].reshape(3, 3)), row[2:5])
        return base_estimate(float(row[1]), gtsam.NavState(pose, row[14:17].copy()), np.zeros(3), self.imu_R_base,
                              self.imu_p_base, None, None)


def _block_diag_rot_pos(C: np.ndarray) -> np.ndarray:
    """The preintegrated rotation and position covariance as a (δθ, δt) block (cross terms dropped)."""
    out = np.zeros((6, 6))
    out[0:3, 0:3] = C[0:3, 0:3]
    out[3:6, 3:6] = C[3:6, 3:6]
    return out


def make_isam_params(factorization: str, relinearize_threshold: float, relinearize_skip: int) -> gtsam.ISAM2Params:
    """iSAM2 parameters: QR by default (GTSAM 4.3's Cholesky throws false "indeterminate
    system" errors on ordinary IMU graphs), and reuse of removed factor slots so the graph
    does not grow without bound."""
    p = gtsam.ISAM2Params()
    p.setFactorization(factorization)
    p.setRelinearizeThreshold(relinearize_threshold)
    p.relinearizeSkip = relinearize_skip
    p.findUnusedFactorSlots = True
    return p


def make_keyframe_builder(config: FgquadConfig, robot: RobotModel, leg_odometry_substeps: int | None = None) -> KeyframeBuilder:
    """The builder from the ``graph`` config (shared by ``batch``, which may cut the leg odometry finer:
    ``leg_odometry_substeps``, None: the graph's)."""
    c = config.estimators.graph
    n = config.imu_noise.overridden(c.gyro_noise, c.accel_noise)
    params = factors.make_preintegration_params(
        gyro_noise=n.gyro_noise,
        accel_noise=n.accel_noise,
        gyro_bias_rw=n.gyro_bias_rw,
        accel_bias_rw=n.accel_bias_rw,
        gravity_mps2=n.gravity_mps2,
        integration_sigma=c.integration_sigma,
    )
    return KeyframeBuilder(
        robot, params,
        keyframe_rate_hz=c.keyframe_rate_hz,
        keyframe_on_contact_events=c.keyframe_on_contact_events,
        keyframe_jitter=c.keyframe_jitter,
        leg_odometry_substeps=c.leg_odometry_substeps if leg_odometry_substeps is None else leg_odometry_substeps,
        wait_s=c.measurement_wait_s,
        encoder_sigma_rad=c.encoder_sigma_rad if c.encoder_sigma_rad is not None else config.leg_odometry.encoder_sigma_rad,
        kinematic_floor_m=c.kinematic_floor_m,
        contact_kernel=c.contact_kernel,
        contact_kernel_k=c.contact_kernel_k,
        slip_sigma_m=c.slip_sigma_m,
        leg_velocity=c.leg_velocity,
        leg_velocity_noise_scale=c.leg_velocity_noise_scale,
        standstill_sigmas=tuple(c.standstill_sigmas) if c.standstill_factor else None,
        slip_handling=c.slip_handling,
        leg_odometry=c.leg_odometry,
        leg_odometry_noise_scale=c.leg_odometry_noise_scale,
        leg_odometry_adaptive=c.leg_odometry_adaptive,
        leg_factor=c.leg_factor,
        leg_track_noise_scale=c.leg_track_noise_scale,
        terrain_sigma_m=c.terrain_sigma_m if c.terrain == "flat" else None,
        tag_kernel=config.camera.kernel,
        tag_kernel_k=config.camera.kernel_k,
        tag_landmarks=config.camera.landmarks,
        base_T_camera=robot.base_T_camera,
    )


@register("graph", order=10)
def make_graph(config: FgquadConfig, robot: RobotModel, context: BuildContext) -> FixedLagGraph:
    """Factory: the shared front end and ekf (fallback), the keyframe builder and the smoother."""
    c = config.estimators.graph
    return FixedLagGraph(
        robot, context.shared_front_end(), make_keyframe_builder(config, robot),
        lag_s=c.lag_s,
        isam_params=make_isam_params(c.factorization, c.relinearize_threshold, c.relinearize_skip),
        covariance=c.covariance,
        max_update_s=c.max_update_s,
        recover_updates=c.recover_updates,
        max_velocity_disagreement_mps=c.max_velocity_disagreement_mps,
        max_jump_m=c.max_jump_m,
        eliminate_light=c.light_keyframes == "eliminated",
        light_lag_s=c.light_keyframes_lag_s,
        output_motion=c.output_motion,
    )

