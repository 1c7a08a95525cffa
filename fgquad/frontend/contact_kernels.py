"""Compiled kernel of the contact machine's kinematic fallback (numba, cached on disk).

:meth:`fgquad.frontend.contact.ContactDetector.on_joints` keeps every foot's kinematic
contact up to date on every joint sample, whether a sensor needs it or not: its state
(hysteresis included) must be current the moment a sensor turns implausible. This kernel
steps that state in one call; its arithmetic is in the order of the Python it replaced, so
both give the same to the bit (``tests/test_contact.py`` holds it to a plain-Python twin).

State (``kin``, float64, (F, :data:`K_SIZE`)): the foot's base-frame position ``K_X``,
``K_Y``, ``K_Z`` [m], its vertical velocity ``K_VZ`` [m/s] over the velocity window, and
``K_CONTACT`` (1.0: in contact by kinematics). The feet's heights over the window are a
ring buffer shared by all feet (every joint sample gives every foot): ``ring_t`` (C,) the
stamps, ``ring_z`` (C, F) the heights, ``ring_at`` (head row, count); the caller grows it
(:func:`fgquad.kernels.grown_rings`) before it fills.
"""

from __future__ import annotations

import numpy as np
from numba import njit

K_X, K_Y, K_Z, K_VZ, K_CONTACT = 0, 1, 2, 3, 4
K_SIZE = 5


@njit(cache=True)
def kinematic_contacts(kin, ring_t, ring_z, ring_at, stamp, base_p_feet, support, wx, wy, window_s,
                       height_tol, height_off, velocity_tol, rise_off):  # fmt: skip
    """One joint sample: the feet's positions and vertical velocities, then their kinematic contacts.

    A foot is in contact when it is near the lowest other foot in contact (by a source other
    than kinematics: ``support``; all other feet if there is none besides it) and does not move
    vertically relative to it, beyond the ``-(ω × (p_f − p_ref))_z`` that the base's rotation
    (``wx``, ``wy`` [rad/s], base frame) gives two fixed points. Entering takes ``height_tol``
    and ``velocity_tol`` (either way), staying ``height_off`` and ``rise_off`` (upwards only).

    Returns False, changing nothing, when a position is not finite.
    """
    n = base_p_feet.shape[0]
    for i in range(n):
        for k in range(3):
            if not np.isfinite(base_p_feet[i, k]):
                return False
    size = ring_t.shape[0]
    head, count = int(ring_at[0]), int(ring_at[1])
    row = (head + count) % size
    ring_t[row] = stamp
    for i in range(n):
        ring_z[row, i] = base_p_feet[i, 2]
    count += 1
    since = stamp - window_s
    while count > 2 and ring_t[(head + 1) % size] <= since:  # the oldest kept: the newest at least the window old
        head = (head + 1) % size
        count -= 1
    ring_at[0], ring_at[1] = head, count
    t0 = ring_t[head]
    for i in range(n):
        z = base_p_feet[i, 2]
        kin[i, K_VZ] = (z - ring_z[head, i]) / (stamp - t0) if stamp > t0 else 0.0
        kin[i, K_X], kin[i, K_Y], kin[i, K_Z] = base_p_feet[i, 0], base_p_feet[i, 1], z
    if n < 2:
        return True
    n_support = 0
    for g in range(n):
        if support[g]:
            n_support += 1
    for f in range(n):
        from_support = n_support > 1 or (n_support == 1 and not support[f])
        ref = -1
        for g in range(n):
            if g != f and (support[g] or not from_support) and (ref < 0 or kin[g, K_Z] < kin[ref, K_Z]):
                ref = g
        dz = kin[f, K_Z] - kin[ref, K_Z]
        dv = kin[f, K_VZ] - kin[ref, K_VZ] + (wx * (kin[f, K_Y] - kin[ref, K_Y]) - wy * (kin[f, K_X] - kin[ref, K_X]))
        if kin[f, K_CONTACT] != 0.0:
            on = dz <= height_off and dv <= rise_off
        else:
            on = dz <= height_tol and abs(dv) <= velocity_tol
        kin[f, K_CONTACT] = 1.0 if on else 0.0
    return True
