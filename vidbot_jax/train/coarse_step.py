"""Jitted, data-parallel train step shared by the coarse predictors and the fine model (any task with
``init_params(key)`` and ``loss(params, batch, rng) -> (loss, metrics)``).

``make_train_step`` returns ``step(state, batch) -> (state, metrics)`` compiled once with the state replicated
and the batch sharded along its leading axis over the mesh (``train.sharding``); gradients are averaged by XLA
across devices (the loss is a mean over the global batch), so 1 and N devices compute the same update up to
float summation order. The state argument is donated (updated in place on the device).

Randomness: dropout uses ``fold_in(state.rng, state.step)``, so a run is a pure function of (initial state, data
sequence) and a restored state continues the same stream.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from functools import partial

import jax
import optax

from vidbot_jax import coarse
from vidbot_jax.coarse import ContactConfig, GoalConfig, ReadoutConfig
from vidbot_jax.train import augment, coarse_losses, ema, sharding
from vidbot_jax.train.batches import CoarseBatch
from vidbot_jax.train.coarse_losses import CoarseLossConfig
from vidbot_jax.train.optim import OptimConfig, make_optimizer
from vidbot_jax.train.state import TrainState

Array = jax.Array

MODEL_KINDS = ("goal", "contact")


@dataclasses.dataclass(frozen=True)
class CoarseTask:
    """Which predictor to train, with its configs (hashable: a static argument).

    ``mirror_probability``: share of the training samples mirrored left-right (``train.augment``; not in the
    evaluation loss, ``rng=None``).
    """

    kind: str
    goal: GoalConfig = GoalConfig()
    contact: ContactConfig = ContactConfig()
    loss_cfg: CoarseLossConfig = CoarseLossConfig()
    readout: ReadoutConfig = ReadoutConfig()
    mirror_probability: float = 0.5

    def __post_init__(self) -> None:
        if self.kind not in MODEL_KINDS:
            raise ValueError(f"kind must be one of {MODEL_KINDS}; got {self.kind!r}")
        augment.check_probability(self.mirror_probability)

    @property
    def model_config(self) -> GoalConfig | ContactConfig:
        return self.goal if self.kind == "goal" else self.contact

    def init_params(self, key: Array) -> dict:
        return coarse.init_goal(self.goal, key) if self.kind == "goal" else coarse.init_contact(self.contact, key)

    def loss(self, params: dict, batch: CoarseBatch, rng: Array | None) -> tuple[Array, dict]:
        if rng is not None and self.mirror_probability > 0:
            batch = augment.mirror_coarse_batch(batch, rng, self.mirror_probability)
        if self.kind == "goal":
            return coarse_losses.goal_loss(params, batch, rng, self.goal, self.loss_cfg, self.readout)
        return coarse_losses.contact_loss(params, batch, rng, self.contact, self.loss_cfg)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Loop settings. ``seed`` makes the root key (split into init and training streams) and the data order."""

    batch_size: int = 64
    steps: int = 100_000
    seed: int = 0
    ema_decay: float = 0.999
    optim: OptimConfig = OptimConfig()
    log_every: int = 50
    checkpoint_every: int = 1000


Optim = OptimConfig | optax.GradientTransformation


def as_transformation(optim: Optim) -> optax.GradientTransformation:
    """An ``OptimConfig`` (preferred: hashable by value, so cached jitted steps are shared between equal configs)
    or a ready optax transformation (hashed by identity)."""
    return make_optimizer(optim) if isinstance(optim, OptimConfig) else optim


def init_state(task, optim: Optim, key: Array) -> TrainState:
    """Fresh TrainState from a root key: ``key_init`` for the parameters, ``key_train`` for the step stream.

    ``task``: anything with ``init_params(key)`` and ``loss(params, batch, rng) -> (loss, metrics)`` (the coarse
    ``CoarseTask``, the fine ``FineTask``).
    """
    key_init, key_train = jax.random.split(key)
    return TrainState.create(task.init_params(key_init), as_transformation(optim), key_train)


def train_step(state: TrainState, batch, *, task, optim: Optim, ema_decay: float) -> tuple[TrainState, dict]:
    """One optimiser step (pure). Metrics: the loss terms (unweighted) and the gradient's global norm."""
    tx = as_transformation(optim)
    rng = jax.random.fold_in(state.rng, state.step)
    (_, metrics), grads = jax.value_and_grad(task.loss, has_aux=True)(state.params, batch, rng)
    updates, opt_state = tx.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    ema_params = ema.ema_update(state.ema_params, params, ema.ema_decay_at(state.step, ema_decay))
    metrics = dict(metrics, grad_norm=optax.global_norm(grads))
    new = state.replace(step=state.step + 1, params=params, opt_state=opt_state, ema_params=ema_params,
                        data_position=state.data_position + 1)
    return new, metrics


# The jitted functions are cached by their (hashable) static configuration, so equal configs compile once per
# process (tests, repeated runs in a notebook) instead of once per call.


@functools.cache
def make_train_step(task, optim: Optim, ema_decay: float,
                    mesh: jax.sharding.Mesh) -> Callable[[TrainState, CoarseBatch], tuple[TrainState, dict]]:
    """The jitted step for ``mesh`` (state replicated, batch sharded, state donated: do not reuse the state
    passed in)."""
    rep = sharding.replicated(mesh)
    fn = partial(train_step, task=task, optim=optim, ema_decay=ema_decay)
    return jax.jit(fn, in_shardings=(rep, sharding.batch_sharding(mesh)), out_shardings=(rep, rep),
                   donate_argnums=(0,))


@functools.cache
def make_init_state(task, optim: Optim, mesh: jax.sharding.Mesh) -> Callable[[Array], TrainState]:
    """Jitted ``key -> TrainState`` with the state replicated on ``mesh``."""
    return jax.jit(partial(init_state, task, optim), out_shardings=sharding.replicated(mesh))


def setup(task: CoarseTask, cfg: TrainConfig, mesh: jax.sharding.Mesh | None = None):
    """-> (mesh, state on the mesh, jitted step). The root key is ``PRNGKey(cfg.seed)``."""
    mesh = sharding.data_mesh() if mesh is None else mesh
    sharding.check_batch_size(cfg.batch_size, mesh)
    state = make_init_state(task, cfg.optim, mesh)(jax.random.PRNGKey(cfg.seed))
    return mesh, state, make_train_step(task, cfg.optim, cfg.ema_decay, mesh)


def abstract_state(task, optim: Optim, mesh: jax.sharding.Mesh):
    """The restore target of this task's TrainState (shapes, dtypes, replicated shardings)."""
    from vidbot_jax.train.checkpoint import abstract_like

    shapes = jax.eval_shape(partial(init_state, task, optim), jax.random.PRNGKey(0))
    return abstract_like(shapes, sharding.replicated(mesh))


def metrics_to_host(metrics: dict) -> dict[str, float]:
    return {k: float(v) for k, v in jax.device_get(metrics).items()}

