"""Robot kinematics from a URDF (pinocchio), joints and feet mapped by name."""

from fgquad.robot.model import ReachError, RobotModel, load_robot, resolve_urdf

__all__ = ["ReachError", "RobotModel", "load_robot", "resolve_urdf"]
