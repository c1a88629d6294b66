"""Shared test configuration: CPU, float32, deterministic."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "egl")
# Most tests here are compile-bound on CPU (tiny shapes, a program compiled for a few calls): XLA's cheaper
# backend passes cut the suite from about 1,510 s to 1,250 s on a 2-core machine in one process (two xdist
# workers, as the README runs it: 936 s); the few training-loop tests run about a quarter slower. The flags
# change how hard LLVM optimises, not what the program computes.
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true")

import atexit  # noqa: E402
import gc  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402

# One persistent compilation cache for the session, fresh each run: many modules compile the same programs (the
# tiny release's predict, the executor templates), and the per-module cache clearing below would otherwise make
# each module compile them again; the xdist workers and the CLI tests' subprocesses inherit it through the
# environment (the controller imports this file first). A cached program is the compiled program, so results
# are unchanged.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _xla_cache = tempfile.mkdtemp(prefix="vidbot-jax-tests-xla-")
    atexit.register(shutil.rmtree, _xla_cache, True)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _xla_cache
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")

import pytest  # noqa: E402


@pytest.fixture(scope="module", autouse=True)
def _release_compiled_programs():
    """Drops every compiled XLA program after each test module.

    XLA's CPU client maps about 15 memory regions per compiled program, and JAX keeps each program (every eager op
    shape included) for the life of the process. One process running the whole suite passed the kernel's
    ``vm.max_map_count`` (65,530) after about 360 tests; the next compile then failed, and the C++ exception
    crashed while unwinding (a deadlock under pycolmap's glog signal handler). Tests of one module still share
    what they compile.
    """
    yield
    import jax

    jax.clear_caches()
    gc.collect()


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
