"""The fine model trains: it overfits a handful of trajectories, and guided sampling returns them."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vidbot_jax import diffusion, fine, guidance, tsdf
from vidbot_jax.train import fine_step, sharding
from vidbot_jax.train.coarse_step import make_init_state, make_train_step
from vidbot_jax.train.optim import OptimConfig, make_optimizer

CFG = fine.FineConfig(horizon=16, tsdf_resolution=8, feature_dim=8, tsdf_unet_features=(8, 16), unet_base=16,
                      unet_mults=(1, 2, 4), object_crop=16, vit_dim=16, vit_depth=1, vit_heads=2, cond_dim=64,
                      time_dim=16, pe_frequencies=4, cond_heads=2)
STEPS = 20
B = 4


def make_batch(seed=0):
    rng = np.random.default_rng(seed)
    contact = rng.uniform(-0.2, 0.2, (B, 3)).astype(np.float32) + np.array([0, 0, 1.0], np.float32)
    goal = contact + rng.normal(size=(B, 3)).astype(np.float32) * 0.2
    s = np.linspace(0, 1, CFG.horizon)[None, :, None]
    traj = contact[:, None] + s * (goal - contact)[:, None] + np.sin(np.pi * s) * rng.normal(size=(B, 1, 3)) * 0.05
    r = CFG.tsdf_resolution
    return fine_step.FineBatch(
        traj=jnp.asarray(traj, jnp.float32), tsdf_values=jnp.asarray(rng.uniform(-1, 1, (B, r, r, r)), jnp.float32),
        tsdf_origin=jnp.full((B, 3), -1.0), tsdf_voxel_size=jnp.full((B,), 3.0 / r),
        object_crop=jnp.asarray(rng.uniform(size=(B, 16, 16, 3)), jnp.float32),
        text_emb=jnp.asarray(rng.normal(size=(B, 384)), jnp.float32), goal=jnp.asarray(goal),
        contact=jnp.asarray(contact))


@pytest.fixture(scope="module")
def trained():
    task = fine_step.FineTask(model=CFG, num_steps=STEPS, cond_dropout=0.0, goal_noise_m=0.0, goal_dropout=0.0)
    tx = make_optimizer(OptimConfig(learning_rate=2e-3, warmup_steps=50, total_steps=700, weight_decay=0.0))
    mesh = sharding.data_mesh()
    # Born on the mesh, as the step returns it: a host-placed state would compile the step a second time.
    state = make_init_state(task, tx, mesh)(jax.random.PRNGKey(0))
    step = make_train_step(task, tx, 0.99, mesh)
    batch = make_batch()
    first = None
    for _ in range(700):
        state, m = step(state, batch)
        first = float(m["loss"]) if first is None else first
    return task, state, batch, first, float(m["loss"])


def test_loss_falls(trained):
    _, _, _, first, last = trained
    assert last < first / 100


def test_sampled_trajectories_within_1cm_of_training_trajectories(trained):
    task, state, batch, _, _ = trained
    model = fine.FineModel(CFG)
    ctx = model.apply(state.params, batch.tsdf_values, batch.tsdf_origin, batch.tsdf_voxel_size, batch.object_crop,
                      batch.text_emb, batch.goal, batch.contact, method=fine.FineModel.encode)
    schedule = diffusion.cosine_schedule(STEPS)
    scfg = diffusion.SamplerConfig(num_samples=4, horizon=CFG.horizon, guide=False, cfg_weight=0.0)
    empty = tsdf.empty_volume(-1.0, 2.0, 8)

    @jax.jit
    def sample_obs(params, ctx, i, key):
        nz = diffusion.TrajectoryNormalizer.from_contact_goal(batch.contact[i], batch.goal[i])
        den = fine.make_denoise_fn(model, params, ctx, nz, index=i)
        scene = guidance.make_scene(batch.goal[i][None], batch.contact[i][None], jnp.array([0.0, 0, 1]),
                                    batch.contact[i][None], empty)
        return diffusion.sample(den, schedule, nz, scene, guidance.GuidanceWeights(), key, scfg).trajectories

    for i in range(B):
        traj = sample_obs(state.params, ctx, i, jax.random.key(i))
        err = jnp.linalg.norm(traj - batch.traj[i], axis=-1)
        assert float(err.max()) < 0.01, (i, float(err.max()))


def test_eval_loss_is_deterministic(trained):
    task, state, batch, _, _ = trained
    eval_loss = jax.jit(lambda p: task.loss(p, batch, None)[0])  # jitted: op-by-op dispatch is slower here
    a = eval_loss(state.params)
    b = eval_loss(state.params)
    assert float(a) == float(b)
