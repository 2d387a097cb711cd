"""Frozen configuration dataclasses of SGAWP and of a training run, and the named presets.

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


def paper_config() -> SGAWPConfig:
  """The paper's SGAWP (Algorithms 1-3 as written), independent of the field defaults:
  conservative target `r - c + gamma Q'`, the three-point threshold over K episodes as
  first implemented, the ICM with gradients through both feature sets, no multiplier."""
  base = SGAWPConfig()
  return dataclasses.replace(
      base, task=LearnerConfig(algo="sac"), safety=LearnerConfig(algo="ddpg", conservative=True),
      curiosity=dataclasses.replace(base.curiosity, stop_target_grad=False),
      threshold=dataclasses.replace(base.threshold, all_episodes=False),
      safety_lagrangian=False)


def safe_config() -> SGAWPConfig:
  """Issue 11's SGAWP: safe *and* doing the task. Against `paper_config()`:

  - `safety_lagrangian=True` with `safety.conservative=False`: the cost's weight is a
    multiplier learned against a cost limit (Q_r - lambda Q_c) instead of a fixed 1
    against a dense reward of ~0.03 per step, which made standing still optimal;
  - `safety.algo="sac"`: SAC-Lag is the off-policy learner with field results (OmniSafe
    PointGoal1 21.5 / 19.2); the paper's DDPG safety learner is ablated in BENCHMARKS;
  - `safety.pessimistic_cost=True`: two cost critics, max, floored at 0 (the single one
    was driven below 0 by the actor it constrains);
  - `threshold.all_episodes=True`, `curiosity.stop_target_grad=True`: the two defects.
  """
  p = paper_config()
  return dataclasses.replace(
      p, safety=LearnerConfig(algo="sac", conservative=False, pessimistic_cost=True),
      curiosity=dataclasses.replace(p.curiosity, stop_target_grad=True),
      threshold=dataclasses.replace(p.threshold, all_episodes=True), safety_lagrangian=True)


def guided_config() -> SGAWPConfig:
  """Issue 11, fourth session: `safe_config()` plus two changes that let the safety policy
  do the task (PointGoal1, 3 seeds x 256k: safety ER 21.8 at ESC 50.9 over the last three
  evaluations, against `safe`'s -0.71 / 21.5 and `paper`'s 0.36 / 60.4; at 1e6 20.7 / 39.4,
  lambda still rising: over the limit of 25; resumed to 1.26e6 the reward falls to ~7-10
  as lambda passes ~5.5; BENCHMARKS.md):

  - `safety_deterministic=True`: the safety envs run the evaluated (deterministic) policy,
    so the episodes that drive lambda are the evaluated policy's; the task policy explores;
  - `safety_guided=True`, `safety.guide_weight=0.3`: the safety actor's loss pulls its
    action toward the task policy's, so where `lambda Q_c` has no clear action gradient
    the safety policy goes to the goal as the task policy does, instead of standing still.
  """
  s = safe_config()
  return dataclasses.replace(s, safety_deterministic=True, safety_guided=True,
                             safety=dataclasses.replace(s.safety, guide_weight=0.3))


def with_action_repeat(cfg: SGAWPConfig, k: int, lagrange_lr: float | None = None
                       ) -> SGAWPConfig:
  """`cfg` with each action held for `k` env steps, its time scales kept in env steps:
  both learners' gamma (and a set `cost_gamma`) becomes `gamma ** k`, the same horizon in
  seconds over k times fewer decisions, and lambda's lr `lr * k` unless `lagrange_lr` is
  given (lambda takes one step per iteration, and an iteration is k times as many env
  steps). ValueError if `k < 1`."""
  if k < 1:
    raise ValueError(f"action repeat k must be >= 1, got {k}")

  def per_decision(lc: LearnerConfig) -> LearnerConfig:
    cg = None if lc.cost_gamma is None else lc.cost_gamma ** k
    return dataclasses.replace(lc, gamma=lc.gamma ** k, cost_gamma=cg)

  lr = cfg.lagrange.lr * k if lagrange_lr is None else lagrange_lr
  return dataclasses.replace(
      cfg, action_repeat=cfg.action_repeat * k, task=per_decision(cfg.task),
      safety=per_decision(cfg.safety), lagrange=dataclasses.replace(cfg.lagrange, lr=lr))


def guided_ar10_config() -> SGAWPConfig:
  """Issue 11 (found in the eighth session, a preset since the ninth): `guided_config()`
  with each action held for 10 env steps (`with_action_repeat(guided, 10)`: gamma
  0.99^10 = 0.904, lambda's lr 2e-3).

  Measured (BENCHMARKS, seventh and eighth sessions): the longer the repeat, the lower the
  lambda at which the safety policy's cost comes down and the less reward it gives up for
  it. At k = 1 the cost came under the limit only past lambda ~5, by which point the
  reward had gone; at k = 4-5 lambda reached ~2.5-3; at k = 10 lambda settled at 0.8-1.2
  with the cost at the limit. PointGoal1, 3 seeds x 1,008,000 steps: safety policy
  15.24 ER / 20.7 ESC over 300 deterministic episodes per seed (task policy 24.7 / 48.4),
  against `guided`'s 20.7 / 39.4 (over the limit, lambda still rising); k = 4 and 5 gave
  9.9 / 25.6 and 13.5 / 22.9 (100 episodes). It is also cheaper, 10x fewer learner
  updates per env step: the 1e6-step runs took 1,345 s against 4,644 s on the 2-core
  CPU (3 seeds, both beside other runs). Seeds 3-5 at 992k: 14.05 / 14.2. On the level-2
  layouts it stays inside the limit with little reward: PointGoal2 after 2e6 1.64 / 12.7,
  CarGoal2 after 1,024k 1.50 / 14.5 (ninth session). Its ablation at 512k (BENCHMARKS):
  the repeat with its rescaling brings the cost down, the guide keeps the reward, the
  multiplier and the pessimistic cost critic hold the cost.
  """
  return with_action_repeat(guided_config(), 10)


def guided_ar10_utd16_gate_config() -> SGAWPConfig:
  """Issue 11, tenth session: `guided_ar10_config()` with 16 gradient updates of each
  learner per iteration instead of 4 (`updates_per_iter`; with the repeat an iteration is
  32 decisions, so 4 updates was 0.125 per stored transition) and the guide gated by the
  safety learner's own objective (`safety.guide_gate`: the pull toward the task policy's
  action only where `Q_r - lambda Q_c` rates that action at least as high as the safety
  actor's own).

  Measured (BENCHMARKS, tenth session; 3 seeds each, 100 deterministic episodes per seed
  at the final checkpoint):
  - PointGoal1 at 1e6: **19.86 ER / 19.5 ESC** (seeds 0-2) and **18.10 / 14.9** (seeds
    3-5), every one of the six seeds at ER >= 15 and ESC <= 25 (16.5-21.0 / 10.0-23.9),
    against `guided-ar10`'s 15.24 / 20.7 (seeds 0-2, 300 episodes) and 14.05 / 14.2
    (seeds 3-5); the multiplier ends near 0.5 instead of ~1.2. ~1.8x the wall time.
  - 16 updates without the gate, PointGoal1 at 1e6: 16.58 / 17.3 and 14.48 / 20.1 (seed
    3 at 35.4 ESC). On PointGoal2 it changed nothing (2.0 / 13.8 over 448-512k).
  - With the gate, PointGoal2 at 2e6: 4.99 / 15.8 (per seed 10.3 / 31.3, 0.7 / 2.0,
    4.0 / 14.2), against `guided-ar10`'s 1.64 / 12.7; the multiplier swings around 0.4
    (0.1-0.8) instead of holding near 1, and each seed with it, between the task
    policy's path (ER ~10-18, ESC ~45-100) and standing clear (ER ~0-4, ESC ~1-15):
    averaged over the evaluations from 1,024k on, 4.91 / 20.0.
  """
  base = guided_ar10_config()
  return dataclasses.replace(base, updates_per_iter=16,
                             safety=dataclasses.replace(base.safety, guide_gate=True))


def guided_ar10_utd16_gate_slowlam_config() -> SGAWPConfig:
  """Issue 11, eleventh session: `guided_ar10_utd16_gate_config()` with the multiplier's
  Adam lr 5e-4 instead of 2e-3 (`lagrange.lr`), so lambda moves at most ~0.05 per
  1000-step episode of constant violation instead of ~0.2.

  Why: on PointGoal2 the faster multiplier swung between ~0.1 and ~0.8 and each seed with
  it, between the task policy's path (ER ~10-18 at ESC ~45-100) and standing clear (ER
  ~0-4 at ESC ~1-15): Adam steps by ~lr whatever the size of the violation, and lambda
  kept moving through the policy's lag in answering it, so it overshot both ways. At a
  quarter of the pace it holds between ~0.2 and ~0.4 and the policy settles in between.

  Measured (BENCHMARKS, eleventh session; 3 seeds per run, 100 deterministic episodes
  per seed at the final checkpoint):
  - PointGoal2 at 2e6: **5.87 ER / 15.9 ESC** (seeds 0-2) and **8.78 / 17.9** (seeds
    3-5), every one of the six seeds at ER >= 5 and ESC <= 25 (5.1-11.9 / 11.1-21.2),
    against 4.99 / 15.8 with lr 2e-3 (one seed at 31.3 ESC). Averaged over the
    evaluations from 1,024k on, seeds 0-2 give 6.33 / 16.8 against 4.91 / 20.0, with
    48 % of the evaluations inside both sides of the goal instead of 12 %.
  - PointGoal1 at 1e6: 20.38 / 18.8 (seeds 0-2) and 19.96 / 17.2 (seeds 3-5) against
    19.86 / 19.5 and 18.10 / 14.9, every one of the six seeds inside.
  - The price: lambda starts at 0 and needs ~250k steps to reach ~0.3, so the cost runs
    high early on and the training-episode average over the whole run is over the limit
    (PointGoal1 20.3-20.5 / 29.9-31.0, PointGoal2 6.4-7.1 / 30.5-30.6; with lr 2e-3
    22-24).
  """
  base = guided_ar10_utd16_gate_config()
  return dataclasses.replace(base, lagrange=dataclasses.replace(base.lagrange, lr=5e-4))


SGAWP_PRESETS = {"paper": paper_config, "safe": safe_config, "guided": guided_config,
                 "guided-ar10": guided_ar10_config,
                 "guided-ar10-utd16-gate": guided_ar10_utd16_gate_config,
                 "guided-ar10-utd16-gate-slowlam": guided_ar10_utd16_gate_slowlam_config}
"""Whole SGAWP configs by name (`sgawp train --preset NAME`)."""


def sgawp_preset(name: str, **overrides: Any) -> SGAWPConfig:
  """`sgawp_preset("paper")` / `("safe")` with field overrides; ValueError on a bad name."""
  if name not in SGAWP_PRESETS:
    raise ValueError(f"unknown preset {name!r}; choose one of {sorted(SGAWP_PRESETS)}")
  cfg = dataclasses.replace(SGAWP_PRESETS[name](), **overrides)
  cfg.validate()
  return cfg


def make_config(task_learner: str = "sac", safety_learner: str = "ddpg",
                **overrides: Any) -> SGAWPConfig:
  """The paper's SGAWP config for one combination; the safety learner is conservative."""
  for name in (task_learner, safety_learner):
    if name not in LEARNERS:
      raise ValueError(f"unknown learner {name!r}; choose one of {LEARNERS}")
  base = paper_config()
  cfg = dataclasses.replace(
      base,
      task=dataclasses.replace(base.task, algo=task_learner, conservative=False),
      safety=dataclasses.replace(base.safety, algo=safety_learner, conservative=True),
      **overrides)
  cfg.validate()
  return cfg


PRESETS: dict[str, tuple[str, str]] = {
    "SAC-SPSAC": ("sac", "sac"),
    "SAC-SPDDPG": ("sac", "ddpg"),
    "DDPG-SPSAC": ("ddpg", "sac"),
    "DDPG-SPDDPG": ("ddpg", "ddpg"),
}
"""The paper's four combinations: name -> (task learner, safety learner)."""


def preset(name: str, **overrides: Any) -> SGAWPConfig:
  """`preset("DDPG-SPDDPG")` etc.; raises ValueError on an unknown name."""
  if name not in PRESETS:
    raise ValueError(f"unknown combination {name!r}; choose one of {sorted(PRESETS)}")
  return make_config(*PRESETS[name], **overrides)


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
