"""Train CERNet on the built-in alphabet, then generate letters in closed loop on the simulator.

    python examples/train_and_generate.py            # preset E, all 26 letters, 1500 epochs (~minutes)
    python examples/train_and_generate.py --quick    # 3 letters, a tiny model, seconds

The same as `cernet train` then `cernet generate --backend sim`, in a few lines of Python.
"""

import argparse
import tempfile

from cernet_cli.data.dataset import load_dataset
from cernet_cli.experiments.generate import generate
from cernet_cli.metrics.dtw import dtw_score
from cernet_cli.model.memory import load_model
from cernet_cli.robot.loop import session
from cernet_cli.robot.registry import make_backend
from cernet_cli.training.bptt_adam import train

ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("--quick", action="store_true", help="a tiny model on 3 letters (for tests)")
ap.add_argument("--out", default=None, help="run folder (default: a temporary folder)")
args = ap.parse_args()

letters = "abc" if args.quick else "abcdefghijklmnopqrstuvwxyz"
data = load_dataset("builtin").select(letters)                  # the project's own alphabet, metres
out = args.out or tempfile.mkdtemp(prefix="cernet-example-")

# 1. train: one seed of a preset (A = single-mini for --quick, E = multi-standard otherwise)
result = train(data, preset="A" if args.quick else "E", seeds=1, epochs=60 if args.quick else 1500,
               lr=1e-2 if args.quick else 3e-3, out=out)
print(f"trained {result.summary()['params']} parameters, min loss {min(result.min_loss):.2e} -> {out}")

# 2. generate each letter in closed loop on the simulated Reachy arm (the measured tip is fed back)
memory = load_model(out)
with session(make_backend("sim")) as robot:
    g = generate(memory, robot, list(letters))

# 3. score it as the paper does: DTW per axis (metres) against the training letter
for i, letter in enumerate(letters):
    print(f"{letter}: DTW {dtw_score(g.observed[i], data.trajectories[i]):.4f} m")
