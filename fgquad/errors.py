"""Error types. The CLI turns every FgquadError into one line on stderr."""


class FgquadError(Exception):
    """Base of every error a user can cause (bad file, bad config, bad name)."""


class ConfigError(FgquadError):
    """An invalid or unknown configuration key or value."""


class LogError(FgquadError):
    """A log file that is missing, truncated, corrupt or lacks a required topic."""


class RobotError(FgquadError):
    """An unknown robot, URDF, foot frame or joint name."""


class EstimatorError(FgquadError):
    """An unknown estimator name or an estimator that cannot start on the given data."""


class EvalError(FgquadError):
    """Trajectories that cannot be scored (no overlap with ground truth, too short)."""


class OutputError(FgquadError):
    """An output folder or file that cannot be created or written."""


class LidarError(FgquadError):
    """A point cloud or map that is missing, empty, non-finite or too small to register."""


class CameraError(FgquadError):
    """An image, camera calibration or tag family that is missing, unreadable or malformed."""
