"""cernet: a motor memory for robot arms (CERNet, Sawada, Pitti & Quoy).

The CLI (``cernet ...``) is a thin layer over this API::

    from cernet_cli import load_dataset, train, load_model, make_backend, session, generate
    ds = load_dataset("builtin")
    run = train(ds, preset="E", seeds=2, epochs=300, out="runs/e")
    mem = load_model("runs/e")
    with session(make_backend("sim")) as robot:
        g = generate(mem, robot, list("abc"))

Where things live (one home each; see CONTRIBUTING.md):

    model/        the network (network.py: the paper's equations), BPTT, the numba kernel, checkpoints
    data/         the dataset format and file I/O, the built-in alphabet, importers, the ground truth a model is scored against
    robot/        the backend interface, the registry of backends, the control loop and its safety limits
    training/     training rules (BPTT + Adam)
    inference/    online class inference by past reconstruction
    experiments/  record, generate, perturb, recognise, the paper's tables, the demo: each returns a result
    metrics/      DTW, recovery after a disturbance, recognition statistics
    baselines/    peers: DMP/ProMP reproduction, DTW nearest-neighbour recognition
    report/       Markdown reports and matplotlib figures
    viz/          live Rerun logging (sinks, blueprint, logger, arm, loop adapter, preview)
    cli/          the `cernet` command: option parsing and printing only

Importing ``cernet_cli`` is light: every name below is imported on first use, so the CLI starts
without torch, pinocchio, rerun or numba.
"""

from importlib import import_module

__version__ = "0.1.0"

# public name -> module that defines it (imported on first access)
_API = {
    "PRESETS": "constants",
    "get_preset": "constants",
    "CERNet": "model.network",
    "ModelConfig": "model.network",
    "n_params": "model.network",
    "Dataset": "data.dataset",
    "load_dataset": "data.dataset",
    "save_dataset": "data.dataset",
    "train": "training.loop",
    "TrainResult": "training.parts",
    "load_model": "model.memory",
    "MotorMemory": "model.memory",
    "Backend": "robot.backend",
    "BackendError": "robot.backend",
    "Features": "robot.backend",
    "make_backend": "robot.registry",
    "session": "robot.loop",
    "ControlLoop": "robot.loop",
    "SafetyLimits": "robot.safety",
    "generate": "experiments.generate",
    "LiveOptions": "experiments.generate",
    "Perturbation": "metrics.recovery",
    "perturb": "experiments.perturb",
    "record": "experiments.record",
    "RecordOptions": "experiments.record",
    "export_lerobot": "data.lerobot",
    "import_lerobot": "data.lerobot",
    "InferConfig": "inference.config",
    "Recogniser": "inference.reconstruction",
    "infer_batch": "inference.reconstruction",
}

__all__ = sorted(_API) + ["__version__"]


def __getattr__(name):
    if name in _API:
        return getattr(import_module(f".{_API[name]}", __name__), name)
    raise AttributeError(f"module 'cernet_cli' has no attribute {name!r}")


def __dir__():
    return __all__
