"""experiments/table1.py: benchmark runs of several policies -> one Table 1 (JSON, Markdown beside the paper, PNG)."""

import gzip
import json
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))


def test_table1_combines_policies_beside_the_paper(tmp_path):
    import benchmark
    import table1

    runs = []
    for pol in ("oracle", "still"):
        out = benchmark.main(["--policy", pol, "--protocol", "paper", "--tasks", "T06", "--views", "0",
                              "--trials", "1", "--backend", "cpu", "--no-render", "--out-dir", str(tmp_path / pol)])
        runs.append(os.path.join(out["out_dir"], "metrics.json"))
    res = table1.main(runs + ["--out-dir", str(tmp_path / "t1")])
    assert res["protocols"]["paper"]["oracle"]["mean_success"] == 1.0
    assert res["protocols"]["paper"]["still"]["mean_success"] == 0.0
    md = (tmp_path / "t1" / "table1.md").read_text()
    assert "| oracle |" in md and "| VRB |" in md and "59.0" in md  # ours measured, the paper's rows beside
    assert (tmp_path / "t1" / "table1.png").stat().st_size > 0
    assert json.loads((tmp_path / "t1" / "table1.json").read_text())["sources"] == runs
    with pytest.raises(FileNotFoundError):
        table1.main([str(tmp_path / "missing.json"), "--out-dir", str(tmp_path / "t2")])
    # committed runs are gzipped in their folders (experiments/runs/README.md): the same table from those
    committed = tmp_path / "committed"
    committed.mkdir()
    with open(runs[0], "rb") as f, gzip.open(committed / "metrics.json.gz", "wb") as g:
        g.write(f.read())
    res_gz = table1.main([str(committed), runs[1], "--out-dir", str(tmp_path / "t3")])
    assert res_gz["protocols"] == res["protocols"]
