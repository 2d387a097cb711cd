"""Checkpoints: leaves keyed by tree path, empty leaves, refusals naming what differs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgawp_jax.training import checkpoint as ckpt


def _state():
  return {"w": jnp.arange(3.0), "empty": jnp.zeros((0,)), "inner": {"b": jnp.ones((2, 2))}}


def test_roundtrip_keeps_values_and_empty_leaves(tmp_path):
  c = ckpt.Checkpointer(str(tmp_path), max_to_keep=1, meta={})
  c.save(2, _state())
  got, step = c.restore(jax.eval_shape(_state))
  assert step == 2 and got["empty"].shape == (0,)
  np.testing.assert_array_equal(got["w"], jnp.arange(3.0))
  np.testing.assert_array_equal(got["inner"]["b"], jnp.ones((2, 2)))
  assert [p for p, _ in ckpt.leaf_paths(_state())] == ["empty", "inner/b", "w"]


def test_changed_structure_names_the_leaves(tmp_path):
  c = ckpt.Checkpointer(str(tmp_path), max_to_keep=1, meta={})
  c.save(1, _state())
  other = lambda: {"w": jnp.arange(4.0), "inner": {"c": jnp.ones((2, 2))}}
  with pytest.raises(ValueError, match=r"missing: inner/c; unexpected: inner/b; "
                                       r"other shape: w"):
    c.restore(jax.eval_shape(other))


def test_leaves_under_a_prefix_can_come_from_a_fresh_state(tmp_path):
  """A policy saved beside an env state of an older layout: the strict restore names
  the env leaves; with `fresh` they come from the fresh tree and the rest from disk."""
  c = ckpt.Checkpointer(str(tmp_path), max_to_keep=1, meta={})
  c.save(1, {"alg": {"env": {"x": jnp.ones(3)}, "agent": {"w": jnp.arange(3.0)}}})
  new = lambda: {"alg": {"env": {"x": jnp.zeros(4), "y": jnp.zeros(2)},
                         "agent": {"w": jnp.zeros(3)}}}
  with pytest.raises(ckpt.StructureMismatch) as e:
    c.restore(jax.eval_shape(new))
  assert sorted(e.value.paths) == ["alg/env/x", "alg/env/y"]
  fresh = {"alg": {"env": {"x": jnp.full(4, 7.0), "y": jnp.full(2, 8.0)},
                   "agent": {"w": jnp.zeros(3)}}}
  got, _ = c.restore(jax.eval_shape(new), fresh=fresh, fresh_prefix="alg/env/")
  np.testing.assert_array_equal(got["alg"]["agent"]["w"], jnp.arange(3.0))  # from disk
  np.testing.assert_array_equal(got["alg"]["env"]["x"], jnp.full(4, 7.0))  # fresh
  np.testing.assert_array_equal(got["alg"]["env"]["y"], jnp.full(2, 8.0))
  with pytest.raises(ckpt.StructureMismatch):  # the rest is still checked
    c.restore(jax.eval_shape(lambda: {"alg": {"env": {}, "agent": {"w": jnp.zeros(5)}}}),
              fresh={"alg": {"env": {}, "agent": {"w": jnp.zeros(5)}}}, fresh_prefix="alg/env/")


def test_other_format_and_missing_step_are_refused(tmp_path, monkeypatch):
  monkeypatch.setattr(ckpt, "FORMAT_VERSION", ckpt.FORMAT_VERSION - 1)
  old = ckpt.Checkpointer(str(tmp_path), max_to_keep=1, meta={})
  old.save(1, _state())
  old.close()
  monkeypatch.undo()
  new = ckpt.Checkpointer(str(tmp_path), max_to_keep=1, meta={})
  with pytest.raises(ValueError, match="has format"):
    new.restore(jax.eval_shape(_state))
  with pytest.raises(FileNotFoundError, match="no checkpoint at step 9"):
    new.restore(jax.eval_shape(_state), step=9)
  with pytest.raises(FileNotFoundError, match="no checkpoint in"):
    ckpt.Checkpointer(str(tmp_path / "none"), 1, {}).restore(jax.eval_shape(_state))


def test_a_save_that_did_not_happen_raises(tmp_path):
  c = ckpt.Checkpointer(str(tmp_path), max_to_keep=2, meta={})
  c.save(5, _state())
  with pytest.raises(RuntimeError, match="was not written"):
    c.save(3, _state())  # orbax skips a step older than its latest
