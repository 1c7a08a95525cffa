"""Base paths on the ground plane, parametrised by progress, and the time law along them.

A planar path is defined by its heading, built from a curvature profile that is a sum of
smooth steps (so curvature, heading and position are all C3 or better in arc length):

    kappa(s) = sum_j dk_j * step((s - c_j) / l_j),   heading(s) = heading0 + integral kappa,
    world_p_xy(s) = integral (cos heading, sin heading) ds  (Gauss-Legendre, exact to ~1e-12 m).

Derivatives with respect to s are analytic: d p/ds = (cos, sin), d^2 p/ds^2 = kappa (-sin, cos).
``turn_in_place`` is a path whose progress is the yaw angle itself. A ``sequence`` chains
segments (straights, squares, figure eights, turns) into one curvature profile, so heading
and position stay continuous and, as every segment starts and ends straight, so does the
curvature with all its derivatives. Any path can be turned and moved to start at a point
of the world (``heading0_rad``, ``origin_xy``). The time law s(t)
stands still, ramps smoothly up to the cruise speed, cruises, and ramps down to a stop
exactly at the end of the path.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fgquad.config import PathConfig, PathSegmentConfig
from fgquad.errors import ConfigError
from fgquad.sim.smooth import Jet, step, step_d1, step_d2, step_integral

_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)


@dataclass(frozen=True)
class PathSample:
    """A path evaluated at progress s: position, heading and their s-derivatives."""

    xy: np.ndarray  # (N, 2) [m]
    xy_s: np.ndarray  # (N, 2) d xy / ds
    xy_ss: np.ndarray  # (N, 2) d^2 xy / ds^2
    heading: np.ndarray  # (N,) [rad]
    heading_s: np.ndarray  # (N,) d heading / ds
    heading_ss: np.ndarray  # (N,) d^2 heading / ds^2


class BasePath(Protocol):
    """A path the base follows: ``length`` in units of progress (metres, or radians)."""

    length: float

    def evaluate(self, s: np.ndarray) -> PathSample: ...


class CurvatureProfile:
    """kappa(s) as a sum of smooth steps; heading and curvature rate in closed form.

    Args:
        starts_m: where each step begins [m].
        lengths_m: over how much arc length each step rises [m].
        deltas_per_m: the curvature change of each step [1/m].
        heading0_rad: heading at s = 0.
    """

    def __init__(self, starts_m: list[float], lengths_m: list[float], deltas_per_m: list[float], heading0_rad: float = 0.0) -> None:
        self.c = np.asarray(starts_m, dtype=float)
        self.l = np.asarray(lengths_m, dtype=float)
        self.dk = np.asarray(deltas_per_m, dtype=float)
        self.heading0 = float(heading0_rad)

    CHUNK = 65536  # values of s per block: memory and time stay linear in the log length

    def _terms(self, s: np.ndarray, order: int) -> np.ndarray:
        """Σ_j of the ``order``-th term (-1 heading integral, 0 curvature, 1 rate, 2 accel), blockwise.

        Per block only the steps under way in its range of s are evaluated; the steps
        already complete add their closed form (curvature dk, heading dk (s − c − l/2)),
        those not yet begun add nothing. A long log (hundreds of corners) then costs
        O(N), not O(N × corners).
        """
        s = np.asarray(s, dtype=float)
        flat = s.reshape(-1)
        out = np.empty_like(flat)
        end = self.c + self.l
        for a in range(0, len(flat), self.CHUNK):
            block = flat[a : a + self.CHUNK]
            lo, hi = block.min(), block.max()
            active = (self.c < hi) & (end > lo)
            done = (end <= lo) & ~active
            c, l, dk = self.c[active], self.l[active], self.dk[active]
            u = (block[:, None] - c) / l
            if order == -1:
                part = np.sum(dk * l * step_integral(u), axis=-1)
                part += block * self.dk[done].sum() - np.sum(self.dk[done] * (self.c[done] + 0.5 * self.l[done]))
            elif order == 0:
                part = np.sum(dk * step(u), axis=-1) + self.dk[done].sum()
            elif order == 1:
                part = np.sum(dk / l * step_d1(u), axis=-1)
            else:
                part = np.sum(dk / l**2 * step_d2(u), axis=-1)
            out[a : a + self.CHUNK] = part
        return out.reshape(s.shape)

    def heading(self, s: np.ndarray) -> np.ndarray:
        return self.heading0 + self._terms(s, -1)

    def curvature(self, s: np.ndarray) -> np.ndarray:
        return self._terms(s, 0)

    def curvature_rate(self, s: np.ndarray) -> np.ndarray:
        return self._terms(s, 1)

    def curvature_accel(self, s: np.ndarray) -> np.ndarray:
        return self._terms(s, 2)


class PlanarPath:
    """A path by arc length with the heading of a :class:`CurvatureProfile`.

    Args:
        profile: the curvature profile.
        length_m: path length [m].
        cell_m: cell size of the cumulative position table [m].
    """

    def __init__(self, profile: CurvatureProfile, length_m: float, cell_m: float = 0.01) -> None:
        self.profile = profile
        self.length = float(length_m)
        self._cell = float(cell_m)
        n_cells = max(1, int(np.ceil(self.length / self._cell)))
        edges = np.arange(n_cells + 1) * self._cell
        cell_integrals = self._integral(edges[:-1], edges[1:])
        self._edges = edges
        self._cumulative = np.vstack([np.zeros(2), np.cumsum(cell_integrals, axis=0)])

    def _integral(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Integral of (cos, sin)(heading) over [a, b], elementwise, shape (N, 2)."""
        half = 0.5 * (b - a)
        nodes = (0.5 * (a + b))[:, None] + half[:, None] * _GL_X
        h = self.profile.heading(nodes)
        return np.stack([np.cos(h) @ _GL_W, np.sin(h) @ _GL_W], axis=1) * half[:, None]

    def evaluate(self, s: np.ndarray) -> PathSample:
        s = np.atleast_1d(np.asarray(s, dtype=float))
        k = np.clip(np.floor(s / self._cell).astype(int), 0, len(self._edges) - 2)
        xy = self._cumulative[k] + self._integral(self._edges[k], s)
        heading = self.profile.heading(s)
        kappa = self.profile.curvature(s)
        tangent = np.stack([np.cos(heading), np.sin(heading)], axis=1)
        normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
        return PathSample(xy, tangent, kappa[:, None] * normal, heading, kappa, self.profile.curvature_rate(s))


class SpinPath:
    """Turning in place: progress is the yaw angle [rad], the position stays put."""

    def __init__(self, angle_rad: float, heading0_rad: float = 0.0) -> None:
        self.length = float(angle_rad)
        self.heading0 = float(heading0_rad)

    def evaluate(self, s: np.ndarray) -> PathSample:
        s = np.atleast_1d(np.asarray(s, dtype=float))
        z2 = np.zeros((len(s), 2))
        one = np.ones_like(s)
        return PathSample(z2, z2.copy(), z2.copy(), self.heading0 + s, one, np.zeros_like(s))


# ----------------------------------------------------------------------------- path kinds


def _turn(start_m: float, angle_rad: float, radius_m: float, ramp_fraction: float) -> tuple[list[float], list[float], list[float], float]:
    """Curvature steps of a smoothed turn of ``angle`` (sign = direction) at peak curvature 1/radius.

    Returns the steps (starts, lengths, deltas) and the arc length the turn occupies.
    """
    kappa = np.sign(angle_rad) / radius_m
    plateau = abs(angle_rad) * radius_m  # turn angle = kappa * (distance between the two steps)
    ramp = ramp_fraction * plateau
    return [start_m, start_m + plateau], [ramp, ramp], [kappa, -kappa], plateau + ramp


def _turn_chord(angle_rad: float, radius_m: float, ramp_fraction: float) -> np.ndarray:
    """Displacement over one smoothed turn starting at heading 0, shape (2,)."""
    starts, lengths, deltas, span = _turn(0.0, angle_rad, radius_m, ramp_fraction)
    path = PlanarPath(CurvatureProfile(starts, lengths, deltas), span, cell_m=span / 200)
    return path.evaluate(np.array([span])).xy[0]


class PlacedPath:
    """A path turned by ``heading0_rad`` about its start and moved to start at ``origin_xy``."""

    def __init__(self, path: BasePath, origin_xy: np.ndarray, heading0_rad: float) -> None:
        self.path = path
        self.length = path.length
        self.origin_xy = np.asarray(origin_xy, float)
        self.heading0 = float(heading0_rad)
        c, s = np.cos(self.heading0), np.sin(self.heading0)
        self._R_T = np.array([[c, s], [-s, c]])  # row vectors times R^T

    def evaluate(self, s: np.ndarray) -> PathSample:
        p = self.path.evaluate(s)
        R_T = self._R_T
        return PathSample(self.origin_xy + p.xy @ R_T, p.xy_s @ R_T, p.xy_ss @ R_T, p.heading + self.heading0, p.heading_s, p.heading_ss)


Segment = PathConfig | PathSegmentConfig


def straight_path(cfg: Segment) -> PlanarPath:
    """Along +x for ``size_m * laps`` metres."""
    return PlanarPath(CurvatureProfile([], [], []), cfg.size_m * cfg.laps)


def square_path(cfg: Segment) -> PlanarPath:
    """Counter-clockwise square of side ``size_m`` with smoothed corners, from the middle of a side."""
    ramp_fraction = 0.5
    chord = _turn_chord(np.pi / 2, cfg.corner_radius_m, ramp_fraction)
    side = cfg.size_m - chord[0] - chord[1]  # straight part of each side
    if side <= 0.0:
        raise ConfigError(f"sim.path: corner_radius_m {cfg.corner_radius_m} too large for size_m {cfg.size_m}")
    starts: list[float] = []
    lengths: list[float] = []
    deltas: list[float] = []
    s = side / 2
    lap_m = 0.0
    for i in range(4 * int(np.ceil(cfg.laps))):
        c, ln, dk, span = _turn(s, np.pi / 2, cfg.corner_radius_m, ramp_fraction)
        starts += c
        lengths += ln
        deltas += dk
        s += span + side
        if i == 3:
            lap_m = s - side / 2
    return PlanarPath(CurvatureProfile(starts, lengths, deltas), lap_m * cfg.laps)


def figure_eight_path(cfg: Segment) -> PlanarPath:
    """Two lobes of about ``size_m`` overall width, crossing at the start at +-45 degrees.

    Each lobe turns 270 degrees (right, then left) at peak curvature 1/R with
    R = size / (2 (1 + sqrt 2)); the straight through the crossing is sized so that
    the lap closes exactly.
    """
    ramp_fraction = 0.15
    radius = cfg.size_m / (2.0 * (1.0 + np.sqrt(2.0)))
    beta = np.pi / 4
    lobe = np.pi + 2 * beta
    chord = _turn_chord(-lobe, radius, ramp_fraction)  # entry heading 0; rotate by beta below
    c, s_ = np.cos(beta), np.sin(beta)
    chord_y = s_ * chord[0] + c * chord[1]
    straight = -chord_y / np.sin(beta)  # lobes displace along -y; the crossing straight undoes it
    starts: list[float] = []
    lengths: list[float] = []
    deltas: list[float] = []
    s = straight / 2
    lap_m = 0.0
    for i in range(2 * int(np.ceil(cfg.laps))):
        sign = -1.0 if i % 2 == 0 else 1.0
        cc, ln, dk, span = _turn(s, sign * lobe, radius, ramp_fraction)
        starts += cc
        lengths += ln
        deltas += dk
        s += span + straight
        if i == 1:
            lap_m = s - straight / 2
    return PlanarPath(CurvatureProfile(starts, lengths, deltas, heading0_rad=beta), lap_m * cfg.laps)


def turn_in_place_path(cfg: PathConfig) -> SpinPath:
    """``laps`` full turns counter-clockwise (progress in radians)."""
    return SpinPath(2.0 * np.pi * cfg.laps)


def turn_path(cfg: Segment) -> PlanarPath:
    """A smoothed arc of ``angle_rad`` (left positive) at peak curvature 1/``corner_radius_m``."""
    if cfg.corner_radius_m <= 0.0 or cfg.angle_rad == 0.0:
        raise ConfigError("sim.path: a turn needs corner_radius_m > 0 and a non-zero angle_rad")
    starts, lengths, deltas, span = _turn(0.0, cfg.angle_rad, cfg.corner_radius_m, 0.5)
    return PlanarPath(CurvatureProfile(starts, lengths, deltas), span)


SEGMENTS: dict[str, Callable[[Segment], PlanarPath]] = {
    "straight": straight_path,
    "square": square_path,
    "figure_eight": figure_eight_path,
    "turn": turn_path,
}


def sequence_path(cfg: PathConfig) -> PlanarPath:
    """``cfg.segments`` one after the other, each turned to start with the heading the last one ended with.

    The first segment keeps its own start heading (a figure eight starts at 45 degrees).

    Raises:
        ConfigError: a segment that ends inside a turn (the next one would inherit its curvature).
    """
    starts: list[np.ndarray] = []
    lengths: list[np.ndarray] = []
    deltas: list[np.ndarray] = []
    offset = 0.0
    heading0 = 0.0
    for i, seg in enumerate(cfg.segments):
        part = SEGMENTS[seg.kind](seg)
        prof, length = part.profile, part.length
        inside = prof.c < length
        if np.any(inside & (prof.c + prof.l > length)) or abs(float(prof.curvature(np.array([length]))[0])) > 1e-9:
            raise ConfigError(f"sim.path.segments.{i}: the segment ends inside a turn (give whole laps)")
        if i == 0:
            heading0 = prof.heading0
        starts.append(prof.c[inside] + offset)
        lengths.append(prof.l[inside])
        deltas.append(prof.dk[inside])
        offset += length
    profile = CurvatureProfile(list(np.concatenate(starts)), list(np.concatenate(lengths)), list(np.concatenate(deltas)), heading0)
    return PlanarPath(profile, offset)


PATHS: dict[str, Callable[[PathConfig], BasePath]] = {
    "straight": straight_path,
    "square": square_path,
    "figure_eight": figure_eight_path,
    "turn_in_place": turn_in_place_path,
    "turn": turn_path,
    "sequence": sequence_path,
}


def make_path(cfg: PathConfig) -> tuple[BasePath, float]:
    """The path of ``cfg.kind``, placed at ``origin_xy`` / ``heading0_rad``, and its cruise rate of
    progress ([m/s], or [rad/s] turning in place)."""
    path = PATHS[cfg.kind](cfg)
    if cfg.heading0_rad != 0.0 or any(v != 0.0 for v in cfg.origin_xy):
        path = PlacedPath(path, np.asarray(cfg.origin_xy, float), cfg.heading0_rad)
    rate = cfg.yaw_rate_radps if cfg.kind == "turn_in_place" else cfg.speed_mps
    if rate <= 0.0:
        raise ConfigError("sim.path: speed_mps / yaw_rate_radps must be positive")
    return path, rate


# ----------------------------------------------------------------------------- time law


@dataclass(frozen=True)
class TimeLaw:
    """Progress s(t): still until ``start_s``, smooth ramp to ``rate``, cruise, smooth stop at ``length``.

    s'(t) = rate * (step((t - t0) / T) - step((t - t1) / T)), with t1 = t0 + length / rate,
    so the distance covered is exactly ``length`` and motion ends at t1 + T.
    """

    start_s: float
    length: float
    rate: float
    ramp_s: float = 1.0

    @property
    def cruise_end_s(self) -> float:
        return self.start_s + self.length / self.rate

    @property
    def end_s(self) -> float:
        """When the base comes to rest [s]."""
        return self.cruise_end_s + self.ramp_s

    def progress(self, t: np.ndarray) -> Jet:
        t = np.asarray(t, dtype=float)
        T = self.ramp_s
        u0 = (t - self.start_s) / T
        u1 = (t - self.cruise_end_s) / T
        s = self.rate * T * (step_integral(u0) - step_integral(u1))
        ds = self.rate * (step(u0) - step(u1))
        dds = self.rate / T * (step_d1(u0) - step_d1(u1))
        return Jet(s, ds, dds)
