"""envs.commands: the functions behind `vidbot tasks | render | eval`."""

import json

import cv2
import numpy as np
import pytest

from envs.commands import eval_command, render_command, tasks_command


def test_tasks_command(capsys):
    tasks_command()
    out = capsys.readouterr().out
    for i in range(1, 14):
        assert f"T{i:02d}" in out


def test_render_command(tmp_path):
    out = tmp_path / "obs.png"
    render_command("T05", 1, str(out), seed=2, width=320, height=192)
    rgb = cv2.imread(str(out))
    depth = cv2.imread(str(tmp_path / "obs_depth.png"), cv2.IMREAD_UNCHANGED)
    seg = cv2.imread(str(tmp_path / "obs_seg.png"), cv2.IMREAD_UNCHANGED)
    meta = json.loads((tmp_path / "obs.json").read_text())
    assert rgb.shape == (192, 320, 3) and depth.dtype == np.uint16 and seg.shape == (192, 320)
    assert 300 < np.median(depth[depth > 0]) < 5000  # millimetres
    assert set(np.unique(seg)) >= {1, 3}
    K = np.array(meta["K"])
    assert K.shape == (3, 3) and np.isclose(K[0, 2], 159.5) and len(meta["cam_from_world"]) == 4
    with pytest.raises(ValueError, match="view"):
        render_command("T05", 7, str(out))
    with pytest.raises(ValueError, match="unknown task"):
        render_command("T00", 0, str(out))


def test_eval_command(tmp_path, capsys):
    m = eval_command("line", tasks="T03", trials=1, views="0", out_dir=str(tmp_path), backend="cpu", video=False)
    assert m["tasks"]["T03"]["slip_rate"] == 1.0 and m["tasks"]["T03"]["success_rate"] == 0.0
    assert "T03" in capsys.readouterr().out
    with pytest.raises(ValueError, match="valid policies"):
        eval_command("nope", tasks="T01", out_dir=str(tmp_path))
    with pytest.raises(ValueError, match="valid grippers"):
        eval_command("oracle", tasks="T01", gripper="hand", out_dir=str(tmp_path))
    with pytest.raises(ValueError, match="attach_from must be one of"):
        eval_command("oracle", tasks="T01", attach_from="palm", out_dir=str(tmp_path))


def test_eval_command_records_the_attach_reference(tmp_path):
    """The default executor attaches from the jaws' tips; --attach-from grasp_point gives the earlier runs'."""
    for attach_from in ("jaw_tips", "grasp_point"):
        kw = {} if attach_from == "jaw_tips" else {"attach_from": attach_from}
        m = eval_command("oracle", tasks="T05", trials=1, views="0", out_dir="", backend="cpu", video=False, **kw)
        assert m["config"]["exec"]["attach_from"] == attach_from
        assert m["tasks"]["T05"]["success_rate"] == 1.0
