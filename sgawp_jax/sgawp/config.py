"""Frozen configs of SGAWP (Algorithm 1): its two learners, curiosity, the threshold,
the shield and the multiplier. The named configs are in `sgawp_jax.sgawp.presets`.

Sizes are *per seed*: `--seeds S` runs S copies of everything in one program.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from sgawp_jax.learners.config import BufferConfig, LearnerConfig
from sgawp_jax.learners.lagrange import LagrangeConfig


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
  """No gradient of the forward loss through the target features phi(s'), so the
  forward loss cannot shrink the features to lower itself (the encoder then learns from
  the inverse loss and through phi(s) only). False: gradients through both feature sets
  (the paper does not say; `paper` keeps this first implementation)."""
  safety_reward: bool = True
  """Add the intrinsic reward to the safety learner's reward too (the paper's Algorithm 1).
  False: curiosity drives the task policy, the explorer, only; the safety
  policy is then valued on the task reward alone (at `scale` 0.01 the intrinsic reward is
  about half of the ~0.02-per-step dense reward on PointGoal1)."""




@dataclass(frozen=True)
class ThresholdConfig:
  """Three-point threshold on the step reward for safety transitions (Algorithm 3)."""

  enabled: bool = True
  k_episodes: int = 8
  """K: the threshold is the formula over the minima of K finished safety-policy
  episodes, re-estimated when K more have finished. Episodes ending on the same step fill
  the list in env order; with `all_episodes=False` those beyond K are dropped (with 16
  envs ending together, the estimate then moves once per 16 episodes)."""
  all_episodes: bool = False
  """Count every episode that finishes, also beyond the K-th in one step (with
  16 envs ending together, False ignores half of them). False: the original tracker."""


@dataclass(frozen=True)
class ShieldConfig:
  """The shielded safety policy (`sgawp_jax.sgawp.shield`): at each step the safety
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
  """The safety learner gets a cost critic Q_c and maximises Q_r - lambda Q_c,
  lambda learned against `lagrange.cost_limit` from the safety policy's own training
  episodes, instead of (or besides, if `safety.conservative`) the fixed weight 1 on c."""
  lagrange: LagrangeConfig = field(
      default_factory=lambda: LagrangeConfig(cost_limit=20.0, init=0.0, lr=2e-4))
  """The safety learner's multiplier (with `safety_lagrangian`): one Adam step per
  learning iteration, ~1,000 per 1000-step episode burst, so lambda moves up to ~0.2 per
  episode of constant violation. Single-seed PointGoal1 screens:
  lr 1e-3 drove lambda to ~5 by 100k steps and the safety policy's reward below 0; 2e-4
  keeps lambda below ~1.2 over 320k steps. The limit is 20, not the goal's 25: lambda only
  pushes the *training* cost to the limit, so a margin is left for its oscillation."""
  cost_window: int = 16
  """Finished safety-policy episodes whose mean cost is the multiplier's J_c."""
  safety_guided: bool = False
  """The safety actor's loss gains `safety.guide_weight * ||mu_safety(s) -
  mu_task(s)||^2` on its batch, the task policy's deterministic action as a guide (as in
  guided safe exploration, Yang et al. 2023, with the roles turned: here the guide is the
  one that does the task). Where the cost critic's action gradient is weak (far from
  hazards) the safety policy then follows the task policy to the goal instead of the
  noise of `lambda Q_c`; near hazards `lambda Q_c` outweighs it. Needs
  `safety.guide_weight > 0`."""
  safety_deterministic: bool = False
  """The safety policy acts in its training envs as it is evaluated, with its
  deterministic action (SAC's mean, DDPG without noise; the shield with its evaluation
  candidates). The task policy is SGAWP's explorer and fills most of the shared buffer,
  so the safety envs need not explore; then the episodes whose cost drives lambda are
  those of the evaluated policy. With a stochastic safety policy they are not: the
  SAC-Lag probe found training episodes at 28-88 cost while the
  deterministic policy stood still at 0, and lambda kept rising. False: the paper's
  stochastic behaviour policy."""
  safety_task_critic: bool = False
  """The safety actor maximises `Q_task(s, a) - lambda Q_c(s, a)`, the task
  learner's reward critic in place of its own (which still trains). Its own critic values
  the continuation under the safety policy: once that policy turns cautious, its `Q_r`
  flattens (the 1e6 guided run's batch-mean `Q_r` fell from 1.2 to 0.3) and the reward
  gradient goes with it. The task critic values the continuation under the task policy,
  which keeps reaching goals, so its action gradient says where a detour costs reward and
  where it does not, unlike the guide's uniform pull. Needs `safety_lagrangian`.
  Measured on PointGoal1 with `guided`: no change at either
  lambda pace (lr 2e-4 to 256k, 1e-3 to 352k), so it is off in every preset."""
  budget_in_state: bool = False
  """Saute RL (Sootla et al. 2022). Every env's observation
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

  def unread(self) -> tuple[str, ...]:
    """The fields (dotted names) that these settings never read: their values cannot
    change a run, so a sweep compares a stored run with the file without them. `paper`
    has no multiplier, so the sweep's cost limit (written into `lagrange.cost_limit`)
    does not decide its runs."""
    out = []
    if not self.safety_lagrangian:
      out.append("cost_window")
      if self.budget_in_state:  # the budget is the only reader of the limit
        out += [f"lagrange.{f.name}" for f in dataclasses.fields(self.lagrange)
                if f.name != "cost_limit"]
      else:
        out.append("lagrange")
    if not self.shield.enabled:
      out += [f"shield.{f.name}" for f in dataclasses.fields(self.shield) if f.name != "enabled"]
    if not self.budget_in_state:
      out.append("budget_penalty")
    return tuple(out)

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


