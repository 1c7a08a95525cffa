"""open3d imports from a pip-only install (bundled libusb) and reads the real scans."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from conftest import DATA


def test_open3d_imports_in_a_fresh_interpreter():
    code = "from fgquad.lidar.open3d_loader import import_open3d; o3d = import_open3d(); print(o3d.__version__)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip()


def test_open3d_reads_the_real_pcl_room_scan():
    path = DATA / "lidar" / "pcl_room_scan1.pcd"
    if not path.is_file():
        pytest.skip("real data absent")
    from fgquad.lidar.open3d_loader import import_open3d

    o3d = import_open3d()
    cloud = o3d.io.read_point_cloud(str(path))
    points = np.asarray(cloud.points)
    assert 100_000 < len(points) < 120_000
    assert np.all(np.isfinite(points))
