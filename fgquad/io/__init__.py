"""Log I/O: MCAP reading and writing in the ROS 2 schema, TUM trajectories."""
