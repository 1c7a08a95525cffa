"""LiDAR: point-cloud I/O and registration (open3d, KISS-ICP)."""
