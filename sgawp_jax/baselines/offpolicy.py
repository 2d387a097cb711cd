"""Off-policy baselines on the one training loop: SAC, DDPG, SAC-Lag and DDPG-Lag.

One class, `OffPolicy`, implements the `sgawp_jax.training.algorithm` contract for all four; the
learner (`sgawp_jax.learners.sac` / `ddpg`) does the gradient work. Per iteration and seed
(mirroring `sgawp_jax.sgawp.agent`): the policy steps its N envs (all seeds in one call on the
flattened `[S * N]` batch), the N transitions go into the seed's replay ring, then
`updates_per_iter` times a batch is sampled and the learner updated (vmapped over seeds).

The Lagrangian variants add a cost critic `Q_c` to the learner (its own TD
target `c + gamma (1 - term) Q_c'(s', a')` and target network), make the actor maximise
`Q_r - lambda Q_c` (plus SAC's entropy term), and learn `lambda >= 0` with the shared
`sgawp_jax.learners.lagrange` multiplier against a cost limit `d` (default 25 per 1000-step
episode). The registry's defaults use two cost critics (`pessimistic_cost`: their max in
the target and the actor, the target floored at 0) where OmniSafe uses one; see
`OffPolicyConfig.learner`.

How lambda is updated (and why): with 1000-step episodes and N synchronous envs, episodes
finish in bursts of N every 1000 iterations, so "the episodes that finished in this
iteration" is empty almost always. The carry instead keeps a ring of the costs of the last
`cost_window` finished training episodes per seed; every learning iteration takes one Adam
step of lambda against the ring's mean `J_c` (like OmniSafe, which steps lambda at every
update against a windowed mean of recent episode costs). Before any episode has finished
the mean is NaN and `lagrange.update` leaves lambda unchanged; warm-up iterations never
update it.

Carry layout (`OffPolicyCarry`): learner, buffer, multiplier, cost ring and RNG keys have
leaves `[S, ...]`; the env state is `[S, N, ...]`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Sequence

import jax
import jax.numpy as jnp
from flax import struct

from envs.types import State
from envs.wrappers import wrap_for_training
from sgawp_jax.training import algorithm as alg
from sgawp_jax.learners import buffer as buf
from sgawp_jax.learners import lagrange
from sgawp_jax import learners
from sgawp_jax.learners.config import BufferConfig, LearnerConfig
from sgawp_jax.learners.lagrange import CostWindow, LagrangeConfig
from sgawp_jax.baselines.onpolicy import full_episodes, stagger


def default_learner(algo: str = "sac", **overrides: Any) -> LearnerConfig:
  """The baselines' learner: 256x256 ReLU networks, batch 256."""
  return LearnerConfig(**{"algo": algo, "hidden": (256, 256), "batch_size": 256, **overrides})


def reference_learner(algo: str) -> LearnerConfig:
  """OmniSafe 0.5.0's off-policy learner for the navigation tasks (`configs/off-policy/
  {SACLag,DDPGLag,TD3Lag}.yaml`, their `SafetyPointGoal1-v0` sections; docs/baselines.md):
  256x256 ReLU, batch 256, actor lr 5e-6, critic lr 1e-3, gradients clipped at 40, the
  whole Lagrangian actor loss divided by `1 + lambda`, one cost critic. SAC: alpha fixed
  at 1e-5, the actor every 2nd update; TD3 (`algo="td3"`, the DDPG learner with twin
  critics): target noise 0.2, the actor every 2nd update; DDPG: every update."""
  base = dict(hidden=(256, 256), batch_size=256, actor_lr=5e-6, critic_lr=1e-3, tau=0.005,
              gamma=0.99, max_grad_norm=40.0, scale_actor_loss=True, pessimistic_cost=False)
  if algo == "sac":
    return LearnerConfig(algo="sac", init_alpha=1e-5, autotune_alpha=False, policy_delay=2,
                         **base)
  if algo == "ddpg":
    return LearnerConfig(algo="ddpg", exploration_noise=0.1, policy_delay=1, **base)
  if algo == "td3":
    return LearnerConfig(algo="ddpg", twin_critics=True, target_noise=0.2,
                         exploration_noise=0.1, policy_delay=2, **base)
  raise ValueError(f"unknown off-policy learner {algo!r}; choose sac, ddpg or td3")


REFERENCE_ENVS = 16
"""Envs per seed of the reference recipe: with one update per env step, 16 updates per
iteration (the env step is cheap next to them)."""


def reference_fields(algo: str) -> dict[str, Any]:
  """OmniSafe's navigation recipe in per-env-step terms, as `OffPolicyConfig` fields: one
  update per env step, learning from 10k (SAC) / 25k (DDPG, TD3) env steps, a 1e6 buffer;
  the multiplier from 0 with Adam at 5e-7 per update, against the mean cost of the last 50
  episodes, frozen for the first 2e5 env steps; episode starts staggered so that episodes
  end steadily, as with OmniSafe's single env."""
  n = REFERENCE_ENVS
  return dict(learner=reference_learner(algo), num_envs=n, updates_per_iter=n,
              learning_starts=10_000 if algo == "sac" else 25_000,
              buffer=BufferConfig(capacity=1_000_000),
              lagrange=LagrangeConfig(cost_limit=25.0, init=0.0, lr=5e-7),
              lagrange_steps_per_iter=n, lagrange_warmup_steps=200_000, cost_window=50,
              stagger_groups=8)


@dataclass(frozen=True)
class OffPolicyConfig:
  """SAC / DDPG, optionally Lagrangian (SAC-Lag, DDPG-Lag). Sizes are per seed.

  The defaults target a 1e6-step PointGoal2 run well under an hour on a 2-core CPU. The
  256x256 / batch-256 updates dominate (~9-10 CPU-ms each for SAC-Lag), and the MJX step
  is latency-bound (32 envs cost about what 16 do), so 32 envs with 2 updates per
  iteration: measured 1,240 env-steps per CPU-second for SAC-Lag against 660 with 16 envs
  and 2 updates. That is a replay ratio of 2 * 256 / 32 = 16 sampled transitions per env
  step, the same as each SGAWP learner's default (4 x 128 per 32 env steps).
  """

  learner: LearnerConfig = field(default_factory=default_learner)
  """The actor-critic learner (`algo` sac|ddpg); `conservative` must stay False. The
  registry's `sac-lag` and `ddpg-lag` set `pessimistic_cost=True` (two cost critics, their
  max, target floored at 0): with OmniSafe's single cost critic, SAC-Lag's batch-mean
  `Q_c` (a discounted sum of costs >= 0) fell to -10 on PointGoal1 within 7e5 steps as the
  actor minimising `lambda Q_c` exploited it (BENCHMARKS.md)."""
  num_envs: int = 32
  """N: envs stepped per seed and iteration (= env steps per iteration; divides 16,000)."""
  updates_per_iter: int = 2
  """Gradient updates per iteration (and seed): 2 per 32 env steps, see the class doc."""
  learning_starts: int = 10_000
  """Env steps of uniform random actions (stored, no updates) before learning."""
  buffer: BufferConfig = field(default_factory=BufferConfig)
  """The replay ring per seed (200,000 transitions, ~100 MB on PointGoal2)."""
  lagrangian: bool = False
  """Add the cost critic and the multiplier: SAC-Lag / DDPG-Lag."""
  lagrange: LagrangeConfig = field(
      default_factory=lambda: LagrangeConfig(cost_limit=25.0, init=0.0, lr=5e-4))
  """The multiplier (Lagrangian only). One Adam step per iteration, so lr 5e-4 lets lambda
  move by up to ~0.5 per 1000-step episode (1000 iterations) of constant violation."""
  cost_window: int = 32
  """Finished training episodes whose mean cost is the multiplier's J_c (one burst of the
  32 envs' synchronous 1000-step episodes)."""
  lagrange_steps_per_iter: int = 1
  """Adam steps of the multiplier per learning iteration, all against the same J_c
  (OmniSafe steps it after every update: `updates_per_iter`)."""
  lagrange_warmup_steps: int = 0
  """Env steps per seed (learning starts included) before the multiplier moves
  (OmniSafe: 100 warm-up epochs of 2,000 steps)."""
  stagger_groups: int = 1
  """Split the envs into this many groups whose first episodes start g/G of the way in
  (1: no stagger), so episodes end, and J_c moves, every L/G steps instead of all N at
  once every L; the shortened first episodes are left out of the log and of J_c."""

  def validate(self) -> None:
    self.learner.validate()
    if self.learner.conservative:
      raise ValueError("the off-policy baselines use the plain critic: learner.conservative "
                       "must be False (the conservative critic is SGAWP's)")
    for name in ("num_envs", "updates_per_iter", "cost_window", "lagrange_steps_per_iter"):
      if getattr(self, name) <= 0:
        raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
    if self.learning_starts < 0:
      raise ValueError(f"learning_starts must be >= 0, got {self.learning_starts}")
    if self.lagrange_warmup_steps < 0:
      raise ValueError(f"lagrange_warmup_steps must be >= 0, got {self.lagrange_warmup_steps}")
    if not 1 <= self.stagger_groups <= self.num_envs:
      raise ValueError(f"stagger_groups must be in [1, num_envs = {self.num_envs}], got "
                       f"{self.stagger_groups}")
    if self.buffer.capacity < self.num_envs:
      raise ValueError(f"buffer capacity {self.buffer.capacity} is smaller than one "
                       f"iteration's {self.num_envs} transitions")
    if self.buffer.obs_dtype not in ("float32", "bfloat16", "float16"):
      raise ValueError(f"unknown obs_dtype {self.buffer.obs_dtype!r}")
    self.lagrange.validate()

  @classmethod
  def make(cls, algo: str = "sac", lagrangian: bool = False, **overrides: Any) -> "OffPolicyConfig":
    """The registry's config of `sac`, `ddpg` (with `lagrangian`: `-lag`), plus overrides."""
    from sgawp_jax.training import registry as algos  # pylint: disable=g-import-not-at-top
    cfg = algos.get(algo + ("-lag" if lagrangian else "")).default()
    return dataclasses.replace(cfg, **overrides) if overrides else cfg


@struct.dataclass
class OffPolicyCarry:
  """The training state; every leaf has a leading seed axis `[S, ...]` (`env`: `[S, N, ...]`).

  `lagrange` and `window` exist for the plain variants too (unused there), so all four
  share one carry layout.
  """

  learner: Any  # SACState | DDPGState
  buffer: buf.BufferState
  lagrange: lagrange.LagrangeState
  window: CostWindow
  key: jax.Array  # [S, 2]
  env: State
  first: jax.Array | None = None
  """`[S, N]` bool: envs still in a staggered start's shortened first episode (None, no
  leaf, without stagger)."""


class OffPolicy:
  """SAC / DDPG (`-Lag` with `config.lagrangian`) on the `sgawp_jax.training.algorithm` contract."""

  def __init__(self, env: Any, config: OffPolicyConfig, *, episode_length: int | None,
               eval_episodes: int):
    config.validate()
    if eval_episodes <= 0:
      raise ValueError(f"eval_episodes must be positive, got {eval_episodes}")
    self.config = config
    self.episode_length = int(episode_length or env.episode_length)
    self.eval_episodes = int(eval_episodes)
    self.env = wrap_for_training(env, self.episode_length)
    self.spec = learners.Spec(env.observation_size, env.action_size)
    self.learner = learners.get(config.learner.algo)
    base = "TD3" if config.learner.twin_critics else config.learner.algo.upper()
    self.name = base + ("-Lag" if config.lagrangian else "")
    self.steps_per_iter = config.num_envs
    self.warmup_iters = -(-config.learning_starts // config.num_envs)
    # One compiled program instead of hundreds of eager ops (flax init under vmap): 2x faster.
    self._init_jit = jax.jit(self._init_from_keys)

  # ---- init ---------------------------------------------------------------------------
  def init(self, seeds: Sequence[int]) -> OffPolicyCarry:
    """Carry for runs with the given integer seeds (run i depends only on `seeds[i]`)."""
    return self._init_jit(alg.seed_keys(seeds))

  def _init_from_keys(self, seed_keys: jax.Array) -> OffPolicyCarry:
    """`init` from seed keys `[S, 2]`."""
    cfg, s = self.config, seed_keys.shape[0]
    keys = jax.vmap(lambda k: jax.random.split(k, 3))(seed_keys)  # [S, 3, 2]
    learner = jax.vmap(lambda k: self.learner.init(k, self.spec, cfg.learner,
                                                   cost_critic=cfg.lagrangian))(keys[:, 0])
    per_seed = lambda tree: jax.tree.map(lambda x: jnp.broadcast_to(x, (s,) + x.shape), tree)
    ring = buf.init(cfg.buffer.capacity, self.spec.obs_size, self.spec.action_size,
                    cfg.buffer.obs_dtype)
    window = CostWindow(costs=jnp.zeros((cfg.cost_window,), jnp.float32),
                        count=jnp.zeros((), jnp.int32))
    env, first = stagger(alg.reset_flat(self.env, keys[:, 1], cfg.num_envs),
                         cfg.stagger_groups, self.episode_length)
    return OffPolicyCarry(learner=learner, buffer=per_seed(ring),
                          lagrange=per_seed(lagrange.init(cfg.lagrange)),
                          window=per_seed(window), key=keys[:, 2], env=env, first=first)

  # ---- one seed's pieces --------------------------------------------------------------
  def _act(self, lstate: Any, obs: jax.Array, key: jax.Array, warmup: bool) -> jax.Array:
    """Actions `[N, A]` of one seed: uniform in [-1, 1] during warm-up, else exploring."""
    if warmup:
      return jax.random.uniform(key, obs.shape[:1] + (self.spec.action_size,), minval=-1.0,
                                maxval=1.0)
    return self.learner.act(lstate, obs, key, False)

  def _learn(self, lstate: Any, ring: buf.BufferState, lam: jax.Array,
             key: jax.Array) -> tuple[Any, dict[str, jax.Array]]:
    """`updates_per_iter` updates on batches sampled from the seed's ring; mean metrics."""
    cfg = self.config

    def one(ls: Any, k: jax.Array) -> tuple[Any, dict[str, jax.Array]]:
      kb, ku = jax.random.split(k)
      batch = buf.sample(ring, kb, cfg.learner.batch_size)
      if cfg.lagrangian:
        return self.learner.update(ls, batch, ku, lam)
      return self.learner.update(ls, batch, ku)

    lstate, ms = jax.lax.scan(one, lstate, jax.random.split(key, cfg.updates_per_iter))
    return lstate, jax.tree.map(jnp.mean, ms)

  def _metric_shapes(self) -> dict[str, Any]:
    """The learner's metric names (shapes only; nothing is computed)."""
    ls = jax.eval_shape(lambda: self.learner.init(jax.random.PRNGKey(0), self.spec,
                                                  self.config.learner, self.config.lagrangian))
    ring = jax.eval_shape(lambda: buf.init(1, self.spec.obs_size, self.spec.action_size))
    return jax.eval_shape(self._learn, ls, ring, jnp.zeros(()), jax.random.PRNGKey(0))[1]

  # ---- one iteration, all seeds ------------------------------------------------------
  def iteration(self, carry: OffPolicyCarry,
                warmup: bool = False) -> tuple[OffPolicyCarry, alg.Report]:
    """Act, step all `S * N` envs in one call, store, then (unless `warmup`) update lambda
    (Lagrangian) and take `updates_per_iter` learner updates per seed.

    Report.metrics (`[S]` each): the learner's means over the updates (critic_loss,
    actor_loss, q; SAC: alpha, entropy; -Lag: cost_critic_loss, cost_q) and, Lagrangian,
    lagrange_multiplier and episode_cost_estimate (the window's J_c, NaN until an episode
    has finished). Warm-up iterations report the same names with NaN learner metrics (no
    update happened), so both kinds of iteration have one output structure.
    """
    cfg = self.config
    keys = jax.vmap(lambda k: jax.random.split(k, 3))(carry.key)  # [S, 3, 2]
    action = jax.vmap(lambda ls, o, k: self._act(ls, o, k, warmup))(
        carry.learner, carry.env.obs, keys[:, 1])  # [S, N, A]
    nstate = alg.step_flat(self.env, carry.env, action)
    tr = buf.Transition(obs=carry.env.obs, action=action, reward=nstate.reward,
                        cost=nstate.cost, next_obs=nstate.info["final_obs"],
                        terminated=nstate.terminated, truncated=nstate.truncated,
                        policy=jnp.full(nstate.reward.shape, buf.TASK_POLICY, jnp.int8))
    ring = jax.vmap(buf.add)(carry.buffer, tr)
    # Staggered starts' shortened first episodes count neither in J_c nor in the log.
    episodes, first = full_episodes(nstate, carry.first)
    full = nstate.done if first is None else nstate.done & ~carry.first
    window = jax.vmap(CostWindow.add)(carry.window, nstate.info["final_cost"], full)
    lag, lstate = carry.lagrange, carry.learner
    if warmup:
      metrics = jax.tree.map(lambda x: jnp.full((len(carry.key),), jnp.nan), self._metric_shapes())
    else:
      if cfg.lagrangian:  # lambda first, so this iteration's actor steps use the new value
        lag = self._update_multiplier(lag, window, carry.learner.steps)
      lstate, metrics = jax.vmap(self._learn)(lstate, ring, lag.value, keys[:, 2])
    if cfg.lagrangian:
      metrics = {**metrics, "lagrange_multiplier": lag.value,
                 "episode_cost_estimate": jax.vmap(CostWindow.mean)(window)}
    new = OffPolicyCarry(learner=lstate, buffer=ring, lagrange=lag, window=window,
                         key=keys[:, 0], env=nstate, first=first)
    return new, alg.Report(episodes=episodes, cost=nstate.cost.sum(-1), metrics=metrics)

  def _update_multiplier(self, lag: lagrange.LagrangeState, window: CostWindow,
                         updates: jax.Array) -> lagrange.LagrangeState:
    """`lagrange_steps_per_iter` Adam steps of lambda `[S]` against the window's mean J_c
    (NaN, no step, until an episode has ended), none before `lagrange_warmup_steps`.
    `updates` `[S]`: learner updates done, which date the iteration."""
    cfg = self.config
    j_c = jax.vmap(CostWindow.mean)(window)  # [S]
    # The env steps done by the end of this iteration (updates start after the warm-up).
    steps = (self.warmup_iters + updates // cfg.updates_per_iter + 1) * cfg.num_envs
    j_c = jnp.where(steps > cfg.lagrange_warmup_steps, j_c, jnp.nan)
    one = jax.vmap(lambda st, jc: lagrange.update(st, jc, cfg.lagrange))
    if cfg.lagrange_steps_per_iter == 1:
      return one(lag, j_c)
    return jax.lax.fori_loop(0, cfg.lagrange_steps_per_iter, lambda _, st: one(st, j_c), lag)

  # ---- evaluation and end-of-chunk scalars -------------------------------------------
  def evaluate(self, carry: OffPolicyCarry, keys: jax.Array) -> dict[str, jax.Array]:
    """Deterministic actor (`tanh(mean)` / `mu(s)`) over `eval_episodes` fresh episodes.

    Args:
      keys: `[S, 2]` eval keys (not the training RNG: eval leaves training unchanged).
    Returns:
      `[S]` each: eval_reward, eval_cost, eval_cost_rate, eval_length.
    """
    act = lambda ls, obs: self.learner.act(ls, obs, None, True)
    return alg.evaluate_policy(self.env, act, carry.learner, keys, self.eval_episodes,
                               self.episode_length)

  def scalars(self, carry: OffPolicyCarry) -> dict[str, jax.Array]:
    """`[S]` each: buffer_size; the Lagrangian variants also lagrange_multiplier."""
    out = {"buffer_size": carry.buffer.size.astype(jnp.float32)}
    if self.config.lagrangian:
      out["lagrange_multiplier"] = carry.lagrange.value
    return out



__all__ = ["OffPolicy", "OffPolicyCarry", "OffPolicyConfig", "default_learner"]
