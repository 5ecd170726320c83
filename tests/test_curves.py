import json
import math

import numpy as np

from torchrl_simmetric.analysis.curves import aggregate, load_histories, plot_figure2, results_table, summarise


def history(values, every=100):
    return [{"env_steps": every * (i + 1), "success_rate": v} for i, v in enumerate(values)]


def test_mean_standard_error_and_thresholds_by_hand(tmp_path):
    runs = {
        "multi_step": [history([0.2, 0.6, 1.0, 1.0]), history([0.0, 0.4, 0.8, 1.0])],
        "none": [history([0.0, 0.0, 0.2, 0.4]), history([0.0, 0.2, 0.2, 0.6])],
    }
    curves = aggregate(runs, points=4)
    assert np.allclose(curves["multi_step"]["steps"], [100, 200, 300, 400])
    assert np.allclose(curves["multi_step"]["mean"], [0.1, 0.5, 0.9, 1.0])
    # se = std(ddof=1) / sqrt(2) = |a - b| / 2 for two seeds.
    assert np.allclose(curves["multi_step"]["se"], [0.1, 0.1, 0.1, 0.0])
    table = summarise(curves, at_fractions=(0.5, 1.0), thresholds=(0.5, 0.9))
    assert np.allclose(table["multi_step"]["success_at_200"], (0.5, 0.1))
    assert table["multi_step"]["steps_to_50"][0] == 250  # seeds reach 0.5 at 200 and 300
    assert table["multi_step"]["reached_90"] == 2 and table["none"]["reached_50"] == 1
    assert table["none"]["steps_to_90"][0] != table["none"]["steps_to_90"][0]  # NaN: never reached
    assert math.isclose(table["none"]["auc"][0], np.mean([0.15, 0.25]))
    assert "No pretraining" in results_table(table) and "Multi-step" in results_table(table)
    plot_figure2(curves, tmp_path / "figure2.png")
    assert (tmp_path / "figure2.png").stat().st_size > 1000


def test_load_histories_groups_runs_by_init(tmp_path):
    for name, init in [("a", "none"), ("b", "none"), ("c", "multi_step")]:
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text(json.dumps({"init": init}))
        (tmp_path / name / "history.json").write_text(json.dumps(history([0.5])))
    runs = load_histories(tmp_path)
    assert sorted(runs) == ["multi_step", "none"] and len(runs["none"]) == 2
