"""The stack's bringup, above the library and the node packages (as nav2_bringup stands above nav2's servers).

`stack`: the one description of the node stack, `cogol up` and the launch file `launch/cogol.launch.py`
(`ros2 launch cogol_bringup cogol.launch.py`); `demo`: `cogol demo`, each env's scenario run through the stack;
`commands`: the `cogol up` and `cogol demo` subcommands, registered with the `cogol` CLI as plugins
(the `cogol.commands` entry points, read by `cogol_ros.cli`).
"""
