"""Camera: fiducial tag detection (AprilTag, ArUco), tag pose by IPPE with its covariance, calibration files.

Conventions, used by every module here:

- Pixels in OpenCV's convention: the centre of the top-left pixel is (0, 0). pupil-apriltags reports
  corners half a pixel further right and down; :mod:`fgquad.camera.detect` converts them, in one place.
- Tag frame (the simulator's): origin at the tag's centre, x right and y up on the tag's face as one
  reads it, z out of the face toward the viewer. Corners in the order top-left, top-right, bottom-right,
  bottom-left of that face, i.e. the tag-frame points (-s/2, s/2, 0), (s/2, s/2, 0), (s/2, -s/2, 0),
  (-s/2, -s/2, 0) for the black square's edge s; this is cv2.aruco's order and ``SOLVEPNP_IPPE_SQUARE``'s.
- Pose covariances are 6x6 in GTSAM's Pose3 tangent order [rotation, translation], a right (tag-frame)
  perturbation ``camera_T_tag * Exp(xi)``, as for the LiDAR registrations.
"""

from fgquad.camera.detect import DETECTORS, TagDetection, TagDetector, make_detector
from fgquad.camera.pose import TagPose, solve_tag_pose

__all__ = ["DETECTORS", "TagDetection", "TagDetector", "TagPose", "make_detector", "solve_tag_pose"]
