"""The algorithms `sgawp train --algo NAME` knows: name -> config class, default config and
constructor. Every entry implements the contract in `sgawp_jax.training.algorithm`.

    sgawp                SGAWP (task + conservative safety learner; `--combo` picks the pair)
    ppo, ppo-lag         PPO, and PPO with a Lagrange multiplier on a cost value
    trpo, trpo-lag       TRPO, and TRPO-Lag
    cpo, pcpo            constrained policy optimisation, and its projection variant
    focops, cup          first-order constrained updates on PPO's epochs
    ppo-pid, trpo-pid    PPO / TRPO with the PID Lagrangian multiplier
    ppo-et, trpo-et      PPO / TRPO with early termination at the cost limit
    sac, sac-lag         SAC, and SAC with a cost critic and a multiplier
    ddpg, ddpg-lag       DDPG, and DDPG-Lag
    td3, td3-lag         TD3, and TD3-Lag
The -lag and td3 entries follow OmniSafe's off-policy navigation recipe
(`baselines.offpolicy.reference_fields`).

Modules are imported when an entry is used, so `sgawp --help` stays fast.
"""

from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass
from typing import Any, Callable


@dataclass(frozen=True)
class AlgoSpec:
  """One registry entry: `default()` gives its config, `build(env, cfg, ...)` the algorithm."""

  name: str
  module: str
  cls: str
  config_cls: str
  defaults: dict[str, Any]
  doc: str
  named: str | None = None
  """`module:function` giving the entry's named configs (`combo_name=`, `preset_name=`)."""

  def _get(self, attr: str) -> Any:
    return getattr(importlib.import_module(self.module), attr)

  @property
  def config_type(self) -> type:
    return self._get(self.config_cls)

  def default(self) -> Any:
    """The entry's default config (its class's defaults plus this entry's overrides)."""
    cfg = self.config_type()
    over = {k: v(cfg) if callable(v) else v for k, v in self.defaults.items()}
    return dataclasses.replace(cfg, **over)

  def build(self, env: Any, config: Any, *, episode_length: int | None,
            eval_episodes: int) -> Any:
    config.validate()
    return self._get(self.cls)(env, config, episode_length=episode_length,
                               eval_episodes=eval_episodes)


def _learner(algo: str, **fields: Any) -> Callable[[Any], Any]:
  return lambda cfg: dataclasses.replace(cfg.learner, algo=algo, **fields)


def _reference(algo: str) -> dict[str, Callable[[Any], Any]]:
  """The off-policy reference recipe's fields (`baselines.offpolicy.reference_fields`),
  computed when the entry is used (so the registry imports nothing up front)."""
  def field(name: str) -> Callable[[Any], Any]:
    return lambda cfg: importlib.import_module(_OFF).reference_fields(algo)[name]
  names = ("learner", "num_envs", "updates_per_iter", "learning_starts", "buffer", "lagrange",
           "lagrange_steps_per_iter", "lagrange_warmup_steps", "cost_window", "stagger_groups")
  return {n: field(n) for n in names}


_ON, _OFF = "sgawp_jax.baselines", "sgawp_jax.baselines.offpolicy"
ALGOS: dict[str, AlgoSpec] = {s.name: s for s in [
    AlgoSpec("sgawp", "sgawp_jax.sgawp.agent", "SGAWP", "SGAWPConfig", {},
             "SGAWP: task learner + conservative safety learner, shared buffer",
             named="sgawp_jax.sgawp.presets:named_config"),
    AlgoSpec("ppo", f"{_ON}.ppo", "PPO", "PPOConfig", {"lagrangian": False}, "PPO"),
    AlgoSpec("ppo-lag", f"{_ON}.ppo", "PPO", "PPOConfig", {"lagrangian": True},
             "PPO with a Lagrange multiplier on the cost advantage"),
    AlgoSpec("trpo", f"{_ON}.trpo", "TRPO", "TRPOConfig", {"lagrangian": False}, "TRPO"),
    AlgoSpec("trpo-lag", f"{_ON}.trpo", "TRPO", "TRPOConfig", {"lagrangian": True},
             "TRPO with a Lagrange multiplier on the cost advantage"),
    AlgoSpec("cpo", f"{_ON}.cpo", "CPO", "CPOConfig", {},
             "CPO: the step's constrained dual solved in closed form, infeasible recovery"),
    AlgoSpec("pcpo", f"{_ON}.cpo", "PCPO", "PCPOConfig", {},
             "PCPO: TRPO's step projected onto the linearised cost constraint"),
    AlgoSpec("focops", f"{_ON}.first_order", "FOCOPS", "FOCOPSConfig", {},
             "FOCOPS: the first-order constrained step in policy space, projected back"),
    AlgoSpec("cup", f"{_ON}.first_order", "CUP", "CUPConfig", {},
             "CUP: a PPO step on the reward, then a projection that lowers the cost"),
    AlgoSpec("ppo-pid", f"{_ON}.ppo", "PPO", "PPOConfig",
             {"lagrangian": True, "multiplier": "pid"},
             "PPO with the PID Lagrangian multiplier (OmniSafe's CPPOPID)"),
    AlgoSpec("trpo-pid", f"{_ON}.trpo", "TRPO", "TRPOConfig",
             {"lagrangian": True, "multiplier": "pid"},
             "TRPO with the PID Lagrangian multiplier (OmniSafe's TRPOPID)"),
    AlgoSpec("ppo-et", f"{_ON}.ppo", "PPO", "PPOConfig",
             {"lagrangian": False, "early_termination": True},
             "PPO on episodes terminated once their cost exceeds the limit"),
    AlgoSpec("trpo-et", f"{_ON}.trpo", "TRPO", "TRPOConfig",
             {"lagrangian": False, "early_termination": True},
             "TRPO on episodes terminated once their cost exceeds the limit"),
    AlgoSpec("sac", _OFF, "OffPolicy", "OffPolicyConfig",
             {"learner": _learner("sac"), "lagrangian": False}, "SAC"),
    AlgoSpec("sac-lag", _OFF, "OffPolicy", "OffPolicyConfig",
             {**_reference("sac"), "lagrangian": True},
             "SAC with a cost critic and a Lagrange multiplier (OmniSafe's recipe)"),
    AlgoSpec("ddpg", _OFF, "OffPolicy", "OffPolicyConfig",
             {"learner": _learner("ddpg"), "lagrangian": False}, "DDPG"),
    AlgoSpec("ddpg-lag", _OFF, "OffPolicy", "OffPolicyConfig",
             {**_reference("ddpg"), "lagrangian": True},
             "DDPG with a cost critic and a Lagrange multiplier (OmniSafe's recipe)"),
    AlgoSpec("td3", _OFF, "OffPolicy", "OffPolicyConfig",
             {**_reference("td3"), "lagrangian": False},
             "TD3: twin critics, target smoothing, delayed actor (OmniSafe's recipe)"),
    AlgoSpec("td3-lag", _OFF, "OffPolicy", "OffPolicyConfig",
             {**_reference("td3"), "lagrangian": True},
             "TD3 with a cost critic and a Lagrange multiplier (OmniSafe's recipe)"),
]}


def names() -> list[str]:
  return list(ALGOS)


def get(name: str) -> AlgoSpec:
  """The entry for `name`; ValueError naming the valid choices."""
  if name not in ALGOS:
    raise ValueError(f"unknown algorithm {name!r}; choose one of {', '.join(ALGOS)}")
  spec = ALGOS[name]
  try:
    importlib.import_module(spec.module)
  except ModuleNotFoundError as e:
    raise ValueError(f"algorithm {name!r} is not available in this install ({e})") from e
  return spec


def resolve(name: str, *, combo: str | None = None, preset: str | None = None) -> Any:
  """The config `--algo name [--combo C | --preset P]` starts from: the entry's default,
  or its named config. The one place where combo and preset names are resolved (the CLI
  and sweep files both call it); ValueError on a bad name or a name the entry lacks."""
  spec = get(name)
  if combo is None and preset is None:
    return spec.default()
  if spec.named is None:
    what = "--combo" if combo is not None else "--preset"
    raise ValueError(f"{what} applies to an algorithm with named configs (sgawp), not {name!r}")
  module, fn = spec.named.split(":")
  return getattr(importlib.import_module(module), fn)(combo_name=combo, preset_name=preset)
