"""experiments/make_release.py: a release packed on top of a base release keeps its inference settings."""

import json
import os
import sys

import jax
import pytest
from random_params import numpy_params, tiny_release_config

from vidbot_jax import pretrained

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))

CFG = tiny_release_config()


@pytest.fixture(scope="module")
def base_release(tmp_path_factory):
    d = tmp_path_factory.mktemp("base")
    params = numpy_params(lambda k: pretrained.init_params(CFG, k), jax.random.key(0))
    pretrained.save_release(d, params, CFG, sampler={"smooth_sigma": 2.0},
                            affordance={"normal_weight_scale": 0.5})
    return d


def test_base_release_sampler_and_affordance_settings_are_carried(tmp_path, base_release):
    import make_release

    make_release.main(["--base-release", str(base_release), "--out", str(tmp_path / "r")])
    man = json.loads((tmp_path / "r" / pretrained.RELEASE_FILE).read_text())
    assert man["sampler"] == {"smooth_sigma": 2.0}
    assert man["affordance"] == {"normal_weight_scale": 0.5}
    cfg, _, _ = pretrained.load_release(tmp_path / "r")
    assert cfg.normal_weight_scale == 0.5 and cfg.sampler.smooth_sigma == 2.0
    # same weights and settings: the repacked release predicts exactly as its base does
    assert pretrained.release_digest(tmp_path / "r") == pretrained.release_digest(base_release)


def test_smooth_sigma_flag_overrides_the_base_release(tmp_path, base_release):
    import make_release

    make_release.main(["--base-release", str(base_release), "--out", str(tmp_path / "r"), "--smooth-sigma", "3"])
    cfg, _, man = pretrained.load_release(tmp_path / "r")
    assert cfg.sampler.smooth_sigma == 3.0 and man["affordance"] == {"normal_weight_scale": 0.5}
