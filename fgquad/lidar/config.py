"""LiDAR configuration: preprocessing, scan registration, gating and global registration.

Defaults are the paper's where it gives a value (range 0.5-10 m, clusters of fewer than 30
points removed) and otherwise what ``benchmarks/lidar_speed.py`` and the real scan pairs in
``../shared/data/lidar`` were measured with.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from fgquad.config_base import ConfigModel as _Model


class DeskewConfig(_Model):
    """Motion compensation; a scan without per-point times or without poses is used as it is."""

    enabled: bool = True
    time_field: str = "time"  # the per-point field holding seconds since the sweep start
    bin_s: float = Field(0.0005, ge=0.0)  # points grouped by time in bins this long share a pose (0: one per point)


class RangeCropConfig(_Model):
    enabled: bool = True
    min_range_m: float = Field(0.5, ge=0.0)
    max_range_m: float = Field(10.0, gt=0.0)

    @model_validator(mode="after")
    def _ordered(self) -> RangeCropConfig:
        if self.min_range_m >= self.max_range_m:
            raise ValueError("min_range_m must be below max_range_m")
        return self


class GroundConfig(_Model):
    """Ground segmentation in the LiDAR frame (z up).

    ``max_ground_z_m``: a point above this height in the LiDAR frame is never ground, whatever
    the segmenter says (Patchwork++ labels patches of a ceiling ground when the floor near the
    sensor is not seen).
    """

    enabled: bool = True
    method: Literal["patchworkpp", "ransac"] = "patchworkpp"
    sensor_height_m: float = Field(0.45, gt=0.0)  # LiDAR above the ground: Patchwork++'s prior
    max_ground_z_m: float = 0.0
    ransac_distance_m: float = Field(0.05, gt=0.0)
    ransac_iterations: int = Field(200, ge=10)
    max_tilt_deg: float = Field(20.0, gt=0.0, le=90.0)  # the RANSAC plane's normal from +z
    seed: int = 0


class ClusterConfig(_Model):
    """Small-cluster removal by connected components of occupied voxels (26-neighbourhood)."""

    enabled: bool = True
    min_points: int = Field(30, ge=1)
    voxel_m: float = Field(0.25, gt=0.0)


class DownsampleConfig(_Model):
    enabled: bool = True
    voxel_m: float = Field(0.1, gt=0.0)


class LidarPreprocessConfig(_Model):
    """The preprocessing steps, run in this order: deskew, range crop, ground, clusters, downsample."""

    deskew: DeskewConfig = Field(default_factory=DeskewConfig)
    range_crop: RangeCropConfig = Field(default_factory=RangeCropConfig)
    ground: GroundConfig = Field(default_factory=GroundConfig)
    clusters: ClusterConfig = Field(default_factory=ClusterConfig)
    downsample: DownsampleConfig = Field(default_factory=DownsampleConfig)


class NdtConfig(_Model):
    """NDT, open3d's ``registration_ndt`` formulation (``fgquad.lidar.ndt``); 1 m cells and 10 points per
    cell agree best with the reference transforms of both real pairs (``tests/test_lidar_registration.py``)."""

    voxel_m: float = Field(1.0, gt=0.0)
    min_points_per_voxel: int = Field(10, ge=3)
    # per pass. The gated objective is not smooth: Gauss-Newton keeps taking ~1 mm steps and often runs to
    # 60 without the 1e-8 stops firing; 30 bounds the time (p99) with the errors of 60 on both real pairs and
    # on lidar_mapping's visible surfaces (20: one scan 1.6 -> 9.1 cm there; benchmarks/lidar_registration_accuracy.py)
    max_iterations: int = Field(30, ge=1)
    outlier_threshold: float = Field(9.0, gt=0.0)
    # a pass stops once an update is shorter than this (|[ω rad, v m]|): 1 mm / 0.06°, below the scans' 3-4 mm
    # p50 error. At open3d's 1e-8 the ~1 mm steps of the non-smooth objective ran every pass to max_iterations:
    # on lidar_mapping (visible map, 104 scans from 5 cm / 1 deg) NDT p50 11.1 -> 6.7 ms, error p50 0.35 / 0.35 cm,
    # max 1.61 / 1.57 cm (benchmarks/lidar_registration_accuracy.py --visible-map; docs/lidar_speed.md)
    transformation_epsilon: float = Field(1e-3, gt=0.0)
    # ... or once the mean objective changes by less than this fraction. Not loosened with the step: at 1e-3 it
    # stopped the coarse pass early on one lidar_mapping scan, which ended 7.4 cm off (1.6 cm at 1e-8 to 1e-5)
    relative_objective: float = Field(1e-8, gt=0.0)
    # each cell's covariance eigenvalues floored at this fraction of its largest (open3d's default)
    covariance_regularization: float = Field(1e-3, gt=0.0, lt=1.0)
    # a first pass with this looser floor (None: one pass): from a 5 cm / 1 deg guess on lidar_mapping's
    # visible surfaces, max error 15 -> 9 cm, NEES 67 -> 6 (benchmarks/lidar_registration_accuracy.py --visible-map)
    coarse_covariance_regularization: float | None = Field(1e-2, gt=0.0, lt=1.0)
    # the first pass scores every k-th source point: on lidar_mapping / lidar_room from 5 cm / 1 deg, 2 costs
    # 0.6-0.7x the time at the same p50 error (visible map max 8.4 -> 1.6 cm, all surfaces 13.6 -> 13.7 cm)
    # (benchmarks/lidar_registration_accuracy.py, docs/lidar_speed.md)
    coarse_stride: int = Field(2, ge=1)


class GicpConfig(_Model):
    """GICP: small_gicp (the default, faster than open3d's on the same points:
    ``benchmarks/lidar_speed.py``) or open3d's ``registration_generalized_icp``."""

    backend: Literal["small_gicp", "open3d"] = "small_gicp"
    max_correspondence_m: float = Field(0.5, gt=0.0)  # 1 m biases small_gicp on the outdoor pair by ~0.4 deg
    max_iterations: int = Field(50, ge=1)
    covariance_neighbors: int = Field(20, ge=5)  # small_gicp: the source points' covariances
    rotation_epsilon_deg: float = Field(0.1, gt=0.0)  # small_gicp's convergence: an update below both
    translation_epsilon_m: float = Field(1e-3, gt=0.0)
    # 1: with the other core busy, OpenMP's 2 threads spin-wait and one registration takes 5x longer
    # (benchmarks/lidar_speed.py)
    num_threads: int = Field(1, ge=1)


class CovarianceConfig(_Model):
    """The registration covariance from the point-to-plane Hessian at the converged pose."""

    max_correspondence_m: float = Field(0.5, gt=0.0)  # an inlier for the Hessian and the fitness
    sigma_floor_m: float = Field(0.005, gt=0.0)  # the noise floor under the inlier RMSE
    regularisation: float = Field(1e-9, ge=0.0)  # added to H, relative to its largest eigenvalue
    # multiplies H^-1: neighbouring residuals are correlated, so H^-1 is optimistic. 10: the mean NEES of
    # GICP scan-to-map poses on the simulated lidar_mapping log is 65 with scale 1 (6 if honest);
    # checked on lidar_room, a log it was not chosen on: 97, i.e. ~10 with this scale
    # (benchmarks/lidar_registration_accuracy.py)
    scale: float = Field(10.0, gt=0.0)
    # A translation direction whose information (rotation marginalised) is below this fraction of the
    # strongest one is degenerate: its information is removed, so a plain corridor constrains nothing
    # along itself (Zhang, Kaess & Singh, ICRA 2016). Chosen between the two scene kinds measured:
    # corridor.yaml scans 0.0013-0.002 away from its end walls, lidar_room.yaml >= 0.13 (all scans);
    # 0 disables (benchmarks/lidar_degeneracy.py)
    degeneracy_ratio: float = Field(0.01, ge=0.0, lt=1.0)


class RegistrationConfig(_Model):
    # GICP (small_gicp) by default: on a map sampled from every surface it is ~13x more accurate than NDT
    # (0.48 vs 6.3 cm p50 on lidar_mapping: benchmarks/lidar_registration_accuracy.py); NDT, the paper's
    # method, stays selectable and is now the faster per scan (benchmarks/lidar_speed.py, docs/lidar_speed.md)
    method: Literal["ndt", "gicp"] = "gicp"
    min_source_points: int = Field(50, ge=6)
    map_voxel_m: float = Field(0.1, gt=0.0)  # PointMap downsampling
    normal_radius_m: float = Field(0.5, gt=0.0)
    # 50 neighbours: with 20, the 3 cm range noise tilts the normals and gives a corridor scan spurious
    # information along the corridor (sigma 13 mm there; 40 mm with 50, 1.4 mm across either way)
    normal_max_nn: int = Field(50, ge=3)
    ndt: NdtConfig = Field(default_factory=NdtConfig)
    gicp: GicpConfig = Field(default_factory=GicpConfig)
    covariance: CovarianceConfig = Field(default_factory=CovarianceConfig)


class GateConfig(_Model):
    """Acceptance of a registration: enough overlap and consistent with the prediction."""

    min_fitness: float = Field(0.5, ge=0.0, le=1.0)
    max_mahalanobis2: float = Field(22.46, gt=0.0)  # chi-square, 6 DoF, p = 0.001


class GlobalRegistrationConfig(_Model):
    """FPFH + RANSAC, repeated with different seeds; confident only when the runs agree."""

    voxel_m: float = Field(0.25, gt=0.0)
    normal_radius_factor: float = Field(2.0, gt=0.0)  # x voxel_m
    feature_radius_factor: float = Field(5.0, gt=0.0)  # x voxel_m
    distance_factor: float = Field(1.5, gt=0.0)  # RANSAC inlier distance, x voxel_m
    ransac_max_iterations: int = Field(100_000, ge=100)
    ransac_confidence: float = Field(0.999, gt=0.0, lt=1.0)
    n_runs: int = Field(3, ge=2)
    seed: int = 0
    refine: Literal["ndt", "gicp"] = "gicp"
    min_fitness: float = Field(0.6, ge=0.0, le=1.0)
    agreement_translation_m: float = Field(0.2, gt=0.0)
    agreement_rotation_deg: float = Field(3.0, gt=0.0)
    min_eigenvalue_ratio: float = Field(1e-6, ge=0.0)  # smallest / largest Hessian eigenvalue
    # a candidate whose up (from the estimator's gravity) is further than this from the map's z is
    # discarded (global_register): a map from fgquad map has z up. Roll and pitch are known to
    # ~0.5 deg. null for a map whose z is not up (one from a tool that keeps a tilted sensor's frame)
    max_tilt_deg: float | None = Field(5.0, gt=0.0, le=180.0)
