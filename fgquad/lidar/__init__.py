"""LiDAR: preprocessing (``preprocess``: deskew, range crop, Patchwork++ ground, small clusters, voxels),
scan registration with a Hessian covariance, gating and global registration (``registration``), the
``fgquad register`` command (``register_cli``); open3d is imported only through ``open3d_loader``."""
