"""Sensor models: IMU (exact kinematics + white noise + bias random walk), encoders, foot sensors."""

from __future__ import annotations

import numpy as np

from fgquad.config import SimFootSensorConfig, SimImuConfig
from fgquad.sim.gait import GaitSchedule
from fgquad.sim.motion import BaseMotion
from fgquad.sim.smooth import step

GRAVITY_MPS2 = 9.81


def imu_exact(
    motion: BaseMotion, base_p_imu: np.ndarray, base_R_imu: np.ndarray, gravity_mps2: float = GRAVITY_MPS2
) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free gyro and accelerometer readings of an IMU mounted at base_T_imu.

    imu_omega = imu_R_world omega, and imu_f = imu_R_world (world_a_imu - g) with
    world_a_imu = world_a_base + alpha x r + omega x (omega x r), r = world_R_base base_p_imu,
    g = (0, 0, -gravity).

    Returns:
        imu_omega [rad/s] and imu_f [m/s^2], each (N, 3).
    """
    R = motion.world_R_base
    r = R @ np.asarray(base_p_imu, dtype=float)
    w, a = motion.world_omega_base, motion.world_alpha_base
    world_a_imu = motion.world_a_base + np.cross(a, r) + np.cross(w, np.cross(w, r))
    world_f = world_a_imu + np.array([0.0, 0.0, gravity_mps2])
    imu_R_world = np.einsum("ji,njk->nik", base_R_imu, np.transpose(R, (0, 2, 1)))  # base_R_imu^T world_R_base^T
    return np.einsum("nij,nj->ni", imu_R_world, w), np.einsum("nij,nj->ni", imu_R_world, world_f)


def _random_walk(n: int, bias0: np.ndarray, sigma_step: float, rng: np.random.Generator) -> np.ndarray:
    steps = rng.normal(0.0, 1.0, (n, 3)) * sigma_step
    steps[0] = 0.0
    return np.asarray(bias0, dtype=float) + np.cumsum(steps, axis=0)


def imu_noisy(
    imu_omega: np.ndarray, imu_f: np.ndarray, rate_hz: float, cfg: SimImuConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Add bias (random walk from bias0) and white noise (std = density * sqrt(rate)).

    Returns:
        imu_omega, imu_f, gyro bias, accel bias, each (N, 3).
    """
    n = len(imu_omega)
    dt = 1.0 / rate_hz
    b_g = _random_walk(n, np.asarray(cfg.gyro_bias0), cfg.gyro_bias_rw * np.sqrt(dt), rng)
    b_a = _random_walk(n, np.asarray(cfg.accel_bias0), cfg.accel_bias_rw * np.sqrt(dt), rng)
    n_g = rng.normal(0.0, 1.0, (n, 3)) * cfg.gyro_noise * np.sqrt(rate_hz)
    n_a = rng.normal(0.0, 1.0, (n, 3)) * cfg.accel_noise * np.sqrt(rate_hz)
    return imu_omega + b_g + n_g, imu_f + b_a + n_a, b_g, b_a


def encoder_readings(q: np.ndarray, noise_rad: float, resolution_rad: float, rng: np.random.Generator) -> np.ndarray:
    """Joint positions plus white noise, quantised to ``resolution_rad`` (0: no quantisation)."""
    out = q + rng.normal(0.0, 1.0, q.shape) * noise_rad
    if resolution_rad > 0.0:
        out = np.round(out / resolution_rad) * resolution_rad
    return out


def foot_loads(schedule: GaitSchedule, t: np.ndarray, full_scale: float, ramp_s: float) -> np.ndarray:
    """Smooth normal load per foot (N, F), in the units of ``full_scale``.

    Each foot's contact weight w rises over ``ramp_s`` after its true touchdown and falls
    over ``ramp_s`` before its true lift-off. The body weight is shared by the loaded
    feet: load = full_scale * w * (F / 2) / smax(sum w, F / 2), so two feet in stance (a
    trot, pace or bound) read ~full_scale each, a walk's three 2/3 of it and four
    standing feet half of it: the weight over the feet in stance.
    """
    t = np.asarray(t, dtype=float)
    w = np.zeros((len(t), len(schedule.feet)))
    for i in range(len(schedule.feet)):
        ep = schedule.episodes(t, i)
        st = ~ep.in_swing
        start = np.where(ep.swing[st] < 0, -np.inf, ep.start_s[st])  # the initial stance is loaded from the start
        rise = step((t[st] - start) / ramp_s)
        fall = step((ep.end_s[st] - t[st]) / ramp_s)
        w[st, i] = rise * fall
    half = 0.5 * len(schedule.feet)
    total = w.sum(axis=1)
    smax = 0.5 * (total + half + np.sqrt((total - half) ** 2 + 0.1**2))
    return full_scale * w * half / smax[:, None]


def foot_sensor_readings(loads: np.ndarray, cfg: SimFootSensorConfig, rng: np.random.Generator) -> np.ndarray:
    """Pressure-like readings (N, F): offset + gain * load + white noise, per foot."""
    offsets = np.asarray(cfg.offsets, dtype=float)
    gains = np.asarray(cfg.gains, dtype=float)
    return offsets + gains * loads + rng.normal(0.0, 1.0, loads.shape) * cfg.noise
