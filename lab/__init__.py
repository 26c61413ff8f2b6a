"""The lab beside the library: the experiments of docs/results.md (`reproduce`), the research checks of trained
models (`checks`), the scripts that produced the other measurements (`lab/scripts/`) and the result files
(`lab/results/`). It imports the library (`cogol_ros`) and the bringup (`cogol_bringup`, for the experiment that
runs the node stack); neither imports it (`tests/test_layout.py`). `cogol reproduce` and `cogol stats` are its
subcommands, registered with the `cogol` CLI as plugins (`commands`, the `cogol.commands` entry points)."""
