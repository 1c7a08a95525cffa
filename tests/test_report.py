"""fgquad.eval.report: the run's sections (factor graph health, run summary) as markdown."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fgquad.eval.report import run_sections


@dataclass
class FakeRun:
    """The two fields of ``RunResult`` the report reads."""

    n_outputs: int
    summary: dict[str, Any] = field(default_factory=dict)


GRAPH_SUMMARY = {
    "keyframes": 50, "smoother_updates": 49, "smoother_update_ms_p50": np.float64(1.234), "smoother_update_ms_p99": 5.5,
    "fallbacks": 1, "fallbacks_by_reason": {"indeterminate": 1}, "rebuilds": 2, "ekf_outputs_fallback": 7,
    "bias": np.array([1.0, 2.0]),
}  # fmt: skip
BATCH_SUMMARY = {"keyframes": 50, "iterations": 12, "error_initial": 1234.5678, "error_final": np.float32(0.5)}


def test_run_sections_give_the_graph_table_and_the_run_summary():
    # the text pipeline.compare wrote before these sections moved into eval.report
    results = {
        "graph": FakeRun(100, GRAPH_SUMMARY),
        "batch": FakeRun(50, BATCH_SUMMARY),
        "ekf": FakeRun(100, {"x": np.int64(3), "p": Path("/a")}),
    }
    sections = run_sections({"messages": np.int64(5)}, results)
    assert list(sections) == ["Factor graph", "Run summary"]
    assert sections["Factor graph"] == (
        "`graph` is the IMU-rate real-time output (the newest smoothed keyframe propagated by the IMU); "
        "`graph_keyframes` the keyframe-rate smoothed trajectory (each keyframe as last estimated, up to the lag after it); "
        "`batch` the full-batch re-optimisation.\n\n"
        "| estimator | keyframes | smoother updates | update p50 [ms] | update p99 [ms] | fallbacks | rebuilds | EKF outputs while falling back |\n"
        "|---|---|---|---|---|---|---|---|\n"
        "| graph | 50 | 49 | 1.23 | 5.50 | 1 {'indeterminate': 1} | 2 | 7 |\n"
        "| batch | 50 | LM: 12 iterations, error 1235 → 0.5 | | | | | |"
    )
    assert sections["Run summary"] == (
        '- reader: {"messages": 5}\n'
        '- graph: 100 outputs; {"keyframes": 50, "smoother_updates": 49, "smoother_update_ms_p50": 1.234, '
        '"smoother_update_ms_p99": 5.5, "fallbacks": 1, "fallbacks_by_reason": {"indeterminate": 1}, "rebuilds": 2, '
        '"ekf_outputs_fallback": 7, "bias": [1.0, 2.0]}\n'
        '- batch: 50 outputs; {"keyframes": 50, "iterations": 12, "error_initial": 1234.5678, "error_final": 0.5}\n'
        '- ekf: 100 outputs; {"x": 3, "p": "/a"}'
    )


def test_no_graph_section_without_a_smoother():
    sections = run_sections({}, {"ekf": FakeRun(3)})
    assert sections == {"Run summary": "- reader: {}\n- ekf: 3 outputs; {}"}
