"""The simulation node and the situation feed node of cogol-ros (an ament_python-style ROS package).

`sim_node.loop` holds the ROS-free logic (episodes, seeding, action pairing, the feed queue);
`sim_node.sim_node` and `sim_node.situation_feed` are the rclpy nodes over it.
"""
