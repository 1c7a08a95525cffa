"""Fiducial tag detection behind one interface: pupil-apriltags for AprilTag families, cv2.aruco for ArUco.

Every backend returns :class:`TagDetection` with corners in OpenCV's pixel convention (the centre of
the top-left pixel at (0, 0)) and in one order: the tag's top-left, top-right, bottom-right,
bottom-left corner as one reads the tag (the package docstring's tag frame). The AprilTag library
puts pixel centres at (0.5, 0.5) instead; :func:`apriltag_to_opencv_px` is the one place that
converts (docs/camera.md shows the measurement that fixes the sign).

``make_detector(family)`` picks the backend from the family name: AprilTag names (``tag36h11``, ...)
go to pupil-apriltags, OpenCV dictionary names (``DICT_4X4_50``, ``DICT_APRILTAG_36h11``, ...) to
cv2.aruco; ``backend="aruco"`` also runs the AprilTag families that OpenCV has (for comparison,
``benchmarks/tag_detection.py``).
"""

from __future__ import annotations

import contextlib
import logging
import time
import weakref
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from fgquad.errors import CameraError

log = logging.getLogger(__name__)

# the AprilTag library's pixel-centre offset: its (0.5, 0.5) is OpenCV's (0, 0)
APRILTAG_PIXEL_OFFSET_PX = 0.5
# pupil-apriltags lists the corners the other way round, from the top-right: ours = pupil[_PUPIL_ORDER]
_PUPIL_ORDER = [1, 0, 3, 2]

APRILTAG_FAMILIES = ("tag36h11", "tag25h9", "tag16h5", "tagCircle21h7", "tagCircle49h12",
                     "tagStandard41h12", "tagStandard52h13", "tagCustom48h12")
# AprilTag families that OpenCV's aruco module also has
_ARUCO_APRILTAG = {"tag16h5": "DICT_APRILTAG_16h5", "tag25h9": "DICT_APRILTAG_25h9",
                   "tag36h10": "DICT_APRILTAG_36h10", "tag36h11": "DICT_APRILTAG_36h11"}


@dataclass(frozen=True)
class TagDetection:
    """One detected tag.

    Attributes:
        tag_id: the tag's id in its family.
        family: the family or dictionary name it was detected with.
        corners_px: (4, 2) corners [px], OpenCV's pixel convention, order top-left, top-right,
            bottom-right, bottom-left of the tag's face (module docstring).
        decision_margin: pupil-apriltags' decoding margin (higher is surer); NaN from cv2.aruco.
        hamming: bits corrected while decoding; None where the backend does not say (cv2.aruco).
        detect_time_s: wall time of the detector on the whole image this tag was found in [s].
        backend: the backend's name in :data:`DETECTORS`.
    """

    tag_id: int
    family: str
    corners_px: np.ndarray
    decision_margin: float
    hamming: int | None
    detect_time_s: float
    backend: str


class TagDetector(Protocol):
    """Detects the tags of one family in a grayscale image."""

    family: str

    def detect(self, image: np.ndarray) -> list[TagDetection]:
        """All tags of the family in ``image`` (H x W uint8 grayscale, or BGR which is converted)."""
        ...


def apriltag_to_opencv_px(corners_px: np.ndarray) -> np.ndarray:
    """Corners from the AprilTag library's pixel convention (pixel centres at +0.5) to OpenCV's."""
    return np.asarray(corners_px, dtype=np.float64) - APRILTAG_PIXEL_OFFSET_PX


def as_gray(image: np.ndarray) -> np.ndarray:
    """A contiguous uint8 grayscale copy or view of ``image`` (grayscale, BGR or BGRA).

    Raises:
        CameraError: an image that is not 2-D grayscale or 3/4-channel, or not 8-bit.
    """
    import cv2

    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise CameraError(f"expected an 8-bit image, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] in (3, 4):
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    elif image.ndim != 2:
        raise CameraError(f"expected a grayscale or colour image, got shape {image.shape}")
    return np.ascontiguousarray(image)


class PupilAprilTagDetector:
    """AprilTag 3 through pupil-apriltags.

    Args:
        family: an AprilTag family (:data:`APRILTAG_FAMILIES`).
        quad_decimate: detect quads on an image decimated by this factor (the corners are refined on
            the full image; 2 is the library's default).
        nthreads: threads of the C detector.
        refine_edges: fit the quad's edges on the full-resolution gradient.
        decode_sharpening: sharpening of the decoded bits.
    """

    name = "apriltag"

    def __init__(self, family: str = "tag36h11", quad_decimate: float = 2.0, nthreads: int = 1,
                 refine_edges: bool = True, decode_sharpening: float = 0.25) -> None:
        if family not in APRILTAG_FAMILIES:
            raise CameraError(f"unknown AprilTag family {family!r} (known: {', '.join(APRILTAG_FAMILIES)})")
        from pupil_apriltags import Detector

        self.family = family
        self._detector = Detector(families=family, nthreads=nthreads, quad_decimate=quad_decimate,
                                  refine_edges=int(refine_edges), decode_sharpening=decode_sharpening)
        weakref.finalize(self, release_pupil_detector, self._detector)

    def detect(self, image: np.ndarray) -> list[TagDetection]:
        gray = as_gray(image)
        t0 = time.perf_counter()
        found = self._detector.detect(gray)
        dt = time.perf_counter() - t0
        return [TagDetection(tag_id=int(d.tag_id), family=self.family,
                             corners_px=apriltag_to_opencv_px(np.asarray(d.corners)[_PUPIL_ORDER]),
                             decision_margin=float(d.decision_margin), hamming=int(d.hamming),
                             detect_time_s=dt, backend=self.name) for d in found]


def release_pupil_detector(detector: Any) -> None:
    """Free a ``pupil_apriltags.Detector`` in the safe order: the detector, then its tag families.

    pupil-apriltags' own ``__del__`` frees the families first while the detector still reads
    them when it is destroyed: a use after free that segfaults now and then (pupil-labs/apriltags
    issue 46; the fix upstream of its fork, duckietown/lib-dt-apriltags PR 26, is this order).
    Afterwards its ``__del__`` does nothing. Safe to call twice.
    """
    ptr = getattr(detector, "tag_detector_ptr", None)
    if ptr is None:
        return
    lib = detector.libc
    lib.apriltag_detector_destroy.restype = None
    lib.apriltag_detector_destroy(ptr)
    detector.tag_detector_ptr = None
    for family, tf in detector.tag_families.items():
        destroy = getattr(lib, f"{family}_destroy", None)
        if destroy is not None:
            destroy.restype = None
            destroy(tf)
    detector.tag_families = {}


@contextlib.contextmanager
def pupil_detector(**kwargs: Any) -> Iterator[Any]:
    """A raw ``pupil_apriltags.Detector(**kwargs)``, released in the safe order (``release_pupil_detector``)."""
    from pupil_apriltags import Detector

    detector = Detector(**kwargs)
    try:
        yield detector
    finally:
        release_pupil_detector(detector)


class ArucoTagDetector:
    """OpenCV's ``cv2.aruco.ArucoDetector``.

    Args:
        family: an OpenCV dictionary name (``DICT_4X4_50``, ...) or an AprilTag family OpenCV has
            (``tag36h11`` means ``DICT_APRILTAG_36h11``).
        refinement: corner refinement: ``"subpix"`` (cv2.cornerSubPix, OpenCV's pixel convention),
            ``"apriltag"`` (OpenCV's port of the AprilTag quad fit, which keeps the AprilTag pixel
            convention and is converted like pupil-apriltags' corners) or ``"none"`` (integer contour
            corners).
    """

    name = "aruco"
    _REFINEMENTS = ("subpix", "apriltag", "none")

    def __init__(self, family: str = "DICT_4X4_50", refinement: str = "subpix") -> None:
        import cv2

        dictionary_name = _ARUCO_APRILTAG.get(family, family)
        if not dictionary_name.startswith("DICT_") or not hasattr(cv2.aruco, dictionary_name):
            raise CameraError(f"unknown ArUco dictionary {family!r} (e.g. DICT_4X4_50, DICT_APRILTAG_36h11)")
        if refinement not in self._REFINEMENTS:
            raise CameraError(f"unknown corner refinement {refinement!r} (known: {', '.join(self._REFINEMENTS)})")
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = {"subpix": cv2.aruco.CORNER_REFINE_SUBPIX, "none": cv2.aruco.CORNER_REFINE_NONE,
                                         "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG}[refinement]
        self.family = family
        self.refinement = refinement
        self._detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary_name)), params)

    def detect(self, image: np.ndarray) -> list[TagDetection]:
        gray = as_gray(image)
        t0 = time.perf_counter()
        corners, ids, _ = self._detector.detectMarkers(gray)
        dt = time.perf_counter() - t0
        if ids is None:
            return []
        out = []
        for c, tag_id in zip(corners, np.ravel(ids)):  # OpenCV 4 gives ids (N, 1), OpenCV 5 (N,)
            c = np.asarray(c, dtype=np.float64).reshape(4, 2)
            if self.refinement == "apriltag":
                c = apriltag_to_opencv_px(c)
            out.append(TagDetection(tag_id=int(tag_id), family=self.family, corners_px=c, decision_margin=float("nan"),
                                    hamming=None, detect_time_s=dt, backend=self.name))
        return out


DETECTORS: dict[str, Callable[..., TagDetector]] = {"apriltag": PupilAprilTagDetector, "aruco": ArucoTagDetector}


def backend_for(family: str) -> str:
    """The default backend of a family: pupil-apriltags for AprilTag families, cv2.aruco for ``DICT_*``."""
    return "aruco" if family.startswith("DICT_") else "apriltag"


def make_detector(family: str = "tag36h11", backend: str | None = None, **options: object) -> TagDetector:
    """A detector for ``family`` (backend from :func:`backend_for` unless given).

    Args:
        family: tag family or dictionary name.
        backend: a key of :data:`DETECTORS`, or None for the family's default.
        **options: the backend's constructor options.

    Raises:
        CameraError: an unknown backend or family.
    """
    backend = backend or backend_for(family)
    if backend not in DETECTORS:
        raise CameraError(f"unknown tag detector backend {backend!r} (known: {', '.join(DETECTORS)})")
    return DETECTORS[backend](family, **options)
