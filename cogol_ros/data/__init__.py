"""Offline situation data: sequences c_1:T generated from an env's situation process or read from logs.

`generate` samples the situation process of an environment without any agent; `load`/`save` read and
write .npz (exact, with channel names, env, z and a format version) and CSV (episode, step, one column
per channel: the form a demand history or a sensor log arrives in). Loaded values must lie in the ranges
their env declares (`checks`: demand >= 0, calendars on the unit circle that advance). `from_history`
turns a warehouse's long-format export (date, sku, quantity rows) into inventory situations. Bad files
raise `SituationDataError` naming the file and the line.
"""
from cogol_ros.data.files import FORMAT_VERSION, load, load_csv, load_npz, save, save_csv, save_npz
from cogol_ros.data.situations import SituationData, SituationDataError, concat, generate
from cogol_ros.data.history import DailyHistory, History, HistoryConfig, daily_history, from_history

__all__ = ["FORMAT_VERSION", "DailyHistory", "History", "HistoryConfig", "SituationData", "SituationDataError", "concat",
           "daily_history", "from_history", "generate", "load", "load_csv", "load_npz", "save", "save_csv", "save_npz"]
