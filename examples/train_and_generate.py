"""Train CERNet on the built-in alphabet, then generate letters in closed loop on the simulator.

    python examples/train_and_generate.py            # what a bare `cernet train` trains (its defaults)
    python examples/train_and_generate.py --quick    # 3 letters, preset A, 60 epochs: seconds

The same as `cernet train` then `cernet generate --backend sim`, through the same API: the
training settings are the CLI's own defaults (`config_for`, so they follow any change to
`cernet train`), the progress lines and the projected time are the CLI's, and the DTW table is
the one `cernet generate` prints (x1e-1). `--quick` is `cernet train --preset A --epochs 60`.
"""

import argparse
import tempfile

from rich.console import Console

from cernet_cli.cli.generate import dtw_table
from cernet_cli.cli.train import config_for, projected_progress
from cernet_cli.data.dataset import load_dataset
from cernet_cli.data.truth import truth_for
from cernet_cli.experiments.generate import LiveOptions, generate
from cernet_cli.model.memory import load_model
from cernet_cli.progress import StepProgress
from cernet_cli.robot.loop import session
from cernet_cli.robot.registry import make_backend
from cernet_cli.training.loop import train

ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("--quick", action="store_true", help="preset A, 60 epochs, letters a-c (for tests)")
ap.add_argument("--data", default="builtin", help="'builtin' or a dataset file, as `cernet train --data`")
ap.add_argument("--out", default=None, help="run folder (default: a temporary folder)")
args = ap.parse_args()
console = Console()

data = load_dataset(args.data)  # the project's own alphabet, metres
if args.quick:
    data = data.select([c for c in "abc" if c in data.classes])
out = args.out or tempfile.mkdtemp(prefix="cernet-example-")

# 1. train: what `cernet train` would, with --preset A --epochs 60 under --quick
config = config_for(data, preset="A", epochs=60) if args.quick else config_for(data)
cfg, seeds, epochs, lr = config.model_config(), len(config.seed_list()), config.epochs, config.rule.lr
preset = cfg.preset
with StepProgress("train", epochs, console) as bar:
    console.print(f"training {preset} {cfg.nodes}, {seeds} seed(s) x {epochs} epochs, lr {lr:g} -> {out}")
    result = train(config, data, out=out, progress=projected_progress(bar, epochs))
best = min(result.summary()["seeds"], key=lambda r: r["min_loss"])
console.print(f"best seed {best['seed']}: min loss {best['min_loss']:.3e} at epoch {best['best_epoch']} -> {out}")

# 2. generate each letter in closed loop on the simulated Reachy arm (the measured tip is fed back)
memory = load_model(out)
labels = list(memory.classes)
with session(make_backend("sim")) as robot, StepProgress("generate", len(labels) * memory.steps, console, transient=True) as bar:
    live = LiveOptions(on_step=lambda letter, t, r: bar.update(advance=1, info=f"letter {letter}"))
    g = generate(memory, robot, labels, options=live)

# 3. score it as `cernet generate` does: the paper's DTW per axis against the training letter
console.print(dtw_table(g.score(truth_for(memory, "auto")), open_loop=False))
