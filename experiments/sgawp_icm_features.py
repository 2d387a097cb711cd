"""Do the ICM features shrink when the forward loss trains the encoder through phi(s')?

    python experiments/sgawp_icm_features.py

3,000 ICM updates (default CuriosityConfig, beta 0.8) on synthetic transitions
(obs [12] ~ N(0, 1), action [2] ~ U(-1, 1), s' = s + a W), with and without
`stop_target_grad`; prints the mean feature norm, the forward and the inverse error.
"""
import jax, jax.numpy as jnp, numpy as np
from sgawp_jax import curiosity as icm
from sgawp_jax.buffer import Transition
from sgawp_jax.config import CuriosityConfig
from sgawp_jax.learners import Spec
from sgawp_jax.networks import ICM
spec = Spec(12, 2)
W = jax.random.normal(jax.random.PRNGKey(9), (2, 12)) * 0.3
def batch(k):
  k1, k2 = jax.random.split(k)
  o = jax.random.normal(k1, (128, 12)); a = jax.random.uniform(k2, (128, 2), minval=-1, maxval=1)
  return Transition(obs=o, action=a, reward=jnp.zeros(128), cost=jnp.zeros(128), next_obs=o + a @ W,
                    terminated=jnp.zeros(128, bool), truncated=jnp.zeros(128, bool), policy=jnp.zeros(128, jnp.int8))
for stop in (False, True):
  cfg = CuriosityConfig(stop_target_grad=stop)
  st = icm.init(jax.random.PRNGKey(0), spec, cfg)
  @jax.jit
  def run(st, k):
    def body(s, kk):
      s, m = icm.update(s, batch(kk)); return s, m["icm_forward"]
    return jax.lax.scan(body, st, jax.random.split(k, 3000))
  st, fwd = run(st, jax.random.PRNGKey(1))
  b = batch(jax.random.PRNGKey(2))
  f = ICM(cfg.hidden, cfg.feature_dim, 2).apply(st.params, b.obs, method=lambda m, x: m.encoder(x))
  _, inv = icm._errors(st.params, st, b)
  print(f"stop_target_grad={stop}: mean |phi(s)| {float(jnp.linalg.norm(f, axis=-1).mean()):.4f}, forward error {float(fwd[-100:].mean()):.2e}, inverse error {float(inv.mean()):.4f}")
