"""The simulation, situation feed and recorder nodes of cogol-ros (an ament_python-style ROS package).

`sim_node.loop` holds the sim's ROS-free logic (episodes, seeding, action pairing, the feed queue) and
`sim_node.feed` the feed's (its configuration and stream of values); `sim_node.sim_node`,
`sim_node.situation_feed` and `sim_node.recorder` are the rclpy nodes, run by `node_runtime`.
"""
