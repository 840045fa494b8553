"""``cernet doctor``: is this environment ready, and if not, what to fix.

Each check gives a status (OK / WARN / FAIL), what it found, and a fix when it is not OK.  A
FAIL in an *essential* check (Python, torch, numpy, safetensors, the built-in alphabet, a tiny
training run) means cernet cannot work here; everything else (simulator libraries, Rerun, the
DTW C extension, each backend's extras) only limits what it can do.

    from cernet_cli.doctor import run_checks
    for c in run_checks():
        print(c.status, c.name, c.detail, c.fix)
"""

from __future__ import annotations

import importlib
import importlib.metadata as md
import os
import platform
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from typing import Callable

from cernet_cli.viz.sinks import has_display

OK, WARN, FAIL = "OK", "WARN", "FAIL"
RERUN_VERSION = "0.41"
TORCH_HINT = "pip install torch==2.13.0 (the CPU wheel; a bare `torch` requirement pulls a CUDA build)"
CPU_INDEX = "https://download.pytorch.org/whl/cpu"
CPU_WHEEL_FIX = (
    f"pip install --force-reinstall --no-deps torch==2.13.0 --index-url {CPU_INDEX}, then "
    "pip uninstall the nvidia-* packages (README, Install): saves several GB"
)
CUDA_WHEEL_FIX = (
    "to train on the GPU (--device cuda): pip install --force-reinstall torch==2.13.0 "
    "--index-url https://download.pytorch.org/whl/cu128 (pick the CUDA version nvidia-smi shows)"
)


@dataclass
class Check:
    name: str
    status: str  # OK, WARN or FAIL
    detail: str  # what was found
    fix: str = ""  # what to do when not OK
    essential: bool = False  # a FAIL here means cernet cannot run

    def to_dict(self) -> dict:
        return asdict(self)


def _version(dist: str) -> str | None:
    try:
        return md.version(dist)
    except md.PackageNotFoundError:
        return None


def _major_minor(v: str) -> tuple[int, int]:
    parts = (v.split("+")[0].split(".") + ["0", "0"])[:2]
    return tuple(int("".join(ch for ch in p if ch.isdigit()) or 0) for p in parts)


# --- the checks -------------------------------------------------------------------------------
def check_python() -> Check:
    v = platform.python_version()
    if sys.version_info >= (3, 11):
        return Check("python", OK, f"{v} ({sys.executable})", essential=True)
    return Check("python", FAIL, f"{v}: cernet needs Python >= 3.11", "use Python 3.11 or newer", essential=True)


def check_torch() -> Check:
    try:
        import torch
    except ImportError as e:
        return Check("torch", FAIL, f"not importable ({e})", TORCH_HINT, essential=True)
    threads, cores = torch.get_num_threads(), os.cpu_count() or 1
    if torch.cuda.is_available():
        where = f"CUDA {torch.version.cuda}, {torch.cuda.get_device_name(0)}"
    else:
        where = "CPU only" + (" (CUDA build, no GPU seen)" if torch.version.cuda else "")
    detail = f"{torch.__version__}, {where}, {threads} threads on {cores} cores"
    if threads > cores:
        return Check(
            "torch", WARN, detail, f"set OMP_NUM_THREADS={cores} (more threads than cores slows training)", essential=True
        )
    return Check("torch", OK, detail, essential=True)


def gpu_on_machine() -> str | None:
    """An NVIDIA GPU on this machine, whatever torch can use: its name (nvidia-smi) or 'NVIDIA driver'."""
    smi = shutil.which("nvidia-smi")
    if smi:
        try:
            r = subprocess.run([smi, "--query-gpu=name", "--format=csv,noheader"], capture_output=True, text=True, timeout=10)
            names = [line.strip() for line in r.stdout.splitlines() if line.strip()]
            if r.returncode == 0 and names:
                return names[0]
        except (OSError, subprocess.SubprocessError):
            pass
    if os.path.exists("/proc/driver/nvidia/version"):
        return "NVIDIA driver"
    return None


def _nvidia_libs_mb() -> float:
    """Size of the NVIDIA wheels next to torch (site-packages/nvidia), in MB."""
    import torch

    root = os.path.join(os.path.dirname(os.path.dirname(torch.__file__)), "nvidia")
    total = 0
    for d, _, files in os.walk(root):
        total += sum(os.path.getsize(os.path.join(d, f)) for f in files if not os.path.islink(os.path.join(d, f)))
    return total / 1e6


def torch_build_check(cuda_build: str | None, torch_sees_gpu: bool, gpu: str | None, libs_mb: float = 0.0) -> Check:
    """Does the installed torch build (CPU, or CUDA x.y) match this machine (a GPU or not)?"""
    name = "torch build"
    if cuda_build is None:
        if gpu:
            return Check(
                name,
                WARN,
                f"CPU build, but this machine has a GPU ({gpu}): training and inference run on "
                "the CPU (fine at these sizes; the GPU is unused)",
                CUDA_WHEEL_FIX,
            )
        return Check(name, OK, "CPU build, and this machine has no GPU: they match")
    libs = f" ({libs_mb / 1e3:.1f} GB of NVIDIA libraries)" if libs_mb > 50 else ""
    if torch_sees_gpu:
        return Check(name, OK, f"CUDA {cuda_build} build{libs}, and torch sees the GPU: they match")
    if gpu:
        return Check(
            name,
            WARN,
            f"CUDA {cuda_build} build{libs} and a GPU ({gpu}), but torch cannot use it "
            "(driver older than CUDA " + cuda_build + "?)",
            "update the NVIDIA driver, or install the torch build for the CUDA version nvidia-smi shows",
        )
    return Check(
        name, WARN, f"CUDA {cuda_build} build{libs} on a machine with no GPU: the CUDA part is never used", CPU_WHEEL_FIX
    )


def check_torch_build() -> Check:
    import torch

    cuda = torch.version.cuda
    return torch_build_check(cuda, bool(cuda) and torch.cuda.is_available(), gpu_on_machine(), _nvidia_libs_mb() if cuda else 0.0)


def check_numpy() -> Check:
    try:
        import numpy as np
    except ImportError as e:
        return Check("numpy", FAIL, f"not importable ({e})", "pip install 'numpy>=2'", essential=True)
    if _major_minor(np.__version__) < (2, 0):
        return Check("numpy", FAIL, f"{np.__version__}: cernet needs numpy >= 2", "pip install -U 'numpy>=2'", essential=True)
    return Check("numpy", OK, np.__version__, essential=True)


def check_safetensors() -> Check:
    try:
        import safetensors  # noqa: F401
    except ImportError as e:
        return Check(
            "safetensors", FAIL, f"not importable ({e}); checkpoints cannot be written", "pip install safetensors", essential=True
        )
    return Check("safetensors", OK, _version("safetensors") or "installed", essential=True)


def _module_check(name: str, module: str, dist: str, needed_for: str) -> Check:
    try:
        importlib.import_module(module)
    except Exception as e:  # ImportError, or a broken binary wheel
        return Check(name, WARN, f"not importable ({type(e).__name__}: {e}); needed for {needed_for}", f"pip install {dist}")
    return Check(name, OK, _version(dist) or "installed")


def check_placo() -> Check:
    return _module_check("placo", "placo", "placo", "the simulator's inverse kinematics")


def check_pinocchio() -> Check:
    return _module_check("pinocchio (pin)", "pinocchio", "pin", "forward kinematics (sim, dynamixel)")


def check_numba() -> Check:
    """The live-recognition kernel: numba imports, and the window kernel compiles and runs."""
    try:
        import numba  # noqa: F401
    except Exception as e:
        return Check(
            "numba (live kernel)",
            WARN,
            f"not importable ({type(e).__name__}: {e}); live recognition "
            "falls back to torch, ~7x slower at batch 1 (too slow for 20 Hz with F)",
            "pip install 'numba>=0.61'",
        )
    import torch

    from cernet_cli.model.kernels import NumbaWindow
    from cernet_cli.model.network import CERNet, ModelConfig

    net = CERNet(ModelConfig.from_preset("D", n_classes=3), 1, generator=torch.Generator().manual_seed(0))
    t0 = time.perf_counter()
    nw = NumbaWindow(net)  # compiles (first run) or loads numba's cache
    ready = time.perf_counter() - t0
    import numpy as np

    loss, dC, _ = nw.one(
        np.full(3, 1 / 3, np.float32), np.zeros((20, 3), np.float32), None, np.full(20, 1 / 20, np.float32), False
    )
    if not (np.isfinite(loss) and np.isfinite(dC).all()):
        return Check(
            "numba (live kernel)",
            WARN,
            "the window kernel returned non-finite values",
            "reinstall numba (pip install --force-reinstall 'numba>=0.61')",
        )
    return Check("numba (live kernel)", OK, f"{_version('numba') or 'installed'}, window kernel ready in {ready:.1f} s")


def check_rerun() -> list[Check]:
    v = _version("rerun-sdk")
    if v is None:
        return [
            Check(
                "rerun-sdk",
                WARN,
                "not installed: no live visualisation or .rrd recordings",
                f"pip install 'rerun-sdk=={RERUN_VERSION}.*'",
            )
        ]
    try:
        import rerun  # noqa: F401
    except Exception as e:
        return [
            Check(
                "rerun-sdk",
                WARN,
                f"{v} installed but not importable ({e})",
                f"pip install --force-reinstall 'rerun-sdk=={RERUN_VERSION}.*'",
            )
        ]
    out = []
    if ".".join(v.split(".")[:2]) != RERUN_VERSION:
        out.append(
            Check(
                "rerun-sdk",
                WARN,
                f"{v}: cernet is written for {RERUN_VERSION} (the API changed a lot)",
                f"pip install 'rerun-sdk=={RERUN_VERSION}.*'",
            )
        )
    else:
        out.append(Check("rerun-sdk", OK, v))
    if has_display():
        out.append(Check("display (viewer)", OK, "a display is available: the viewer can be spawned"))
    else:
        out.append(
            Check(
                "display (viewer)",
                WARN,
                "no DISPLAY/WAYLAND_DISPLAY: spawning the viewer would silently drop the data",
                "save a .rrd recording and open it where there is a screen (`rerun file.rrd`), "
                "or stream to a viewer on another machine",
            )
        )
    return out


def check_dtaidistance() -> Check:
    try:
        from dtaidistance import dtw
    except ImportError as e:
        return Check(
            "dtaidistance", FAIL, f"not importable ({e}); DTW scores and the DTW peer need it", "pip install dtaidistance"
        )
    v = _version("dtaidistance") or "installed"
    try:
        c_ok = bool(dtw.try_import_c(verbose=False))
    except Exception:
        c_ok = False
    if not c_ok:
        return Check(
            "dtaidistance",
            WARN,
            f"{v}, C extension missing: DTW falls back to slow Python",
            "pip install --force-reinstall --no-binary dtaidistance dtaidistance "
            "(needs a C compiler), or a wheel for this platform",
        )
    return Check("dtaidistance", OK, f"{v}, C extension available")


def check_backends() -> list[Check]:
    from cernet_cli.robot.backend import BackendError
    from cernet_cli.robot.registry import discover, install_hint

    entries = discover()
    if not entries:
        return [
            Check(
                "backends",
                FAIL,
                "no backend registered under the cernet.backends entry point",
                "reinstall cernet (pip install -e .) so its entry points are registered",
            )
        ]
    out = []
    for name, entry in entries.items():
        label = f"backend {name}"
        src = f"from {entry.dist}" if entry.dist else entry.value
        for other in entry.shadowed:  # a plugin registering a built-in's name: the built-in wins
            out.append(Check(label, WARN, f"{other} registers the same name and is ignored", "rename that plugin's entry point"))
        try:
            cls = entry.load()
        except BackendError as e:
            hint = f"fix or uninstall the package {entry.dist}" if entry.dist and entry.dist != "cernet" else install_hint(name)
            out.append(Check(label, WARN, f"{src}: cannot be loaded ({e})", hint))
            continue
        except Exception as e:  # a broken plugin must not break the doctor
            out.append(
                Check(
                    label,
                    WARN,
                    f"{src}: loading {entry.value} failed ({type(e).__name__}: {e})",
                    f"fix or uninstall the package {entry.dist or ''}".strip(),
                )
            )
            continue
        miss = cls.missing()
        if miss:  # the command the backend names (Backend.install_command), the one `cernet backends` prints
            fix = cls.install_command()
            if fix is None and entry.dist and entry.dist != "cernet":  # a plugin: its own dependencies
                fix = f"pip install --force-reinstall {entry.dist} (it brings its dependencies)"
            out.append(Check(label, WARN, f"{src}: needs {', '.join(miss)}, not installed", fix or install_hint(name)))
        else:
            f = cls.features
            what = ", ".join(
                k for k, on in (("simulated", f.simulated), ("move", f.can_move), ("compliant", f.can_compliant)) if on
            )
            out.append(Check(label, OK, f"{src}: usable ({what}; {1 / f.control_period:g} Hz)"))
    return out


def check_alphabet() -> Check:
    import numpy as np

    from cernet_cli.constants import N_CLASSES, STEPS_PER_LETTER
    from cernet_cli.data.alphabet import builtin_alphabet

    ds = builtin_alphabet()
    a = ds.trajectories
    if a.shape != (N_CLASSES, STEPS_PER_LETTER, 3) or not np.isfinite(a).all():
        return Check(
            "built-in alphabet",
            FAIL,
            f"unexpected shape {a.shape} or non-finite values",
            "reinstall cernet and Hershey-Fonts (pip install -e . Hershey-Fonts)",
            essential=True,
        )
    return Check(
        "built-in alphabet",
        OK,
        f"{len(ds)} letters x {ds.steps} steps, x {a[..., 0].min():.2f}..{a[..., 0].max():.2f} m",
        essential=True,
    )


def check_training(epochs: int = 20) -> Check:
    """A tiny model (preset A, three letters) trains a few epochs and its loss goes down."""
    import numpy as np

    from cernet_cli.data.alphabet import builtin_alphabet
    from cernet_cli.training.config import BPTTConfig, TrainConfig
    from cernet_cli.training.loop import train

    ds = builtin_alphabet(steps=30).select("abc")
    t0 = time.perf_counter()
    res = train(TrainConfig(preset="A", seeds=1, epochs=epochs, save_every=None, rule=BPTTConfig(lr=1e-2)), ds)
    wall = time.perf_counter() - t0
    h = np.asarray(res.history)[:, 0]
    if not np.isfinite(h).all() or not h[-1] < h[0]:
        return Check(
            "tiny training",
            FAIL,
            f"loss did not go down ({h[0]:.3g} -> {h[-1]:.3g})",
            "check the torch install (pip install --force-reinstall torch==2.13.0)",
            essential=True,
        )
    return Check(
        "tiny training",
        OK,
        f"{epochs} epochs in {wall:.1f} s ({wall / epochs * 1e3:.0f} ms/epoch), loss {h[0]:.3g} -> {h[-1]:.3g}",
        essential=True,
    )


def _guard(name: str, fn: Callable, essential: bool) -> list[Check]:
    try:
        r = fn()
    except Exception as e:
        return [
            Check(
                name,
                FAIL if essential else WARN,
                f"{type(e).__name__}: {e}",
                "see the message; reinstall cernet with pip install -e .",
                essential,
            )
        ]
    return r if isinstance(r, list) else [r]


# what the slow checks are doing, for the progress line
SLOW = {
    "numba (live kernel)": "compiling the live kernel (about 20 s the first time, then cached)",
    "tiny training": "training a tiny model for a few epochs",
    "placo": "importing placo",
    "rerun-sdk": "importing rerun",
}


def run_checks(
    train: bool = True, on_check: Callable[[Check], None] | None = None, on_start: Callable[[str], None] | None = None
) -> list[Check]:
    """Every check, in order (``train=False`` skips the tiny training run).  ``on_start(name)`` is
    called before each check, ``on_check(check)`` after each result."""
    plan = [
        ("python", check_python, True),
        ("torch", check_torch, True),
        ("torch build", check_torch_build, False),
        ("numpy", check_numpy, True),
        ("safetensors", check_safetensors, True),
        ("placo", check_placo, False),
        ("pinocchio (pin)", check_pinocchio, False),
        ("rerun-sdk", check_rerun, False),
        ("dtaidistance", check_dtaidistance, False),
        ("numba (live kernel)", check_numba, False),
        ("backends", check_backends, False),
        ("built-in alphabet", check_alphabet, True),
    ]
    if train:
        plan.append(("tiny training", check_training, True))
    out = []
    for name, fn, essential in plan:
        if on_start is not None:
            on_start(name)
        for c in _guard(name, fn, essential):
            out.append(c)
            if on_check is not None:
                on_check(c)
    return out


def essential_failures(checks: list[Check]) -> list[Check]:
    return [c for c in checks if c.essential and c.status == FAIL]
