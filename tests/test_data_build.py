"""build-dataset: skip reasons, SfM backend choice, a killed build resumes without duplicates (worker pool)."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np

from vidbot_jax.data import build
from vidbot_jax.data import format as fmt
from vidbot_jax.data.loader import AffordanceDataset

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OPTS = {"num_frames": 8, "height": 64, "width": 80, "hand_radius": 0.08}


def test_pycolmap_selection_is_evenly_spaced_and_at_least_the_fraction():
    for n in (1, 7, 20, 21, 100, 5000, 1234):
        count = sum(build.uses_pycolmap(i, 0.05) for i in range(n))
        assert count >= 0.05 * n and count == int(np.ceil(0.05 * n - 1e-9))
    assert [i for i in range(45) if build.uses_pycolmap(i, 0.05)] == [0, 20, 40]
    assert not any(build.uses_pycolmap(i, 0.0) for i in range(10))


def test_seeds_are_deterministic_and_distinct():
    a = build.clip_seeds(0, 3)
    assert a == build.clip_seeds(0, 3) and a != build.clip_seeds(0, 4) and a != build.clip_seeds(1, 3)
    assert len(set(a)) == 3


def test_faulty_clips_are_skipped_with_reasons_and_the_build_goes_on(tmp_path):
    cfg = build.BuildConfig(num_clips=6, source="analytic", source_options=OPTS, shard_size=6,
                            pycolmap_fraction=0.0, refine_iterations=10,
                            inject_faults={0: "no_hand", 1: "nan_depth", 2: "empty_mask", 3: "two_frames",
                                           4: "empty_mask0"})
    rep = build.build_dataset(str(tmp_path), cfg, workers=1, progress=False)
    reasons = {s["clip_id"]: s["reason"] for s in rep["skipped_clips"]}
    assert reasons == {0: "no_hand", 1: "depth_all_invalid", 2: "empty_object_mask", 3: "too_few_frames",
                       4: "empty_object_mask0"}
    assert rep["kept"] == 1 and rep["complete"]
    ds = AffordanceDataset(str(tmp_path))
    m = ds[0]["meta"]
    assert m["clip_id"] == 5 and m["sfm_backend"] == "gt_noise" and set(m["seeds"]) == {"clip", "standins", "sfm"}
    assert np.all(np.isfinite(ds[0]["trajectory"])) and ds[0]["rgb"].shape == (64, 80, 3)


def test_killed_build_resumes_without_duplicates(tmp_path):
    out = str(tmp_path / "ds")
    cfg = build.BuildConfig(num_clips=6, source="analytic", source_options=OPTS, shard_size=2,
                            pycolmap_fraction=0.0, refine_iterations=10)
    code = (f"import sys; sys.path.insert(0, {ROOT!r})\n"
            "import time\n"
            "from vidbot_jax.data import build, format as fmt\n"
            # the kill must land between shards: a fast machine finished all three within one poll
            "write = fmt.write_shard\n"
            "def write_then_wait(out_dir, j, *a, **k):\n"
            "    write(out_dir, j, *a, **k)\n"
            "    time.sleep(600)\n"
            "fmt.write_shard = write_then_wait\n"
            f"cfg = build.BuildConfig(**{cfg.to_json()!r})\n"
            f"build.build_dataset({out!r}, cfg, workers=1, progress=False)\n")
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 150
        while time.time() < deadline and not fmt.completed_shards(out):
            time.sleep(0.2)
        assert fmt.completed_shards(out), "the first shard never appeared"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    done_before = set(fmt.completed_shards(out))
    assert done_before == {0}
    # the report a killed build never wrote, rebuilt from its committed shards
    rep = build.write_report_for(out)
    assert rep["shards"] == len(done_before) and not rep["complete"] and rep["processed_clips"] == 2 * len(done_before)
    with open(os.path.join(out, "report.json")) as f:
        assert json.load(f)["shards"] == len(done_before)
    # a half-written shard left behind by the kill
    with open(fmt.shard_paths(out, 2)[0] + ".tmp-999", "wb") as f:
        f.write(b"PK\x03\x04 truncated")
    rep = build.build_dataset(out, cfg, workers=2, progress=False)
    assert rep["complete"] and rep["stale_temporaries_removed"] >= 1
    shards = fmt.completed_shards(out)
    ids = [i for j in sorted(shards) for i in shards[j]["clip_ids"]]
    assert ids == list(range(6))  # every clip exactly once
    kept = [m["clip_id"] for j in sorted(shards) for m in shards[j]["samples"]]
    assert len(kept) == len(set(kept))
    with open(os.path.join(out, "report.json")) as f:
        assert json.load(f)["processed_clips"] == 6
    assert len(AffordanceDataset(out)) == rep["kept"]


def test_batched_optimizer_mode_matches_per_clip(tmp_path):
    cfg = build.BuildConfig(num_clips=3, source="analytic", source_options=OPTS, shard_size=2,
                            pycolmap_fraction=0.0, refine_iterations=10)
    rep = build.build_dataset(str(tmp_path), cfg, workers=1, progress=False, optimizer="batched", batch_size=2)
    assert rep["complete"] and rep["shards"] == 2
    ds = AffordanceDataset(str(tmp_path))
    for k in range(len(ds)):
        one = build.process_clip(ds[k]["meta"]["clip_id"], cfg)
        np.testing.assert_allclose(ds[k]["trajectory"], one["sample"]["trajectory"], atol=1e-5)


def test_label_trajectory_is_recorded_and_an_older_dataset_json_still_resumes(tmp_path):
    opts = OPTS | {"height": 160, "width": 200}  # enough object pixels to track (at 64 x 80 there are < 20)
    cfg = build.BuildConfig(num_clips=2, source="analytic", source_options=opts, pycolmap_fraction=0.0,
                            refine_iterations=10, label_trajectory="part")
    # batched with a pool: the part labels are computed in the workers (finalize jobs), the optimizer here
    rep = build.build_dataset(str(tmp_path), cfg, workers=2, progress=False, optimizer="batched", batch_size=1)
    assert rep["complete"] and rep["kept"] >= 1, rep["skipped_clips"]
    ds = AffordanceDataset(str(tmp_path))
    for k in range(len(ds)):
        meta = ds[k]["meta"]
        assert meta["extraction"]["label_source"] in ("part_rigid", "part_translation")
        one = build.process_clip(meta["clip_id"], cfg)
        np.testing.assert_allclose(ds[k]["trajectory"], one["sample"]["trajectory"], atol=1e-4)
    # another label source is another dataset
    other = build.BuildConfig(**{**cfg.to_json(), "label_trajectory": "hand", "inject_faults": {}})
    try:
        build.build_dataset(str(tmp_path), other, workers=1, progress=False)
    except ValueError as e:
        assert "another configuration" in str(e)
    else:
        raise AssertionError("a build with another label_trajectory reused the folder")
    # a dataset.json written before label_trajectory existed reads as the default ("hand")
    info = tmp_path / "dataset.json"
    d = json.loads(info.read_text())
    del d["build_config"]["label_trajectory"]
    info.write_text(json.dumps(d))
    assert build.build_dataset(str(tmp_path), other, workers=1, progress=False)["complete"]
    try:
        build.BuildConfig(num_clips=1, label_trajectory="wrist")
    except ValueError as e:
        assert "label_trajectory" in str(e)
    else:
        raise AssertionError("an unknown label_trajectory was accepted")


def test_min_hand_fraction_filters_a_clip_that_loses_the_hand(monkeypatch):
    # clip 4 of a one-task demos build (T06, root seed 0): the hand centre is missing in 1 of its 24 frames
    # (found by `experiments/label_execution.py --pipeline`); the default filter keeps it, 1.0 rejects it
    from vidbot_jax.extraction import pipeline

    opts = {"num_frames": 24, "height": 192, "width": 336, "tasks": ["T06"]}
    cfg = build.BuildConfig(num_clips=10, seed=0, source="demos", source_options=opts, pycolmap_fraction=0.0)
    strict = build.BuildConfig(**{**cfg.to_json(), "min_hand_fraction": 1.0, "inject_faults": {}})
    assert build._extraction_config(strict).quality.min_hand_fraction == 1.0
    prep = build.prepare_clip(4, cfg)
    assert prep["status"] == "prepared", prep
    ecfg = build._extraction_config(cfg)
    out = pipeline.optimize(build.unpack_inputs(prep), ecfg.scale, ecfg.refine)
    kept = build.finalize_clip(prep, out, cfg)
    assert kept["status"] == "ok"
    assert 0.5 <= kept["meta"]["quality"]["hand_frame_fraction"] < 1.0
    rejected = build.finalize_clip(prep, out, strict)
    assert rejected["status"] == "skip" and rejected["reason"] == "filtered:few_hand_frames", rejected
    # an exception while finishing one clip is that clip's skip with its message, not the end of the build
    def broken_finish(*args, **kwargs):
        raise RuntimeError("injected")
    monkeypatch.setattr(pipeline, "finish", broken_finish)
    err = build.finalize_clip(prep, out, cfg)
    assert err["status"] == "skip" and err["reason"] == "extraction_error" and err["clip_id"] == 4, err
    assert err["detail"] == "RuntimeError: injected" and "broken_finish" in err["traceback"]
    for bad in (-0.1, 1.5):
        try:
            build.BuildConfig(num_clips=1, min_hand_fraction=bad)
        except ValueError as e:
            assert "min_hand_fraction" in str(e)
        else:
            raise AssertionError(f"min_hand_fraction={bad} was accepted")


def test_cli_close_to_stop_is_refused_for_sources_that_do_not_read_it(tmp_path):
    from typer.testing import CliRunner

    from vidbot_jax.cli import app

    res = CliRunner().invoke(app, ["build-dataset", "--out-dir", str(tmp_path / "d"), "--num-clips", "1",
                                   "--source", "synthetic", "--close-to-stop"])
    assert res.exit_code == 2 and "--close-to-stop" in res.output and "demos" in res.output
    assert not (tmp_path / "d").exists()
    # a refusal from deep inside says where it was raised, and its brackets are printed as they are
    res = CliRunner().invoke(app, ["build-dataset", "--out-dir", str(tmp_path / "d"), "--num-clips", "1",
                                   "--source", "demos", "--frames", "0"])
    out = " ".join(res.output.split())
    assert res.exit_code == 2 and "num_frames (--frames) must be at least 3" in out and "raised in build.py:" in out
    assert not (tmp_path / "d").exists()


def test_source_options_a_source_would_ignore_are_refused(tmp_path):
    # the Python API: --close-to-stop's option given to a source that does not read it (the CLI refuses it too)
    try:
        build.build_dataset_main(str(tmp_path / "d"), 1, source="synthetic", source_options={"close_to_stop": True},
                                 progress=False)
    except ValueError as e:
        assert "close_to_stop" in str(e) and "'synthetic'" in str(e)
    else:
        raise AssertionError("close_to_stop was accepted by the synthetic source, which ignores it")
    assert not (tmp_path / "d").exists()
    for source, opts in (("analytic", OPTS | {"tasks": ["T06"]}), ("demos", {"hand_radius": 0.05})):
        try:
            build.BuildConfig(num_clips=1, source=source, source_options=opts)
        except ValueError as e:
            assert source in str(e) and str(sorted(set(opts) - build.source_option_names(source))) in str(e)
        else:
            raise AssertionError(f"the {source} source accepted options it does not read: {opts}")
    # every option a built-in source reads is accepted, and a user's source without option_names is not checked
    assert {"close_to_stop", "tasks", "num_frames"} <= build.source_option_names("demos")
    build.BuildConfig(num_clips=1, source="demos", source_options={"close_to_stop": True, "tasks": ["T01"]})
    assert build.source_option_names("vidbot_jax.extraction.synthetic:make_clip") is None
    build.BuildConfig(num_clips=1, source="vidbot_jax.extraction.synthetic:make_clip", source_options={"any": 1})
    for bad in ("no_such_module:f", "vidbot_jax.extraction.synthetic:no_such_source", "pictures"):
        try:
            build.BuildConfig(num_clips=1, source=bad)
        except ValueError as e:
            assert repr(bad) in str(e)
        else:
            raise AssertionError(f"source {bad!r} was accepted")
