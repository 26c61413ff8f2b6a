# The cogol-ros topic contract, machine-readable. msgs_doc/README.md is the prose of the same contract;
# tests check the running nodes against this file (topic names, types, QoS, publishers).
version: 1
qos:
  control:   {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
  events:    {reliability: reliable, durability: transient_local, history: keep_last, depth: 10}
  feed:      {reliability: reliable, durability: volatile, history: keep_last, depth: 100}
  diagnostics: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
topics:
  state:
    type: sensor_msgs/msg/JointState
    publisher: sim_node
    qos: control
    rate: one per step (lockstep) or the sim rate (realtime, default 1/dt)
    stamp: the step stamp of s_t; header.frame_id is the episode tag (ep<seed>.<run>)
    fields: per-env layout (layouts.<env>.state)
  situation:
    type: sensor_msgs/msg/JointState
    publisher: sim_node
    qos: control
    rate: one per step
    stamp: the step stamp of c_t (same stamp as the state of that step); header.frame_id is the episode tag (ep<seed>.<run>)
    fields: name = situation channels, position = values
  belief:
    type: sensor_msgs/msg/JointState
    publisher: belief_node
    qos: control
    rate: one per situation message
    stamp: the header of the situation it was computed from (stamp and episode tag)
    fields: name = b.mean0..b.mean{d-1}, b.var0..b.var{d-1}; position = values
  action:
    type: sensor_msgs/msg/JointState
    publisher: policy_node
    qos: control
    rate: one per step
    stamp: the step stamp of the state it answers; header.frame_id is the episode tag (ep<seed>.<run>)
    fields: name = actuated joints (layouts.<env>.action), effort = values in action units
  action_cmd:
    type: std_msgs/msg/Float64MultiArray
    publisher: policy_node
    qos: control
    rate: one per action
    fields: data = the same values as action.effort, in layouts.<env>.action order (ros2_control forward_command_controller)
  reward:
    type: sensor_msgs/msg/JointState
    publisher: sim_node
    qos: control
    rate: one per step
    stamp: the step stamp of (s_t, a_t, c_t) it rewards
    fields: name = [reward, <reward terms>], position = values
  episode:
    type: std_msgs/msg/String
    publisher: sim_node
    qos: events
    rate: two per episode
    fields: 'data = JSON {"event": "begin"|"end", "episode": tag, "stamp": [sec, nanosec] of the first/last step, "z": [...], "seed": int, "return": float (end), "steps": int (end), "safe_actions": int (end)}'
  situation_in:
    type: sensor_msgs/msg/JointState
    publisher: external feed (situation_feed node or the user's)
    subscriber: sim_node with situation_source:=external
    qos: feed
    fields: name = situation channels (any order, all present), position = values; header.stamp must increase
  situation_in_raw:
    type: std_msgs/msg/Float64MultiArray
    publisher: external feed, unstamped
    subscriber: sim_node with situation_source:=external
    qos: feed
    fields: data = values in the situation channel order; taken in arrival order
  /diagnostics:
    type: diagnostic_msgs/msg/DiagnosticArray
    publisher: every node
    qos: diagnostics
    rate: 1 Hz
    fields: one DiagnosticStatus per node; values = rates, rejected messages, timeouts, safe actions, inference latency p50/p99
layouts:
  tracking:
    state: {joints: [robot], position: [robot], velocity: [robot], maps_to: ['robot_cos = cos(position)', 'robot_sin = sin(position)', 'robot_vel = velocity']}
    situation: [target_cos, target_sin]
    action: [robot]
  cheetah-goal:
    state: {joints: [rootx, rootz, rooty, bthigh, bshin, bfoot, fthigh, fshin, ffoot], position: all, velocity: all}
    situation: [goal_x]
    action: [bthigh, bshin, bfoot, fthigh, fshin, ffoot]
  inventory:
    state: {joints: state channel names (onhand_*, pipeline_*), position: all, velocity: none}
    situation: demand channels then calendar channels (see cogol_ros.envs.inventory)
    action: order-up-to targets (order_up_to_*, inventory position after ordering, units) by default; order channels (order_*, units) with env_kwargs action=order_quantity
    action_cmd: 'the order placed per SKU (order_*, units; clip(target - position, 0, max_order) for a target), published by sim_node, one per step: what a warehouse system receives'
