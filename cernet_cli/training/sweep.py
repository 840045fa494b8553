"""A grid of training runs (presets x rule x lr x any train option), each an ordinary run folder.

    specs = expand_grid({"preset": ["A", "D"], "rule": ["bptt"], "lr": [3e-3, 1e-2], "seeds": 10})
    res = run_sweep(specs, out="runs/sweep", data="builtin", engine="ray", workers=2)

Every run is one call of ``training.loop.train`` (the seeds of one preset batched inside it)
writing ``<out>/<name>/`` (seed_NN.safetensors + .json, run.json), which ``cernet evaluate --runs
<out>`` reads.  Engines: ``ray`` (a local Ray with one task per core and one torch thread per task,
or an existing cluster by ``address`` / RAY_ADDRESS) and ``local`` (the same runs, one after the
other, in this process).

Resumable: a run whose run.json says it finished (epochs done == epochs asked, not interrupted)
is skipped; an unfinished one goes on from its resume state (``training/resume.py``: written
every ``save_every`` epochs and on Ctrl-C), so a kill loses at most one checkpoint interval of
each run in flight; one without a usable state (none yet, or other settings) starts again.  A
failed run is reported with its error and does not stop the others.  ``<out>/sweep.json`` holds every run's status (done / running / failed).
"""

from __future__ import annotations

import importlib.util
import itertools
import logging
import os
import time
import traceback
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Callable

from cernet_cli.run_layout import LOCK, RESUME_META, RUN_JSON, SWEEP_JSON, foreign_files
from cernet_cli.training.config import (
    RULES,
    STORED_RELEASE,
    ConfigError,
    TrainConfig,
    TrainOption,
    all_options,
    auto_of,
    coerce,
    from_options,
    renamed,
    rule_name,
    stored_rule_name,
)

RAY_HINT = "cernet sweep runs on Ray, which is not installed: pip install 'cernet[sweep]' (or use --engine local)"
# grid keys that name the run (and its folder); every other axis is a train option of training/config.py
RUN_KEYS = ("preset", "rule", "seeds", "first_seed", "epochs")
DEFAULTS = {"preset": auto_of("preset"), "rule": "bptt", "seeds": auto_of("seeds"), "first_seed": 0, "epochs": auto_of("epochs")}
SETTINGS = ("data", "save_every")  # of the whole sweep, not axes
MAX_RUNS = 10_000  # runs in one sweep: a larger grid is refused up front (its every run is checked before any starts)


def grid_options() -> dict[str, tuple[str, TrainOption]]:
    """Every grid key: the options of training/config.py marked ``sweep`` -> (where, TrainOption)."""
    return {k: v for k, v in all_options().items() if v[1].sweep}


TRAIN_OPTIONS = {k: v for k, v in grid_options().items() if k not in RUN_KEYS}


class RayMissing(ValueError):
    """--engine ray without ray installed (a ValueError: the CLI says it in one line, exit 2)."""


@dataclass(frozen=True)
class RunSpec:
    """One run of the grid: one ``train`` call, one run folder ``<out>/<name>``.  The run's
    TrainConfig is ``config`` (what trains); the other fields name it and are what sweep.json
    records (its preset, rule, seeds and epochs, and the grid's ``options`` of this run); ``error``:
    the reason its values were refused (it is reported failed and never started, ``config`` None)."""

    name: str
    preset: str
    rule: str
    seeds: int
    first_seed: int
    epochs: int
    options: dict = field(default_factory=dict)
    error: str | None = None
    config: TrainConfig | None = field(default=None, compare=False, repr=False)

    def record(self) -> dict:
        """The run as sweep.json lists it (its config aside: that is in the run's own run.json)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "config"}


def _as_list(v) -> list:
    return list(v) if isinstance(v, (list, tuple)) else [v]


def _check_keys(grid: dict) -> None:
    if not isinstance(grid, dict):
        raise ConfigError(f"a sweep grid is a table of keys, not {type(grid).__name__}")
    unknown = sorted(set(grid) - set(grid_options()) - {"rule"})
    rules = _as_list(grid.get("rule", DEFAULTS["rule"]))
    one = rules[0] if len(rules) == 1 and rules[0] in RULES else None
    for k in unknown:  # an old spelling: one line naming the new one
        if renamed(k, one):
            raise ConfigError(renamed(k, one))
    if unknown:
        raise ConfigError(f"unknown sweep key(s) {', '.join(unknown)}; known: {', '.join(['rule', *grid_options()])}")
    for k, v in grid.items():
        if isinstance(v, dict) or any(isinstance(x, (dict, list, tuple)) for x in _as_list(v)):
            raise ConfigError(
                f"sweep key {k}: a value or a list of values, not {'a table' if isinstance(v, dict) else 'a nested list'}"
            )
        if isinstance(v, (list, tuple)) and not v:
            raise ConfigError(f"sweep key {k}: an empty list gives no runs; give at least one value")
    for k in ("seeds", "first_seed"):
        if k in grid and len(_as_list(grid[k])) != 1:
            raise ConfigError(f"{k} is one value for the whole sweep (the seeds of a run train batched in one task)")


def _applies(rule: str, key: str) -> bool:
    where = grid_options()[key][0] if key in grid_options() else "run"
    return where == "run" or where == rule


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "on" if v else "off"
    return f"{v:g}" if isinstance(v, float) else str(v)


def run_name(preset: str, rule: str, varying: dict) -> str:
    """``<preset>_<rule>`` then ``_<key><value>`` for every axis of the grid with several values."""
    parts = [preset, rule] + [f"{k}{_fmt(v)}" for k, v in varying.items()]
    return "_".join(parts).replace("/", "-").replace(" ", "")


def expand_grid(grid: dict) -> list[RunSpec]:
    """Every combination of the grid's list-valued keys as a RunSpec (options that do not apply
    to a run's rule are dropped, so a bptt x release grid has no duplicate release runs).

    Every run's values are checked by its TrainConfig before anything starts: a grid whose every
    run is refused raises ConfigError (one line); otherwise the refused runs carry their ``error``
    and are reported failed without a folder, and the others run."""
    _check_keys(grid)
    g = {**DEFAULTS, **grid}
    g["preset"] = [str(p).upper() if isinstance(p, str) and len(p) == 1 else p for p in _as_list(g["preset"])]
    axes = {k: _as_list(v) for k, v in g.items()}
    _check_size(axes)
    several = [k for k, v in axes.items() if len(v) > 1 and k not in ("preset", "rule")]
    specs: dict[str, RunSpec] = {}
    for combo in itertools.product(*axes.values()):
        c = dict(zip(axes, combo))
        rule = rule_name(c["rule"]) if isinstance(c["rule"], str) else c["rule"]
        if rule not in RULES:
            raise ConfigError(f"rule must be bptt or release, not {rule!r}")
        opts = {k: c[k] for k in c if k in TRAIN_OPTIONS and _applies(rule, k)}
        name = run_name(str(c["preset"]), rule, {k: c[k] for k in several if _applies(rule, k)})
        if name in specs:
            continue
        spec = RunSpec(name, c["preset"], rule, c["seeds"], c["first_seed"], c["epochs"], opts)
        try:
            conf = from_options(rule, **{k: c[k] for k in RUN_KEYS if k != "rule"}, **opts)
        except ValueError as e:
            specs[name] = replace(spec, error=str(e))
            continue
        specs[name] = replace(
            spec,
            preset=conf.preset,
            seeds=len(conf.seed_list()),
            first_seed=conf.first_seed,
            epochs=conf.epochs,
            options={k: _value(conf, k) for k in opts},
            config=conf,
        )
    if specs and all(s.error for s in specs.values()):
        raise ConfigError(next(iter(specs.values())).error)
    return list(specs.values())


def grid_size(axes: dict[str, list]) -> int:
    """How many runs the grid's ``axes`` make (per rule, the axes that apply to it), before any is built."""
    total = 0
    for r in dict.fromkeys(axes["rule"]):
        rule = rule_name(r) if isinstance(r, str) else r
        n = 1
        for k, v in axes.items():
            if k != "rule" and (k not in TRAIN_OPTIONS or _applies(rule, k)):
                n *= len(v)
        total += n
    return total


def _check_size(axes: dict[str, list]) -> None:
    n = grid_size(axes)
    if n > MAX_RUNS:
        sizes = " x ".join(f"{len(v):,} {k}" for k, v in axes.items() if len(v) > 1)
        raise ConfigError(
            f"the grid is {n:,} runs ({sizes}), more than one sweep takes ({MAX_RUNS:,}); give fewer values, or split it into several sweeps"
        )


def _value(conf: TrainConfig, key: str):
    return getattr(conf, key) if hasattr(conf, key) and key != "rule" else getattr(conf.rule, key)


def check_settings(settings: dict) -> dict:
    """The sweep's own settings (``data``, ``save_every`` of a grid file), checked as train options."""
    opts = all_options()
    out = {}
    for k, v in settings.items():
        o = opts[k][1]
        out[k] = coerce(k, replace(o, none=False), v)
    return out


def parse_values(text: str) -> list:
    """'1e-2,3e-3' -> [0.01, 0.003]; 'true,false' -> [True, False]; 'A,D' -> ['A', 'D']."""
    out: list = []
    for s in (t.strip() for t in text.split(",")):
        if s.lower() in ("true", "false", "on", "off"):
            out.append(s.lower() in ("true", "on"))
            continue
        for typ in (int, float):
            try:
                out.append(typ(s))
                break
            except ValueError:
                pass
        else:
            out.append(None if s.lower() == "none" else s)
    return out


def load_grid(path: str | Path) -> dict:
    """A TOML grid: top-level keys as in ``expand_grid`` (a value or a list); ``data`` and
    ``save_every`` may be given too and are returned under the same names."""
    from cernet_cli import readers

    return readers.read_toml(path, "sweep grid")


def run_finished(folder: Path, spec: RunSpec) -> bool:
    """The run folder holds a run.json of a run that trained all its epochs."""
    from cernet_cli.readers import read_json

    try:
        s = read_json(folder / RUN_JSON, "run summary")
    except (OSError, ValueError):
        return False
    return s.get("epochs") == spec.epochs and not s.get("interrupted") and len(s.get("seeds", [])) == spec.seeds


def train_one(
    config: dict, folder: str, data: str, save_every: int, device: str = "cpu", clear: bool = True, threads: int | None = 1
) -> dict:
    """One run (a Ray task or a local call): the TrainConfig ``config`` (``to_dict``: it travels to
    the Ray task as JSON does) with the sweep's ``data``, ``save_every``, ``device`` and ``threads``,
    trained into ``folder``, going on from its resume state
    if it has one; never raises, a failure comes back as ``{"status": "failed", "error": ...}``.

    The folder is held (``.cernet.lock``, as ``cernet train`` holds its own) for the whole run: a
    folder another cernet process is writing is refused, never written into.  Starting again
    removes the run's own files only (``run_layout.RUN_FILES``); anything else refuses the run.
    ``clear=False`` (a cernet run this sweep did not write): go on from its state, never start it again.
    ``threads``: 1 for a Ray task (one a core); None where the run trains alone (``--engine local``,
    one run after the other): the thread policy gives it the free cores (cernet_cli.compute)."""
    t0 = time.perf_counter()
    try:
        if threads == 1:
            os.environ.setdefault("OMP_NUM_THREADS", "1")
        from cernet_cli.files import output_lock
        from cernet_cli.training.loop import train
        from cernet_cli.training.resume import ResumeError, has_state

        conf = replace(TrainConfig.from_dict(config), data=data, save_every=save_every, device=device, threads=threads)
        path = Path(folder)
        res, note = None, None
        with output_lock(path / LOCK, f"run folder {path}"):
            if has_state(path):
                try:
                    res = train(conf, out=path, progress=_quiet, resume=True)
                except ResumeError as e:  # other settings, or a damaged state: start again
                    if not clear:
                        raise ForeignFiles(
                            f"{path} holds an unfinished cernet run this sweep did not write, with "
                            f"other settings ({e}); --overwrite trains it again"
                        ) from None
                    note = f"started again: {e}"
            if res is None:
                clear_run(path)
                res = train(conf, out=path, progress=_quiet)
        if res.interrupted:
            return {"status": "failed", "error": "interrupted", "wall_s": time.perf_counter() - t0}
        out = {
            "status": "done",
            "wall_s": round(time.perf_counter() - t0, 2),
            "min_loss": min(res.min_loss),
            "best_seed": res.best_seed,
            "resumed_from": res.resumed_from,
        }
        return {**out, "note": note} if note else out
    except Exception as e:  # noqa: BLE001 -- reported, the sweep goes on
        from cernet_cli.files import Busy

        if isinstance(e, (Busy, ForeignFiles)):  # not this sweep's folder: never listed as its own
            return {"status": "failed", "error": str(e), "foreign": True, "wall_s": round(time.perf_counter() - t0, 2)}
        return {
            "status": "failed",
            "error": f"{type(e).__name__}: {e}",
            "wall_s": round(time.perf_counter() - t0, 2),
            "traceback": traceback.format_exc(limit=5),
        }


class ForeignFiles(ValueError):
    """A run folder holds files that are not a cernet run's: the sweep never removes them."""


def clear_run(path: Path) -> None:
    """Remove a run folder's cernet files (never anything else: ``ForeignFiles`` if there is)."""
    if not path.is_dir():
        return
    foreign = foreign_files(path)
    if foreign:
        raise ForeignFiles(
            f"{path} holds files that are not a cernet run ({', '.join(foreign[:3])}); "
            "the sweep never removes them: move them away or give another --out"
        )
    for p in path.iterdir():
        if p.name != LOCK:
            p.unlink()


def claim(out: Path, specs: list[RunSpec], overwrite: bool = False) -> tuple[list[RunSpec], dict, set]:
    """Before anything runs: which runs to train, and the status of the others.  A finished run
    is ``skipped``; a folder another cernet process holds is ``failed`` (busy, said so).  Refused
    up front (ValueError, one line) when a run folder holds files that are not a cernet run, or a
    cernet run this sweep did not write (not in its sweep.json) unless ``overwrite`` -- except an
    unfinished one with a resume state, which is gone on from, never cleared (the third value)."""
    from cernet_cli.files import Busy, output_lock
    from cernet_cli.training.resume import has_state

    mine = _listed(out)
    todo, status, resume_only = [], {}, set()
    for s in specs:
        folder = out / s.name
        if folder.exists() and not folder.is_dir():
            raise ValueError(f"{folder} is a file, not a run folder; move it away or give another --out")
        if run_finished(folder, s):
            status[s.name] = {"status": "skipped"}
            continue
        present = [p for p in folder.iterdir() if p.name != LOCK] if folder.is_dir() else []
        foreign = foreign_files(folder) if present else []
        if foreign:
            raise ValueError(
                f"{folder} holds files that are not a cernet run ({', '.join(foreign[:3])}); "
                "the sweep never removes them (not even with --overwrite): move them away "
                "or give another --out"
            )
        if present and s.name not in mine and not overwrite and has_state(folder):
            resume_only.add(s.name)
        elif present and s.name not in mine and not overwrite:
            raise ValueError(
                f"{folder} holds a cernet run this sweep did not write (not in {out / SWEEP_JSON}); "
                "--overwrite trains it again (removing only its run files), or give another --out"
            )
        try:
            if folder.is_dir():
                with output_lock(folder / LOCK, f"run folder {folder}"):
                    pass
        except Busy as e:
            status[s.name] = {"status": "failed", "error": str(e), "foreign": True}
            continue
        todo.append(s)
    return todo, status, resume_only


def _listed_runs(out: Path) -> dict[str, dict]:
    """The runs the sweep.json of ``out`` lists (name -> its record), none when there is none."""
    try:
        from cernet_cli.readers import read_json

        doc = read_json(out / SWEEP_JSON, "sweep summary")
    except (OSError, ValueError, RecursionError):
        return {}
    runs = doc.get("runs") if isinstance(doc, dict) else None
    return {n: r for n, r in runs.items() if isinstance(r, dict)} if isinstance(runs, dict) else {}


def _listed(out: Path) -> set[str]:
    """The runs a previous sweep into ``out`` wrote (its sweep.json), which it may train again; not
    those it refused (``foreign``: another process held them, or they held a run it did not write)."""
    return {n for n, r in _listed_runs(out).items() if not r.get("foreign")}


def old_folder_names(out: Path, specs: list[RunSpec]) -> list[RunSpec]:
    """``specs`` with each release run named as the folder an earlier sweep into ``out`` gave it:
    sweeps before the release rule was stored as "release" named its folders ``<preset>_reference...``;
    a sweep.json that lists such a folder (and not the new name) goes on in it."""
    listed = _listed(out)
    out_specs = []
    for s in specs:
        head, sep, tail = s.name.partition("_release")  # run_name: <preset>_<rule>[_<key><value>...]
        old = f"{head}_{STORED_RELEASE}{tail}"
        if s.rule == "release" and sep and s.name not in listed and old in listed:
            s = replace(s, name=old)
        out_specs.append(s)
    return out_specs


def _quiet(done, loss, best) -> None:
    return None


@dataclass
class SweepResult:
    out: Path
    runs: dict  # name -> {"status": ..., ...}
    wall_s: float = 0.0

    def counts(self) -> dict:
        c = {"done": 0, "skipped": 0, "running": 0, "pending": 0, "failed": 0}
        for r in self.runs.values():
            c[r["status"]] = c.get(r["status"], 0) + 1
        return c

    @property
    def failed(self) -> dict:
        return {k: v for k, v in self.runs.items() if v["status"] == "failed"}


class Status:
    """``<out>/sweep.json``, rewritten (atomically) on every change, and the progress callback.

    The runs an earlier sweep into ``out`` listed and this one does not (a sweep of fewer presets
    or values into the same folder) stay listed as they were: sweep.json lists every run of the
    folder, so ``sweep_status`` (``cernet sweep --status``) still reports them."""

    def __init__(self, out: Path, specs: list[RunSpec], meta: dict, on_change: Callable | None):
        self.out, self.meta, self.on_change = out, meta, on_change
        self.specs = {s.name: s for s in specs}
        self.res = SweepResult(out, {s.name: {"status": "pending"} for s in specs})
        self.earlier = {n: r for n, r in _listed_runs(out).items() if n not in self.specs}
        self.t0 = time.perf_counter()

    def set(self, name: str, **info) -> None:
        self.res.runs[name] = dict(info)
        self.write()
        if self.on_change is not None:
            self.on_change(self.res)

    def write(self) -> None:
        from cernet_cli.files import write_json

        self.res.wall_s = round(time.perf_counter() - self.t0, 2)
        doc = {
            **self.meta,
            "counts": self.res.counts(),
            "wall_s": self.res.wall_s,
            "runs": {**self.earlier, **{n: {**self.specs[n].record(), **r} for n, r in self.res.runs.items()}},
        }
        write_json(self.out / SWEEP_JSON, doc, indent=2, unknown=str, own=True)


def ray_available() -> bool:
    return importlib.util.find_spec("ray") is not None


def run_sweep(
    specs: list[RunSpec],
    out: str | Path,
    data: str = "builtin",
    engine: str = "ray",
    workers: int | None = None,
    save_every: int = 500,
    on_change: Callable | None = None,
    **options,
) -> SweepResult:
    """Train every run of ``specs`` not finished yet into ``<out>/<name>``; returns every run's status.
    ``options``: ``address`` (an existing cluster) and ``gpus_per_task`` of the Ray engine, and
    ``overwrite``.  A run folder is only ever written if it is new, this sweep's own, or
    (``overwrite``) another cernet run; never one holding other files, nor one another cernet
    process holds (``claim``)."""
    if engine not in ("ray", "local"):
        raise ValueError(f"engine must be ray or local, not {engine!r}")
    if engine == "ray" and not ray_available():
        raise RayMissing(RAY_HINT)
    unknown = sorted(set(options) - {"address", "gpus_per_task", "overwrite"})
    if unknown:
        raise TypeError(f"run_sweep() got unexpected keyword(s) {', '.join(unknown)}")
    settings = check_settings({"data": data if isinstance(data, str) else str(data), "save_every": save_every})
    data, save_every = settings["data"], settings["save_every"]
    from cernet_cli.files import output_lock

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data = str(Path(data).resolve()) if str(data) != "builtin" else "builtin"  # tasks may run elsewhere
    run = _Engine(engine, workers, options.get("address"), float(options.get("gpus_per_task") or 0.0), save_every)
    with output_lock(out / ".sweep.lock", f"the sweep in {out}"):
        specs = old_folder_names(out, specs)
        todo, status, keep = claim(out, [s for s in specs if not s.error], bool(options.get("overwrite")))
        return _sweep(specs, todo, status, keep, out, data, run, on_change)


@dataclass(frozen=True)
class _Engine:
    """Where and how the runs of a sweep train."""

    name: str
    workers: int | None
    address: str | None
    gpus_per_task: float
    save_every: int


def _sweep(specs, todo, status: dict, keep: set, out: Path, data: str, run: _Engine, on_change) -> SweepResult:
    engine, save_every = run.name, run.save_every
    st = Status(out, specs, {"engine": engine, "data": data, "save_every": save_every}, on_change)
    for s in specs:
        if s.error:  # refused by its config: never started, no folder
            st.res.runs[s.name] = {"status": "failed", "error": s.error}
    st.res.runs.update(status)
    st.write()
    if on_change is not None:
        on_change(st.res)
    try:
        if engine == "local":
            for s in todo:
                st.set(s.name, status="running")
                # one run at a time in this process: it may use every free core (threads=None)
                run = train_one(s.config.to_dict(), str(out / s.name), data, save_every, clear=s.name not in keep, threads=None)
                st.set(s.name, **run)
                if st.res.runs[s.name].get("error") == "interrupted":  # Ctrl-C inside train: stop the sweep
                    raise KeyboardInterrupt
        else:
            _run_ray(todo, out, data, st, run, keep)
    except KeyboardInterrupt:
        for r in st.res.runs.values():  # what was cut short is trained again by the next sweep
            if r["status"] == "running" or r.get("error") == "interrupted":
                r.clear()
                r["status"] = "pending"
        raise
    finally:
        st.write()
    return st.res


def _run_ray(todo: list[RunSpec], out: Path, data: str, st: Status, run: "_Engine", keep: set = frozenset()) -> None:
    """The runs as Ray tasks (one CPU each, OMP_NUM_THREADS=1); statuses as they finish."""
    import ray

    workers, gpus, save_every = run.workers, run.gpus_per_task, run.save_every
    address = run.address or os.environ.get("RAY_ADDRESS") or None
    env = {"env_vars": {"OMP_NUM_THREADS": "1", "CERNET_THREADS": "1"}}
    started = not ray.is_initialized()
    if started:
        if address:
            ray.init(address=address, runtime_env=env, log_to_driver=False, logging_level=logging.WARNING)
        else:
            ray.init(
                num_cpus=workers or os.cpu_count() or 1,
                num_gpus=None if gpus else 0,
                include_dashboard=False,
                runtime_env=env,
                log_to_driver=False,
                logging_level=logging.WARNING,
            )
    try:
        task = ray.remote(num_cpus=1, num_gpus=gpus, max_retries=0)(train_one)
        have = ray.cluster_resources()
        if gpus and not have.get("GPU"):
            raise ValueError("--gpus-per-task was given but the Ray cluster has no GPU")
        slots = int(have.get("CPU", 1))
        device = "cuda" if gpus else "cpu"
        refs = {
            task.remote(s.config.to_dict(), str(out / s.name), data, save_every, device, s.name not in keep): s.name for s in todo
        }
        for name in list(refs.values())[:slots]:
            st.set(name, status="running")
        waiting = list(refs)
        while waiting:
            ready, waiting = ray.wait(waiting, num_returns=1)
            name = refs[ready[0]]
            try:
                st.set(name, **ray.get(ready[0]))
            except Exception as e:  # noqa: BLE001 -- the worker died: reported, the others go on
                st.set(name, status="failed", error=f"{type(e).__name__}: {e}".splitlines()[0])
            for ref in waiting[:slots]:  # the queue moves up: the next ones start
                if st.res.runs[refs[ref]]["status"] == "pending":
                    st.set(refs[ref], status="running")
    finally:
        if started:
            ray.shutdown()


# --- where a sweep stands: `cernet sweep --status DIR` -------------------------------------------
# relative cost of one epoch, for projecting runs that have not started: the matrix products of a
# step (sum h^2 + 2 sum h h') plus a fixed share of the per-step work, per seed, half for the release
# rule (a forward pass, no backward); scaled by the s/epoch the sweep's own runs measured
STEP_OVERHEAD = 5_000


def epoch_cost(nodes: list[int], seeds: int, rule: str) -> float:
    sq = sum(h * h for h in nodes) + 2 * sum(a * b for a, b in zip(nodes[:-1], nodes[1:]))
    return seeds * (sq + STEP_OVERHEAD) * (0.5 if stored_rule_name(rule) == "release" else 1.0)


def _run_state(folder: Path, spec: RunSpec) -> dict:
    """One run's state from its folder: finished (run.json), in flight or stopped (resume.json's
    epoch and wall time), or not started."""
    from cernet_cli.files import is_held
    from cernet_cli.readers import read_json

    if run_finished(folder, spec):
        s = read_json(folder / RUN_JSON, "run summary")
        wall = s.get("wall_s")
        rate = wall / spec.epochs if isinstance(wall, (int, float)) and spec.epochs else None
        return {"state": "finished", "epoch": spec.epochs, "s_per_epoch": rate}
    busy = folder.is_dir() and is_held(folder / LOCK)
    try:
        doc = read_json(folder / RESUME_META, "resume state")
        epoch = int(doc.get("epoch", 0))
        wall = (doc.get("meta") or {}).get("wall_s")
    except (OSError, ValueError):
        epoch, wall = 0, None
    rate = wall / epoch if isinstance(wall, (int, float)) and epoch else None
    state = "in flight" if busy else ("stopped" if epoch else "left")
    return {"state": state, "epoch": epoch, "s_per_epoch": rate}


def sweep_status(out: str | Path) -> dict:
    """Where the sweep in ``out`` stands (its sweep.json and its run folders, on any machine the
    folder is copied to): per run its state (finished / in flight / stopped at epoch N / left /
    failed), epochs done, s/epoch measured, and the time left projected from the runs' own rates
    (one run at a time, as ``--engine local`` trains)."""
    from cernet_cli.constants import get_preset
    from cernet_cli.readers import read_json

    out = Path(out)
    doc = read_json(out / SWEEP_JSON, "sweep summary")
    runs = doc.get("runs") if isinstance(doc, dict) else None
    if not isinstance(runs, dict) or not runs:
        raise ValueError(f"{out / SWEEP_JSON} lists no runs: is {out} a cernet sweep folder?")
    rows = []
    for name, r in runs.items():
        if not isinstance(r, dict):
            continue
        spec = RunSpec(**{k: r[k] for k in ("name", "preset", "rule", "seeds", "first_seed", "epochs", "options") if k in r})
        spec = replace(spec, rule=stored_rule_name(spec.rule))  # an older sweep.json: the release as "reference"
        row = {"run": name, "preset": spec.preset, "rule": spec.rule, "epochs": spec.epochs, **_run_state(out / name, spec)}
        if r.get("status") == "failed" and row["state"] != "finished":
            row["state"], row["error"] = "failed", r.get("error")
        nodes = spec.options.get("nodes") or list(get_preset(spec.preset).nodes)
        row["cost"] = epoch_cost(nodes, spec.seeds, spec.rule) * spec.epochs
        rows.append(row)
    scales = [r["s_per_epoch"] * r["epochs"] / r["cost"] for r in rows if r["s_per_epoch"]]
    scale = float(sorted(scales)[len(scales) // 2]) if scales else None
    for r in rows:
        left = 1 - r["epoch"] / r["epochs"] if r["epochs"] else 0.0
        if r["state"] == "finished":
            r["left_s"] = 0.0
        elif r["s_per_epoch"]:
            r["left_s"] = r["s_per_epoch"] * (r["epochs"] - r["epoch"])
        else:
            r["left_s"] = scale * r["cost"] * left if scale else None
        del r["cost"]
    count = {s: sum(r["state"] == s for r in rows) for s in ("finished", "in flight", "stopped", "left", "failed")}
    known = [r["left_s"] for r in rows if r["left_s"] is not None]
    total = sum(known) if len(known) == len(rows) else None
    return {"out": str(out), "runs": rows, "counts": count, "left_s": total}
