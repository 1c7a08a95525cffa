"""The prior map's last step: noisy walls become surfaces again, exact geometry keeps its shape."""

from __future__ import annotations

import numpy as np

from fgquad.lidar.mapping import project_to_local_planes

STEP = 0.05  # a 5 cm voxel map's spacing [m]


def _grid(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.meshgrid(u, v)
    return a.ravel(), b.ravel()


def test_a_wall_seen_through_range_noise_becomes_a_surface():
    x, y = _grid(np.arange(-1.0, 1.0, STEP), np.arange(-1.0, 1.0, STEP))
    z = np.random.default_rng(0).normal(0.0, 0.03, x.size)  # the VLP-16's 3 cm, across the wall
    out = project_to_local_planes(np.c_[x, y, z])
    inner = (np.abs(x) < 0.8) & (np.abs(y) < 0.8)
    rms_before, rms_after = np.sqrt(np.mean(z[inner] ** 2)), np.sqrt(np.mean(out[inner, 2] ** 2))
    assert rms_before > 0.028 and rms_after < 0.01  # measured: 3.0 -> 0.66 cm


def test_corners_and_pillars_keep_their_shape():
    # a floor meeting a wall: near the corner the other surface is out-weighed, not averaged in
    a, b = _grid(np.arange(0.0, 1.0, STEP), np.arange(-1.0, 1.0, STEP))
    corner = np.r_[np.c_[a, b, 0.0 * a], np.c_[0.0 * a, b, a]]
    moved = np.linalg.norm(project_to_local_planes(corner) - corner, axis=1)
    assert moved.max() < 0.01  # measured 0.7 cm (6 cm with a plain plane fit over the neighbourhood)
    # a 0.2 m pillar: curved at the neighbourhood's scale
    t, h = _grid(np.arange(0.0, 2 * np.pi, STEP / 0.2), np.arange(0.0, 1.0, STEP))
    pillar = np.c_[0.2 * np.cos(t), 0.2 * np.sin(t), h]
    out = project_to_local_planes(pillar)
    assert np.abs(np.hypot(out[:, 0], out[:, 1]) - 0.2).max() < 0.02  # measured 1.8 cm
    # a blob and a line fit no plane: untouched
    blob = np.random.default_rng(1).normal(0.0, 0.05, (300, 3))
    line = np.c_[np.arange(0.0, 1.0, 0.01), np.zeros(100), np.zeros(100)]
    np.testing.assert_array_equal(project_to_local_planes(blob), blob)
    np.testing.assert_array_equal(project_to_local_planes(line), line)
    assert len(project_to_local_planes(np.zeros((2, 3)))) == 2


def test_the_kernel_is_its_numpy_twin():
    from fgquad.lidar.mapping import project_to_local_planes_numpy

    rng = np.random.default_rng(2)
    a, b = _grid(np.arange(0.0, 1.0, STEP), np.arange(-1.0, 1.0, STEP))
    scene = np.r_[np.c_[a, b, rng.normal(0.0, 0.03, a.size)], np.c_[rng.normal(0.0, 0.03, a.size), b, a],
                  rng.normal(0.0, 0.05, (300, 3)) + [0.5, 0.5, 0.5],
                  rng.uniform(-1.0, 1.0, (20, 3)) + [5.0, 5.0, 5.0]]  # sparse: too few neighbours, left alone
    # chunks smaller than the cloud: a chunk's neighbours come from the whole cloud
    kernel = project_to_local_planes(scene, chunk=700)
    np.testing.assert_allclose(kernel, project_to_local_planes_numpy(scene, chunk=700), rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(kernel, project_to_local_planes(scene), rtol=0.0, atol=1e-12)
    assert np.mean(np.any(kernel != scene, axis=1)) > 0.5
    np.testing.assert_array_equal(kernel[-20:], scene[-20:])
