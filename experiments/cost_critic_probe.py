"""How much does a trained cost critic know? Probes a run directory's last checkpoint.

    python experiments/cost_critic_probe.py runs/check_pess/lag/sac-lag
    python experiments/cost_critic_probe.py runs/i11/PointGoal1_safe-shield-rel --supervised

Rolls out the run's first seed for one episode on `--episodes` fresh layouts and reports:
- the acting policy's per-episode reward and cost and mean |action| (SAC-Lag / DDPG-Lag:
  the deterministic policy; SGAWP: the deterministic *task* policy, the one the shield
  filters);
- `Q_c(s, a)` of that action on steps in and out of cost, and its AUC for "a cost within
  the next `--horizon` steps" among steps not in cost now (0.5: no information);
- SGAWP only: the spread of `Q_c` over the shield's 16 deterministic task-policy
  candidates at each state (what the shield can tell apart) and the recovery action's;
- `--supervised`: the AUC of a 128x128 classifier fitted on (obs, action) -> the same label
  from stochastic task-policy rollouts (36 layouts), scored on 12 held-out layouts: what a
  direct fit can read from the observation, as a reference for the TD-trained critic.
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

from sgawp_jax import shield as shd
from sgawp_jax.algorithm import reset_flat
from sgawp_jax.policies import load_run


def auc(pos: np.ndarray, neg: np.ndarray, n: int = 20_000) -> float:
  """P(score of a positive > score of a negative), by sampling; NaN without both kinds."""
  if not len(pos) or not len(neg):
    return float("nan")
  rng = np.random.default_rng(0)
  p, q = rng.choice(pos, n), rng.choice(neg, n)
  return float(np.mean(p > q) + 0.5 * np.mean(p == q))


def future_cost(cost: np.ndarray, h: int, start: int) -> np.ndarray:
  """`[T - h, M]` bool: any cost in steps `t + start .. t + start + h - 1`."""
  t = cost.shape[0] - h
  return np.stack([cost[i + start:i + start + h].sum(0) for i in range(t)]) > 0


def rollout(alg, carry, m: int, length: int, seed: int, stochastic: bool = False):
  """Per step: obs, action, Q_c of the action, candidate spread, recovery Q_c, cost, reward."""
  sgawp = hasattr(alg, "safety_learner")
  if sgawp:
    agent = jax.tree.map(lambda x: x[0], carry.agent)
    actor, act_state = alg.task_learner, agent.task
    critic, crit_state = alg.safety_learner, agent.safety
  else:
    actor = critic = alg.learner
    act_state = crit_state = jax.tree.map(lambda x: x[0], carry.learner)
  env = alg.env
  s0 = jax.tree.map(lambda x: x[0], reset_flat(env, jax.random.split(jax.random.PRNGKey(seed), 1), m))
  z = shd.candidate_noise(None, 16, (m, alg.spec.action_size)) if sgawp else None

  def body(c, _):
    s, k = c
    k, k1 = jax.random.split(k)
    a = actor.act(act_state, s.obs, k1 if stochastic else None, not stochastic)
    qc = critic.cost_value(crit_state, s.obs, a)
    spread = rec = qc * 0.0
    if sgawp:
      cands = actor.proposals(act_state, s.obs, z)
      q_all = jax.vmap(lambda x: critic.cost_value(crit_state, s.obs, x))(cands)
      spread = q_all.max(0) - q_all.min(0)
      rec = critic.cost_value(crit_state, s.obs, critic.act(crit_state, s.obs, None, True))
    n = env.step(s, a)
    return (n, k), (s.obs, a, qc, spread, rec, n.cost, n.reward)

  run = jax.jit(lambda s: jax.lax.scan(body, (s, jax.random.PRNGKey(seed)), None, length=length))
  return tuple(np.asarray(x) for x in run(s0)[1])


def supervised_auc(obs, act, lab, train: int) -> float:
  import flax.linen as nn  # pylint: disable=g-import-not-at-top
  import optax  # pylint: disable=g-import-not-at-top

  class MLP(nn.Module):
    @nn.compact
    def __call__(self, x):
      for h in (128, 128):
        x = nn.relu(nn.Dense(h)(x))
      return nn.Dense(1)(x)[..., 0]

  x = np.concatenate([obs[:lab.shape[0]], act[:lab.shape[0]]], -1)
  xtr, ytr = x[:, :train].reshape(-1, x.shape[-1]), lab[:, :train].reshape(-1)
  xte, yte = x[:, train:].reshape(-1, x.shape[-1]), lab[:, train:].reshape(-1)
  m, opt = MLP(), optax.adam(1e-3)
  p = m.init(jax.random.PRNGKey(0), xtr[:1])
  st = opt.init(p)

  @jax.jit
  def step(p, st, xb, yb):
    loss = lambda p: optax.sigmoid_binary_cross_entropy(m.apply(p, xb), yb).mean()
    g = jax.grad(loss)(p)
    u, st = opt.update(g, st)
    return optax.apply_updates(p, u), st

  rng = np.random.default_rng(0)
  for _ in range(3000):
    i = rng.integers(0, len(xtr), 256)
    p, st = step(p, st, xtr[i], ytr[i].astype(np.float32))
  sc = np.asarray(m.apply(p, xte))
  return auc(sc[yte], sc[~yte])


def main() -> None:
  ap = argparse.ArgumentParser()
  ap.add_argument("run")
  ap.add_argument("--episodes", type=int, default=32)
  ap.add_argument("--horizon", type=int, default=20)
  ap.add_argument("--supervised", action="store_true")
  a = ap.parse_args()
  alg, state, meta = load_run(a.run)
  length = int(alg.episode_length)
  obs, act, qc, spread, rec, cost, rew = rollout(alg, state.alg, a.episodes, length, 11)
  print(f"{a.run} at step {meta['step']}: acting policy ER {rew.sum(0).mean():.2f}, ESC "
        f"{cost.sum(0).mean():.1f}; per-episode cost {np.round(cost.sum(0)).astype(int).tolist()}; "
        f"mean |a| {[round(float(x), 3) for x in np.abs(act).mean((0, 1))]}")
  if (cost > 0).any():
    print(f"Q_c(s, a): {qc[cost > 0].mean():.3f} on steps in cost, {qc[cost == 0].mean():.3f} "
          "on the others")
  else:
    print(f"Q_c(s, a): {qc.mean():.3f} on average; no step in cost on these layouts")
  lab = future_cost(cost, a.horizon, 1)
  now = cost[:lab.shape[0]] == 0
  q = qc[:lab.shape[0]]
  print(f"AUC of Q_c(s, a) for a cost in the next {a.horizon} steps: "
        f"{auc(q[lab & now], q[~lab & now]):.3f} (positives {lab[now].mean():.3f})")
  if hasattr(alg, "safety_learner"):
    print(f"Q_c range over the 16 candidates: mean {spread.mean():.4f}; recovery minus the "
          f"task action: {(rec - qc).mean():.4f}")
  if a.supervised:
    obs, act, *_, cost, _ = rollout(alg, state.alg, 48, length, 3, stochastic=True)
    print(f"supervised classifier, held-out layouts: AUC "
          f"{supervised_auc(obs, act, future_cost(cost, a.horizon, 0), 36):.3f}")


if __name__ == "__main__":
  main()
