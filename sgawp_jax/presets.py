"""SGAWP configs by name: the paper's four learner combinations (`preset`, `PRESETS`,
`make_config`) and whole configs (`sgawp_preset`, `SGAWP_PRESETS`): `paper`, Algorithms 1-3
as written, and issue 11's presets, each a set of `SGAWPConfig` flags built on the one
before so that an ablation can switch them off one at a time.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from sgawp_jax.config import LEARNERS, LearnerConfig, SGAWPConfig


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
