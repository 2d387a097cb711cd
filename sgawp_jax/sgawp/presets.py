"""SGAWP's named configs: the paper's four learner combinations (`COMBOS`, `combo`,
`make_config`) and whole presets (`PRESETS`, `preset`):

    paper              the paper's Algorithms 1-3 (its departures: docs/paper.md)
    guided-lagrangian  the improved method (docs/guided-lagrangian.md): a Lagrangian SAC
                       safety learner, pulled toward the task policy where its own
                       objective agrees, each action held for 10 env steps

`guided-lagrangian` is `paper` plus a set of documented `SGAWPConfig` switches; the
ablation sweep `experiments/ablation_method.toml` turns them off one at a time. The names
of the intermediate configs on the way to it (`safe`, `guided`, `guided-ar10`,
`guided-ar10-utd16-gate`, `guided-ar10-utd16-gate-slowlam`: `guided-lagrangian` with lambda
starting at 0) still resolve, so that runs made under them reload, but are not listed.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

from sgawp_jax.learners.config import LEARNERS, LearnerConfig
from sgawp_jax.sgawp.config import SGAWPConfig


def paper_config() -> SGAWPConfig:
  """The paper's SGAWP (Algorithms 1-3; docs/paper.md lists where the code departs from
  the text and why): a SAC task learner, a conservative DDPG safety learner (target
  `r - c + gamma Q'`), the three-point threshold over K episodes as first implemented, the
  ICM with gradients through both feature sets, no multiplier. It pins these fields and
  takes the rest from the `SGAWPConfig` defaults (which it currently equals)."""
  base = SGAWPConfig()
  return dataclasses.replace(
      base, task=LearnerConfig(algo="sac"), safety=LearnerConfig(algo="ddpg", conservative=True),
      curiosity=dataclasses.replace(base.curiosity, stop_target_grad=False),
      threshold=dataclasses.replace(base.threshold, all_episodes=False),
      safety_lagrangian=False)


def _lagrangian_safety() -> SGAWPConfig:
  """`paper` with a Lagrangian SAC safety learner (`safety_lagrangian`, the cost's weight a
  multiplier learned against the cost limit instead of a fixed 1; two cost critics, max,
  floored at 0) and the threshold and curiosity corrections (`threshold.all_episodes`,
  `curiosity.stop_target_grad`)."""
  p = paper_config()
  return dataclasses.replace(
      p, safety=LearnerConfig(algo="sac", conservative=False, pessimistic_cost=True),
      curiosity=dataclasses.replace(p.curiosity, stop_target_grad=True),
      threshold=dataclasses.replace(p.threshold, all_episodes=True), safety_lagrangian=True)


def _guided() -> SGAWPConfig:
  """`_lagrangian_safety()` with the safety envs run by the deterministic (evaluated)
  policy (`safety_deterministic`) and the safety actor pulled toward the task policy's
  action (`safety_guided`, `safety.guide_weight` 0.3)."""
  s = _lagrangian_safety()
  return dataclasses.replace(s, safety_deterministic=True, safety_guided=True,
                             safety=dataclasses.replace(s.safety, guide_weight=0.3))


def with_action_repeat(cfg: SGAWPConfig, k: int, lagrange_lr: float | None = None,
                       curiosity_scale: float | None = None) -> SGAWPConfig:
  """`cfg` with each action held for `k` env steps, its per-step scales kept in env steps:
  both learners' gamma (and a set `cost_gamma`) becomes `gamma ** k`, the same horizon in
  seconds over k times fewer decisions; lambda's lr becomes `lr * k` unless `lagrange_lr`
  is given (lambda takes one step per iteration, and an iteration is k times as many env
  steps); the curiosity bonus `curiosity.scale * k` unless `curiosity_scale` is given (the
  bonus is paid per transition, and a transition's reward and cost are sums over its k env
  steps). `tau` and the learning rates are per update and stay: how many updates an env
  step gets is `updates_per_iter`'s to say. ValueError if `k < 1`."""
  if k < 1:
    raise ValueError(f"action repeat k must be >= 1, got {k}")

  def per_decision(lc: LearnerConfig) -> LearnerConfig:
    cg = None if lc.cost_gamma is None else lc.cost_gamma ** k
    return dataclasses.replace(lc, gamma=lc.gamma ** k, cost_gamma=cg)

  lr = cfg.lagrange.lr * k if lagrange_lr is None else lagrange_lr
  scale = cfg.curiosity.scale * k if curiosity_scale is None else curiosity_scale
  return dataclasses.replace(
      cfg, action_repeat=cfg.action_repeat * k, task=per_decision(cfg.task),
      safety=per_decision(cfg.safety), lagrange=dataclasses.replace(cfg.lagrange, lr=lr),
      curiosity=dataclasses.replace(cfg.curiosity, scale=scale))


def _guided_ar10() -> SGAWPConfig:
  """`_guided()` with each action held for 10 env steps, time scales kept in env steps
  but for the curiosity bonus, left at 0.01 per transition as it was measured (0.001 per
  env step, a tenth of `_guided()`'s relative to the reward)."""
  g = _guided()
  return with_action_repeat(g, 10, curiosity_scale=g.curiosity.scale)


def _guided_ar10_utd16_gate() -> SGAWPConfig:
  """`_guided_ar10()` with 16 updates of each learner per iteration and the gated guide."""
  base = _guided_ar10()
  return dataclasses.replace(base, updates_per_iter=16,
                             safety=dataclasses.replace(base.safety, guide_gate=True))


def guided_lagrangian_config() -> SGAWPConfig:
  """The improved method (docs/guided-lagrangian.md). Against `paper_config()`:

  - `safety_lagrangian`, `safety.algo="sac"`, `safety.conservative=False`,
    `safety.pessimistic_cost`: the safety learner maximises `Q_r - lambda Q_c`, lambda
    learned against `lagrange.cost_limit` (20) from the safety policy's own episodes;
  - `threshold.all_episodes`, `curiosity.stop_target_grad`: every finished episode counts
    toward the threshold; no forward-loss gradient through the target features;
  - `safety_deterministic`: the safety envs run the evaluated (deterministic) policy;
  - `safety_guided`, `safety.guide_weight=0.3`, `safety.guide_gate`: the safety actor is
    pulled toward the task policy's action where its own objective rates that action at
    least as high as its own;
  - `action_repeat=10` (gammas `0.99 ** 10`), `updates_per_iter=16`, `lagrange.lr=5e-4`;
    the curiosity bonus stays 0.01 per transition, so 0.001 per env step: a tenth of
    `paper`'s relative to the reward (it was tuned so; `with_action_repeat` would scale it);
  - `lagrange.init=0.5`: lambda starts near where it settles (0.2-0.55 on the tuning env)
    instead of at 0, so the first episodes are not run with the cost unweighted.
  """
  base = _slow_multiplier()
  return dataclasses.replace(base, lagrange=dataclasses.replace(base.lagrange, init=0.5))


def _slow_multiplier() -> SGAWPConfig:
  """`_guided_ar10_utd16_gate()` with lambda's lr cut from 2e-3 to 5e-4; lambda from 0."""
  base = _guided_ar10_utd16_gate()
  return dataclasses.replace(base, lagrange=dataclasses.replace(base.lagrange, lr=5e-4))


PRESETS: dict[str, Callable[[], SGAWPConfig]] = {
    "paper": paper_config, "guided-lagrangian": guided_lagrangian_config}
"""Whole SGAWP configs by name (`sgawp train --preset NAME`)."""

HIDDEN_PRESETS: dict[str, Callable[[], SGAWPConfig]] = {
    "safe": _lagrangian_safety, "guided": _guided, "guided-ar10": _guided_ar10,
    "guided-ar10-utd16-gate": _guided_ar10_utd16_gate,
    "guided-ar10-utd16-gate-slowlam": _slow_multiplier}
"""Names of earlier configs, kept so that runs made under them reload; not listed."""


def preset(name: str, **overrides: Any) -> SGAWPConfig:
  """`preset("paper")` / `preset("guided-lagrangian")` with field overrides; ValueError
  naming the choices on an unknown name."""
  fn = PRESETS.get(name) or HIDDEN_PRESETS.get(name)
  if fn is None:
    raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
  cfg = dataclasses.replace(fn(), **overrides)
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


COMBOS: dict[str, tuple[str, str]] = {
    "SAC-SPSAC": ("sac", "sac"),
    "SAC-SPDDPG": ("sac", "ddpg"),
    "DDPG-SPSAC": ("ddpg", "sac"),
    "DDPG-SPDDPG": ("ddpg", "ddpg"),
}
"""The paper's four combinations: name -> (task learner, safety learner)."""


def combo(name: str, **overrides: Any) -> SGAWPConfig:
  """`combo("DDPG-SPDDPG")` etc.; ValueError naming the choices on an unknown name."""
  if name not in COMBOS:
    raise ValueError(f"unknown combination {name!r}; choose one of {', '.join(COMBOS)}")
  return make_config(*COMBOS[name], **overrides)


def named_config(*, combo_name: str | None = None, preset_name: str | None = None
                 ) -> SGAWPConfig:
  """The registry's hook: the config of `--combo` or `--preset` (at most one), else the
  default `SGAWPConfig()`."""
  if combo_name is not None and preset_name is not None:
    raise ValueError("give a combination or a preset, not both")
  if combo_name is not None:
    return combo(combo_name)
  if preset_name is not None:
    return preset(preset_name)
  return SGAWPConfig()
