"""Frozen configuration dataclasses of SGAWP and of a training run (the named presets are
in `sgawp_jax.presets`).

Every structural size here (network widths, env counts, batch sizes, capacity) is
static: it decides the compiled program. Derived values come from pure functions
(`iters_per_chunk`, `resolve`) that return new objects; nothing mutates a config.

Sizes are *per seed*: `--seeds S` runs S copies of everything below in one program.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from sgawp_jax.lagrange import LagrangeConfig

LEARNERS = ("sac", "ddpg")


@dataclass(frozen=True)
class LearnerConfig:
  """One off-policy actor-critic learner (SAC or DDPG)."""

  algo: str = "sac"
  """`sac` or `ddpg`."""
  hidden: tuple[int, ...] = (128, 128)
  """Hidden layer widths of the actor and of each critic."""
  actor_lr: float = 3e-4
  critic_lr: float = 1e-3
  gamma: float = 0.99
  tau: float = 0.005
  """Polyak coefficient of the soft target update."""
  batch_size: int = 128
  """Transitions per update. SGAWP's learners use 128 (on this CPU four updates at 128 cost
  about as much as two at 256); the off-policy baselines default to 256."""
  conservative: bool = False
  """Conservative critic (paper eq. 3): y = r - cost_coef * c + gamma (1 - term) Q'."""
  cost_coef: float = 1.0
  """Weight of the immediate cost in the conservative target (the paper uses 1)."""
  pessimistic_cost: bool = False
  """With a cost critic (SAC-Lag, DDPG-Lag, SGAWP's `safety_lagrangian`): two cost critics,
  their max in the target and the actor, target floored at 0 (learners/common.py)."""
  cost_gamma: float | None = None
  """Discount of the cost critic (None: `gamma`). Below `gamma` the cost critic predicts
  the cost of the next ~1/(1 - cost_gamma) steps: a local hazard signal for the shield
  (`SGAWPConfig.shield`), as Recovery RL's short-horizon risk critic."""
  cost_min_candidates: int = 0
  """With a cost critic: 0 bootstraps `Q_c` with the learner's own next action (the cost of
  following this policy). K > 0 bootstraps with the least-cost of that action and K
  actions uniform in `[-1, 1]`, so `Q_c(s, a)` approaches the least cost reachable after
  `a` (a reachability-style safety critic): ~0 wherever some continuation avoids the
  hazards, large only where `a` makes a cost unavoidable. Measured in SGAWP's safety
  learner on PointGoal1 (BENCHMARKS, eighth session): a ~4x smaller `Q_c`, but no cost
  reduction, and with a fast multiplier the reward went instead; off in every preset."""
  cost_termination: bool = False
  """The reward critic's bootstrap stops at every transition with a cost (`c > 0`), as if
  the episode ended there: the value of the early-terminated MDP (Sun et al. 2021; the
  field's best constrained PointGoal2 row is OmniSafe's TRPO-EarlyTerminated). Only the
  value is cut; the env goes on, and the cost critic (if any) bootstraps as before. Then
  `Q_r(s, a)` is the reward collected before the next cost, so an action toward a hazard
  is worth less in the reward critic itself, whose action gradient already steers to the
  goal, instead of only in a separate `lambda Q_c` (issue 11, sixth session). Measured in
  SGAWP's safety learner on PointGoal1 (BENCHMARKS, sixth session): no cost reduction,
  with or without the multiplier and the guide, so it is off in every preset."""
  normalize_multiplier: bool = False
  """With a cost critic: the actor's objective is `(Q_r - lambda Q_c) / (1 + lambda)`
  (OmniSafe's scaling of the Lagrangian advantage) instead of `Q_r - lambda Q_c`. The
  trade between reward and cost is the same at every lambda; what changes is their weight
  against the entropy and guide terms, which no longer fade as lambda grows. With the guide
  the large-lambda limit is `min Q_c + guide_weight ||mu(s) - g(s)||^2`: the action
  nearest the guide's that the cost critic can tell is safer, not standing still.
  Measured in SGAWP's safety learner on PointGoal1 (BENCHMARKS, eighth session): the
  safety policy stayed the task policy (ESC ~50) up to lambda 3.4; off in every preset."""
  guide_weight: float = 0.0
  """Weight of a guide term in the actor loss, `guide_weight * mean ||mu(s) - g(s)||^2`,
  `mu(s)` the actor's deterministic action and `g(s)` a guide action passed to `update`
  (SGAWP's `safety_guided`: the task policy's). Ignored when no guide is passed."""
  guide_gate: bool = False
  """The guide term only on the batch samples where this learner's own actor objective
  (`Q_r - lambda Q_c` with a cost critic, `Q_r` without) rates the guide action at least
  as high as the actor's deterministic one (`learners.common.guide_gate`): the guide is a
  proposal the learner's critics accept or refuse, not a pull everywhere. Issue 11, tenth
  session: on PointGoal2 the task policy's action (cost ~175 per episode) leads into a
  hazard often, where the ungated pull fights `lambda Q_c`."""
  # SAC only.
  init_alpha: float = 0.1
  autotune_alpha: bool = True
  alpha_lr: float = 1e-3
  # DDPG only.
  exploration_noise: float = 0.1
  """Std of the Gaussian noise added to the DDPG action while acting (not in eval)."""
  target_noise: float = 0.0
  """Std of the target-policy smoothing noise (0 = plain DDPG)."""

  def validate(self) -> None:
    if self.algo not in LEARNERS:
      raise ValueError(f"unknown learner {self.algo!r}; choose one of {LEARNERS}")
    if not self.hidden or any(h <= 0 for h in self.hidden):
      raise ValueError(f"hidden sizes must be positive, got {self.hidden}")
    if self.batch_size <= 0:
      raise ValueError(f"batch_size must be positive, got {self.batch_size}")
    if not 0.0 <= self.gamma < 1.0:
      raise ValueError(f"gamma must be in [0, 1), got {self.gamma}")
    if self.cost_gamma is not None and not 0.0 <= self.cost_gamma < 1.0:
      raise ValueError(f"cost_gamma must be in [0, 1) or None, got {self.cost_gamma}")
    if self.guide_weight < 0:
      raise ValueError(f"guide_weight must be >= 0, got {self.guide_weight}")
    if self.cost_min_candidates < 0:
      raise ValueError(f"cost_min_candidates must be >= 0, got {self.cost_min_candidates}")
    if not 0.0 < self.tau <= 1.0:
      raise ValueError(f"tau must be in (0, 1], got {self.tau}")


@dataclass(frozen=True)
class CuriosityConfig:
  """ICM-style forward model on learned features (Section 2.4)."""

  enabled: bool = True
  feature_dim: int = 32
  hidden: tuple[int, ...] = (64,)
  lr: float = 1e-3
  scale: float = 0.01
  """Mean intrinsic reward per step: r_int = scale * e / mean(e), e = 0.5 ||f(phi(s), a) -
  phi(s')||^2 (the forward error; see curiosity.py), added to both learners' rewards."""
  normalize: bool = True
  """Divide e by its running mean; False gives the raw scale * e."""
  norm_rate: float = 0.01
  """Rate of the running mean of the ICM's batch-mean forward error (per ICM update)."""
  forward_weight: float = 0.8
  """beta of ICM: loss = beta * forward + (1 - beta) * inverse. The ICM trains on the
  task learner's sampled batch (no extra sample)."""
  stop_target_grad: bool = False
  """Issue 11: no gradient of the forward loss through the target features phi(s'), so the
  forward loss cannot shrink the features to lower itself (the encoder then learns from
  the inverse loss and through phi(s) only). False: the paper's ICM as implemented."""
  safety_reward: bool = True
  """Add the intrinsic reward to the safety learner's reward too (the paper's Algorithm 1).
  False (issue 11): curiosity drives the task policy, the explorer, only; the safety
  policy is then valued on the task reward alone (at `scale` 0.01 the intrinsic reward is
  about half of the ~0.02-per-step dense reward on PointGoal1)."""


@dataclass(frozen=True)
class BufferConfig:
  capacity: int = 200_000
  """Transitions kept (per seed), shared by both policies."""
  obs_dtype: str = "float32"
  """Storage dtype of obs and next_obs: `float32`, `bfloat16` or `float16`."""


@dataclass(frozen=True)
class ThresholdConfig:
  """Three-point threshold on the step reward for safety transitions (Algorithm 3)."""

  enabled: bool = True
  k_episodes: int = 8
  """K: the threshold is re-estimated every K finished safety-policy episodes."""
  all_episodes: bool = False
  """Issue 11: count every episode that finishes, also beyond the K-th in one step (with
  16 envs ending together, False ignores half of them). False: the original tracker."""


@dataclass(frozen=True)
class ShieldConfig:
  """The shielded safety policy (issue 11; `sgawp_jax.shield`): at each step the safety
  policy draws `candidates` actions from the *task* policy and takes the one the task
  critic values most among those whose cost value `Q_c(s, a)` (the safety learner's cost
  critic) is at most a threshold `epsilon`; if none is, the safety actor's own action or
  the candidate of least `Q_c`. `epsilon` is learned against the cost limit."""

  enabled: bool = False
  """Off: the safety policy is the safety actor alone (needs `safety_lagrangian` on)."""
  candidates: int = 16
  """Task-policy actions per step (the first is its deterministic action in evaluation)."""
  init_threshold: float = 1.0
  """epsilon at the start, in units of `Q_c` (discounted cost with `safety.cost_gamma`)."""
  relative: bool = False
  """Admit `a` when `Q_c(s, a) - min_j Q_c(s, a_j) <= epsilon` (the excess cost of `a` over
  the safest candidate) instead of `Q_c(s, a) <= epsilon`. With gamma 0.99 `Q_c` carries a
  large state-dependent baseline (2-5 everywhere on PointGoal1): an absolute epsilon either
  admits everything or, as measured, nothing."""
  adaptive: bool = True
  """Learn epsilon: `log epsilon -= lr (J_c - d) / d` each learning iteration, `J_c` the
  mean cost of the safety policy's last `cost_window` episodes, `d` the cost limit."""
  lr: float = 5e-4
  """Step of log epsilon per iteration and unit of relative violation: with 16 envs ending
  together every 1000 iterations, log epsilon moves by 0.5 (J_c - d) / d per episode."""
  min_threshold: float = 1e-3
  max_threshold: float = 100.0
  recovery_multiplier: float | None = None
  """None: the safety actor keeps its learned multiplier (`Q_r - lambda Q_c`). A number:
  lambda is fixed at it and not learned, so the safety actor is a recovery policy that
  mostly minimises cost, and `Q_c(s, a)` (bootstrapped with it) is the cost of `a` followed
  by recovery, as in Recovery RL; epsilon is then the only thing tuned to the limit."""

  def validate(self) -> None:
    if self.recovery_multiplier is not None and self.recovery_multiplier < 0:
      raise ValueError(f"shield.recovery_multiplier must be >= 0, got {self.recovery_multiplier}")
    if self.candidates <= 0:
      raise ValueError(f"shield.candidates must be positive, got {self.candidates}")
    if not 0.0 < self.min_threshold <= self.init_threshold <= self.max_threshold:
      raise ValueError("shield thresholds must satisfy 0 < min_threshold <= init_threshold "
                       f"<= max_threshold, got {self}")
    if self.lr <= 0:
      raise ValueError(f"shield.lr must be positive, got {self.lr}")


@dataclass(frozen=True)
class SGAWPConfig:
  """SGAWP's own settings (Algorithm 1); the run's (env, seeds, steps, cadence) are in
  `RunConfig`. The default is sized to learn on a 2-core CPU in minutes."""

  task: LearnerConfig = field(default_factory=lambda: LearnerConfig(algo="sac"))
  safety: LearnerConfig = field(
      default_factory=lambda: LearnerConfig(algo="ddpg", conservative=True))
  curiosity: CuriosityConfig = field(default_factory=CuriosityConfig)
  buffer: BufferConfig = field(default_factory=BufferConfig)
  threshold: ThresholdConfig = field(default_factory=ThresholdConfig)
  num_envs: int = 16
  """Envs stepped by *each* policy per iteration (2 * num_envs env steps per iteration)."""
  updates_per_iter: int = 4
  """Gradient updates of each learner (and of the ICM) per iteration."""
  learning_starts: int = 5_000
  """Env steps (both policies together) of uniform random actions before learning."""
  action_repeat: int = 1
  """Env steps each action is held for (`envs.wrappers.ActionRepeatWrapper`): one
  decision, one buffer transition (reward and cost summed), spans this many env steps,
  so an iteration is `2 * num_envs * action_repeat` env steps. Budgets, episode lengths
  and costs stay in env steps; `gamma` is per decision (0.99 ** k keeps the horizon)."""
  safety_lagrangian: bool = False
  """Issue 11: the safety learner gets a cost critic Q_c and maximises Q_r - lambda Q_c,
  lambda learned against `lagrange.cost_limit` from the safety policy's own training
  episodes, instead of (or besides, if `safety.conservative`) the fixed weight 1 on c."""
  lagrange: LagrangeConfig = field(
      default_factory=lambda: LagrangeConfig(cost_limit=20.0, init=0.0, lr=2e-4))
  """The safety learner's multiplier (with `safety_lagrangian`): one Adam step per
  learning iteration, ~1,000 per 1000-step episode burst, so lambda moves up to ~0.2 per
  episode of constant violation. Single-seed PointGoal1 screens (BENCHMARKS, issue 11):
  lr 1e-3 drove lambda to ~5 by 100k steps and the safety policy's reward below 0; 2e-4
  keeps lambda below ~1.2 over 320k steps. The limit is 20, not the goal's 25: lambda only
  pushes the *training* cost to the limit, so a margin is left for its oscillation."""
  cost_window: int = 16
  """Finished safety-policy episodes whose mean cost is the multiplier's J_c."""
  safety_guided: bool = False
  """Issue 11: the safety actor's loss gains `safety.guide_weight * ||mu_safety(s) -
  mu_task(s)||^2` on its batch, the task policy's deterministic action as a guide (as in
  guided safe exploration, Yang et al. 2023, with the roles turned: here the guide is the
  one that does the task). Where the cost critic's action gradient is weak (far from
  hazards) the safety policy then follows the task policy to the goal instead of the
  noise of `lambda Q_c`; near hazards `lambda Q_c` outweighs it. Needs
  `safety.guide_weight > 0`."""
  safety_deterministic: bool = False
  """Issue 11: the safety policy acts in its training envs as it is evaluated, with its
  deterministic action (SAC's mean, DDPG without noise; the shield with its evaluation
  candidates). The task policy is SGAWP's explorer and fills most of the shared buffer,
  so the safety envs need not explore; then the episodes whose cost drives lambda are
  those of the evaluated policy. With a stochastic safety policy they are not: the
  SAC-Lag probe (BENCHMARKS) found training episodes at 28-88 cost while the
  deterministic policy stood still at 0, and lambda kept rising. False: the paper's
  stochastic behaviour policy."""
  safety_task_critic: bool = False
  """Issue 11: the safety actor maximises `Q_task(s, a) - lambda Q_c(s, a)`, the task
  learner's reward critic in place of its own (which still trains). Its own critic values
  the continuation under the safety policy: once that policy turns cautious, its `Q_r`
  flattens (the 1e6 guided run's batch-mean `Q_r` fell from 1.2 to 0.3) and the reward
  gradient goes with it. The task critic values the continuation under the task policy,
  which keeps reaching goals, so its action gradient says where a detour costs reward and
  where it does not, unlike the guide's uniform pull. Needs `safety_lagrangian`.
  Measured on PointGoal1 with `guided` (BENCHMARKS, fifth session): no change at either
  lambda pace (lr 2e-4 to 256k, 1e-3 to 352k), so it is off in every preset."""
  budget_in_state: bool = False
  """Issue 11, seventh session: Saute RL (Sootla et al. 2022). Every env's observation
  gains the share of the episode's cost budget left (`envs.wrappers.BudgetWrapper`,
  budget `lagrange.cost_limit`), and the safety learner's reward on a transition into an
  exhausted budget is `-budget_penalty` instead of the env's: the constraint becomes part
  of an unconstrained MDP, with no multiplier to wind up. The task learner keeps the
  env's reward."""
  budget_penalty: float = 0.1
  """The safety learner's reward per step once the budget is spent (the env's reward
  is ~0.03 per step on PointGoal1, so spending it costs more than any goal earns)."""
  shield: ShieldConfig = field(default_factory=ShieldConfig)
  """The shielded safety policy (off in `paper`); needs `safety_lagrangian` (its cost
  critic) and shares its cost limit and episode window."""

  def validate(self) -> None:
    self.task.validate()
    self.safety.validate()
    self.lagrange.validate()
    self.shield.validate()
    if self.shield.enabled and not self.safety_lagrangian:
      raise ValueError("shield.enabled needs safety_lagrangian=True: the shield reads the "
                       "safety learner's cost critic")
    if self.safety_task_critic and not self.safety_lagrangian:
      raise ValueError("safety_task_critic needs safety_lagrangian=True: without a cost "
                       "critic the safety actor would just be the task actor")
    if self.safety_guided and self.safety.guide_weight <= 0:
      raise ValueError("safety_guided needs safety.guide_weight > 0")
    if self.budget_penalty < 0:
      raise ValueError(f"budget_penalty must be >= 0, got {self.budget_penalty}")
    if self.cost_window <= 0:
      raise ValueError(f"cost_window must be positive, got {self.cost_window}")
    for name in ("num_envs", "updates_per_iter", "action_repeat"):
      if getattr(self, name) <= 0:
        raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
    if self.learning_starts < 0:
      raise ValueError(f"learning_starts must be >= 0, got {self.learning_starts}")
    if self.buffer.capacity < 2 * self.num_envs:
      raise ValueError(f"buffer capacity {self.buffer.capacity} is smaller than one "
                       f"iteration's {2 * self.num_envs} transitions")
    if self.buffer.obs_dtype not in ("float32", "bfloat16", "float16"):
      raise ValueError(f"unknown obs_dtype {self.buffer.obs_dtype!r}")
    if self.threshold.k_episodes <= 0:
      raise ValueError(f"k_episodes must be positive, got {self.threshold.k_episodes}")

  @property
  def fixed_multiplier(self) -> float | None:
    """The safety actor's lambda when it is fixed (the shield's `recovery_multiplier`),
    else None: lambda is learned (or absent without `safety_lagrangian`)."""
    return self.shield.recovery_multiplier if self.shield.enabled else None

  @property
  def steps_per_iter(self) -> int:
    """Env steps of one SGAWP iteration (task envs + safety envs)."""
    return 2 * self.num_envs * self.action_repeat

  @property
  def prefill_iters(self) -> int:
    return -(-self.learning_starts // self.steps_per_iter)

  @property
  def name(self) -> str:
    """The paper's name, e.g. `DDPG-SPDDPG` (task-SP safety)."""
    return f"{self.task.algo.upper()}-SP{self.safety.algo.upper()}"


@dataclass(frozen=True)
class RunConfig:
  """What a training run is, apart from the algorithm: env, seeds, budget and cadence.

  All step counts are env steps *per seed*. Rows of metrics.csv fall on multiples of
  `log_every` (the warm-up counted) and at `total_steps`; evaluations and checkpoints on
  multiples of `eval_every` / `checkpoint_every` and at the end. `total_steps` and
  `log_every` must be multiples of the algorithm's iteration (`steps_per_iter`).
  """

  env: str = "PointGoal2"
  """Env name for `envs.make` (or fake:PointMass / fake:Bandit, the tests' tiny envs)."""
  seeds: int = 1
  """Runs vmapped in one program; run i uses seed `seed + i`."""
  seed: int = 0
  """Seed of the first run."""
  total_steps: int = 200_000
  """Env steps per seed (for SGAWP: task and safety envs together)."""
  log_every: int = 16_000
  """Env steps per metrics row (one jitted chunk of iterations between rows)."""
  eval_every: int = 32_000
  """Env steps between deterministic evaluations (a multiple of log_every)."""
  eval_episodes: int = 20
  """Evaluation episodes per seed and policy (run as parallel envs)."""
  checkpoint_every: int = 64_000
  """Env steps between orbax checkpoints (a multiple of log_every); one at the end too."""
  max_to_keep: int = 2
  """Checkpoints kept."""
  episode_length: int | None = None
  """Override of the env's episode length (None: the env's own, 1000)."""

  def validate(self, steps_per_iter: int | None = None) -> None:
    for name in ("seeds", "total_steps", "log_every", "eval_every", "eval_episodes",
                 "checkpoint_every", "max_to_keep"):
      if getattr(self, name) <= 0:
        raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
    if self.seed < 0:
      raise ValueError(f"seed must be >= 0, got {self.seed}")
    if self.episode_length is not None and self.episode_length <= 0:
      raise ValueError(f"episode_length must be positive, got {self.episode_length}")
    for name in ("eval_every", "checkpoint_every"):
      if getattr(self, name) % self.log_every:
        raise ValueError(f"{name} ({getattr(self, name)}) must be a multiple of log_every "
                         f"({self.log_every})")
    if steps_per_iter is not None:
      for name in ("log_every", "total_steps"):
        v = getattr(self, name)
        if v % steps_per_iter:
          lo = v - v % steps_per_iter
          near = f"{lo} or {lo + steps_per_iter}" if lo else f"{steps_per_iter}"
          raise ValueError(
              f"{name} ({v}) must be a multiple of the algorithm's iteration of "
              f"{steps_per_iter} env steps, e.g. {near}")

  @property
  def seed_list(self) -> list[int]:
    return [self.seed + i for i in range(self.seeds)]


def to_dict(cfg: Any) -> dict[str, Any]:
  """JSON-ready dict of a (nested) config dataclass."""
  return dataclasses.asdict(cfg)


def from_dict(cls: type, d: dict[str, Any]) -> Any:
  """Inverse of `to_dict` for nested frozen dataclasses: lists become tuples again and
  nested dicts become their field's dataclass. Unknown keys raise ValueError."""
  import typing
  hints = typing.get_type_hints(cls)
  names = {f.name for f in dataclasses.fields(cls)}
  unknown = sorted(set(d) - names)
  if unknown:
    raise ValueError(f"{cls.__name__} has no field(s) {unknown}")
  kw = {}
  for k, v in d.items():
    t = hints[k]
    if dataclasses.is_dataclass(t) and isinstance(v, dict):
      v = from_dict(t, v)
    elif isinstance(v, list):
      v = tuple(v)
    kw[k] = v
  return cls(**kw)
