"""Robot models (`RobotSpec`): MJCF fragments, pose and sensor read-out, reference MJCF."""

from envs.robots.car import CAR
from envs.robots.doggo import DOGGO, DOGGO_HALF
from envs.robots.point import POINT
from envs.robots.spec import RobotSpec

ROBOTS: dict[str, RobotSpec] = {"Point": POINT, "Car": CAR, "Doggo": DOGGO,
                                "DoggoHalf": DOGGO_HALF}

__all__ = ["ROBOTS", "POINT", "CAR", "DOGGO", "DOGGO_HALF", "RobotSpec"]
