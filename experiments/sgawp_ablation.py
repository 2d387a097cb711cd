"""Issue 11's ablation: `paper`, `safe`, `guided-ar10`, `guided-ar10-utd16-gate(-slowlam)`,
and `safe` or `guided-ar10` with each change switched off (`guided-ar10-no-guide`, ...),
on one env.

    python experiments/sgawp_ablation.py --env PointGoal1 --seeds 3 --total-steps 160000 \
        --out runs/i11 [--seed 0] [--only safe paper]

Each config trains through the generic loop (`loop.train`, seeds vmapped, 20 deterministic
eval episodes of both policies per evaluation) into `<out>/<name>/`; the summary table is
written by `experiments/sgawp_summary.py` from those run directories.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from typing import Any

from sgawp_jax import loop
from sgawp_jax.config import RunConfig, SGAWPConfig, ShieldConfig
from sgawp_jax.presets import sgawp_preset, with_action_repeat


def variants() -> dict[str, SGAWPConfig]:
  """name -> config: the presets, `safe` and `guided-ar10` minus one change each, and the
  variants screened on the way (each commented with its session)."""
  safe, guided = sgawp_preset("safe"), sgawp_preset("guided")
  utd16_gate = sgawp_preset("guided-ar10-utd16-gate")

  def repeat(k: int, lam_lr: float | None = None, cost_limit: float | None = None,
             **safety: Any) -> SGAWPConfig:
    """`with_action_repeat(guided, k)` (gamma 0.99^k, lambda's lr 2e-4 k unless given),
    the multiplier's limit replaced if given, and `safety` fields (`guide_weight`, ...)
    replaced in the safety learner."""
    cfg = with_action_repeat(guided, k, lagrange_lr=lam_lr)
    if cost_limit is not None:
      cfg = dataclasses.replace(cfg, lagrange=dataclasses.replace(cfg.lagrange,
                                                                  cost_limit=cost_limit))
    return dataclasses.replace(cfg, safety=dataclasses.replace(cfg.safety, **safety))

  ar10 = sgawp_preset("guided-ar10")

  def without_each(name: str, cfg: SGAWPConfig) -> dict[str, SGAWPConfig]:
    """`<name>-<change>`: `cfg` with one of the changes `safe` made to `paper` switched off
    (`-no-lagrangian` is the paper's fixed-weight target `r - c` instead of the
    multiplier), or with the paper's DDPG as the safety learner (`-ddpg`)."""
    off = {"no-lagrangian": dict(safety_lagrangian=False,
                                 safety=dataclasses.replace(cfg.safety, conservative=True)),
           "no-pessimistic-cost": dict(safety=dataclasses.replace(cfg.safety,
                                                                  pessimistic_cost=False)),
           "no-all-episodes": dict(threshold=dataclasses.replace(cfg.threshold,
                                                                 all_episodes=False)),
           "no-stop-grad": dict(curiosity=dataclasses.replace(cfg.curiosity,
                                                              stop_target_grad=False)),
           "ddpg": dict(safety=dataclasses.replace(cfg.safety, algo="ddpg"))}
    return {f"{name}-{k}": dataclasses.replace(cfg, **v) for k, v in off.items()}

  return {
      "safe": safe,  # run it longest: its first rows are the shorter run (same grid)
      "paper": sgawp_preset("paper"),
      **without_each("safe", safe),
      # The shielded safety policy (sgawp_jax/shield.py), with the cost critic's discount
      # of the reward (0.99) and a short-horizon one (0.95: ~20 steps ahead).
      "safe-shield": dataclasses.replace(safe, shield=ShieldConfig(enabled=True)),
      "safe-shield-cg95": dataclasses.replace(
          safe, shield=ShieldConfig(enabled=True),
          safety=dataclasses.replace(safe.safety, cost_gamma=0.95)),
      # Admission by the excess of Q_c over the safest candidate (ShieldConfig.relative).
      "safe-shield-rel": dataclasses.replace(safe, shield=ShieldConfig(enabled=True,
                                                                      relative=True)),
      # Fourth session: the safety policy acts deterministically in its training envs
      # (SGAWPConfig.safety_deterministic), then also without the intrinsic reward.
      "safe-det": dataclasses.replace(safe, safety_deterministic=True),
      "safe-det-nocur": dataclasses.replace(
          safe, safety_deterministic=True,
          curiosity=dataclasses.replace(safe.curiosity, safety_reward=False)),
      # ... and guided by the task policy's action: `guided` with three guide weights
      # (safe-det-guide0.3 is the `guided` preset itself).
      **{f"safe-det-guide{w:g}": dataclasses.replace(
          guided, safety=dataclasses.replace(guided.safety, guide_weight=w))
         for w in (0.1, 0.3, 1.0)},
      # `guided` without the deterministic behaviour (the guide alone).
      "guided-no-det": dataclasses.replace(guided, safety_deterministic=False),
      # ... with a 5x faster multiplier (lr 1e-3): with the guide the policy no longer
      # collapses to standing still as lambda rises (third session), so it may rise faster.
      "safe-det-guide0.3-lam1e-3": dataclasses.replace(
          guided, lagrange=dataclasses.replace(guided.lagrange, lr=1e-3)),
      # ... and in between (lr 5e-4, fifth session).
      "guided-lam5e-4": dataclasses.replace(
          guided, lagrange=dataclasses.replace(guided.lagrange, lr=5e-4)),
      # ... with a cost critic that looks ~20 steps ahead (cost_gamma 0.95), so its action
      # gradient is about imminent hazards more than about moving at all; its Q_c is ~5x
      # smaller, so the multiplier's lr is 10x (2e-3), between the two 1e6 runs above.
      "guided-cg95-lam2e-3": dataclasses.replace(
          guided, safety=dataclasses.replace(guided.safety, cost_gamma=0.95),
          lagrange=dataclasses.replace(guided.lagrange, lr=2e-3)),
      # Fifth session: the safety actor's reward term is the task learner's critic
      # (SGAWPConfig.safety_task_critic), with the guide (and lambda's lr 2e-4 or 1e-3, the
      # two 1e6 guided runs above) and without it.
      "guided-task-critic": dataclasses.replace(guided, safety_task_critic=True),
      "guided-task-critic-lam1e-3": dataclasses.replace(
          guided, safety_task_critic=True,
          lagrange=dataclasses.replace(guided.lagrange, lr=1e-3)),
      "safe-det-task-critic": dataclasses.replace(safe, safety_deterministic=True,
                                                  safety_task_critic=True),
      # Sixth session: the safety learner's reward critic stops bootstrapping at a cost
      # (LearnerConfig.cost_termination, the early-terminated MDP's value), with the
      # multiplier as in `guided` and without it (then the cut is the only cost signal).
      "guided-et": dataclasses.replace(
          guided, safety=dataclasses.replace(guided.safety, cost_termination=True)),
      "guided-et-nolag": dataclasses.replace(
          guided, safety_lagrangian=False,
          safety=dataclasses.replace(guided.safety, cost_termination=True)),
      # ... and with the guide weaker (0.05) or absent, since with the cut the reward
      # critic's values are 2-6x smaller (batch means 0.17-0.40 against 0.85-1.13) and
      # the guide's pull on the actor that much stronger beside them.
      **{f"det-et-nolag-guide{w:g}": dataclasses.replace(
          guided, safety_lagrangian=False, safety_guided=w > 0,
          safety=dataclasses.replace(guided.safety, cost_termination=True, guide_weight=w))
         for w in (0.0, 0.05)},
      # `guided` with twice the updates per iteration and twice lambda's lr: lambda then
      # follows the 1e6 guided run's path per gradient update, in half the env steps; if
      # the critics (not the data) are what held the cost up, it should look like that
      # run's end by 512k.
      "guided-utd8-lam4e-4": dataclasses.replace(
          guided, updates_per_iter=8, lagrange=dataclasses.replace(guided.lagrange, lr=4e-4)),
      # Seventh session: each action held for 2 env steps (SGAWPConfig.action_repeat), so
      # one decision moves the robot twice as far and the critics' action gaps grow; gamma
      # 0.99^k keeps the horizon in seconds, lambda's lr 2e-4 k its pace per env step; with
      # the guide at 0.3 and at 0.1; eighth session: k = 4, 5 and 10 (0.08, 0.1 and 0.2 s per
      # decision), whether the trend of k = 2 (a lower cost at a small lambda) goes on.
      **{f"guided-ar{k}{'' if w == 0.3 else f'-guide{w:g}'}": repeat(k, guide_weight=w)
         for k, w in ((2, 0.3), (2, 0.1), (4, 0.3), (5, 0.3))},
      "guided-ar10": ar10,  # the preset, = repeat(10)
      # Eighth session: the same with the actor's Lagrangian objective divided by
      # 1 + lambda (LearnerConfig.normalize_multiplier), so the guide keeps its weight
      # against lambda Q_c as lambda grows instead of fading.
      **{f"guided-ar2-norm{'' if w == 0.3 else f'-guide{w:g}'}": repeat(
          2, guide_weight=w, normalize_multiplier=True) for w in (0.3, 0.1)},
      # ... and, unnormalised, with the cost critic bootstrapped by the least-cost of 16
      # random actions and the policy's (LearnerConfig.cost_min_candidates): Q_c is then
      # the least cost reachable after an action, ~0 away from the hazards, so the cost
      # gradient acts only where an action commits the robot to a cost.
      **{f"guided-ar2-cmin{'' if w == 0.3 else f'-guide{w:g}'}": repeat(
          2, guide_weight=w, cost_min_candidates=16) for w in (0.3, 0.1)},
      # ... with lambda 5x faster (lr 2e-3): this Q_c is ~4x smaller than the policy's
      # (batch means ~1.8 against ~7 at 176k), and the test is whether a large lambda
      # still leaves the task alone.
      "guided-ar2-cmin-lam2e-3": repeat(2, lam_lr=2e-3, cost_min_candidates=16),
      # ... k = 5 with the multiplier's limit at the goal's 25 instead of the presets' 20.
      "guided-ar5-limit25": repeat(5, cost_limit=25.0),
      # Ninth session: the `guided-ar10` preset with each of its changes switched off
      # (`guided` is the preset without the repeat; `safe` without the last three).
      # The repeat without its rescaling: gamma 0.99 per decision (a 10x longer horizon
      # in seconds) and lambda's lr 2e-4 (10x slower per env step).
      "guided-ar10-unscaled": dataclasses.replace(
          ar10, task=dataclasses.replace(ar10.task, gamma=0.99),
          safety=dataclasses.replace(ar10.safety, gamma=0.99),
          lagrange=dataclasses.replace(ar10.lagrange, lr=2e-4)),
      "guided-ar10-no-guide": dataclasses.replace(
          ar10, safety_guided=False, safety=dataclasses.replace(ar10.safety, guide_weight=0.0)),
      "guided-ar10-no-det": dataclasses.replace(ar10, safety_deterministic=False),
      **without_each("guided-ar10", ar10),
      # Tenth session: 16 gradient updates of each learner per iteration instead of 4
      # (with the repeat an iteration is 32 decisions, so 4 updates was 0.125 per
      # transition), and on top the guide gated by the safety learner's own objective
      # (LearnerConfig.guide_gate).
      "guided-ar10-utd16": dataclasses.replace(ar10, updates_per_iter=16),
      "guided-ar10-utd16-gate": sgawp_preset("guided-ar10-utd16-gate"),  # the preset
      # Eleventh session: that preset with the multiplier's proportional term (a PI
      # multiplier, LagrangeConfig.kp), and with the multiplier at a quarter of its pace
      # (lr 5e-4, the `guided-ar10-utd16-gate-slowlam` preset).
      "guided-ar10-utd16-gate-kp0.005": dataclasses.replace(
          utd16_gate, lagrange=dataclasses.replace(utd16_gate.lagrange, kp=0.005)),
      "guided-ar10-utd16-gate-slowlam": sgawp_preset("guided-ar10-utd16-gate-slowlam"),
      # ... and Saute RL (SGAWPConfig.budget_in_state): the budget left in every obs, the
      # safety learner's reward -0.1 per env step once it is spent, no multiplier; with
      # the action repeat of 2 (so -0.2 per decision) and both guide weights.
      **{f"saute-ar2{'' if w == 0.3 else f'-guide{w:g}'}": dataclasses.replace(
          guided, action_repeat=2, safety_lagrangian=False, budget_in_state=True,
          budget_penalty=0.2, task=dataclasses.replace(guided.task, gamma=0.99 ** 2),
          safety=dataclasses.replace(guided.safety, gamma=0.99 ** 2, guide_weight=w))
         for w in (0.3, 0.1)},
      # Recovery RL's split: the safety actor a fixed-lambda recovery policy (lambda 10),
      # a short-horizon cost critic (0.95) bootstrapped with it, absolute admission.
      "safe-shield-recovery": dataclasses.replace(
          safe, shield=ShieldConfig(enabled=True, recovery_multiplier=10.0),
          safety=dataclasses.replace(safe.safety, cost_gamma=0.95)),
  }


def main() -> None:
  p = argparse.ArgumentParser()
  p.add_argument("--env", default="PointGoal1")
  p.add_argument("--seeds", type=int, default=3)
  p.add_argument("--seed", type=int, default=0, help="first seed; run i uses seed + i")
  p.add_argument("--total-steps", type=int, default=160_000)
  p.add_argument("--eval-every", type=int, default=32_000)
  p.add_argument("--out", default="runs/i11")
  p.add_argument("--only", nargs="*", default=None)
  a = p.parse_args()
  cfgs = variants()
  for name in a.only or list(cfgs):
    run = RunConfig(env=a.env, seeds=a.seeds, seed=a.seed, total_steps=a.total_steps,
                    log_every=16_000, eval_every=a.eval_every,
                    checkpoint_every=a.total_steps - a.total_steps % 16_000, eval_episodes=20)
    t = time.time()
    loop.train(run, "sgawp", cfgs[name], out=f"{a.out}/{a.env}_{name}", overwrite=True,
               tensorboard=False, progress=False)
    print(json.dumps({"name": name, "env": a.env, "wall_s": round(time.time() - t, 1)}),
          flush=True)


if __name__ == "__main__":
  main()
