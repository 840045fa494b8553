"""cernet: a motor memory for robot arms (CERNet, Sawada, Pitti & Quoy).

The CLI (``cernet ...``) is a thin layer over this API::

    from cernet_cli import load_dataset, train, load_model
    ds = load_dataset("builtin")
    run = train(ds, preset="E", seeds=2, epochs=300, out="runs/e")
    mem = load_model("runs/e")
"""

from .constants import PRESETS, get_preset
from .model import CERNet, ModelConfig, n_params

__version__ = "0.1.0"

__all__ = ["CERNet", "ModelConfig", "n_params", "PRESETS", "get_preset", "__version__"]


def __getattr__(name):   # lazy, so `import cernet_cli` stays light
    from importlib import import_module
    lazy = {
        "Dataset": "dataset", "load_dataset": "dataset", "save_dataset": "dataset",
        "train": "training", "TrainResult": "training",
        "load_model": "checkpoint", "MotorMemory": "checkpoint",
    }
    if name in lazy:
        return getattr(import_module(f".{lazy[name]}", __name__), name)
    raise AttributeError(name)
