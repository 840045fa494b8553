"""Recognise which letter each recorded demonstration is, and how confident the model is.

    python examples/infer_from_recording.py --model runs/F --recording data/recorded/demonstrations.npz
    python examples/infer_from_recording.py --quick      # tiny model + a simulated recording, seconds

The same as `cernet infer --model M --from RECORDING`, through the same API: the recognition
settings and the calibration are the CLI's own defaults (`default_config`, so they follow any
change to `cernet infer`), with its progress lines and its summary.  Without --recording, the
simulated person draws the letters on the simulator first (as `cernet record --backend sim`
would); without --model, a small model is trained on the built-in alphabet (`cernet train
--preset A`'s settings, with the CLI's progress).
"""

import argparse
import tempfile

from rich.console import Console

from cernet_cli.cli.infer import default_config, print_batch
from cernet_cli.cli.train import config_for, projected_progress
from cernet_cli.data.dataset import load_dataset
from cernet_cli.data.truth import truth_for
from cernet_cli.experiments.recognise import Scoring, recognise, recorded_trials
from cernet_cli.experiments.record import record
from cernet_cli.model.memory import load_model
from cernet_cli.progress import StepProgress
from cernet_cli.robot.loop import session
from cernet_cli.robot.registry import make_backend
from cernet_cli.training.loop import train

ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("--model", help="a run folder from `cernet train` or a .safetensors checkpoint")
ap.add_argument("--recording", help="a dataset (.npz) from `cernet record`")
ap.add_argument("--quick", action="store_true", help="tiny model, 2 letters (for tests)")
args = ap.parse_args()
console = Console()
letters = "lo" if args.quick else "abcde"

if args.model:
    memory = load_model(args.model)
else:  # `cernet train --preset A --epochs N` on these letters
    out = tempfile.mkdtemp(prefix="cernet-example-")
    ds = load_dataset("builtin").select(letters)
    config = config_for(ds, preset="A", epochs=60 if args.quick else 600)
    with StepProgress("train", config.epochs, console) as bar:
        train(config, ds, out=out, progress=projected_progress(bar, config.epochs))
    memory = load_model(out)

if args.recording:
    demos = load_dataset(args.recording)
else:  # the simulated person draws each letter on the simulated arm
    with session(make_backend("sim", {"variation": "human", "seed": 1})) as robot:
        demos = record(robot, letters, steps=memory.steps, person_draws="builtin").dataset

cfg, calibration = default_config(memory, seed=0)  # a bare `cernet infer`'s settings
trials = recorded_trials(demos, args.recording or "simulated recording")
with StepProgress("infer", trials.observed.shape[1], console, transient=True) as bar:
    rec = recognise(
        memory,
        trials,
        cfg,
        Scoring(truth=truth_for(memory, "auto")),
        calibration=calibration,
        progress=lambda done, total: bar.update(done),
    )

for label, top1, top2 in zip(trials.labels, rec.top1, rec.top2):
    console.print(f"drawn {label}: top-1 {top1}, top-2 {top2}")
print_batch(rec)
