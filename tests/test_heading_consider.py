"""The heading an IMU gap lost, taken out of the covariance and added back at the outputs."""

from types import SimpleNamespace

import numpy as np
from scipy.spatial.transform import Rotation

from fgquad.estimators.heading_consider import HeadingConsider, shrink_along

EZ = np.array([0.0, 0.0, 1.0])


def _state(rng):
    """An ESKF covariance (δp, δv, δθ IMU-right, δb_a, δb_g) whose heading part is a rotation through a pivot."""
    R = Rotation.from_euler("zyx", [35.0, 4.0, -3.0], degrees=True).as_matrix()
    p, v, q = np.array([1.2, -0.4, 0.3]), np.array([0.4, 0.2, 0.01]), np.array([0.5, 0.7, 0.3])
    up = R[2]  # world z in the IMU frame
    a = np.zeros(15)  # what a rotation δψ about gravity through q does to every state
    a[0:3] = np.cross(EZ, p - q)
    a[3:6] = np.cross(EZ, v)
    a[6:9] = up
    a[14] = 1e-3  # the gyro bias that drove it
    B = rng.normal(size=(15, 15)) * 0.01
    B[6:9] -= np.outer(up, up @ B[6:9])  # the rest carries no heading
    other = B @ B.T
    sigma2 = np.radians(5.0) ** 2
    return SimpleNamespace(R=R, p=p, v=v, q=q, a=a, other=other, P=other + sigma2 * np.outer(a, a), sigma2=sigma2)


def test_the_split_takes_out_exactly_the_rotation_and_finds_its_pivot():
    st = _state(np.random.default_rng(0))
    R, p, v, q, a, other, P, sigma2 = st.R, st.p, st.v, st.q, st.a, st.other, st.P, st.sigma2
    h = HeadingConsider()
    P_new = h.split(P, R, p, keep_variance=0.0)
    np.testing.assert_allclose(P_new, other, atol=1e-12)
    assert abs(h.variance - sigma2) < 1e-12
    # added back at the split's state, the output sees the removed rotation again (IMU = base here)
    pose, vel = h.apply(np.zeros((6, 6)), np.zeros((3, 3)), p, R, v)
    removed = sigma2 * np.outer(a, a)
    np.testing.assert_allclose(pose[0:3, 0:3], removed[0:3, 0:3], atol=1e-12)  # the pivot is q
    np.testing.assert_allclose(pose[3:6, 3:6], removed[6:9, 6:9], atol=1e-12)
    np.testing.assert_allclose(pose[0:3, 3:6], removed[0:3, 6:9], atol=1e-12)
    np.testing.assert_allclose(vel, removed[3:6, 3:6], atol=1e-12)
    # later, further from the pivot, the position's share grows with the lever
    p2 = p + np.array([2.0, 0.0, 0.0])
    pose2, _ = h.apply(np.zeros((6, 6)), np.zeros((3, 3)), p2, R, v)
    j = np.cross(EZ, p2 - q)
    np.testing.assert_allclose(pose2[0:3, 0:3], sigma2 * np.outer(j, j), atol=1e-12)


def test_a_partial_split_keeps_the_heading_variance_asked_for_and_stays_positive():
    st = _state(np.random.default_rng(1))
    R, p, P = st.R, st.p, st.P
    keep = np.radians(0.3) ** 2
    P_new = HeadingConsider().split(P, R, p, keep_variance=keep)
    up = R[2]
    assert abs(up @ P_new[6:9, 6:9] @ up - keep) < 1e-12
    assert np.linalg.eigvalsh(P_new).min() > -1e-12
    assert np.all(np.diag(P_new) <= np.diag(P) + 1e-15)


def test_nothing_is_split_when_the_heading_is_not_above_what_is_kept():
    st = _state(np.random.default_rng(2))
    R, p, v, P, sigma2 = st.R, st.p, st.v, st.P, st.sigma2
    h = HeadingConsider()
    assert h.split(P, R, p, keep_variance=2 * sigma2) is P and h.variance == 0.0
    pose, vel = h.apply(np.eye(6), np.eye(3), p, R, v)
    np.testing.assert_array_equal(pose, np.eye(6))
    np.testing.assert_array_equal(vel, np.eye(3))
    P_same, removed, _ = shrink_along(P, np.zeros(15), 0.0)
    assert P_same is P and removed == 0.0


def test_two_gaps_add_as_independent_rotations():
    st = _state(np.random.default_rng(3))
    R, p, v, q, a, other, P, sigma2 = st.R, st.p, st.v, st.q, st.a, st.other, st.P, st.sigma2
    h = HeadingConsider()
    h.split(P, R, p, keep_variance=0.0)
    p_b, q_b = p + np.array([0.0, 1.5, 0.0]), q + np.array([0.0, 1.5, 0.0])  # a second gap of the same size
    a_b = np.r_[np.cross(EZ, p_b - q_b), a[3:]]
    P_b = other + sigma2 * np.outer(a_b, a_b)
    h.split(P_b, R, p_b, keep_variance=0.0)
    x = np.array([3.0, 3.0, 0.3])
    pose, _ = h.apply(np.zeros((6, 6)), np.zeros((3, 3)), x, R, v)
    j1, j2 = np.cross(EZ, x - q), np.cross(EZ, x - q_b)
    np.testing.assert_allclose(pose[0:3, 0:3], sigma2 * (np.outer(j1, j1) + np.outer(j2, j2)), atol=1e-12)
    np.testing.assert_allclose(pose[3:6, 3:6], 2 * sigma2 * np.outer(R[2], R[2]), atol=1e-12)
    assert abs(h.degrees - np.degrees(np.sqrt(2 * sigma2))) < 1e-9
