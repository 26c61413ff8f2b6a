"""Situation data files: .npz (exact, self-describing) and CSV (the form real logs arrive in).

CSV layout, one row per step, header on line 1:

    episode,step,<channel>,...[,z_0,...]

* `episode`: an integer id; the rows of an episode are contiguous, episodes keep their file order.
* `step`: an integer; within an episode it starts at any value and increases by exactly 1 (a log may
  number steps from its own clock). `save_csv` writes episodes and steps from 0.
* one column per situation channel, in any order (`load_csv` with expected channels reorders them);
  values are finite floats, written with repr precision so a round trip is exact.
* optional z_0, z_1, ...: the latent z of generated data, constant within an episode.

Every episode must have the same number of steps. Anything else is a `SituationDataError` naming the file
and the 1-based line; nothing is skipped or repaired, except blank lines at the very end of the file.

Both formats then pass the value checks of `cogol_ros.data.checks` (the ranges the env declares: demand
>= 0, a calendar on the unit circle that advances), so a finite but impossible value is refused too.
"""
from __future__ import annotations

import csv
import io
import os
import zipfile
import zlib
from pathlib import Path
from typing import Sequence

import numpy as np

from cogol_ros.data.checks import check_values
from cogol_ros.data.situations import (RESERVED_COLUMNS, Z_COLUMN, SituationData, SituationDataError,
                                       _check_channel_names)
from cogol_ros.envs import get_spec, resolve_recorded_env

FORMAT_VERSION = 1
"""Version of the .npz layout; a reader refuses files from a newer version."""
NPZ_KEYS = {"format_version", "sequences", "channel_names", "env", "z"}
"""Keys an .npz may hold; "env" and "z" are absent when None."""

PathLike = str | os.PathLike


def _expected_channels(channels: Sequence[str] | None, env: str | None) -> tuple[str, ...] | None:
    """The channel list to enforce: the given one, else the env spec's, else None (take the file's)."""
    if channels is not None:
        return _check_channel_names(channels)
    return None if env is None else get_spec(env).situation_names


def _channel_order(found: Sequence[str], expected: Sequence[str] | None) -> list[int]:
    """Indices into `found` that give the expected channel order; a message if the sets differ."""
    if expected is None:
        return list(range(len(found)))
    missing = [n for n in expected if n not in found]
    unknown = [n for n in found if n not in expected]
    if missing or unknown:
        raise ValueError(f"channels do not match the expected ({', '.join(expected)}): "
                         f"missing [{', '.join(missing)}], unknown [{', '.join(unknown)}]")
    return [list(found).index(n) for n in expected]


# -- npz -------------------------------------------------------------------------------------------

def save_npz(data: SituationData, path: PathLike) -> None:
    """Write `data` to `path` exactly (compressed .npz, no pickled objects)."""
    arrays = {"format_version": np.array(FORMAT_VERSION, dtype=np.int64), "sequences": data.sequences,
              "channel_names": np.array(data.channel_names, dtype=np.str_)}
    if data.env is not None:
        arrays["env"] = np.array(data.env, dtype=np.str_)
    if data.z is not None:
        arrays["z"] = data.z
    with open(path, "wb") as f:  # a file object: np.savez would append ".npz" to a bare path
        np.savez_compressed(f, **arrays)


def _npz_array(npz, key: str, kinds: str, ndim: int, path: PathLike) -> np.ndarray:
    a = npz[key]
    if a.dtype.kind not in kinds or a.ndim != ndim:
        raise SituationDataError(f"{key!r} must be a {ndim}-D array of kind {kinds!r}, got {a.dtype} {a.shape}", path)
    return a


def load_npz(path: PathLike, expected_channels: Sequence[str] | None = None, env: str | None = None) -> SituationData:
    """Read an .npz written by `save_npz` (never unpickles). `expected_channels` (or the spec of `env`) must be the
    stored channel set and gives their order; `env` must match the stored env or fills it in when absent."""
    expected = _expected_channels(expected_channels, env)
    with open(path, "rb") as f:
        magic = f.read(4)
    if not magic:
        raise SituationDataError("empty file", path)
    if magic != b"PK\x03\x04":  # numpy would take anything else for a pickle and say so
        raise SituationDataError("not an .npz (zip) archive", path)
    try:
        npz = np.load(path, allow_pickle=False)
    except (ValueError, EOFError, zipfile.BadZipFile) as e:
        raise SituationDataError(f"not a situation .npz archive ({e})", path) from None
    with npz:
        keys = set(npz.files)
        missing = sorted({"format_version", "sequences", "channel_names"} - keys)
        unknown = sorted(keys - NPZ_KEYS)
        if missing or unknown:
            raise SituationDataError(f"keys missing [{', '.join(missing)}], unknown [{', '.join(unknown)}]", path)
        try:
            version = _npz_array(npz, "format_version", "iu", 0, path)
            if int(version) != FORMAT_VERSION:
                raise SituationDataError(f"format version {int(version)}, this reader knows {FORMAT_VERSION}", path)
            sequences = _npz_array(npz, "sequences", "fiu", 3, path)
            names = tuple(str(n) for n in _npz_array(npz, "channel_names", "U", 1, path))
            stored_env = str(_npz_array(npz, "env", "U", 0, path)) if "env" in keys else None
            stored_env = resolve_recorded_env(stored_env, names)  # a file of before: inventory for lost_sales
            z = _npz_array(npz, "z", "fiu", 2, path) if "z" in keys else None
        except SituationDataError:
            raise
        except (ValueError, zipfile.BadZipFile, zlib.error) as e:  # e.g. an object array (needs pickle)
            raise SituationDataError(f"unreadable array ({e})", path) from None
    if env is not None and stored_env is not None and env != stored_env:
        raise SituationDataError(f"holds data of env {stored_env!r}, expected {env!r}", path)
    try:
        stored = SituationData(sequences, names, z, stored_env if stored_env is not None else env)
        order = _channel_order(stored.channel_names, expected)
    except ValueError as e:
        raise SituationDataError(str(e), path) from None
    check_values(stored, path)  # rows are "sequence i, step t": an .npz has no lines
    if order == list(range(stored.dim)):
        return stored
    return SituationData(stored.sequences[:, :, order], tuple(names[i] for i in order), stored.z, stored.env)


# -- csv -------------------------------------------------------------------------------------------

def save_csv(data: SituationData, path: PathLike) -> None:
    """Write `data` in the CSV layout of this module (episodes and steps from 0, repr-precision floats)."""
    dz = 0 if data.z is None else data.z.shape[1]
    seqs = data.sequences.tolist()
    zs = [[repr(v) for v in row] for row in data.z.tolist()] if data.z is not None else [[]] * data.num_sequences
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow([*RESERVED_COLUMNS, *data.channel_names, *(f"z_{j}" for j in range(dz))])
        for i, (seq, z_cells) in enumerate(zip(seqs, zs)):
            w.writerows([i, t, *map(repr, c), *z_cells] for t, c in enumerate(seq))


def _int_cell(cell: str, column: str, path: PathLike, line: int) -> int:
    try:
        return int(cell)
    except ValueError:
        raise SituationDataError(f"{column} must be an integer, got {cell!r}", path, line) from None


def _float_cell(cell: str, column: str, path: PathLike, line: int) -> float:
    try:
        value = float(cell)
    except ValueError:
        raise SituationDataError(f"non-numeric value {cell!r} in column {column!r}", path, line) from None
    if not np.isfinite(value):
        raise SituationDataError(f"{column} is {cell.strip()}: values must be finite (no NaN or Inf)", path, line)
    return value


def _csv_rows(path: PathLike):
    """The header and (line, cells) of every record after it; blank lines are allowed only at the end."""
    raw = Path(path).read_bytes()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise SituationDataError(f"not UTF-8 text ({e.reason} at byte {e.start})", path,
                                 raw[:e.start].count(b"\n") + 1) from None
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)  # strict: a stray quote is an error
    rows = []
    try:
        for cells in reader:
            rows.append((reader.line_num, cells))
    except csv.Error as e:
        raise SituationDataError(f"unreadable CSV ({e})", path, reader.line_num) from None
    end = len(rows)
    while end and not rows[end - 1][1]:
        end -= 1
    for line, cells in rows[:end]:
        if not cells:
            raise SituationDataError("blank line inside the data", path, line)
    if not end:
        raise SituationDataError("empty file: expected a header line", path, 1)
    return rows[0][1], rows[1:end]


def _parse_header(header: list[str], expected: tuple[str, ...] | None, path: PathLike):
    """Column indices of episode, step, the channels (in output order) and z; the channel names."""
    cols = [c.strip() for c in header]
    for j, c in enumerate(cols):
        if not c:
            raise SituationDataError(f"column {j + 1} of the header has no name", path, 1)
    repeated = sorted({c for c in cols if cols.count(c) > 1})
    if repeated:
        raise SituationDataError(f"repeated columns in the header: {', '.join(repeated)}", path, 1)
    absent = [c for c in RESERVED_COLUMNS if c not in cols]
    if absent:
        raise SituationDataError(f"header lacks the {' and '.join(absent)} column (the header must be "
                                 f"episode,step,<channels>)", path, 1)
    z_cols = sorted((int(m.group(1)), j) for j, c in enumerate(cols) if (m := Z_COLUMN.match(c)))
    if [k for k, _ in z_cols] != list(range(len(z_cols))):
        raise SituationDataError(f"z columns must be z_0..z_{len(z_cols) - 1}, got "
                                 f"{', '.join(cols[j] for _, j in z_cols)}", path, 1)
    channel_cols = [j for j, c in enumerate(cols) if c not in RESERVED_COLUMNS and not Z_COLUMN.match(c)]
    if not channel_cols:
        raise SituationDataError("header has no situation channel columns", path, 1)
    try:
        order = _channel_order([cols[j] for j in channel_cols], expected)
    except ValueError as e:
        raise SituationDataError(str(e), path, 1) from None
    channel_cols = [channel_cols[i] for i in order]
    return (cols.index("episode"), cols.index("step"), channel_cols, [j for _, j in z_cols],
            tuple(cols[j] for j in channel_cols), cols)


def load_csv(path: PathLike, expected_channels: Sequence[str] | None = None, env: str | None = None) -> SituationData:
    """Read situation sequences from a CSV in this module's layout.

    `expected_channels` (or, when None, the spec of `env`) is the exact set of channel columns the file must have
    and the order of the result; without either the file's channel columns are taken in file order.
    `env` is recorded in the result. z comes from z_* columns, else it is None.
    """
    expected = _expected_channels(expected_channels, env)
    header, rows = _csv_rows(path)
    ep_j, step_j, ch_js, z_js, names, cols = _parse_header(header, expected, path)
    if not rows:
        raise SituationDataError("no data rows after the header", path, 2)
    episodes: list[dict] = []  # id, first and last line, values, z
    seen: set[int] = set()
    for line, cells in rows:
        if len(cells) != len(cols):
            raise SituationDataError(f"{len(cells)} cells, the header has {len(cols)} columns", path, line)
        ep = _int_cell(cells[ep_j], "episode", path, line)
        step = _int_cell(cells[step_j], "step", path, line)
        values = [_float_cell(cells[j], cols[j], path, line) for j in ch_js]
        z = [_float_cell(cells[j], cols[j], path, line) for j in z_js]
        if not episodes or ep != episodes[-1]["id"]:
            if ep in seen:
                raise SituationDataError(f"episode {ep} appears again after other episodes: the rows of an "
                                         "episode must be contiguous", path, line)
            seen.add(ep)
            episodes.append({"id": ep, "first": line, "last": line, "values": [values], "z": z, "step": step,
                             "lines": [line], "steps": [step]})
            continue
        cur = episodes[-1]
        if step != cur["step"] + 1:
            lo, hi = cur["step"] + 1, step - 1
            gap = "steps must increase by 1 (out of order or repeated)" if hi < lo \
                else f"step {lo} is missing" if hi == lo else f"steps {lo}..{hi} are missing"
            raise SituationDataError(f"step {step} follows step {cur['step']} in episode {ep}: {gap}", path, line)
        if z != cur["z"]:
            raise SituationDataError(f"z changes within episode {ep} ({cur['z']} -> {z}): z is one value per "
                                     "episode", path, line)
        cur["values"].append(values)
        cur["lines"].append(line)
        cur["steps"].append(step)
        cur["step"], cur["last"] = step, line
    first = episodes[0]
    for e in episodes[1:]:
        if len(e["values"]) != len(first["values"]):
            raise SituationDataError(f"episode {e['id']} (lines {e['first']}-{e['last']}) has {len(e['values'])} "
                                     f"steps but episode {first['id']} has {len(first['values'])}: all episodes must "
                                     "have the same length", path, e["first"])
    z_all = np.array([e["z"] for e in episodes]) if z_js else None
    try:
        data = SituationData(np.array([e["values"] for e in episodes]), names, z_all, env)
    except ValueError as e:
        raise SituationDataError(str(e), path) from None

    def locate(i: int, t: int | None) -> tuple[int, str]:
        e = episodes[i]
        if t is None:
            return e["first"], f"episode {e['id']} (lines {e['first']}-{e['last']})"
        return e["lines"][t], f"episode {e['id']}, step {e['steps'][t]}"

    check_values(data, path, locate)
    return data


# -- by suffix -------------------------------------------------------------------------------------

def _format(path: PathLike) -> str:
    suffix = Path(path).suffix.lower()
    if suffix not in (".npz", ".csv"):
        raise ValueError(f"{path}: unknown situation data format {suffix!r}; use .npz or .csv")
    return suffix


def save(data: SituationData, path: PathLike) -> None:
    """`save_npz` or `save_csv` by the suffix of `path`."""
    (save_npz if _format(path) == ".npz" else save_csv)(data, path)


def load(path: PathLike, expected_channels: Sequence[str] | None = None, env: str | None = None) -> SituationData:
    """`load_npz` or `load_csv` by the suffix of `path`; `expected_channels` and `env` as there."""
    return (load_npz if _format(path) == ".npz" else load_csv)(path, expected_channels, env)
