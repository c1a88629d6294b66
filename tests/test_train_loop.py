"""The shared training loop's held-out validation: the split, the scores in the log, the best parameters kept,
and a resumed run that scores and keeps exactly what an uninterrupted one does."""

import json

import jax
import numpy as np
import pytest

from vidbot_jax.train import checkpoint, coarse_cli, loop, synthetic_coarse

HW = (32, 56)
TEXT = synthetic_coarse.random_text_encoder()
# 8 synthetic samples, every 4th held out: 6 train, 2 validate
KW = dict(synthetic=8, steps=40, batch_size=4, learning_rate=3e-3, warmup_steps=2, small=True, image_hw=HW,
          text_encoder=TEXT, log_every=2, checkpoint_every=2, val_fraction=0.25, val_every=2, progress=False)


def test_holdout_split_is_disjoint_stable_and_interleaved():
    train, held = loop.holdout_split(100, 0.05)
    np.testing.assert_array_equal(held, [19, 39, 59, 79, 99])
    np.testing.assert_array_equal(np.sort(np.concatenate([train, held])), np.arange(100))
    # a dataset that grows (a resumed build appends clips) keeps its earlier held-out clips held out
    assert set(loop.holdout_split(60, 0.05)[1]) <= set(held)
    train0, held0 = loop.holdout_split(7, 0.0)
    assert held0.size == 0 and train0.size == 7
    with pytest.raises(ValueError, match="validation fraction must be in"):
        loop.holdout_split(100, 0.6)
    with pytest.raises(ValueError, match="holds out no sample of 10"):
        loop.holdout_split(10, 0.05)


def test_run_params_dir_prefers_the_best_and_names_a_bad_run(tmp_path):
    (tmp_path / "params_ema").mkdir()
    assert loop.run_params_dir(tmp_path) == tmp_path / "params_ema"
    (tmp_path / "params_best").mkdir()
    assert loop.run_params_dir(tmp_path) == tmp_path / "params_best"
    assert loop.run_params_dir(tmp_path, "last") == tmp_path / "params_ema"
    with pytest.raises(ValueError, match="select must be one of"):
        loop.run_params_dir(tmp_path, "final")
    with pytest.raises(FileNotFoundError, match="no params_ema"):
        loop.run_params_dir(tmp_path / "missing", "last")


def _leaves_equal(a, b) -> bool:
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in
                                      zip(la, lb, strict=True))


def test_validation_keeps_the_best_parameters_and_a_resumed_run_keeps_the_same(tmp_path):
    a = coarse_cli.train_coarse_main("goal", out_dir=tmp_path / "a", stop_after=8, **KW)
    log = [json.loads(ln) for ln in (tmp_path / "a" / "log.jsonl").read_text().splitlines()]
    scored = [r for r in log if "val_loss" in r]
    assert [r["step"] for r in scored] == [0, 2, 4, 6, 8]  # the starting parameters are scored too
    assert all(np.isfinite(r["val_loss"]) for r in scored)
    best = json.loads((tmp_path / "a" / "params_best.json").read_text())
    i = int(np.argmin([r["val_loss"] for r in scored]))
    assert best["step"] == scored[i]["step"] and best["val_loss"] == scored[i]["val_loss"]
    assert a["validation"]["held_out"] == 2 and a["validation"]["train"] == 6
    assert a["validation"]["best"]["step"] == best["step"]
    # the selection is what loads by default; "last" is the final EMA
    _, p_best = coarse_cli.load_trained(tmp_path / "a", "goal")
    _, p_last = coarse_cli.load_trained(tmp_path / "a", "goal", "last")
    assert _leaves_equal(p_best, checkpoint.load_params(tmp_path / "a" / "params_best"))
    assert _leaves_equal(p_last, checkpoint.load_params(tmp_path / "a" / "params_ema"))
    # interrupted at step 3 and resumed: the same scores, the same best step and parameters
    coarse_cli.train_coarse_main("goal", out_dir=tmp_path / "b", stop_after=3, **KW)
    coarse_cli.train_coarse_main("goal", out_dir=tmp_path / "b", stop_after=8, **KW)
    log_b = [json.loads(ln) for ln in (tmp_path / "b" / "log.jsonl").read_text().splitlines()]
    assert [r["val_loss"] for r in log_b if "val_loss" in r] == [r["val_loss"] for r in scored]
    assert json.loads((tmp_path / "b" / "params_best.json").read_text()) == best
    assert _leaves_equal(checkpoint.load_params(tmp_path / "b" / "params_best"), p_best)
    # the same command again, on a run that has reached its end: nothing to do, and no error
    again = coarse_cli.train_coarse_main("goal", out_dir=tmp_path / "b", stop_after=8, **KW)
    assert again["steps_done"] == 8 and json.loads((tmp_path / "b" / "params_best.json").read_text()) == best
    # another split is another run: refused on resume
    with pytest.raises(ValueError, match="another configuration"):
        coarse_cli.train_coarse_main("goal", out_dir=tmp_path / "b", stop_after=10, **{**KW, "val_fraction": 0.5})
