"""ROS 2 bridge: EZREAL's streams as rmw_zenoh topics on the same Zenoh, so RViz2, rosbag2 and the
`ros2` CLI see the robot with no DDS bridge in between (docs/ros2.md)."""
