"""Issue #16.2: the plan stage projects the data stages to 8,192 h on a 64-core node from a measured scale
table (benchmarks/scale.py --out) or, without one, from the issue's documented measurement."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

from e2e_scale.cli import main
from e2e_scale.logs import scale_cost


def _table(path, rows):
    path.write_text(json.dumps({"machine": "test box", "rows": rows}))
    return path


def test_power_law_recovers_the_exponents_and_projects():
    hours = [10.0, 30.0, 100.0]
    rows = pd.DataFrame(
        [
            {"hours": h, "stage": s, "cpu_s": 3.0 * h, "peak_rss_gb": 0.5 if s == "split" else 0.01 * h}
            for h in hours
            for s in ("split", "generate")
        ]
    )
    proj = scale_cost.project(rows, 8192.0, 64).set_index("stage")
    assert np.isclose(proj.loc["split", "exponent_cpu"], 1.0) and np.isclose(
        proj.loc["split", "exponent_rss"], 0
    )
    assert np.isclose(proj.loc["split", "cpu_hours"], 3.0 * 8192 / 3600)
    assert np.isclose(proj.loc["split", "wall_hours"], proj.loc["split", "cpu_hours"])  # one process
    assert np.isclose(proj.loc["generate", "wall_hours"], 3.0 * 8192 / 3600 / 64)  # sessions over 64 cores
    assert np.isclose(proj.loc["generate", "peak_rss_gb_per_process"], 81.92)


def test_documented_measurement_grows_with_the_hours():
    proj = scale_cost.project(scale_cost.documented_rows(), 8192.0, 64).set_index("stage")
    # issue #16: split 0.43 GB at 10 h -> 6.3 GB at 400 h, i.e. memory in proportion to the hours (k ~ 0.7)
    assert 0.6 < proj.loc["split", "exponent_rss"] < 0.8
    assert proj.loc["split", "peak_rss_gb_per_process"] > 40


def test_plan_stage_states_its_projection_and_source(tmp_path):
    table = _table(
        tmp_path / "scale.json",
        [
            {"hours": h, "stage": "split", "rc": 0, "wall_s": 2.0 * h, "cpu_s": 2.0 * h, "peak_rss_gb": 0.4}
            for h in (10.0, 30.0)
        ],
    )
    root = tmp_path / "out"
    assert main(["plan", f"paths.root={root}", f"plan.scale_table={table}"]) == 0
    (folder,) = (root / "plan").iterdir()
    md = (folder / "plan.md").read_text()
    assert "8,192 h on a 64-core node" in md and "measured by benchmarks/scale.py" in md
    proj = pd.read_csv(folder / "data_projection.csv")
    assert np.isclose(proj.loc[0, "cpu_hours"], 2.0 * 8192 / 3600)
    assert main(["plan", f"paths.root={root}"]) == 0  # the shipped measurement: another artifact
    assert any("shipped measurement" in (f / "plan.md").read_text() for f in (root / "plan").iterdir())
    assert main(["plan", f"paths.root={root}", f"plan.scale_table={tmp_path / 'none.json'}"]) == 1


def test_shipped_measurement_is_the_bounded_memory_one():
    """plan's default table: every data stage measured at 10 h and 1,000 h, peak RSS within issue #16's
    1.5x over that range (the documented pre-bounded-memory figures grew ~0.7 in the exponent)."""
    rows, source = scale_cost.measured_rows()
    assert "shipped measurement" in source
    for stage in ("generate", "validate", "split", "label", "make-splits", "samples"):
        rss = rows[rows["stage"] == stage].set_index("hours")["peak_rss_gb"]
        assert {10.0, 1000.0} <= set(rss.index), stage
        assert rss[1000.0] <= 1.5 * rss[10.0], (stage, rss.to_dict())
    proj = scale_cost.project(rows, 8192.0, 64).set_index("stage")
    assert (proj["peak_rss_gb_per_process"] < 24).all()  # 8,192 h fits a 24 GB machine per process
