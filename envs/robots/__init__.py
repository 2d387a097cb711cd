"""Robot models: MJCF fragment, sensors computed from MJX data, action mapping."""

from envs.robots.point import POINT

ROBOTS = {"Point": POINT}

__all__ = ["ROBOTS", "POINT"]
