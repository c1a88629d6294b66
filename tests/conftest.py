"""Shared test configuration: CPU, float32, deterministic."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """A 3-clip dataset built by the real builder from the analytic source (64x80 images, 8 frames)."""
    from vidbot_jax.data import build

    out = tmp_path_factory.mktemp("tiny_dataset")
    cfg = build.BuildConfig(num_clips=3, source="analytic",
                            source_options={"num_frames": 8, "height": 64, "width": 80, "hand_radius": 0.08},
                            shard_size=3, pycolmap_fraction=0.0, refine_iterations=10)
    rep = build.build_dataset(str(out), cfg, workers=1, progress=False)
    assert rep["kept"] >= 2
    return out
