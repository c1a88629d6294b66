"""`vidbot infer` (vidbot_jax/infer.py): input reading/validation, error messages and exit codes, end to end."""

import json

import cv2
import numpy as np
import pytest

from vidbot_jax import infer

typer_testing = pytest.importorskip("typer.testing")

H, W = 64, 112  # the camera's size; the tiny model's input is 32 x 56 (so inputs are resized)
FX = 90.0
BOX = (40, 20, 72, 44)  # u0 v0 u1 v1 of the object (a box nearer than the back wall)
INSTRUCTION = "pull the drawer"  # in the shipped embedding table: no text-encoder compile


def make_tiny_release(path):
    """A release of tiny random-weight models (shapes from ``init_params`` by ``jax.eval_shape``, values drawn
    in numpy: initialising for real compiles for about a minute on a small CPU)."""
    import dataclasses

    import jax
    from random_params import numpy_params

    from vidbot_jax import coarse, pretrained
    from vidbot_jax.affordance import AffordanceConfig
    from vidbot_jax.train.fine_cli import small_fine_config

    cfg = AffordanceConfig(goal=coarse.tiny_goal_config(32, 56), contact=coarse.tiny_contact_config(),
                           fine=dataclasses.replace(small_fine_config(), horizon=16))
    params = numpy_params(lambda k: pretrained.init_params(cfg, k), jax.random.key(0))
    pretrained.save_release(path, params, cfg, info={"note": "test"})
    return path


@pytest.fixture(scope="session")
def tiny_release(tmp_path_factory):
    return str(make_tiny_release(tmp_path_factory.mktemp("release")))


@pytest.fixture(autouse=True)
def _no_persistent_cache(monkeypatch):
    monkeypatch.setenv("VIDBOT_JAX_CACHE", "off")


def _scene():
    depth = np.full((H, W), 1.2, np.float32)
    u0, v0, u1, v1 = BOX
    depth[v0:v1, u0:u1] = 0.9
    depth[:, :3] = 0.0  # some missing depth
    rng = np.random.default_rng(0)
    rgb = rng.integers(60, 120, (H, W, 3)).astype(np.uint8)
    rgb[v0:v1, u0:u1] = (200, 60, 40)
    return rgb, depth


@pytest.fixture()
def files(tmp_path):
    rgb, depth = _scene()
    cv2.imwrite(str(tmp_path / "rgb.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(tmp_path / "depth.png"), np.round(depth * 1000).astype(np.uint16))
    np.save(tmp_path / "depth.npy", depth)
    K = [[FX, 0.0, (W - 1) / 2], [0.0, FX, (H - 1) / 2], [0.0, 0.0, 1.0]]
    (tmp_path / "K.json").write_text(json.dumps({"K": K}))
    (tmp_path / "K4.json").write_text(json.dumps({"fx": FX, "fy": FX, "cx": (W - 1) / 2, "cy": (H - 1) / 2}))
    mask = np.zeros((H, W), np.uint8)
    u0, v0, u1, v1 = BOX
    mask[v0:v1, u0:u1] = 255
    cv2.imwrite(str(tmp_path / "mask.png"), mask)
    return tmp_path


def _run(args):
    from vidbot_jax.cli import app

    return typer_testing.CliRunner().invoke(app, ["infer", *[str(a) for a in args]])


def _base_args(f, release, **over):
    a = {"--rgb": f / "rgb.png", "--depth": f / "depth.png", "--intrinsics": f / "K.json",
         "--instruction": INSTRUCTION, "--mask": f / "mask.png", "--checkpoint": release,
         "--out-dir": f / "out"}
    a.update(over)
    out = []
    for k, v in a.items():
        if v is None:
            continue
        out += [k, *v] if isinstance(v, tuple) else [k, v]
    return out


# ------------------------------------------------------------------------------------------------------------
# reading and validation (fast: no model)
# ------------------------------------------------------------------------------------------------------------


def test_load_inputs_reads_every_format(files):
    a = infer.load_inputs(files / "rgb.png", files / "depth.png", files / "K.json", INSTRUCTION,
                          mask=files / "mask.png")
    rgb, depth = _scene()
    np.testing.assert_array_equal(a.rgb, rgb)
    np.testing.assert_allclose(a.depth, depth, atol=1e-6)  # mm PNG -> metres
    assert a.mask.sum() == (BOX[2] - BOX[0]) * (BOX[3] - BOX[1])
    b = infer.load_inputs(files / "rgb.png", files / "depth.npy", files / "K4.json", INSTRUCTION, bbox=BOX)
    np.testing.assert_allclose(b.depth, depth)
    np.testing.assert_allclose(a.K, b.K)
    assert a.K[0, 0] == FX and b.mask is None and b.bbox.tolist() == list(map(float, BOX))


def test_model_observation_resizes_with_K_scaled(files):
    from vidbot_jax import coarse

    a = infer.load_inputs(files / "rgb.png", files / "depth.npy", files / "K.json", INSTRUCTION, bbox=BOX)
    obs = infer.model_observation(a, coarse.tiny_goal_config(32, 56))
    assert obs.rgb.shape == (1, 32, 56, 3) and obs.depth.shape == (1, 32, 56)
    np.testing.assert_allclose(np.asarray(obs.K[0, 0, 0]), FX / 2, rtol=1e-6)
    # the same 3D point projects to the same place in both images (pixel centres at integers)
    p = np.array([0.05, -0.02, 0.9])
    uv0 = (a.K @ p)[:2] / p[2]
    uv1 = (np.asarray(obs.K[0]) @ p)[:2] / p[2]
    np.testing.assert_allclose(uv1, (uv0 + 0.5) / 2 - 0.5, atol=1e-4)
    np.testing.assert_allclose(np.asarray(obs.bbox[0]), (np.array(BOX) + 0.5) / 2 - 0.5, atol=1e-5)


def test_parse_intrinsics_rejects_zero_focal():
    with pytest.raises(infer.InputError, match="positive focal"):
        infer.parse_intrinsics({"fx": 0, "fy": 100, "cx": 10, "cy": 10})
    with pytest.raises(infer.InputError, match='"K"'):
        infer.parse_intrinsics({"f": 1})
    np.testing.assert_allclose(infer.parse_intrinsics({"K": [100, 0, 5, 0, 90, 6, 0, 0, 1]})[1, 1], 90)


def _write_bad(f, case):
    """-> the argument overrides of one error case and the words its message must contain."""
    if case == "depth_size":
        cv2.imwrite(str(f / "d_small.png"), np.full((H // 2, W // 2), 1000, np.uint16))
        return {"--depth": f / "d_small.png"}, ["--depth", "registered", f"{W}x{H}"]
    if case == "zero_focal":
        (f / "Kz.json").write_text(json.dumps({"K": [[0, 0, 50], [0, FX, 30], [0, 0, 1]]}))
        return {"--intrinsics": f / "Kz.json"}, ["--intrinsics", "focal"]
    if case == "missing_file":
        return {"--rgb": f / "nope.png"}, ["--rgb", "not found"]
    if case == "unreadable_file":
        (f / "garbage.png").write_bytes(b"this is not a PNG")
        return {"--rgb": f / "garbage.png"}, ["--rgb", "cannot read"]
    if case == "unreadable_json":
        (f / "bad.json").write_text("{fx: 1")
        return {"--intrinsics": f / "bad.json"}, ["--intrinsics", "JSON"]
    if case == "nan_depth":
        d = np.load(f / "depth.npy")
        d[5, 5] = np.nan
        np.save(f / "d_nan.npy", d)
        return {"--depth": f / "d_nan.npy"}, ["--depth", "NaN"]
    if case == "empty_mask":
        cv2.imwrite(str(f / "m0.png"), np.zeros((H, W), np.uint8))
        return {"--mask": f / "m0.png"}, ["--mask", "empty"]
    if case == "bbox_outside":
        return {"--mask": None, "--bbox": ("10", "10", str(W + 40), "30")}, ["--bbox", "outside"]
    if case == "no_object":
        return {"--mask": None}, ["--bbox", "--mask"]
    if case == "unknown_gripper":
        return {"--gripper": "robotiq9000"}, ["--gripper", "robotiq9000", "franka"]
    if case == "no_checkpoint":
        return {"--checkpoint": f / "no_release"}, ["--checkpoint", "no trained checkpoint"]
    if case == "empty_instruction":
        return {"--instruction": "  "}, ["--instruction", "empty"]
    raise AssertionError(case)


@pytest.mark.parametrize("case", ["depth_size", "zero_focal", "missing_file", "unreadable_file", "unreadable_json",
                                  "nan_depth", "empty_mask", "bbox_outside", "no_object", "unknown_gripper",
                                  "no_checkpoint", "empty_instruction"])
def test_infer_errors_exit_2_naming_the_input(files, case, monkeypatch):
    import vidbot_jax.affordance

    def no_predict(*a, **k):
        raise AssertionError("predict must not run for a bad input")

    monkeypatch.setattr(vidbot_jax.affordance, "predict", no_predict)
    over, words = _write_bad(files, case)
    release = files / "release_unused"  # never reached: inputs are validated first
    if case != "no_checkpoint":
        make_tiny_release_stub(release)
    r = _run(_base_args(files, release, **over))
    text = " ".join(r.output.split())
    assert r.exit_code == 2, text
    assert "Traceback" not in r.output and isinstance(r.exception, SystemExit), text
    assert "error" in text
    for w in words:
        assert w in text, (w, text)
    assert not (files / "out" / "affordance.json").exists()


def make_tiny_release_stub(path):
    """A folder that passes ``has_release`` (validation errors must come before loading it)."""
    path.mkdir(exist_ok=True)
    (path / "release.json").write_text("{}")


def test_infer_broken_checkpoint_exit_2(files):
    make_tiny_release_stub(files / "broken")
    r = _run(_base_args(files, files / "broken"))
    assert r.exit_code == 2 and "--checkpoint" in " ".join(r.output.split()) and "Traceback" not in r.output


# ------------------------------------------------------------------------------------------------------------
# end to end (compiles predict for the tiny model)
# ------------------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_infer_end_to_end_writes_json_and_overlay(files, tiny_release):
    r = _run(_base_args(files, tiny_release, **{"--num-samples": "6", "--mask": None, "--bbox": tuple(map(str, BOX)),
                                                "--depth": files / "depth.npy", "--intrinsics": files / "K4.json"}))
    assert r.exit_code == 0, r.output
    out = files / "out"
    rep = json.loads((out / "affordance.json").read_text())
    assert rep["instruction"] == INSTRUCTION and rep["num_samples"] == 6 and rep["top_k"] == 5
    assert "OpenCV" in rep["frame"]
    np.testing.assert_allclose(rep["approach"], -np.asarray(rep["normal"]), atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(rep["approach"]), 1.0, atol=1e-3)
    tr = rep["trajectories"]
    assert [t["rank"] for t in tr] == list(range(1, 7))
    costs = [t["total_cost"] for t in tr]
    assert costs == sorted(costs)
    assert set(tr[0]["costs"]) >= {"goal", "collide", "normal"}
    wp = np.asarray(tr[0]["waypoints"])
    assert wp.shape == (16, 3) and np.all(np.isfinite(wp))
    np.testing.assert_allclose(wp[0], rep["contact"], atol=1e-4)  # trajectories start at the contact
    assert 0.5 < rep["contact"][2] < 1.5  # on the box or the wall (metres, camera frame)
    assert rep["inputs"]["resized_to_model_input"] and rep["inputs"]["image_wh"] == [W, H]
    assert rep["checkpoint"]["info"] == {"note": "test"} and rep["checkpoint"]["param_counts"]["fine"] > 0
    assert rep["config"]["reduced_from_defaults"]["num_samples"] == {"default": 40, "used": 6}
    img = cv2.imread(str(out / "overlay.png"))
    assert img.shape == (H, W, 3)  # drawn over the camera's own image
