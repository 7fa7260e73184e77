"""bench/safe_front.py's grid and table: the best law per jerk budget, overall and among the safe ones."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def _module():
    spec = importlib.util.spec_from_file_location("safe_front", ROOT / "bench" / "safe_front.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _law(rmse: float, jerk: float, unsafe: int = 0, gap: float = 1.0) -> dict:
    return {"paper-100": {"collisions": 0, "min_gap": 3.0, "rmse": rmse, "jerk": jerk},
            "random-pulses": {"collisions": unsafe, "min_gap": gap, "rmse": 1.0, "jerk": jerk},
            "stop-and-go": {"collisions": 0, "min_gap": 2 * gap, "rmse": 1.0, "jerk": jerk}}


def test_grid_includes_its_stop():
    assert np.allclose(_module().grid([0.2, 1.0, 0.2]), [0.2, 0.4, 0.6, 0.8, 1.0])


def test_table_picks_the_best_and_the_best_safe_law_per_budget():
    laws = {"a": _law(0.30, 12.0, unsafe=5), "b": _law(0.35, 12.5, gap=0.5), "c": _law(0.50, 6.0, gap=0.25),
            "d": _law(0.20, 30.0)}
    rows = _module().table(laws, [7, 13]).splitlines()[2:]
    assert rows[0].split(" | ")[1:4] == ["c", "0.5000", "6.00"]
    assert rows[1].split(" | ")[1:7] == ["a", "0.3000", "12.00", "b", "0.3500", "12.50"]
    assert rows[1].endswith("| 0.50, 1.00 |")  # b's min gaps on the two unseen leaders
