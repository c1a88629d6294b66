"""Random-weight parameters for tests, without running a model's ``init``.

A model's init, op by op or jitted, takes half a minute to a minute per model on a 2-core CPU (it traces and
compiles the whole forward pass). Tests that only need *some* weights take the init's shapes from
``jax.eval_shape`` and draw the values in numpy: scales 1, biases 0, other weights N(0, 1 / fan_in).
"""

import jax
import numpy as np


def _leaf_name(path) -> str:
    last = path[-1] if path else None
    return str(getattr(last, "key", getattr(last, "name", "")))


def numpy_params(init_fn, *args, seed: int = 0, **kwargs):
    """The pytree ``init_fn(*args, **kwargs)`` would return, with numpy-drawn float32 values."""
    shapes = jax.eval_shape(init_fn, *args, **kwargs)
    rng = np.random.default_rng(seed)

    def draw(path, s):
        name = _leaf_name(path)
        if name.endswith("scale"):
            return np.ones(s.shape, np.float32)
        if name.endswith("bias"):
            return np.zeros(s.shape, np.float32)
        fan_in = int(np.prod(s.shape[:-1])) if len(s.shape) > 1 else 1
        return (rng.normal(size=s.shape) / np.sqrt(max(fan_in, 1))).astype(np.float32)

    return jax.tree_util.tree_map_with_path(draw, shapes)


def perturbed(params, seed: int):
    """``params`` plus N(0, 1) noise on every leaf: away from the initial values (a GroupNorm's scale 1 and bias
    0), so that every parameter's term in a derivative matters."""
    leaves, tree = jax.tree.flatten(params)
    rng = np.random.default_rng(seed)
    return jax.tree.unflatten(tree, [a + rng.normal(size=a.shape).astype(a.dtype) for a in leaves])


def tiny_release_config():
    """A three-model ``AffordanceConfig`` small enough to init, save and load a release in seconds on a CPU."""
    from vidbot_jax import affordance, coarse, fine

    fine_cfg = fine.FineConfig(horizon=8, tsdf_resolution=8, feature_dim=4, tsdf_unet_features=(4, 8), unet_base=8,
                               unet_mults=(1, 2), object_crop=16, vit_dim=16, vit_depth=1, vit_heads=2, cond_dim=16,
                               time_dim=8, pe_frequencies=2, cond_heads=2)
    return affordance.AffordanceConfig(goal=coarse.tiny_goal_config(32, 56), contact=coarse.tiny_contact_config(16),
                                       fine=fine_cfg)
