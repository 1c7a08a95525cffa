"""Smooth building blocks: a C3 smoothstep (with its derivatives and integral) and a jet.

The simulator builds every trajectory from these, so that velocities and accelerations
are exact derivatives rather than differences of sampled data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ArrayLike = np.ndarray | float


def step(u: ArrayLike) -> np.ndarray:
    """Septic smoothstep: 0 for u <= 0, 1 for u >= 1, C3 in between."""
    u = np.clip(u, 0.0, 1.0)
    return u**4 * (35.0 - 84.0 * u + 70.0 * u**2 - 20.0 * u**3)


def step_d1(u: ArrayLike) -> np.ndarray:
    """d step / du = 140 u^3 (1-u)^3 on [0, 1], 0 outside."""
    u = np.clip(u, 0.0, 1.0)
    return 140.0 * u**3 * (1.0 - u) ** 3


def step_d2(u: ArrayLike) -> np.ndarray:
    """d^2 step / du^2 = 420 u^2 (1-u)^2 (1-2u) on [0, 1], 0 outside."""
    u = np.clip(u, 0.0, 1.0)
    return 420.0 * u**2 * (1.0 - u) ** 2 * (1.0 - 2.0 * u)


def step_integral(u: ArrayLike) -> np.ndarray:
    """Integral of :func:`step` from -inf: 0 for u <= 0, u - 1/2 for u >= 1."""
    u = np.asarray(u, dtype=float)
    c = np.clip(u, 0.0, 1.0)
    inside = c**5 * (7.0 - 14.0 * c + 10.0 * c**2 - 2.5 * c**3)
    return np.where(u > 1.0, u - 0.5, inside)


@dataclass(frozen=True)
class Jet:
    """A function of time with its first two derivatives, ``(f, f', f'')``, elementwise arrays."""

    v: np.ndarray
    d1: np.ndarray
    d2: np.ndarray

    @staticmethod
    def constant(value: ArrayLike, like: np.ndarray) -> Jet:
        z = np.zeros_like(like, dtype=float)
        return Jet(z + value, z, z.copy())

    @staticmethod
    def time(t: np.ndarray) -> Jet:
        t = np.asarray(t, dtype=float)
        return Jet(t.copy(), np.ones_like(t), np.zeros_like(t))

    @staticmethod
    def smoothstep(t: np.ndarray, start_s: float, length_s: float) -> Jet:
        """step((t - start) / length) as a jet of t."""
        u = (np.asarray(t, dtype=float) - start_s) / length_s
        return Jet(step(u), step_d1(u) / length_s, step_d2(u) / length_s**2)

    def compose(self, f: np.ndarray, f_x: np.ndarray, f_xx: np.ndarray) -> Jet:
        """Chain rule: the jet of ``f(self)`` given f, f' and f'' evaluated at ``self.v``."""
        return Jet(f, f_x * self.d1, f_xx * self.d1**2 + f_x * self.d2)

    def __add__(self, other: Jet | float) -> Jet:
        if isinstance(other, Jet):
            return Jet(self.v + other.v, self.d1 + other.d1, self.d2 + other.d2)
        return Jet(self.v + other, self.d1, self.d2)

    __radd__ = __add__

    def __neg__(self) -> Jet:
        return Jet(-self.v, -self.d1, -self.d2)

    def __sub__(self, other: Jet | float) -> Jet:
        return self + (-other)

    def __rsub__(self, other: float) -> Jet:
        return (-self) + other

    def __mul__(self, other: Jet | float) -> Jet:
        if isinstance(other, Jet):
            return Jet(
                self.v * other.v,
                self.v * other.d1 + self.d1 * other.v,
                self.v * other.d2 + 2.0 * self.d1 * other.d1 + self.d2 * other.v,
            )
        return Jet(self.v * other, self.d1 * other, self.d2 * other)

    __rmul__ = __mul__

    def sin(self) -> Jet:
        s, c = np.sin(self.v), np.cos(self.v)
        return self.compose(s, c, -s)

    def cos(self) -> Jet:
        s, c = np.sin(self.v), np.cos(self.v)
        return self.compose(c, -s, -c)
