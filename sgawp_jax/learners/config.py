"""Frozen configs of the off-policy learners (SAC, DDPG) and the replay buffer.

Every size here is static (it decides the compiled program) and per seed.
"""

from __future__ import annotations

from dataclasses import dataclass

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
  learner on PointGoal1: a ~4x smaller `Q_c`, but no cost
  reduction, and with a fast multiplier the reward went instead; off in every preset."""
  cost_termination: bool = False
  """The reward critic's bootstrap stops at every transition with a cost (`c > 0`), as if
  the episode ended there: the value of the early-terminated MDP (Sun et al. 2021; the
  field's best constrained PointGoal2 row is OmniSafe's TRPO-EarlyTerminated). Only the
  value is cut; the env goes on, and the cost critic (if any) bootstraps as before. Then
  `Q_r(s, a)` is the reward collected before the next cost, so an action toward a hazard
  is worth less in the reward critic itself, whose action gradient already steers to the
  goal, instead of only in a separate `lambda Q_c`. Measured in
  SGAWP's safety learner on PointGoal1: no cost reduction,
  with or without the multiplier and the guide, so it is off in every preset."""
  normalize_multiplier: bool = False
  """With a cost critic: the actor's objective is `(Q_r - lambda Q_c) / (1 + lambda)`
  (OmniSafe's scaling of the Lagrangian advantage) instead of `Q_r - lambda Q_c`. The
  trade between reward and cost is the same at every lambda; what changes is their weight
  against the entropy and guide terms, which no longer fade as lambda grows. With the guide
  the large-lambda limit is `min Q_c + guide_weight ||mu(s) - g(s)||^2`: the action
  nearest the guide's that the cost critic can tell is safer, not standing still.
  Measured in SGAWP's safety learner on PointGoal1: the
  safety policy stayed the task policy (ESC ~50) up to lambda 3.4; off in every preset."""
  guide_weight: float = 0.0
  """Weight of a guide term in the actor loss, `guide_weight * mean ||mu(s) - g(s)||^2`,
  `mu(s)` the actor's deterministic action and `g(s)` a guide action passed to `update`
  (SGAWP's `safety_guided`: the task policy's). Ignored when no guide is passed."""
  guide_gate: bool = False
  """The guide term only on the batch samples where this learner's own actor objective
  (`Q_r - lambda Q_c` with a cost critic, `Q_r` without) rates the guide action at least
  as high as the actor's deterministic one (`learners.common.guide_gate`): the guide is a
  proposal the learner's critics accept or refuse, not a pull everywhere. On
  PointGoal2 the task policy's action (cost ~175 per episode) leads into a
  hazard often, where the ungated pull fights `lambda Q_c`."""
  policy_delay: int = 1
  """Critic updates per actor update; the target networks move with the actor (TD3's
  delayed policy update; OmniSafe's off-policy algorithms use 2)."""
  max_grad_norm: float | None = None
  """Clip each network's gradient to this global norm (OmniSafe: 40); None: no clipping."""
  scale_actor_loss: bool = False
  """With a cost critic: the whole actor loss, entropy and guide terms included, divided
  by `1 + lambda` (OmniSafe's SAC-Lag and DDPG-Lag), so the actor's step size stays
  bounded as lambda grows. `normalize_multiplier` divides only `Q_r - lambda Q_c`."""
  # SAC only.
  init_alpha: float = 0.1
  autotune_alpha: bool = True
  alpha_lr: float = 1e-3
  # DDPG only.
  exploration_noise: float = 0.1
  """Std of the Gaussian noise added to the DDPG action while acting (not in eval)."""
  target_noise: float = 0.0
  """Std of the target-policy smoothing noise, clipped to +-0.5 (0 = plain DDPG)."""
  twin_critics: bool = False
  """Two reward critics, the min of their targets in the TD target; the actor follows the
  first (TD3, with `target_noise` 0.2 and `policy_delay` 2)."""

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
    if self.twin_critics and self.algo != "ddpg":
      raise ValueError("twin_critics applies to the ddpg learner (SAC has two critics already)")
    if self.policy_delay < 1:
      raise ValueError(f"policy_delay must be >= 1, got {self.policy_delay}")
    if self.max_grad_norm is not None and not self.max_grad_norm > 0:
      raise ValueError(f"max_grad_norm must be positive or None, got {self.max_grad_norm}")




@dataclass(frozen=True)
class BufferConfig:
  capacity: int = 200_000
  """Transitions kept (per seed), shared by both policies."""
  obs_dtype: str = "float32"
  """Storage dtype of obs and next_obs: `float32`, `bfloat16` or `float16`."""


