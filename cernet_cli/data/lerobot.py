"""LeRobotDataset v3.0 folders: export a cernet dataset to one, import one into a cernet dataset.

The layout, as the LeRobot project documents it (docs "LeRobotDataset v3.0", lerobot/datasets/utils.py)::

    meta/info.json                                  schema (features: dtype, shape, names), fps,
                                                    codebase_version "v3.0", path templates, totals
    meta/stats.json                                 per feature: min, max, mean, std, count
    meta/tasks.parquet                              task strings (the pandas index "task") -> task_index
    meta/episodes/chunk-000/file-000.parquet        one row per episode: episode_index, tasks, length,
                                                    data/chunk_index, data/file_index,
                                                    dataset_from_index, dataset_to_index, stats/...
    data/chunk-{chunk:03d}/file-{file:03d}.parquet  the frames, many episodes per file (<= 100 MB),
                                                    at most 1000 files per chunk folder

One episode per demonstration; its task is its class label.  Frame columns written:

    observation.ee_pos       float32 (3,)  x, y, z: the measured tip position, metres, base frame
    observation.state        float32 (J,)  the joint positions (rad), named, where recorded
    action                   float32 (3,)  x, y, z: the commanded tip target (m), where there is one
    observation.sample_time  float32 (1,)  the measured sample time (s since the episode's start), where recorded
    timestamp                float32 (1,)  frame_index / fps (LeRobot's nominal clock)
    frame_index, episode_index, index, task_index   int64 (1,)

Episode columns beside LeRobot's own (meta/episodes), where the dataset's take records have them
(``Dataset.takes``: ``cernet record`` writes both)::

    recorded_at  string  the wall clock at the take's first sample, ISO 8601 with the time zone (null: unknown)
    sitting      int64   the session that recorded it (0: the file's first; a resumed recording: one more)

Import reads them back from the episode index (v3.0 parquet, v2.1 episodes.jsonl); a dataset
without them imports with no take records: one sitting, no times.

Written with pyarrow only (no lerobot dependency).  Import reads v3.0 and v2.1 folders.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from cernet_cli import readers
from cernet_cli.constants import DT, MAX_STEPS, STEPS_PER_LETTER
from cernet_cli.data.dataset import Dataset, DatasetError
from cernet_cli.files import atomic_folder, json_text, write_json

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk folder
DATA_FILE_MB = 100  # largest data file
VIDEO_FILE_MB = 200
MAX_TEMPLATE = 1024  # longest data_path template
MAX_SPEC_WIDTH = 32  # widest field a data_path's format spec may ask for (LeRobot's are :03d, :06d)
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EE_KEY, STATE_KEY, ACTION_KEY, TIME_KEY = "observation.ee_pos", "observation.state", "action", "observation.sample_time"
XYZ = ["x", "y", "z"]
INDEX_KEYS = ("frame_index", "episode_index", "index", "task_index")
TAKE_KEYS = ("recorded_at", "sitting")  # per-episode columns from the take records (Dataset.takes)


class LeRobotError(DatasetError):
    """A LeRobot folder cannot be read or written; the message says why and what to do."""


# --- export ---------------------------------------------------------------------------------
def fps_of(dt: float) -> int:
    """LeRobot stores an integer frame rate: 1 / dt, which must be a whole number of Hz."""
    fps = 1.0 / float(dt)
    if abs(fps - round(fps)) > 1e-6 * fps:
        raise LeRobotError(f"dt = {dt:g} s is {fps:.4g} Hz; LeRobot stores an integer fps (resample first)")
    return int(round(fps))


def frame_columns(ds: Dataset) -> dict[str, np.ndarray]:
    """Every frame column, (N, D) or (N,), episodes one after the other."""
    K, T = ds.trajectories.shape[:2]
    fps = fps_of(ds.dt)

    def flat(a):
        return a.reshape(K * T, -1)

    cols: dict[str, np.ndarray] = {EE_KEY: flat(ds.trajectories).astype(np.float32)}
    if ds.joints is not None:
        cols[STATE_KEY] = flat(ds.joints).astype(np.float32)
    if ds.commands is not None:
        cols[ACTION_KEY] = flat(ds.commands).astype(np.float32)
    if ds.timestamps is not None:
        cols[TIME_KEY] = (ds.timestamps - ds.timestamps[:, :1]).reshape(-1).astype(np.float32)
    frame = np.tile(np.arange(T, dtype=np.int64), K)
    cols["timestamp"] = (frame / fps).astype(np.float32)
    cols["frame_index"] = frame
    cols["episode_index"] = np.repeat(np.arange(K, dtype=np.int64), T)
    cols["index"] = np.arange(K * T, dtype=np.int64)
    cols["task_index"] = np.repeat(ds.class_index.astype(np.int64), T)
    return cols


def features_of(ds: Dataset, cols: dict[str, np.ndarray]) -> dict:
    """info.json's ``features``: dtype, shape and names of every column."""
    names = {EE_KEY: XYZ, STATE_KEY: ds.joint_names, ACTION_KEY: XYZ}
    out = {}
    for key, a in cols.items():
        shape = [a.shape[1]] if a.ndim == 2 else [1]
        out[key] = {"dtype": str(a.dtype), "shape": shape, "names": names.get(key)}
    return out


def _arrow(a: np.ndarray):
    import pyarrow as pa

    if a.ndim == 1:
        return pa.array(a)
    return pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1)), a.shape[1])


def _lists(a: np.ndarray):
    """(K, D) -> a list<float64|int64> column (one list per episode), as LeRobot's episode stats."""
    import pyarrow as pa

    a = np.asarray(a)
    offsets = pa.array(np.arange(0, a.size + 1, a.shape[1], dtype=np.int32))
    return pa.ListArray.from_arrays(offsets, pa.array(a.reshape(-1)))


def _stats(a: np.ndarray, axis) -> dict[str, np.ndarray]:
    """min, max, mean, std (float64) and count over ``axis`` of a (..., D) array."""
    a = a.astype(np.float64)
    n = np.prod([a.shape[i] for i in np.atleast_1d(axis)])
    return {
        "min": a.min(axis),
        "max": a.max(axis),
        "mean": a.mean(axis),
        "std": a.std(axis),
        "count": np.full(a.min(axis).shape[:-1] + (1,), n, dtype=np.int64),
    }


def write_stats(root: Path, cols: dict[str, np.ndarray]) -> None:
    stats = {k: {s: v.tolist() for s, v in _stats(a.reshape(len(a), -1), 0).items()} for k, a in cols.items()}
    write_json(root / "meta" / "stats.json", stats, indent=4)


def write_tasks(root: Path, tasks: list[str]) -> None:
    """meta/tasks.parquet as LeRobot writes it (pandas: the task string is the index named "task")."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }
    table = pa.table({"task_index": pa.array(np.arange(len(tasks), dtype=np.int64)), "task": pa.array(tasks)})
    pq.write_table(
        table.replace_schema_metadata({b"pandas": json_text(pandas_meta, None).encode()}), root / "meta" / "tasks.parquet"
    )


def data_files(K: int, T: int, cols: dict[str, np.ndarray], file_mb: float = DATA_FILE_MB) -> list[tuple[int, int, int, int]]:
    """(chunk_index, file_index, first episode, end episode) of each data file: whole episodes,
    at most ``file_mb`` MB of column data each, ``CHUNKS_SIZE`` files per chunk."""
    bytes_per_frame = sum(a.itemsize * (a.shape[1] if a.ndim == 2 else 1) for a in cols.values())
    per_file = max(1, int(file_mb * 2**20 // max(1, bytes_per_frame * T)))
    return [(f // CHUNKS_SIZE, f % CHUNKS_SIZE, e, min(K, e + per_file)) for f, e in enumerate(range(0, K, per_file))]


def write_episodes(root: Path, ds: Dataset, cols: dict[str, np.ndarray], files) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    K, T = ds.trajectories.shape[:2]
    where = np.zeros((K, 2), dtype=np.int64)
    for chunk, file, e0, e1 in files:
        where[e0:e1] = chunk, file
    start = np.arange(K, dtype=np.int64) * T
    table = {
        "episode_index": pa.array(np.arange(K, dtype=np.int64)),
        "tasks": pa.array([[label] for label in ds.labels], type=pa.list_(pa.string())),
        "length": pa.array(np.full(K, T, dtype=np.int64)),
        "data/chunk_index": pa.array(where[:, 0]),
        "data/file_index": pa.array(where[:, 1]),
        "dataset_from_index": pa.array(start),
        "dataset_to_index": pa.array(start + T),
    }
    for key, a in cols.items():
        for s, v in _stats(a.reshape(K, T, -1), 1).items():
            table[f"stats/{key}/{s}"] = _lists(v)
    table["meta/episodes/chunk_index"] = pa.array(np.zeros(K, dtype=np.int64))
    table["meta/episodes/file_index"] = pa.array(np.zeros(K, dtype=np.int64))
    table.update(take_columns(ds))
    path = root / EPISODES_PATH.format(chunk_index=0, file_index=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(table), path)


def take_columns(ds: Dataset) -> dict:
    """The episode columns ``TAKE_KEYS`` that some take record of ``ds`` has (none without records):
    ``recorded_at`` as strings (null where a take has none), ``sitting`` as int64 (0 where none)."""
    import pyarrow as pa

    from cernet_cli.data.provenance import take_sittings

    recs = ds.takes or []
    out = {}
    if any(r.get("recorded_at") is not None for r in recs):
        out["recorded_at"] = pa.array(
            [None if r.get("recorded_at") is None else str(r["recorded_at"]) for r in recs], pa.string()
        )
    if any("sitting" in r for r in recs):
        out["sitting"] = pa.array(take_sittings(ds), pa.int64())
    return out


def info_json(ds: Dataset, cols: dict[str, np.ndarray], robot_type: str | None) -> dict:
    K, T = ds.trajectories.shape[:2]
    return {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": K,
        "total_frames": K * T,
        "total_tasks": len(ds.classes),
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILE_MB,
        "video_files_size_in_mb": VIDEO_FILE_MB,
        "fps": fps_of(ds.dt),
        "splits": {"train": f"0:{K}"},
        "data_path": DATA_PATH,
        "video_path": None,
        "features": features_of(ds, cols),
    }


def export_lerobot(ds: Dataset, out: str | os.PathLike, robot_type: str | None = None, file_mb: float = DATA_FILE_MB) -> Path:
    """Write ``ds`` as a LeRobotDataset v3.0 folder ``out`` (a new or empty folder).  The folder is
    built beside ``out`` and renamed into place, so an interrupted export leaves nothing half-written."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise LeRobotError(f"{out}: exists and is not an empty folder; choose a new one")
    robot_type = robot_type or ds.metadata.get("robot")
    cols = frame_columns(ds)
    K, T = ds.trajectories.shape[:2]
    with atomic_folder(out) as tmp:
        (tmp / "meta").mkdir()
        files = data_files(K, T, cols, file_mb)
        for chunk, file, e0, e1 in files:
            path = tmp / DATA_PATH.format(chunk_index=chunk, file_index=file)
            path.parent.mkdir(parents=True, exist_ok=True)
            part = {k: _arrow(a[e0 * T : e1 * T]) for k, a in cols.items()}
            pq.write_table(pa.table(part), path)
        write_episodes(tmp, ds, cols, files)
        write_tasks(tmp, ds.classes)
        write_stats(tmp, cols)
        write_json(tmp / "meta" / "info.json", info_json(ds, cols, robot_type), indent=4)
    return out


def dataset_from_steps(path: str | os.PathLike) -> Dataset:
    """The finished letters of a ``cernet generate`` steps.npz (Generation.save_steps) as a dataset:
    observed tip positions, commands, and the joints and timestamps where the run logged them."""
    path = Path(path)
    readers.check_archive(path, "generation steps file", error=LeRobotError)
    with np.load(path, allow_pickle=False) as z:
        missing = [k for k in ("observed", "commands", "labels", "steps_done") if k not in z.files]
        if missing:
            raise LeRobotError(f"{path}: not a generation steps file (no {', '.join(missing)})")
        obs, cmd, labels = z["observed"], z["commands"], z["labels"].tolist()
        done = z["steps_done"] if z["steps_done"].size else np.full(len(labels), obs.shape[1])
        extra = {k: z[k] for k in ("joints", "joint_names", "timestamps") if k in z.files}
    keep = [i for i, d in enumerate(done) if d == obs.shape[1]]
    if not keep:
        raise LeRobotError(f"{path}: no letter ran to the end")
    stamps = extra.get("timestamps")
    dt = float(np.median(np.diff(stamps[keep], axis=1))) if stamps is not None else DT
    names = extra.get("joint_names")
    return Dataset(
        obs[keep],
        [labels[i] for i in keep],
        dt,
        {"source": f"cernet generate ({path.name})"},
        joints=extra["joints"][keep] if "joints" in extra else None,
        joint_names=None if names is None else names.tolist(),
        commands=cmd[keep],
        timestamps=None if stamps is None else stamps[keep],
    )


def is_steps_file(path: str | os.PathLike) -> bool:
    path = Path(path)
    if path.suffix != ".npz" or not path.is_file():
        return False
    try:
        with np.load(path, allow_pickle=False) as z:
            return "observed" in z.files and "trajectories" not in z.files
    except Exception:
        return False


# --- import ---------------------------------------------------------------------------------
def read_info(root: Path) -> dict:
    """meta/info.json, checked: a v3.0 (or v2.x) folder with an integer fps, features (one object
    each) and a ``data_path`` template that stays inside the folder."""
    path = root / "meta" / "info.json"
    if not root.is_dir():
        raise LeRobotError(f"{root}: no such folder")
    if not path.exists():
        raise LeRobotError(f"{root}: no meta/info.json, so not a LeRobot dataset folder")
    info = readers.read_json(path, "LeRobot meta/info.json", error=LeRobotError)
    version = str(info.get("codebase_version"))[:20]
    if version not in ("v3.0", "v2.1", "v2.0"):
        raise LeRobotError(
            f"{path}: codebase_version {version!r}; cernet reads LeRobot v3.0 (and v2.1) datasets "
            "(convert it with lerobot's convert_dataset_v21_to_v30)"
        )
    readers.get(info, "fps", "number", str(path), lo=1e-3, hi=1e6, error=LeRobotError)
    feats = info.get("features")
    if not isinstance(feats, dict) or not feats:
        raise LeRobotError(f"{path}: no features")
    bad = [k for k, f in feats.items() if not isinstance(f, dict)]
    if bad:
        raise LeRobotError(
            f"{path}: feature {readers.short(bad[0])} is {readers.short(feats[bad[0]])}, not an object with dtype and shape"
        )
    fields = ("chunk_index", "file_index") if version == "v3.0" else ("episode_chunk", "episode_index")
    template = readers.get(
        info, "data_path", "str", str(path), default=DATA_PATH if version == "v3.0" else None, error=LeRobotError
    )
    if template is None:
        raise LeRobotError(f"{path}: missing 'data_path' (the template of the data files' paths)")
    _check_template(template, fields, path)
    info["data_path"] = template
    if version != "v3.0":
        readers.get(info, "chunks_size", "int", str(path), default=CHUNKS_SIZE, lo=1, error=LeRobotError)
    return info


def _check_template(template: str, fields: tuple[str, ...], where: Path) -> None:
    """A ``data_path`` may name only ``fields`` (plain, with a format spec such as ``:03d``)."""
    import re
    import string

    try:
        named = [(f, conv) for _, f, _, conv in string.Formatter().parse(template) if f is not None]
    except ValueError as e:
        raise LeRobotError(f"{where}: data_path {readers.short(template)} is not a path template ({e})") from None
    wrong = [f for f, conv in named if f not in fields or conv is not None]
    if wrong:
        raise LeRobotError(
            f"{where}: data_path {readers.short(template)} names {readers.short(wrong[0])}; it may "
            f"name only {' and '.join('{' + f + '}' for f in fields)}"
        )
    if len(template) > MAX_TEMPLATE:
        raise LeRobotError(f"{where}: data_path is {len(template):,} characters; a path template is at most {MAX_TEMPLATE:,}")
    for _, f, spec, _ in string.Formatter().parse(template):  # bounded before anything is formatted
        if f is None or not spec:
            continue
        sizes = [int(n) for n in re.findall(r"\d+", spec)]
        if not re.fullmatch(r"[0-9a-zA-Z<>=^+\- #,_.]*", spec) or any(n > MAX_SPEC_WIDTH for n in sizes):
            raise LeRobotError(
                f"{where}: data_path {readers.short(template)} formats {{{f}}} as {readers.short(spec)}; "
                f"a format spec is a plain width of at most {MAX_SPEC_WIDTH} (such as :03d)"
            )


def check_totals(root: Path, info: dict, eps: list[dict], frames: list[dict] | None = None, key: str = "") -> None:
    """meta/info.json's ``total_episodes`` (against the episode index) and ``total_frames`` (against
    the frames of the data files, ``frames[i][key]``), where it gives them: a count that is not the
    dataset's (a folder edited or copied in part) is refused, not read as something else."""
    where = str(root / "meta" / "info.json")
    n = readers.get(info, "total_episodes", "int", where, default=None, lo=0, hi=readers.MAX_INT, error=LeRobotError)
    if n is not None and n != len(eps):
        raise LeRobotError(f"{where}: total_episodes is {n:,}, but the episode index lists {len(eps):,} episode(s)")
    if frames is None:
        return
    n = readers.get(info, "total_frames", "int", where, default=None, lo=0, hi=readers.MAX_INT, error=LeRobotError)
    real = sum(len(f[key]) for f in frames)
    if n is not None and n != real:
        raise LeRobotError(f"{where}: total_frames is {n:,}, but the data files hold {real:,} frames of these episodes")


def _data_file(root: Path, info: dict, **fields) -> Path:
    """The data file an episode names: the template filled in, kept inside ``root``."""
    where = f"{root / 'meta' / 'info.json'}: data_path"
    try:
        rel = info["data_path"].format(**fields)
    except (ValueError, KeyError, IndexError, TypeError) as e:
        raise LeRobotError(f"{where} {readers.short(info['data_path'])} cannot be filled in ({e})") from None
    return readers.inside(root, rel, where, LeRobotError)


def _read_table(path: Path, columns=None):
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not path.exists():
        raise LeRobotError(f"{path}: missing (the dataset's metadata points to it)")
    readers.check_regular(path, "parquet file", LeRobotError)
    try:
        return pq.read_table(path, columns=columns)
    except (pa.ArrowException, OSError, ValueError) as e:
        raise LeRobotError(f"{path}: truncated or corrupt parquet file ({e})") from None


def _jsonl(path: Path) -> list[dict]:
    if not path.exists():
        raise LeRobotError(f"{path}: missing (a LeRobot v2.1 dataset has it)")
    return readers.read_jsonl(path, "LeRobot metadata", error=LeRobotError)


def _episode(e: dict, where: str, keys: tuple[str, ...]) -> dict:
    """An episode's index fields checked: whole numbers >= 0 (``length`` >= 1)."""
    for k in keys:
        readers.get(
            e,
            k,
            "int",
            f"{where} (episode {readers.short(e.get('episode_index'))})",
            lo=1 if k == "length" else 0,
            hi=readers.MAX_INT,
            error=LeRobotError,
            default=readers.REQUIRED if k != "length" else None,
        )
    return e


def _tasks(pairs, where: Path) -> dict[int, str]:
    """{task_index: task}: whole-number indices, text tasks (a null task is refused, not "None")."""
    tasks: dict[int, str] = {}
    for i, t in pairs:
        if isinstance(i, bool) or not isinstance(i, int) or not isinstance(t, str) or not t:
            raise LeRobotError(
                f"{where}: task {readers.short(t)} at task_index {readers.short(i)}: every task "
                "needs a whole-number task_index and a non-empty text"
            )
        tasks[i] = t
    return tasks


def _unique_episodes(eps: list[dict], root: Path) -> list[dict]:
    seen: set[int] = set()
    for e in eps:
        if e["episode_index"] in seen:
            raise LeRobotError(
                f"{root}: episode_index {e['episode_index']} appears twice in the episode index; every episode needs its own"
            )
        seen.add(e["episode_index"])
    return eps


def read_episodes(root: Path, info: dict) -> tuple[list[dict], dict[int, str]]:
    """Episodes (episode_index, tasks, length, path of its data file) and tasks {task_index: task}."""
    if info["codebase_version"] != "v3.0":
        f = root / "meta" / "tasks.jsonl"
        tasks = _tasks(((t.get("task_index"), t.get("task")) for t in _jsonl(f)), f)
        f = root / "meta" / "episodes.jsonl"
        eps = [_episode(e, str(f), ("episode_index", "length")) for e in _jsonl(f)]
        size = int(info.get("chunks_size", CHUNKS_SIZE))
        for e in eps:
            e["path"] = _data_file(root, info, episode_chunk=e["episode_index"] // size, episode_index=e["episode_index"])
        return _unique_episodes(eps, root), tasks
    files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not files:
        raise LeRobotError(f"{root}: no meta/episodes/chunk-*/file-*.parquet (the v3.0 episode index)")
    need = ["episode_index", "tasks", "length", "data/chunk_index", "data/file_index"]
    eps = []
    for f in files:
        t = _read_table(f)
        missing = [c for c in need if c not in t.column_names]
        if missing:
            raise LeRobotError(f"{f}: no column(s) {', '.join(missing)}")
        eps += [
            _episode(e, str(f), ("episode_index", "length", "data/chunk_index", "data/file_index"))
            for e in t.select([c for c in t.column_names if not c.startswith("stats/")]).to_pylist()
        ]
    for e in eps:
        e["path"] = _data_file(root, info, chunk_index=e["data/chunk_index"], file_index=e["data/file_index"])
    f = root / "meta" / "tasks.parquet"
    t = _read_table(f)
    if "task_index" not in t.column_names or "task" not in t.column_names:
        raise LeRobotError(f"{f}: needs the columns task and task_index")
    return _unique_episodes(eps, root), _tasks(zip(t["task_index"].to_pylist(), t["task"].to_pylist()), f)


def _numeric(col, key: str, width: int, where: Path) -> np.ndarray:
    """A parquet column -> (N, width) float64 (lists of ``width`` numbers, or plain numbers when width 1)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    col = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    t = col.type
    if pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t):
        lengths = pc.list_value_length(col).to_numpy(zero_copy_only=False)
        if col.null_count or np.any(lengths != width):
            got = sorted(set(np.asarray(lengths)[~np.isnan(lengths.astype(float))].astype(int).tolist()))
            raise LeRobotError(f"{where}: feature {key!r} has rows of {got or 'no'} values, info.json says shape [{width}]")
        values = pc.list_flatten(col)
    elif width == 1:
        values = col
    else:
        raise LeRobotError(f"{where}: feature {key!r} holds single values, info.json says shape [{width}]")
    if not (pa.types.is_floating(values.type) or pa.types.is_integer(values.type)):
        raise LeRobotError(f"{where}: feature {key!r} holds {values.type}, not numbers")
    return values.to_numpy(zero_copy_only=False).astype(np.float64).reshape(-1, width)


def read_frames(eps: list[dict], widths: dict[str, int], raw: tuple[str, ...] = ()) -> list[dict[str, np.ndarray]]:
    """The frames of each episode: {key: (length, width)} for the numeric ``widths`` and the
    first-frame value of each ``raw`` column, ordered by frame_index."""
    cols = list(dict.fromkeys([*widths, *raw, "episode_index", "frame_index"]))
    parts: dict[str, list] = {c: [] for c in cols}
    for path in dict.fromkeys(e["path"] for e in eps):
        t = _read_table(path)
        missing = [c for c in cols if c not in t.column_names]
        if missing:
            raise LeRobotError(f"{path}: no column(s) {', '.join(missing)} (features the metadata lists)")
        for c in cols:
            parts[c].append(t[c].to_pylist() if c in raw else _numeric(t[c], c, widths.get(c, 1), path))
    data: dict[str, np.ndarray | list] = {c: np.concatenate(v) if c not in raw else sum(v, []) for c, v in parts.items()}
    ep, fr = np.asarray(data.pop("episode_index"))[:, 0].astype(np.int64), np.asarray(data.pop("frame_index"))[:, 0]
    order = np.lexsort((fr, ep))
    ep = ep[order]
    out = []
    for e in eps:
        idx = int(e["episode_index"])
        lo, hi = np.searchsorted(ep, idx, "left"), np.searchsorted(ep, idx, "right")
        if "length" in e and hi - lo != int(e["length"]):
            raise LeRobotError(f"episode {idx}: {hi - lo} frames in the data files, the metadata says {e['length']}")
        if hi - lo < 2:
            raise LeRobotError(f"episode {idx}: {hi - lo} frame(s); a trajectory needs at least 2")
        rows = order[lo:hi]
        out.append({c: (data[c][rows] if c not in raw else data[c][rows[0]]) for c in data})
    return out


def _names(feature: dict, width: int) -> list[str]:
    names = feature.get("names")
    if isinstance(names, dict):  # v2-style {"motors": [...]}
        names = next(iter(names.values()), None)
    if isinstance(names, list) and len(names) == width and all(isinstance(n, str) for n in names):
        return names
    return [f"joint_{i}" for i in range(width)]


def _width(features: dict, key: str, want: int | None = None) -> int:
    if key not in features:
        have = ", ".join(k for k, f in features.items() if f.get("dtype") not in ("video", "image")) or "none"
        raise LeRobotError(f"no feature {key!r} in meta/info.json (features: {have})")
    shape = features[key].get("shape")
    if not (isinstance(shape, list | tuple) and len(shape) == 1 and isinstance(shape[0], int) and shape[0] > 0):
        raise LeRobotError(f"feature {key!r} has shape {shape}; cernet reads 1-D numeric features")
    if want is not None and shape[0] != want:
        raise LeRobotError(f"feature {key!r} has shape {list(shape)}; end-effector positions are x, y, z: shape [3]")
    return shape[0]


def plan_columns(features: dict, ee_key: str | None, urdf) -> tuple[str, dict[str, int]]:
    """Which feature gives the tip positions (or STATE_KEY for forward kinematics) and the widths to read."""
    if ee_key is None and urdf is None:
        if EE_KEY not in features:
            xyz = [k for k, f in features.items() if f.get("shape") in ([3], (3,))]
            raise LeRobotError(
                "no end-effector positions: name the (x, y, z) feature with --ee-key "
                f"(shape-[3] features here: {', '.join(xyz) or 'none'}), or give --urdf and "
                f"--tip-frame to compute them from {STATE_KEY}"
            )
        ee_key = EE_KEY
    source = STATE_KEY if ee_key is None else ee_key
    widths = {source: _width(features, source, None if ee_key is None else 3)}
    if STATE_KEY in features:
        widths[STATE_KEY] = _width(features, STATE_KEY)
    action = features.get(ACTION_KEY, {})
    if action.get("shape") in ([3], (3,)) and action.get("names") == XYZ:  # tip targets, as cernet exports
        widths[ACTION_KEY] = 3
    for key in (TIME_KEY, "timestamp", "task_index"):
        if key in features:
            widths[key] = 1
    return source, widths


def check_frames(frames: list[dict], eps: list[dict], fps: float, keys) -> None:
    """No NaN in the features used; every episode's timestamps at the dataset's fps."""
    for e, f in zip(eps, frames):
        for key in keys:
            bad = ~np.isfinite(f[key])
            if bad.any():
                raise LeRobotError(
                    f"episode {e['episode_index']}: feature {key!r} has NaN or infinity "
                    f"(first at frame {int(np.argwhere(bad)[0, 0])})"
                )
        if "timestamp" in f:
            step = float(np.median(np.diff(f["timestamp"][:, 0])))
            if not step > 0 or abs(step * fps - 1) > 0.02:
                rate = f"{1 / step:.4g} Hz" if step > 0 else "not increasing"
                raise LeRobotError(
                    f"episode {e['episode_index']}: its timestamps are {rate}, meta/info.json says "
                    f"fps = {fps:g}: episodes of different fps cannot share one dt (re-record or "
                    "resample them to one rate)"
                )


def resample(a: np.ndarray, steps: int) -> np.ndarray:
    """(L, D) -> (steps, D), linear in the sample index (the first and last samples kept)."""
    if len(a) == steps:
        return a
    pos = np.linspace(0, len(a) - 1, steps)
    i = np.minimum(pos.astype(int), len(a) - 2)
    w = (pos - i)[:, None]
    return a[i] * (1 - w) + a[i + 1] * w


def forward_kinematics(urdf, tip_frame: str | None, names: list[str], q: np.ndarray, degrees: bool = False) -> np.ndarray:
    """(N, J) joint positions named ``names`` -> (N, 3) positions of ``tip_frame`` in the URDF's root frame (m)."""
    import pinocchio as pin

    if not tip_frame:
        raise LeRobotError("--urdf needs --tip-frame (the URDF frame of the end effector)")
    readers.read_bytes(urdf, "URDF file", limit=readers.MAX_JSON_BYTES, error=LeRobotError)  # not a FIFO, not huge
    try:
        model = pin.buildModelFromUrdf(str(urdf))
    except (ValueError, RuntimeError, OSError) as e:
        raise LeRobotError(f"{urdf}: not a readable URDF ({e})") from None
    if not model.existFrame(tip_frame):
        raise LeRobotError(f"{urdf}: no frame {tip_frame!r}; frames: {', '.join(f.name for f in model.frames)}")
    fid = model.getFrameId(tip_frame)
    chain = [j for j in model.supports[model.frames[fid].parentJoint] if j > 0 and model.joints[j].nq > 0]
    missing = [model.names[j] for j in chain if model.names[j] not in names]
    if missing:
        raise LeRobotError(
            f"{STATE_KEY} has no joint(s) {', '.join(missing)} that the URDF's chain to "
            f"{tip_frame!r} needs (its names: {', '.join(names)})"
        )
    q = np.deg2rad(q) if degrees else q
    data, q_full, out = model.createData(), pin.neutral(model), np.empty((len(q), 3))
    slots = [(model.joints[j].idx_q, model.joints[j].nq, names.index(model.names[j])) for j in chain]
    for n in range(len(q)):
        for iq, nq, c in slots:
            if nq == 1:
                q_full[iq] = q[n, c]
            else:  # continuous joint: (cos, sin)
                q_full[iq : iq + 2] = np.cos(q[n, c]), np.sin(q[n, c])
        pin.forwardKinematics(model, data, q_full)
        out[n] = pin.updateFramePlacement(model, data, fid).translation
    return out


def _labels(frames, eps, tasks, label_key: str | None) -> list[str]:
    if label_key is not None:
        vals = [e[label_key] if label_key in e else f[label_key] for e, f in zip(eps, frames)]
        vals = [v[0] if isinstance(v, list) and v else v for v in vals]
        if any(v is None or isinstance(v, (list, dict)) for v in vals):
            raise LeRobotError(f"--label-key {label_key!r}: an episode has no value there (null or a list)")
        return [str(v) for v in vals]
    out = []
    for e, f in zip(eps, frames):
        if "task_index" in f and int(f["task_index"][0, 0]) in tasks:
            out.append(tasks[int(f["task_index"][0, 0])])
        elif isinstance(e.get("tasks"), list) and e["tasks"] and isinstance(e["tasks"][0], str) and e["tasks"][0]:
            out.append(e["tasks"][0])
        else:
            raise LeRobotError(f"episode {e['episode_index']}: no task; name a label column with --label-key")
    return out


def take_records(eps: list[dict], root: Path) -> list[dict] | None:
    """The episodes' take records from their ``TAKE_KEYS`` columns, None when no episode has one (one
    sitting, no times): ``recorded_at`` an ISO 8601 text (null: unknown), ``sitting`` a whole number
    >= 0 (missing: 0); anything else is refused, naming the episode."""
    from datetime import datetime

    if not any(k in e for e in eps for k in TAKE_KEYS):
        return None
    out = []
    for e in eps:
        at, sitting = e.get("recorded_at"), e.get("sitting")
        where = f"{root}: episode {e['episode_index']}"
        if at is not None:
            try:
                datetime.fromisoformat(at)
            except (TypeError, ValueError):
                raise LeRobotError(f"{where}: recorded_at {readers.short(at)} is not an ISO 8601 time") from None
        if isinstance(sitting, float) and sitting.is_integer():  # a whole number written as a float (1.0)
            sitting = int(sitting)
        if sitting is not None and (isinstance(sitting, bool) or not isinstance(sitting, int) or sitting < 0):
            raise LeRobotError(f"{where}: sitting {readers.short(sitting)} is not a whole number >= 0")
        out.append({"recorded_at": at, "sitting": sitting or 0})
    return out


def import_lerobot(
    root: str | os.PathLike,
    ee_key: str | None = None,
    urdf: str | os.PathLike | None = None,
    tip_frame: str | None = None,
    steps: int | None = None,
    label_key: str | None = None,
    degrees: bool = False,
) -> Dataset:
    """A LeRobot v3.0 (or v2.1) folder -> a cernet Dataset, one trajectory per episode.

    Tip positions from the feature ``ee_key`` (default ``observation.ee_pos``), or by forward
    kinematics of ``observation.state`` through ``urdf`` to ``tip_frame`` (``degrees``: the
    joints are in degrees, as on SO-100 arms).  Episodes are resampled to ``steps`` (default:
    their length when all are equal, else the model's 100); labels from the tasks, or the
    episode or frame column ``label_key``.  Joints, tip commands and sample times come along, and
    each episode's ``recorded_at`` and ``sitting`` where the episode index has them (``take_records``).
    """
    root = Path(root)
    if urdf is not None:
        readers.check_regular(urdf, "URDF file", LeRobotError)  # before reading anything: not a FIFO
    info = read_info(root)
    feats, fps = info["features"], float(info["fps"])
    eps, tasks = read_episodes(root, info)
    if not eps:
        raise LeRobotError(f"{root}: no episodes")
    check_totals(root, info, eps)
    source, widths = plan_columns(feats, ee_key, urdf)
    raw: tuple[str, ...] = ()
    if label_key is not None and label_key not in eps[0]:
        if label_key not in feats:
            raise LeRobotError(f"no episode column or feature {label_key!r} for --label-key")
        raw = (label_key,)
    frames = read_frames(eps, {k: w for k, w in widths.items() if k not in raw}, raw)
    check_totals(root, info, eps, frames, source)
    check_frames(frames, eps, fps, [k for k in (source, STATE_KEY, ACTION_KEY, TIME_KEY) if k in widths])
    names = _names(feats[STATE_KEY], widths[STATE_KEY]) if STATE_KEY in widths else None
    for f in frames:
        if source == STATE_KEY and names is not None:
            f["ee"] = forward_kinematics(urdf, tip_frame, names, f[STATE_KEY], degrees)
        else:
            f["ee"] = f[source]
        if TIME_KEY in f or "timestamp" in f:
            f["time"] = f[TIME_KEY] if TIME_KEY in f else f["timestamp"] - f["timestamp"][0]
    lengths = [len(f["ee"]) for f in frames]
    S = int(steps or (lengths[0] if len(set(lengths)) == 1 else STEPS_PER_LETTER))
    if not 2 <= S <= MAX_STEPS:
        raise LeRobotError(f"{root}: {S:,} steps per trajectory; cernet reads 2..{MAX_STEPS:,} (resample with --steps)")

    def stack(key):
        return np.stack([resample(f[key], S) for f in frames])

    dt = 1 / fps if set(lengths) == {S} else float(np.mean([(n - 1) / fps / (S - 1) for n in lengths]))
    meta = {
        "source": f"lerobot:{root}",
        "robot": info.get("robot_type") or "unknown",
        "lerobot": {
            "codebase_version": info["codebase_version"],
            "fps": info["fps"],
            "ee": f"fk:{Path(urdf).name}#{tip_frame}" if urdf is not None and source == STATE_KEY else source,
            **({"resampled_from": sorted(set(lengths))} if set(lengths) != {S} else {}),
        },
    }
    takes = take_records(eps, root)
    try:
        return Dataset(
            stack("ee"),
            _labels(frames, eps, tasks, label_key),
            dt,
            meta,
            joints=None if names is None else stack(STATE_KEY) * (np.pi / 180 if degrees else 1.0),
            joint_names=names,
            commands=stack(ACTION_KEY) if ACTION_KEY in widths else None,
            timestamps=None if "time" not in frames[0] else np.maximum.accumulate(stack("time")[..., 0], axis=1),
            takes=takes,
        )
    except DatasetError as e:
        raise LeRobotError(f"{root}: {e}") from None
