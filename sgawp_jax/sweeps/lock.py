"""Per-cell locks and the stall watchdog of `sgawp sweep` (`sgawp_jax.sweeps.runner`).

A lock is a file `<cell dir>.lock` created with O_CREAT|O_EXCL, holding the owner's host,
pid and start time; its mtime is the heartbeat (touched on every metrics row).
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time
from typing import Any


def _side(d: str, suffix: str) -> str:
  return d.rstrip("/") + suffix


LOCK_STALE_S = 900.0
"""A lock whose owner has not written a row for this long is taken over (another host's
crashed process); on the same host a dead pid frees the lock at once."""


def _pid_alive(pid: int) -> bool:
  try:
    os.kill(pid, 0)
  except ProcessLookupError:
    return False
  except PermissionError:
    return True
  return True


def acquire(d: str) -> bool:
  """Takes the cell's lock; False if a live process holds it."""
  os.makedirs(os.path.dirname(d), exist_ok=True)
  path = _side(d, ".lock")
  me = json.dumps({"host": socket.gethostname(), "pid": os.getpid(), "time": time.time()})
  for _ in range(2):
    try:
      fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
      try:
        with open(path) as f:
          held = json.load(f)
        age = time.time() - os.path.getmtime(path)
      except (FileNotFoundError, json.JSONDecodeError, ValueError):
        continue  # released (or being written) meanwhile: try again
      same_host = held.get("host") == socket.gethostname()
      if (same_host and not _pid_alive(int(held.get("pid", -1)))) or age > LOCK_STALE_S:
        # Rename, not remove: of two processes taking over, only one rename succeeds.
        try:
          os.rename(path, f"{path}.stale.{os.getpid()}")
          os.remove(f"{path}.stale.{os.getpid()}")
        except FileNotFoundError:
          pass
        continue
      return False
    with os.fdopen(fd, "w") as f:
      f.write(me)
    return True
  return False


def release(d: str) -> None:
  try:
    os.remove(_side(d, ".lock"))
  except FileNotFoundError:
    pass


class Watchdog:
  """Ends this process if a cell makes no progress (no metrics row) for `limit` seconds:
  a hung program must not hold the cell's lock, or a shared machine, forever. It records
  the cell as failed first, so a re-run skips it unless --retry-failed."""

  def __init__(self, limit: float, on_stall: Any):
    self.limit, self.on_stall, self.last = limit, on_stall, time.time()
    self._stop = threading.Event()
    threading.Thread(target=self._run, daemon=True).start()

  def beat(self) -> None:
    self.last = time.time()

  def stop(self) -> None:
    self._stop.set()

  def _run(self) -> None:
    while not self._stop.wait(min(30.0, self.limit / 4)):
      if time.time() - self.last > self.limit:
        self.on_stall(time.time() - self.last)
        os._exit(3)  # pylint: disable=protected-access
