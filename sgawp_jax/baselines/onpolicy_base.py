"""The on-policy algorithm skeleton (the `sgawp_jax.training.algorithm` contract) shared by PPO and
TRPO: one iteration is one rollout of the `[S, N]` envs, then per seed (vmapped) GAE, the
multiplier step (Lagrangian versions), the subclass's policy update, the value fits and
the normaliser merge.

Order within an iteration (as OmniSafe's `PPOLag._update`): lambda is updated first from
the rollout's finished episodes, then the policy uses the new lambda. Every network and
the normaliser see the same normaliser statistics (those the rollout acted with), so the
first PPO ratio is exactly 1; the rollout's observations are merged in at the end.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import optax
from flax import struct

from envs.types import State
from envs.wrappers import CostLimitTermination, wrap_for_training
from sgawp_jax.training import algorithm as alg
from sgawp_jax.learners import lagrange, pid
from sgawp_jax.learners.pid import PIDConfig
from sgawp_jax.baselines import onpolicy as op
from sgawp_jax.learners.lagrange import LagrangeConfig


@dataclass(frozen=True)
class OnPolicyConfig:
  """Settings shared by PPO and TRPO (per seed). OmniSafe's Safety-Gym defaults except
  where a docstring says why not."""

  lagrangian: bool = False
  """Constrained version (PPO-Lag / TRPO-Lag): cost value, cost GAE and a multiplier."""
  lagrange: LagrangeConfig = field(default_factory=LagrangeConfig)
  """The multiplier (cost limit 25 per episode, init 0.001, Adam lr 0.035)."""
  multiplier: str = "lagrange"
  """How lambda is learned (with `lagrangian`): `lagrange`, gradient steps of Adam;
  `pid`, the PID Lagrangian (`pid` gains; the limit and the start from `lagrange`)."""
  pid: PIDConfig = field(default_factory=PIDConfig)
  """Gains of the PID multiplier (with `multiplier="pid"`)."""
  early_termination: bool = False
  """End a training episode, with reward 0 on that step, once its cost exceeds
  `lagrange.cost_limit` (PPO-ET / TRPO-ET; the evaluation episodes run in full)."""
  num_envs: int = 128
  """Envs per seed. OmniSafe steps 1 env; MJX on CPU needs a wide batch to be fast."""
  unroll_length: int = 125
  """Steps per env per iteration: 128 x 125 = 16,000 steps per update (OmniSafe: 20,000)."""
  stagger_groups: int = 8
  """Split the envs into this many groups whose first episodes start g/G of the way in
  (1: no stagger). With G = L / T (1000 / 125) one group's episodes (N / G = 16) end in
  every rollout, so lambda is updated every iteration instead of every 8th; the shortened
  first episodes are left out of the logged returns and of lambda's input. Not one group
  per env: the auto-reset pays a full-batch reset whenever any env ends."""
  hidden: tuple[int, ...] = (64, 64)
  """Hidden widths of the policy and value MLPs (tanh)."""
  init_log_std: float = 0.0
  """Initial log-std of the Gaussian policy (OmniSafe: 0)."""
  gamma: float = 0.99
  gae_lambda: float = 0.95
  cost_gamma: float = 0.99
  cost_gae_lambda: float = 0.95
  obs_clip: float = 10.0
  """Normalised observations are clipped to [-obs_clip, obs_clip]."""
  value_lr: float = 3e-4
  value_epochs: int = 10
  """Passes over the rollout for the value nets (OmniSafe: 40 with 64-sample minibatches,
  312 per pass: ~12,500 steps per update, which on this CPU costs more than the env)."""
  value_minibatches: int = 16
  """Minibatches per pass (1,000 samples at the defaults)."""
  value_l2: float = 0.001
  """L2 penalty on the value nets' parameters (OmniSafe's critic_norm_coef)."""
  max_grad_norm: float = 40.0
  """Global-norm gradient clip of every Adam step."""

  @property
  def batch_size(self) -> int:
    return self.num_envs * self.unroll_length

  def validate(self) -> None:
    def positive(**kw: float) -> None:
      for k, v in kw.items():
        if not v > 0:
          raise ValueError(f"{k} must be positive, got {v}")
    positive(num_envs=self.num_envs, unroll_length=self.unroll_length,
             value_lr=self.value_lr, value_epochs=self.value_epochs,
             value_minibatches=self.value_minibatches, obs_clip=self.obs_clip,
             max_grad_norm=self.max_grad_norm)
    if not self.hidden or any(h <= 0 for h in self.hidden):
      raise ValueError(f"hidden sizes must be positive, got {self.hidden}")
    for k in ("gamma", "gae_lambda", "cost_gamma", "cost_gae_lambda"):
      if not 0.0 <= getattr(self, k) <= 1.0:
        raise ValueError(f"{k} must be in [0, 1], got {getattr(self, k)}")
    if not 1 <= self.stagger_groups <= self.num_envs:
      raise ValueError(f"stagger_groups must be in [1, num_envs = {self.num_envs}], got "
                       f"{self.stagger_groups}")
    if self.value_l2 < 0:
      raise ValueError(f"value_l2 must be >= 0, got {self.value_l2}")
    if self.batch_size % self.value_minibatches:
      raise ValueError(f"num_envs * unroll_length = {self.batch_size} is not divisible by "
                       f"value_minibatches = {self.value_minibatches}")
    self.lagrange.validate()
    if self.multiplier not in ("lagrange", "pid"):
      raise ValueError(f"multiplier must be 'lagrange' or 'pid', got {self.multiplier!r}")
    self.pid.validate()


@struct.dataclass
class PolicyBatch:
  """What a policy update gets, per seed, leaves `[B, ...]` with B = N * T.

  `obs` is normalised; `logp`, `mean` come from the rollout's policy, `log_std [A]` too;
  `adv` is the (standardised, Lagrangian-combined) advantage the objective weights.
  """

  obs: jax.Array
  action: jax.Array
  logp: jax.Array
  mean: jax.Array
  log_std: jax.Array
  adv: jax.Array
  cost_adv: jax.Array | None = None
  """`[B]` centred cost advantage, for an algorithm that constrains the policy step itself
  (`OnPolicy.constrains_step`: CPO, PCPO); None otherwise."""
  cost_excess: jax.Array | None = None
  """`[]` J_c - d: the mean cost of the rollout's finished episodes over the limit (0
  when none finished), with `cost_adv`."""
  multiplier: jax.Array | None = None
  """`[]` the multiplier, for an algorithm that weighs `cost_adv` in its own policy step
  (`OnPolicy.separate_cost_adv`: CUP); None otherwise."""


@struct.dataclass
class AgentState:
  """One seed's learning state (leaves gain a leading `[S]` in the carry).

  `cost_value`/`cost_value_opt` are None unless the config is Lagrangian; `lagrange`
  stays at its init value then.
  """

  policy: Any
  policy_opt: Any
  value: Any
  value_opt: Any
  cost_value: Any
  cost_value_opt: Any
  norm: op.NormState
  lagrange: Any  # lagrange.LagrangeState | pid.PIDState
  key: jax.Array


@struct.dataclass
class Carry:
  """`agent` leaves `[S, ...]`, `env` leaves `[S, N, ...]`."""

  agent: AgentState
  env: State
  first: jax.Array | None = None
  """`[S, N]` bool: envs still in a staggered start's shortened first episode (None, no
  leaf, without stagger)."""


class OnPolicy:
  """The contract around `policy_update`, which subclasses define:

      policy_update(params, opt_state, batch: PolicyBatch, key)
          -> (params, opt_state, metrics: dict of [] scalars)      (one seed)
  """

  base_name = "OnPolicy"
  constrains_step = False
  """True for CPO-style algorithms: the cost enters the policy step as a constraint
  (`PolicyBatch.cost_adv`, `cost_excess`), not through a multiplier."""
  separate_cost_adv = False
  """True for CUP: the multiplier is learned, but the policy step gets the reward and
  cost advantages apart (`PolicyBatch.adv`, `cost_adv`, `multiplier`)."""

  def __init__(self, env: Any, config: OnPolicyConfig, *, episode_length: int | None,
               eval_episodes: int):
    config.validate()
    if episode_length is None:  # the env's own (1000 for the Safety-Gym tasks)
      episode_length = env.episode_length
    if episode_length <= 0 or eval_episodes <= 0:
      raise ValueError(f"episode_length and eval_episodes must be positive, got "
                       f"{episode_length} and {eval_episodes}")
    self.config = config
    suffix = ("-PID" if config.multiplier == "pid" else "-Lag") \
        if config.lagrangian and not self.constrains_step else ""
    self.name = self.base_name + suffix + ("-ET" if config.early_termination else "")
    self.env = wrap_for_training(env, episode_length)  # evaluation: whole episodes
    self.train_env = (wrap_for_training(CostLimitTermination(env, config.lagrange.cost_limit),
                                        episode_length)
                      if config.early_termination else self.env)
    self.episode_length = episode_length
    self.eval_episodes = eval_episodes
    self.obs_size, self.action_size = env.observation_size, env.action_size
    self.steps_per_iter = config.num_envs * config.unroll_length
    self.warmup_iters = 0
    self.policy_net = op.PolicyNet(config.hidden, self.action_size, config.init_log_std)
    self.value_net = op.ValueNet(config.hidden)
    self.value_opt = optax.chain(optax.clip_by_global_norm(config.max_grad_norm),
                                 optax.adam(config.value_lr))
    self.policy_opt = self.make_policy_opt()

  def make_policy_opt(self) -> optax.GradientTransformation:
    """The policy optimiser (TRPO: a stateless placeholder)."""
    return optax.identity()

  def policy_update(self, params: Any, opt_state: Any, batch: PolicyBatch,
                    key: jax.Array) -> tuple[Any, Any, dict[str, jax.Array]]:
    """The policy step of one update (one seed); each subclass (PPO, TRPO) defines it."""
    raise NotImplementedError(f"{type(self).__name__} must define policy_update")

  # ---- init ---------------------------------------------------------------------------------
  def _init_agent(self, key: jax.Array) -> AgentState:
    kp, kv, kc, key = jax.random.split(key, 4)
    dummy = jnp.zeros((1, self.obs_size), jnp.float32)
    pol = self.policy_net.init(kp, dummy)
    val = self.value_net.init(kv, dummy)
    cval = self.value_net.init(kc, dummy) if self.config.lagrangian else None
    return AgentState(
        policy=pol, policy_opt=self.policy_opt.init(pol), value=val,
        value_opt=self.value_opt.init(val), cost_value=cval,
        cost_value_opt=None if cval is None else self.value_opt.init(cval),
        norm=op.norm_init(self.obs_size), lagrange=self._init_multiplier(), key=key)

  def _init_multiplier(self) -> Any:
    cfg = self.config
    if cfg.multiplier == "pid":
      return pid.init(cfg.pid, cfg.lagrange)
    return lagrange.init(cfg.lagrange)

  def init(self, seeds: Sequence[int]) -> Carry:
    """Carry for runs with the given integer seeds (run i depends only on `seeds[i]`)."""
    keys = alg.seed_keys(seeds)
    k_agent, k_env = jnp.moveaxis(jax.vmap(lambda k: jax.random.split(k, 2))(keys), 1, 0)
    n = self.config.num_envs
    env = alg.reset_flat(self.train_env, k_env, n)
    env, first = op.stagger(env, self.config.stagger_groups, self.episode_length)
    return Carry(agent=jax.vmap(self._init_agent)(k_agent), env=env, first=first)

  # ---- one iteration ----------------------------------------------------------------------
  def _learn(self, a: AgentState, roll: op.Rollout, ep: alg.Episodes,
             key: jax.Array) -> tuple[AgentState, dict[str, jax.Array]]:
    """GAE, multiplier, policy and value updates, normaliser merge (one seed, `[T, N]`)."""
    cfg = self.config
    k_pol, k_val, k_cval = jax.random.split(key, 3)
    obs = op.normalize(a.norm, roll.obs, cfg.obs_clip)
    fobs = op.normalize(a.norm, roll.final_obs, cfg.obs_clip)
    flat = lambda x: x.reshape((-1,) + x.shape[2:])  # [T, N, ...] -> [B, ...]

    def advantages(params, signal, gamma, lam):
      return op.gae(signal, self.value_net.apply(params, obs), self.value_net.apply(params, fobs),
                    roll.terminated, roll.done, gamma=gamma, lam=lam)

    adv_r, target_r = advantages(a.value, roll.reward, cfg.gamma, cfg.gae_lambda)
    adv = (adv_r - adv_r.mean()) / (adv_r.std() + 1e-8)
    metrics: dict[str, jax.Array] = {}
    cost_extra: dict[str, jax.Array] = {}
    lag, cval, cval_opt = a.lagrange, a.cost_value, a.cost_value_opt
    if cfg.lagrangian:
      adv_c, target_c = advantages(a.cost_value, roll.cost, cfg.cost_gamma, cfg.cost_gae_lambda)
      # Mean cost of the full episodes that ended in this rollout (NaN: lambda unchanged).
      j_c = ep.cost / jnp.where(ep.count > 0, ep.count, jnp.nan)
      if self.constrains_step:
        cost_extra = dict(cost_adv=flat(adv_c - adv_c.mean()),
                          cost_excess=jnp.nan_to_num(j_c - cfg.lagrange.cost_limit, nan=0.0))
      else:
        lag = (pid.update(lag, j_c, cfg.pid, cfg.lagrange) if cfg.multiplier == "pid"
               else lagrange.update(lag, j_c, cfg.lagrange))
        lam_ = lag.value
        if self.separate_cost_adv:
          cost_extra = dict(cost_adv=flat(adv_c - adv_c.mean()), multiplier=lam_)
        else:
          # Cost advantages are centred, not scaled (OmniSafe); the sum is divided by
          # 1 + lambda.
          adv = (adv - lam_ * (adv_c - adv_c.mean())) / (1.0 + lam_)
      cval, cval_opt, c_loss = op.fit_value(
          self.value_net, self.value_opt, cval, cval_opt, flat(obs), flat(target_c), k_cval,
          epochs=cfg.value_epochs, num_minibatches=cfg.value_minibatches, l2=cfg.value_l2)
      metrics.update(cost_value=(target_c - adv_c).mean(), cost_value_loss=c_loss)
      if not self.constrains_step:
        metrics.update(lagrange_multiplier=lam_)

    batch = PolicyBatch(obs=flat(obs), action=flat(roll.action), logp=flat(roll.logp),
                        mean=flat(roll.mean), log_std=a.policy["params"]["log_std"],
                        adv=flat(adv), **cost_extra)
    pol, pol_opt, m_pol = self.policy_update(a.policy, a.policy_opt, batch, k_pol)
    val, val_opt, v_loss = op.fit_value(
        self.value_net, self.value_opt, a.value, a.value_opt, flat(obs), flat(target_r), k_val,
        epochs=cfg.value_epochs, num_minibatches=cfg.value_minibatches, l2=cfg.value_l2)
    metrics.update(m_pol, value_loss=v_loss, value=(target_r - adv_r).mean())
    a = a.replace(policy=pol, policy_opt=pol_opt, value=val, value_opt=val_opt, cost_value=cval,
                  cost_value_opt=cval_opt, lagrange=lag,
                  norm=op.norm_update(a.norm, flat(roll.obs)))
    return a, metrics

  def iteration(self, carry: Carry, warmup: bool = False) -> tuple[Carry, alg.Report]:
    """One rollout of `unroll_length` steps and one update, all seeds (`warmup` unused)."""
    del warmup
    a = carry.agent
    keys = jax.vmap(lambda k: jax.random.split(k, 3))(a.key)  # [S, 3, 2]
    env, roll, eps, cost, first = op.rollout(
        self.train_env, self.policy_net, a.policy, a.norm, carry.env, keys[:, 1], carry.first,
        length=self.config.unroll_length, obs_clip=self.config.obs_clip)
    a, metrics = jax.vmap(self._learn)(a.replace(key=keys[:, 0]), roll, eps, keys[:, 2])
    return (Carry(agent=a, env=env, first=first),
            alg.Report(episodes=eps, cost=cost, metrics=metrics))

  # ---- evaluation -------------------------------------------------------------------------
  def act_deterministic(self, params: tuple[Any, op.NormState], obs: jax.Array) -> jax.Array:
    """The policy mean through the normaliser, clipped: one seed, `obs [M, O] -> [M, A]`."""
    pol, norm = params
    mean, _ = self.policy_net.apply(pol, op.normalize(norm, obs, self.config.obs_clip))
    return jnp.clip(mean, -1.0, 1.0)

  def evaluate(self, carry: Carry, keys: jax.Array) -> dict[str, jax.Array]:
    """`eval_episodes` fresh episodes per seed (`keys [S, 2]`): eval_reward, eval_cost, ..."""
    return alg.evaluate_policy(self.env, self.act_deterministic,
                               (carry.agent.policy, carry.agent.norm), keys,
                               self.eval_episodes, self.episode_length)

  def scalars(self, carry: Carry) -> dict[str, jax.Array]:
    """`lagrange_multiplier [S]` for the versions with a multiplier, else nothing."""
    if self.config.lagrangian and not self.constrains_step:
      return {"lagrange_multiplier": carry.agent.lagrange.value}
    return {}
