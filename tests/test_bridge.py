"""The stance feet's yaw that bridges an IMU stall (fgquad/frontend/bridge.py)."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest

from fgquad.frontend.bridge import LegYawBias, StanceYaw

NOMINAL = np.array([[0.19, 0.13, -0.3], [0.19, -0.13, -0.3], [-0.19, 0.13, -0.3], [-0.19, -0.13, -0.3]])  # FL FR RL RR
PAIRS = ((0, 3), (1, 2))  # the trot's diagonals


def _yaw(t: float) -> float:
    return 0.2 * t + 0.15 * t * t  # a turn that speeds up: 0.2 -> 0.8 rad/s over 2 s


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _feet_in_base(R: np.ndarray, p: np.ndarray, stance: list[bool], was: list[bool], anchors: np.ndarray) -> np.ndarray:
    """The feet in the base frame of a base at (R, p): a stance foot fixed in the world where it landed (``anchors``,
    updated at its touchdown), a swing foot at its nominal place in the base."""
    feet = NOMINAL.copy()
    for i in range(4):
        if stance[i] and not was[i]:  # touchdown: the foot is fixed where it lands
            anchors[i] = p + R @ NOMINAL[i]
        if stance[i]:
            feet[i] = R.T @ (anchors[i] - p)
    return feet


def _trot(duration_s: float, rate_hz: float, stance_s: float, flight_s: float, noise_m: float, seed: int = 0):
    """(stamps, base-frame feet, stance flags) of a base at 0.3 m/s turning by ``_yaw`` whose
    diagonal pairs alternate, world-fixed while in stance, with ``flight_s`` between them."""
    rng = np.random.default_rng(seed)
    stamps = np.arange(0.0, duration_s, 1.0 / rate_hz)
    period = 2 * (stance_s + flight_s)
    anchors = np.zeros((4, 3))
    was = [False] * 4
    out = []
    for t in stamps:
        R = _rz(_yaw(t))
        p = np.array([0.3 * t, 0.0, 0.3])
        phase = t % period
        active = 0 if phase < stance_s else 1 if stance_s + flight_s <= phase < 2 * stance_s + flight_s else None
        stance = [active is not None and i in PAIRS[active] for i in range(4)]
        feet = _feet_in_base(R, p, stance, was, anchors)
        was = stance
        out.append((t, feet + rng.normal(scale=noise_m, size=(4, 3)), stance))
    return out


@pytest.mark.parametrize("rate_hz", [100.0, 500.0])
def test_the_stance_feet_give_the_yaw_of_a_speeding_up_turn(rate_hz):
    samples = _trot(2.0, rate_hz, stance_s=0.27, flight_s=0.04, noise_m=1e-4)
    tracker = StanceYaw(rate0_radps=0.2)
    yaw = sum(tracker.update(t, feet, stance) for t, feet, stance in samples)
    truth = _yaw(samples[-1][0]) - _yaw(samples[0][0])
    # 0.2 -> 0.8 rad/s over 2 s; 6 flights of 40 ms, each held at the rate before it, then corrected
    assert math.degrees(abs(yaw - truth)) < 0.3, (math.degrees(yaw), math.degrees(truth))
    assert tracker.held_samples > 0  # the flights were bridged on the held rate


def test_the_flights_are_corrected_by_the_rate_after_them():
    samples = _trot(2.0, 200.0, stance_s=0.2, flight_s=0.1, noise_m=0.0)
    truth = _yaw(samples[-1][0]) - _yaw(samples[0][0])
    with_correction, without = StanceYaw(0.2), StanceYaw(0.2, correct_after_s=math.inf)
    corrected = sum(with_correction.update(t, f, s) for t, f, s in samples)
    held = sum(without.update(t, f, s) for t, f, s in samples)
    # held, each 0.1 s flight misses the rate's growth since the window before it (~0.3 rad/s² · 0.1 s · 0.1 s)
    assert abs(corrected - truth) < 0.25 * abs(held - truth)
    assert math.degrees(abs(corrected - truth)) < 0.2


def test_a_slipping_pair_is_dropped_not_followed():
    samples = _trot(1.0, 200.0, stance_s=0.27, flight_s=0.04, noise_m=0.0)
    truth = _yaw(samples[-1][0]) - _yaw(samples[0][0])
    tracker = StanceYaw(0.2)
    yaw = 0.0
    for k, (t, feet, stance) in enumerate(samples):
        if stance[0] and 0.1 < t < 0.2:  # FL slides 2 cm/sample outwards in the base (not world-fixed)
            feet = feet.copy()
            feet[0] += [0.0, 0.02 * (k % 10), 0.0]
        yaw += tracker.update(t, feet, stance)
    assert math.degrees(abs(yaw - truth)) < 0.5


def _twisted(samples, offset_radps: float):
    """The samples with the base-frame feet turned by −offset·t about z: the legs read the yaw
    ``offset_radps`` ahead of the truth, as slipping feet or a kinematic error make them."""
    out = []
    for t, feet, stance in samples:
        out.append((t, feet @ _rz(-offset_radps * t).T, stance))
    return out


def _gyro_rate(t: float) -> float:
    return 0.2 + 0.3 * t  # d/dt of _yaw


def test_the_legs_yaw_offset_is_learnt_while_stepping_and_taken_out():
    offset = math.radians(-3.0)
    samples = _twisted(_trot(10.0, 200.0, stance_s=0.27, flight_s=0.04, noise_m=1e-4), offset)
    bias = LegYawBias()
    for t, feet, stance in samples:
        bias.update(t, feet, stance, _gyro_rate(t))
    # 10 s of stepping in 0.5 s chunks, forgetting over 20 s
    assert abs(bias.stepping_s - 20.0 * (1.0 - math.exp(-9.5 / 20.0))) < 0.5
    b, sigma = bias.offset()
    assert abs(b - offset) < math.radians(0.2) and sigma < 0.2 * abs(offset), (math.degrees(b), math.degrees(sigma))
    assert abs(bias.rate_radps - offset) < math.radians(0.3)
    # the next 2 s, on the legs alone: with the offset taken out the yaw is within a fraction of what it loses without
    later = [(t + 10.0, feet, stance) for t, feet, stance in _twisted(_trot(2.0, 200.0, 0.27, 0.04, 1e-4, seed=1), offset)]
    legs = StanceYaw(_gyro_rate(0.0))
    raw = sum(legs.update(t, f, s) for t, f, s in later)
    corrected = raw - bias.rate_radps * (later[-1][0] - later[0][0])
    truth = _yaw(2.0) - _yaw(0.0)
    assert abs(raw - truth - offset * 2.0) < math.radians(0.5)  # the legs alone lose the offset's 6 deg
    assert abs(corrected - truth) < 0.25 * abs(raw - truth)


def test_the_offsets_noise_is_what_it_scatters_by_and_an_offset_inside_it_is_not_taken_out():
    # 1 mm of foot noise and no offset: the legs' yaw is noisy, its learnt offset scatters about zero
    learnt, sigmas, taken = [], [], []
    for seed in range(12):
        bias = LegYawBias()
        for t, feet, stance in _trot(10.0, 200.0, stance_s=0.27, flight_s=0.04, noise_m=1e-3, seed=seed):
            bias.update(t, feet, stance, _gyro_rate(t))
        b, sigma = bias.offset()
        learnt.append(b)
        sigmas.append(sigma)
        taken.append(bias.rate_radps)
    scatter = float(np.std(learnt))
    assert 0.6 < scatter / np.mean(sigmas) < 1.6, (math.degrees(scatter), math.degrees(np.mean(sigmas)))  # measured 1.0
    # measured 0.34 (taken as learnt: 1)
    assert np.mean(np.abs(taken)) < 0.4 * np.mean(np.abs(learnt)), (np.degrees(taken), np.degrees(learnt))


def test_nothing_is_learnt_while_the_robot_stands():
    feet = NOMINAL.copy()
    bias = LegYawBias()
    for k in range(2000):  # 10 s standing, the legs reading a yaw the gyro does not
        t = k / 200.0
        bias.update(t, feet @ _rz(0.05 * t).T, [True] * 4, 0.0)
    assert bias.stepping_s == 0.0 and bias.rate_radps == 0.0


def test_a_hole_in_the_joints_restarts_the_legs_yaw_instead_of_holding_its_rate_across_it():
    offset = math.radians(-3.0)
    samples = _twisted(_trot(6.0, 200.0, stance_s=0.27, flight_s=0.04, noise_m=1e-4), offset)
    kept = [s for s in samples if not 3.0 < s[0] < 3.5]  # 0.5 s without joints
    bias = LegYawBias()
    for t, feet, stance in kept:
        bias.update(t, feet, stance, _gyro_rate(t))
    assert bias.stepping_s < 5.5  # the hole is not stepping time
    b, _ = bias.offset()
    assert abs(b - offset) < math.radians(0.3), math.degrees(b)


# ----------------------------------------------------------------------------- the kernels against plain Python


class _PythonStanceYaw:
    """The stance yaw as plain Python (dict of references, deque of anchored yaws), as it was before the kernels."""

    def __init__(self, rate0: float, rigid_tol: float = 0.005, hold: float = 0.1, correct_after: float = 0.05) -> None:
        self.rigid_tol, self.hold, self.correct_after = rigid_tol, hold, correct_after
        self.yaw, self.rate, self.offset, self.held = 0.0, float(rate0), 0.0, 0
        self.stamp = None
        self.refs: dict = {}
        self.anchored: deque = deque()
        self.gap = None

    def update(self, t: float, feet: np.ndarray, stance: list[bool]) -> float:
        prev_yaw, prev_stamp, self.stamp = self.yaw, self.stamp, t
        feet = feet.tolist()
        if prev_stamp is None:
            self._reference(feet, stance)
            return 0.0
        yaws = []
        for key, (d_ref, length, yaw_ref) in tuple(self.refs.items()):
            i, j = key
            dx, dy, dz = feet[j][0] - feet[i][0], feet[j][1] - feet[i][1], feet[j][2] - feet[i][2]
            if not (stance[i] and stance[j]) or abs(math.sqrt(dx * dx + dy * dy + dz * dz) - length) > self.rigid_tol:
                del self.refs[key]
            else:
                yaws.append(yaw_ref - math.atan2(d_ref[0] * dy - d_ref[1] * dx, d_ref[0] * dx + d_ref[1] * dy))
        if yaws:
            self.yaw = sum(yaws) / len(yaws) + self.offset
            self.anchored.append((t, self.yaw))
            if self.gap is not None and not t - self.gap[1] < self.correct_after:
                start, end, held = self.gap
                after = [(s, y) for s, y in self.anchored if s >= end]
                self.gap = None
                if len(after) >= 2 and after[-1][0] > after[0][0]:
                    delta = 0.5 * ((after[-1][1] - after[0][1]) / (after[-1][0] - after[0][0]) - held) * (end - start)
                    self.offset += delta
                    self.yaw += delta
                    self.anchored = deque((s, y + delta) for s, y in self.anchored)
            keep = max(self.hold, self.correct_after) if math.isfinite(self.correct_after) else self.hold
            while len(self.anchored) > 2 and self.anchored[0][0] < t - keep:
                self.anchored.popleft()
            for k, (t0, y0) in enumerate(self.anchored):
                if t0 >= t - self.hold:
                    t1, y1 = self.anchored[-1]
                    if k < len(self.anchored) - 1 and t1 > t0:
                        self.rate = (y1 - y0) / (t1 - t0)
                    break
        else:
            if self.gap is None or self.gap[1] < prev_stamp:
                self.gap = [prev_stamp, t, self.rate]
            self.gap[1] = t
            self.yaw += self.rate * (t - prev_stamp)
            self.held += 1
        self._reference(feet, stance)
        return self.yaw - prev_yaw

    def _reference(self, feet: list, stance: list[bool]) -> None:
        on = [i for i, s in enumerate(stance) if s]
        if len(self.refs) == len(on) * (len(on) - 1) // 2:
            return
        for k, i in enumerate(on):
            for j in on[k + 1:]:
                d = tuple(feet[j][c] - feet[i][c] for c in range(3))
                if (i, j) not in self.refs and math.hypot(d[0], d[1]) >= 0.05:
                    self.refs[(i, j)] = (d, math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]), self.yaw - self.offset)


class _PythonLegYawBias:
    def __init__(self) -> None:
        self.legs, self.stamp, self.chunk, self.sums, self.chunks, self.last_swing = _PythonStanceYaw(0.0), None, [0.0, 0.0], [0.0] * 4, 0, -math.inf

    def update(self, t: float, feet: np.ndarray, stance: list[bool], gyro: float) -> None:
        prev, self.stamp = self.stamp, t
        if not all(stance):
            self.last_swing = t
        stepping = t - self.last_swing < 0.3
        if prev is not None and t - prev > 0.05:
            self.legs, self.chunk, prev = _PythonStanceYaw(0.0), [0.0, 0.0], None
        increment = self.legs.update(t, feet, stance)
        if prev is None or not stepping:
            return
        self.chunk[0] += increment - gyro * (t - prev)
        self.chunk[1] += t - prev
        if self.chunk[1] >= 0.5:
            e, dt = self.chunk
            keep = math.exp(-dt / 20.0)
            a, se, st, n = self.sums
            self.sums = [a * keep + e * e / dt, se * keep + e, st * keep + dt, n * keep + 1.0]
            self.chunks += 1
            self.chunk = [0.0, 0.0]


def _walk(duration_s: float, rate_hz: float, noise_m: float, seed: int = 0):
    """A base turning by ``_yaw`` on three or four world-fixed feet: standing for 0.3 s, then each foot in turn
    swings for 0.1 s of every 0.5 s (up to six pairs in stance, their yaws averaged)."""
    rng = np.random.default_rng(seed)
    anchors = np.array([_rz(_yaw(0.0)) @ f for f in NOMINAL])
    was = [True] * 4
    out = []
    for t in np.arange(0.0, duration_s, 1.0 / rate_hz):
        R, p = _rz(_yaw(t)), np.array([0.1 * t, 0.0, 0.3])
        swing = int((t - 0.3) / 0.125) % 4 if t >= 0.3 and (t - 0.3) % 0.5 < 0.4 and (t - 0.3) % 0.125 < 0.1 else None
        stance = [i != swing for i in range(4)]
        feet = _feet_in_base(R, p, stance, was, anchors)
        was = stance
        out.append((t, feet + rng.normal(scale=noise_m, size=(4, 3)), stance))
    return out


def _rough(samples, seed: int):
    """The samples with slips (a foot sliding for a few samples), dropped pairs and a hole in the stamps."""
    rng = np.random.default_rng(seed)
    out = []
    for k, (t, feet, stance) in enumerate(samples):
        feet = feet.copy()
        if k % 97 < 4:
            feet[k % 4] += rng.normal(scale=0.01, size=3)
        if 1.0 < t < 1.2:  # the joints stop: the LegYawBias restarts after it
            continue
        out.append((t, feet, list(stance)))
    return out


@pytest.mark.parametrize(("rate_hz", "correct_after"), [(200.0, 0.05), (400.0, math.inf), (5000.0, 0.05)])
def test_the_compiled_stance_yaw_gives_what_the_python_gave_to_the_bit(rate_hz, correct_after):
    # 5 kHz: ~500 anchored yaws within the window, past the ring's first 256 rows (it grows)
    duration = 3.0 if rate_hz < 1000 else 1.0
    samples = _rough(_trot(duration, rate_hz, stance_s=0.2, flight_s=0.05, noise_m=3e-4), seed=int(rate_hz))
    samples += _rough([(t + duration, f, s) for t, f, s in _walk(3.0, rate_hz, noise_m=3e-4)], seed=1)
    compiled, python = StanceYaw(0.2, correct_after_s=correct_after), _PythonStanceYaw(0.2, correct_after=correct_after)
    for t, feet, stance in samples:
        assert compiled.update(t, feet, stance) == python.update(t, feet, stance)
        assert (compiled.yaw, compiled.rate, compiled.held_samples) == (python.yaw, python.rate, python.held)
    assert compiled.held_samples > 0


def test_the_compiled_leg_yaw_bias_gives_what_the_python_gave_to_the_bit():
    samples = _rough(_twisted(_trot(12.0, 400.0, stance_s=0.27, flight_s=0.04, noise_m=1e-3), math.radians(-2.0)), seed=3)
    walk = _twisted(_walk(8.0, 400.0, noise_m=1e-3, seed=4), math.radians(1.0))  # up to six pairs averaged
    samples += _rough([(t + 12.0, f, s) for t, f, s in walk], seed=5)
    compiled, python = LegYawBias(), _PythonLegYawBias()
    for k, (t, feet, stance) in enumerate(samples):
        compiled.update(t, feet, stance, _gyro_rate(t))
        python.update(t, feet, stance, _gyro_rate(t))
        if k % 97 == 0 and python.chunks >= 4:
            a, e, st, n = python.sums
            assert compiled.offset() == (e / st, math.sqrt(max(a - 2.0 * (e / st) * e + (e / st) ** 2 * st, 0.0) / n / st))
    assert python.chunks >= 20
    a, e, t, n = python.sums
    b = e / t
    assert compiled.offset() == (b, math.sqrt(max(a - 2.0 * b * e + b * b * t, 0.0) / n / t))
    assert compiled.stepping_s == t and compiled.last_swing_s == python.last_swing
