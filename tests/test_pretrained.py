"""Shipped-checkpoint format: float16 safetensors round trip, file splitting, config/shape checks, clear errors."""

import json

import jax
import numpy as np
import pytest
from random_params import numpy_params, tiny_release_config

from vidbot_jax import pretrained

CFG = tiny_release_config()


@pytest.fixture(scope="module")
def params():
    return numpy_params(lambda k: pretrained.init_params(CFG, k), jax.random.key(0))


def test_round_trip_is_float16_exact_and_restores_configs(tmp_path, params):
    manifest = pretrained.save_release(tmp_path, params, CFG, info={"note": "test"})
    assert manifest["dtype"] == "float16" and set(manifest["files"]) == {"goal", "contact", "fine"}
    cfg, loaded, man = pretrained.load_release(tmp_path)
    assert cfg.goal == CFG.goal and cfg.contact == CFG.contact and cfg.fine == CFG.fine
    assert man["info"]["note"] == "test" and pretrained.has_release(tmp_path)
    for name in pretrained.MODELS:
        a = pretrained.flatten_params(getattr(params, name))
        b = pretrained.flatten_params(getattr(loaded, name))
        assert a.keys() == b.keys()
        for k in a:
            assert b[k].dtype == np.float32
            np.testing.assert_array_equal(b[k], np.asarray(a[k]).astype(np.float16).astype(np.float32))


def test_large_models_are_split_below_the_file_limit(tmp_path, params, monkeypatch):
    monkeypatch.setattr(pretrained, "MAX_FILE_BYTES", 40_000)
    manifest = pretrained.save_release(tmp_path, params, CFG)
    assert len(manifest["files"]["fine"]) > 1
    assert max(f.stat().st_size for f in tmp_path.glob("*.safetensors")) < 40_000 + 10_000  # + header
    _, loaded, _ = pretrained.load_release(tmp_path)
    assert (pretrained.flatten_params(loaded.fine).keys() == pretrained.flatten_params(params.fine).keys())


def test_missing_release_and_mismatched_config_are_clear_errors(tmp_path, params):
    with pytest.raises(FileNotFoundError, match="release.json"):
        pretrained.load_release(tmp_path / "nothing")
    pretrained.save_release(tmp_path, params, CFG)
    man = json.loads((tmp_path / "release.json").read_text())
    man["configs"]["fine"]["unet_base"] = 16
    (tmp_path / "release.json").write_text(json.dumps(man))
    with pytest.raises(ValueError, match="'fine' does not match its config"):
        pretrained.load_release(tmp_path)
    (tmp_path / man["files"]["goal"][0]).unlink()
    with pytest.raises(FileNotFoundError, match="missing"):
        pretrained.load_release(tmp_path)


def test_release_sampler_settings_apply_on_load_and_bad_ones_are_refused(tmp_path, params):
    pretrained.save_release(tmp_path, params, CFG, sampler={"smooth_sigma": 2.5})
    cfg, _, man = pretrained.load_release(tmp_path)
    assert man["sampler"] == {"smooth_sigma": 2.5} and cfg.sampler.smooth_sigma == 2.5
    assert cfg.sampler.num_samples == CFG.sampler.num_samples  # the other settings are the caller's
    with pytest.raises(ValueError, match="not scalar SamplerConfig fields"):
        pretrained.save_release(tmp_path / "b", params, CFG, sampler={"smoothing": 2.0})
    man["sampler"] = {"smooth_sigma": -1.0}
    (tmp_path / "release.json").write_text(json.dumps(man))
    with pytest.raises(ValueError, match="bad 'sampler' settings: smooth_sigma"):
        pretrained.load_release(tmp_path)
    # the cost options a release may set, nested; the others stay the caller's
    pretrained.save_release(tmp_path / "c", params, CFG, sampler={"cost_options": {"normal_sign": "trajectory"}})
    cfg, _, _ = pretrained.load_release(tmp_path / "c")
    assert cfg.sampler.cost_options.normal_sign == "trajectory"
    assert cfg.sampler.cost_options.collision == CFG.sampler.cost_options.collision
    pretrained.save_release(tmp_path / "g", params, CFG, sampler={"cost_options": {"collision_margin_m": 0.02}})
    assert pretrained.load_release(tmp_path / "g")[0].sampler.cost_options.collision_margin_m == 0.02
    with pytest.raises(ValueError, match="collision_margin_m must be"):
        pretrained.save_release(tmp_path / "h", params, CFG, sampler={"cost_options": {"collision_margin_m": -1}})
    with pytest.raises(ValueError, match="cost options \\['collision'\\] are not supported"):
        pretrained.save_release(tmp_path / "d", params, CFG, sampler={"cost_options": {"collision": "field"}})
    with pytest.raises(ValueError, match="normal_sign must be one of"):
        pretrained.save_release(tmp_path / "e", params, CFG, sampler={"cost_options": {"normal_sign": "x"}})
    with pytest.raises(ValueError, match="must be a dict"):
        pretrained.save_release(tmp_path / "f", params, CFG, sampler={"cost_options": "trajectory"})


def test_release_digest_follows_what_the_release_predicts_with_not_its_folder_or_notes(tmp_path, params):
    import shutil

    pretrained.save_release(tmp_path / "a", params, CFG, info={"note": "first"}, sampler={"smooth_sigma": 2.0})
    digest = pretrained.release_digest(tmp_path / "a")
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    man = json.loads((tmp_path / "b" / "release.json").read_text())
    man["info"]["note"] = "a copy"  # provenance only
    (tmp_path / "b" / "release.json").write_text(json.dumps(man))
    assert pretrained.release_digest(tmp_path / "b") == digest
    man["sampler"]["smooth_sigma"] = 3.0  # a sampler setting changes the predictions
    (tmp_path / "b" / "release.json").write_text(json.dumps(man))
    assert pretrained.release_digest(tmp_path / "b") != digest
    shutil.copytree(tmp_path / "a", tmp_path / "c")
    fname = man["files"]["goal"][0]
    (tmp_path / "c" / fname).write_bytes((tmp_path / "c" / fname).read_bytes()[:-1] + b"\0")
    assert pretrained.release_digest(tmp_path / "c") != digest
    (tmp_path / "c" / fname).unlink()
    with pytest.raises(FileNotFoundError, match="missing"):
        pretrained.release_digest(tmp_path / "c")
    with pytest.raises(FileNotFoundError, match="no release"):
        pretrained.release_digest(tmp_path / "none")


def test_release_affordance_settings_apply_on_load_and_bad_ones_are_refused(tmp_path, params):
    pretrained.save_release(tmp_path, params, CFG, affordance={"normal_window": 31, "normal_radius": 0.05})
    cfg, _, man = pretrained.load_release(tmp_path)
    assert (cfg.normal_window, cfg.normal_radius) == (31, 0.05)
    assert cfg.guidance_resolution == CFG.guidance_resolution  # the other settings are the caller's
    pretrained.save_release(tmp_path / "w", params, CFG, affordance={"goal_weight_scale": 4.0})
    assert pretrained.load_release(tmp_path / "w")[0].goal_weight_scale == 4.0
    pretrained.save_release(tmp_path / "r", params, CFG, affordance={"ranking": "consensus", "ranking_pool": 10})
    cfg_r = pretrained.load_release(tmp_path / "r")[0]
    assert (cfg_r.ranking, cfg_r.ranking_pool) == ("consensus", 10)
    with pytest.raises(ValueError, match="ranking_pool"):
        pretrained.save_release(tmp_path / "rb", params, CFG, affordance={"ranking_pool": -2})
    with pytest.raises(ValueError, match="not supported"):
        pretrained.save_release(tmp_path / "b", params, CFG, affordance={"num_steps": 10})
    man["affordance"] = {"normal_window": 8}
    (tmp_path / "release.json").write_text(json.dumps(man))
    with pytest.raises(ValueError, match="bad 'affordance' settings: normal_window must be an odd integer"):
        pretrained.load_release(tmp_path)


def test_release_readout_settings_apply_on_load_and_bad_ones_are_refused(tmp_path, params):
    pretrained.save_release(tmp_path, params, CFG, affordance={"readout": {"contact_depth": "front"}})
    cfg, _, man = pretrained.load_release(tmp_path)
    assert cfg.readout.contact_depth == "front"
    assert cfg.readout.depth_window == CFG.readout.depth_window  # the other read-out settings are the caller's
    assert pretrained.load_release(tmp_path, base=CFG)[0].readout.num_samples == CFG.readout.num_samples
    with pytest.raises(ValueError, match=r"readout settings \['depth_window'\] are not supported"):
        pretrained.save_release(tmp_path / "b", params, CFG, affordance={"readout": {"depth_window": 7}})
    with pytest.raises(ValueError, match="must be a dict"):
        pretrained.save_release(tmp_path / "c", params, CFG, affordance={"readout": "front"})
    man["affordance"] = {"readout": {"contact_depth": "nearest"}}
    (tmp_path / "release.json").write_text(json.dumps(man))
    with pytest.raises(ValueError, match="bad 'affordance' settings: contact_depth must be one of"):
        pretrained.load_release(tmp_path)


def test_shipped_release_loads_its_measured_sampler_settings():
    """assets/checkpoints is what predict/infer/eval/demo load by default: its J_normal takes one sign per
    trajectory with 2 cm softened directions (Table 1: 54.4 % against 45.6 % with the per-waypoint sign)."""
    if not pretrained.has_release():
        pytest.skip("no shipped release in this checkout")
    cfg, params, manifest = pretrained.load_release()
    assert cfg.sampler.smooth_sigma == 2.0
    assert cfg.sampler.cost_options.normal_sign == "trajectory"
    assert cfg.sampler.cost_options.normal_soften == pytest.approx(0.02)
    assert set(manifest["files"]) == set(pretrained.MODELS)
