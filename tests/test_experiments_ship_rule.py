"""experiments/ship_rule.py: the pre-declared rule that ships a candidate unless it is significantly below."""

import gzip
import json
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))

import ship_rule  # noqa: E402


def _write(folder, successes: list[bool], protocol: str = "paper", seed: int = 0) -> str:
    key = "rank" if protocol == "extended" else "trial"
    trials = [{"task_id": "T04", "scene_seed": seed, "view": 0, key: k, "success": s, "collision": False,
               "slip": not s, "attached": True, "dof_final": 0.0} for k, s in enumerate(successes)]
    folder.mkdir(parents=True)
    with gzip.open(folder / "metrics.json.gz", "wt") as f:
        json.dump({"config": {"experiment": "benchmark"}, "trials": {protocol: trials}, "digest": "x"}, f)
    return str(folder)


def test_a_candidate_level_with_the_shipped_ships_and_one_significantly_below_does_not(tmp_path):
    shipped = _write(tmp_path / "s", [True] * 10 + [False] * 10)
    level = _write(tmp_path / "l", [False, True] * 10)  # lost 5, won 5
    worse = _write(tmp_path / "w", [False] * 20)  # lost 10, won 0: p = 2 / 1024
    out = tmp_path / "verdict.json"
    assert ship_rule.main(["--pair", "table1", "paper", shipped, level, "--out", str(out)]) == 0
    assert json.loads(out.read_text())["groups"]["table1"]["p_two_sided"] == pytest.approx(1.0)
    assert ship_rule.main(["--pair", "table1", "paper", shipped, worse, "--out", str(out)]) == 1
    g = json.loads(out.read_text())["groups"]["table1"]
    assert (g["lost"], g["won"], g["shipped_pct"], g["candidate_pct"]) == (10, 0, 50.0, 0.0)
    assert g["p_two_sided"] == pytest.approx(2 / 1024) and g["significantly_below"]


def test_runs_of_one_group_are_pooled_before_the_test(tmp_path):
    # Each seed alone loses 5 to 0 (p = 0.0625, not significant); pooled, 10 to 0 is (p = 0.002).
    groups = []
    for seed in (0, 1):
        groups += ["--pair", "extended", "extended",
                   _write(tmp_path / f"s{seed}", [True] * 5, "extended", seed),
                   _write(tmp_path / f"c{seed}", [False] * 5, "extended", seed)]
    assert ship_rule.main(groups[:5]) == 0
    assert ship_rule.main(groups) == 1


def test_a_significantly_better_candidate_ships_and_bad_input_exits_2(tmp_path, capsys):
    shipped = _write(tmp_path / "s", [False] * 12)
    better = _write(tmp_path / "b", [True] * 12)
    assert ship_rule.main(["--pair", "table1", "paper", shipped, better]) == 0
    other = _write(tmp_path / "o", [True] * 3)
    capsys.readouterr()
    assert ship_rule.main(["--pair", "table1", "paper", shipped, other]) == 2
    assert "not run on the same trials" in capsys.readouterr().err
    assert ship_rule.main(["--pair", "table1", "extended", shipped, better]) == 2
    assert "no 'extended' trials" in capsys.readouterr().err
    assert ship_rule.main(["--pair", "table1", "paper", shipped, better, "--alpha", "1.5"]) == 2
    assert ship_rule.main([]) == 2
    assert "at least one --pair" in capsys.readouterr().err
