# The cogol-ros topic contract, machine-readable. msgs_doc/README.md is the prose of the same contract;
# tests check the running nodes against this file (topic names, types, QoS, publishers).
version: 1
qos:
  # control: volatile. A subscriber hears the messages published after it matched, never an old step: a robot
  # driver that joins late must not replay stale commands. Nothing of a run is lost all the same, because no
  # first message goes out before the subscribers it must reach are matched: the sim waits for its listeners
  # (wait_for, and every subscriber it sees on the graph) before its first step, and the belief and policy nodes
  # hold their first belief/action until theirs are matched (node_runtime.startup). Keep last 1000: a reliable
  # publisher's room for messages a matched subscriber has not acknowledged yet.
  control:   {reliability: reliable, durability: volatile, history: keep_last, depth: 1000}
  events:    {reliability: reliable, durability: transient_local, history: keep_last, depth: 10}
  # feed: publishers keep the last 1000 unacknowledged messages; the sim's subscriptions keep all. A burst of up
  # to 1000 messages ahead of the sim is queued whole; beyond that the publisher's history drops the oldest,
  # which the sim's reader is told (message-lost event) and counts as lost_<topic> on /diagnostics.
  feed:      {reliability: reliable, durability: volatile, history: keep_last, depth: 1000, subscriber_history: keep_all, burst: 1000}
  diagnostics: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}
  # fleet: the batches of a company's series (issue 34), megabytes each at 10,000 series: lockstep has one day in
  # flight, so a short history bounds what a slow reader makes a publisher keep
  fleet:     {reliability: reliable, durability: volatile, history: keep_last, depth: 8}
topics:
  state:
    type: sensor_msgs/msg/JointState
    publisher: sim_node
    qos: control
    late_joiner: 'nothing old: the next step''s state'
    rate: one per step (lockstep) or the sim rate (realtime, default 1/dt)
    stamp: the step stamp of s_t; header.frame_id is the episode tag (ep<seed>.<run>)
    fields: per-env layout (layouts.<env>.state)
  situation:
    type: sensor_msgs/msg/JointState
    publisher: sim_node
    qos: control
    late_joiner: 'nothing old: the next step''s situation'
    rate: one per step
    stamp: the step stamp of c_t (same stamp as the state of that step); header.frame_id is the episode tag (ep<seed>.<run>)
    fields: name = situation channels, position = values
  belief:
    type: sensor_msgs/msg/JointState
    publisher: belief_node
    qos: control
    late_joiner: 'nothing old: the next belief'
    rate: one per situation message
    stamp: the header of the situation it was computed from (stamp and episode tag)
    fields: name = b.mean0..b.mean{d-1}, b.var0..b.var{d-1}; position = values
  action:
    type: sensor_msgs/msg/JointState
    publisher: policy_node
    qos: control
    late_joiner: 'nothing old: the next action (never a stale command)'
    rate: one per step
    stamp: the step stamp of the state it answers; header.frame_id is the episode tag (ep<seed>.<run>), with '|safe:<reason>' appended (timeout, nonfinite, invalid) when the policy node sends the safe action
    fields: name = actuated joints (layouts.<env>.action), effort = values in action units
  action_cmd:
    type: std_msgs/msg/Float64MultiArray
    publisher: policy_node (tracking, cheetah-goal); sim_node (inventory, lost_sales, where the policy node publishes none)
    qos: control
    late_joiner: 'nothing old: the next command or order'
    rate: one per action (policy_node); one per step, after the step (sim_node, inventory, lost_sales)
    fields: data = the same values as action.effort, in layouts.<env>.action order (ros2_control forward_command_controller); inventory = layouts.inventory.action_cmd (the order placed per SKU)
  reward:
    type: sensor_msgs/msg/JointState
    publisher: sim_node
    qos: control
    late_joiner: 'nothing old: the next step''s reward'
    rate: one per step
    stamp: the step stamp of (s_t, a_t, c_t) it rewards
    fields: name = [reward, <reward terms>], position = values
  warehouse:
    type: sensor_msgs/msg/JointState
    publisher: sim_node (inventory and lost_sales only)
    subscriber: kpi_node, recorder, a warehouse dashboard
    qos: control
    late_joiner: 'nothing old: the next day''s terms'
    rate: one per step, after the step
    stamp: the step stamp of (s_t, a_t, c_t), as the reward of that day; header.frame_id is the episode tag
    fields: name = <term>.sku<i> term-major (layouts.inventory.warehouse), position = units of that day
  kpi:
    type: sensor_msgs/msg/JointState
    publisher: kpi_node (inventory and lost_sales only)
    qos: control
    late_joiner: 'nothing old: the next day''s KPIs'
    rate: one per step (once the warehouse and reward messages of the day are both in)
    stamp: the step stamp of the day it includes; header.frame_id is the episode tag
    fields: name = layouts.inventory.kpi, position = the episode's KPIs so far (cogol_ros.inventory.kpi.InventoryKPI, reset per episode tag)
  episode:
    type: std_msgs/msg/String
    publisher: sim_node
    qos: events
    late_joiner: 'the last 10 events, so the begin event of the running episode (its env, layout names, z, seed)'
    rate: two per episode
    fields: 'data = JSON {"event": "begin"|"end", "episode": tag, "stamp": [sec, nanosec] of the first/last step, "z": [...], "seed": int, "return": float (end), "steps": int (end), "safe_actions": int (end, every safe action applied), "safe_actions_by": {"sim": int, "policy": int} (end, who produced them)}'
  situation_in:
    type: sensor_msgs/msg/JointState
    publisher: external feed (situation_feed node or the user's)
    subscriber: sim_node with situation_source:=external
    qos: feed
    late_joiner: 'nothing old'
    fields: name = situation channels (any order, all present), position = values within the declared ranges (layouts.<env>.situation_ranges); header.stamp must increase and be at most max_stamp_ahead (default 1 s) ahead of the sim's clock
  situation_in_raw:
    type: std_msgs/msg/Float64MultiArray
    publisher: external feed, unstamped
    subscriber: sim_node with situation_source:=external
    qos: feed
    late_joiner: 'nothing old'
    fields: data = values in the situation channel order, within the declared ranges; taken in arrival order
  fleet_series:
    type: std_msgs/msg/String
    publisher: fleet_sim
    subscriber: fleet_agent, recorder
    qos: events
    late_joiner: 'the last 10 series sets, so the current one'
    rate: one at the first day, then one per day a series joins or leaves
    fields: 'data = JSON {"fleet": 1, "version": v, "day": d, "ids": ["WH/SKU" per slot], "active": [slots], "warehouses": [...], "state_channels": [...], "situation_channels": [...], "joined": [slots], "left": [slots], "info": {date, days, lead_time, penalty, holding_cost, warmup}} (cogol_ros.deploy.fleet_contract.SeriesSet)'
  fleet_state:
    type: std_msgs/msg/Float64MultiArray
    publisher: fleet_sim
    subscriber: fleet_agent
    qos: fleet
    late_joiner: 'nothing old: the next day'
    rate: one per day
    fields: 'layout.dim = [{label: "series@<version>:<day>", size: slots, stride: slots x channels}, {label: "<state channels>,<situation channels>" comma separated, size: channels, stride: channels}]; data = slots x channels, row j = slot j of series set <version> (inactive slots too)'
  fleet_action:
    type: std_msgs/msg/Float64MultiArray
    publisher: fleet_agent
    subscriber: fleet_sim, recorder
    qos: fleet
    late_joiner: 'nothing old: the next day''s orders'
    rate: one per fleet_state
    fields: 'layout as fleet_state, channels "order,safe": the order per slot (whole units >= 0, 0 for inactive slots) and 1 where the agent held the slot on the safe order (bad input row, non-finite output)'
  fleet_demand:
    type: std_msgs/msg/Float64MultiArray
    publisher: fleet_feed (ros2 run sim_node fleet_feed, replaying the company), or the user's
    subscriber: fleet_sim with demand_source:=feed
    qos: fleet
    late_joiner: 'nothing old'
    fields: 'layout as fleet_state, channels "demand": the day''s demand per slot (whole units >= 0); a bad row holds that series for the day'
  fleet_outcome:
    type: std_msgs/msg/Float64MultiArray
    publisher: fleet_sim
    subscriber: recorder, cogol report
    qos: fleet
    late_joiner: 'nothing old: the next day''s terms'
    rate: one per day, after the step
    fields: 'layout as fleet_state, channels "sales,demand,lost_units,arrived,ordered,on_hand,profit,held" (cogol_ros.deploy.fleet_contract.OUTCOME_CHANNELS)'
  fleet_kpi:
    type: std_msgs/msg/Float64MultiArray
    publisher: fleet_sim
    subscriber: recorder, a company dashboard
    qos: fleet
    late_joiner: 'nothing old: the next day''s KPIs'
    rate: one per day
    fields: 'layout.dim[0].size = slots + warehouses + 1: one row per slot, then per warehouse (the series set''s order), then the total; channels "profit,profit_per_day,fill_rate,lost_units,stock_value,demand,sales,days,held_days" (KPI_CHANNELS), to date over scored days'
  /diagnostics:
    type: diagnostic_msgs/msg/DiagnosticArray
    publisher: every node
    qos: diagnostics
    late_joiner: 'nothing old: the next status (1 Hz)'
    rate: 1 Hz
    fields: one DiagnosticStatus per node; values = rates, rejected messages, timeouts, safe actions, inference latency p50/p99
layouts:
  tracking:
    state: {joints: [robot], position: [robot], velocity: [robot], maps_to: ['robot_cos = cos(position)', 'robot_sin = sin(position)', 'robot_vel = velocity']}
    situation: [target_cos, target_sin]
    situation_ranges: {unit_circles: [[target_cos, target_sin]]}
    action: [robot]
  cheetah-goal:
    state: {joints: [rootx, rootz, rooty, bthigh, bshin, bfoot, fthigh, fshin, ffoot], position: all, velocity: all}
    situation: [goal_x]
    situation_ranges: {}
    action: [bthigh, bshin, bfoot, fthigh, fshin, ffoot]
  inventory:
    state: {joints: state channel names (onhand_*, pipeline_*, forecast_* with env_kwargs action=days_of_cover), position: all, velocity: none}
    situation: demand channels then calendar channels (see cogol_ros.envs.inventory)
    situation_ranges: {ranges: {'demand_*': [0, .inf]}, unit_circles: [[calendar_cos, calendar_sin]]}
    action: order-up-to targets (order_up_to_*, inventory position after ordering, units) by default; order channels (order_*, units) with env_kwargs action=order_quantity; days of cover of the state's forecast through today (cover_*, days) with action=days_of_cover
    action_cmd: 'the order placed per SKU (order_*, units; clip(target - position, 0, max_order) for a target), published by sim_node, one per step: what a warehouse system receives'
    warehouse: '[sales.sku<i>, demand.sku<i>, lost_units.sku<i>, arrived.sku<i>, ordered.sku<i>, on_hand.sku<i>] (each term for every SKU i < k, then the next term; units of the day, on_hand after it; sim_node.kpis.warehouse_names)'
    kpi: '[fill_rate.sku<i>, cycle_service_level.sku<i>, profit, fill_rate, cycle_service_level, mean_on_hand, days] (per SKU, then pooled over the SKUs; episode to date; sim_node.kpis.kpi_names)'
  lost_sales:
    env: lost_sales (cogol_ros.envs.lost_sales_env; files of before name it as inventory with env_kwargs model=lost_sales, read as lost_sales)
    state: {joints: [onhand, in_transit_1, .., in_transit_9, lead_time, penalty, holding], position: all, velocity: none}
    situation: 'last period''s [sales, stockout, cycle_length, cycle_position] (observation=censored, the default; sales = demand only where stock was left) or [demand, cycle_length, cycle_position] (observation=demand)'
    situation_ranges: {}
    action: '[order] (units, rounded to a whole unit, in [0, max_order])'
    action_cmd: 'the order placed (units), published by sim_node, one per step'
    warehouse: '[sales.sku0, demand.sku0, lost_units.sku0, arrived.sku0, ordered.sku0, on_hand.sku0] (one SKU; on_hand at the period''s end, what its holding cost counts)'
    kpi: '[fill_rate.sku0, cycle_service_level.sku0, profit, fill_rate, cycle_service_level, mean_on_hand, days] (profit in the literature''s form, p x sales - h x on hand, episode to date)'
    reward: 'name = [reward, then every period term of cogol_ros.envs.lost_sales_env.period_terms: demand, sales, lost_units, arrived, ordered, on_hand, cost, profit, revenue, ordering_cost, holding_cost, lost_sales_cost, lost_margin]; reward = -cost'
