"""The IMU rate is data: the ekf and the graph score at 200 Hz and 1 kHz as at 400 Hz (sim.rates.imu_hz)."""

from __future__ import annotations

import numpy as np
import pytest

from fgquad import pipeline
from fgquad.config import load_config
from fgquad.eval.metrics import evaluate
from fgquad.sim import simulate

from conftest import CONFIGS

# the ekf tests' short lap (30 s, one lap, a realistic gyro) at each IMU rate
SHORT = {"sim": {"duration_s": 30.0, "path": {"laps": 1.0}, "imu": {"gyro_noise": 2.0e-4}}}


@pytest.mark.slow
@pytest.mark.parametrize("imu_hz", [200.0, 1000.0])  # 400 Hz: test_ekf's and test_graph's simulated laps, same bounds
def test_ekf_and_graph_at_every_imu_rate(tmp_path, imu_hz):
    overrides = {"sim": {**SHORT["sim"], "rates": {"imu_hz": imu_hz}}}
    cfg = load_config(CONFIGS / "scenarios" / "default.yaml", overrides=overrides)
    log = tmp_path / "lap.mcap"
    simulate(cfg, log)
    run = pipeline.run(log, cfg, ["ekf", "graph"], require_ground_truth=True)
    metrics = evaluate(run.truth.trajectory(), {n: r.trajectory() for n, r in run.results.items()}, None, cfg.eval)["estimators"]
    for name, ate_bound in (("ekf", 0.08), ("graph", 0.03)):  # test_ekf's and (with margin) test_graph's bounds at 400 Hz
        m = metrics[name]
        assert m["ate_rmse_m"] < ate_bound, (name, imu_hz, m["ate_rmse_m"])
        assert m["ddt_pct"]["x"] < 1.0 and m["ddt_pct"]["y"] < 1.0
        assert m["rmse_rpy_deg"]["roll"] < 0.5 and m["rmse_rpy_deg"]["pitch"] < 0.5
        stamps = np.array([e.stamp_s for e in run.results[name].estimates])
        assert np.median(np.diff(stamps)) == pytest.approx(1.0 / imu_hz, rel=1e-3)  # output at the IMU rate
    print({n: round(metrics[n]["ate_rmse_m"], 4) for n in ("ekf", "graph")})
