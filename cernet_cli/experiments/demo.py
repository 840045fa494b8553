"""The main job on built-in defaults: train, generate in closed loop, perturb, infer, report.

``run_demo()`` is what ``cernet demo`` runs: everything on the built-in alphabet and the
simulated Reachy arm, one report folder at the end (report.md with figures, summary.json, a
Rerun recording).  The defaults take a few minutes on two cores; ``paper=True`` switches to the
paper's protocol (multi-large, 10 seeds, 10,000 epochs, 10 trials per letter: hours on a CPU).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from cernet_cli import constants as K
from cernet_cli.files import write_json
from cernet_cli.training.config import BPTTConfig, TrainConfig


def demo_training() -> TrainConfig:
    """The demo's training: the best that bench/time_to_quality.py found for its ~2 min budget on the
    built-in alphabet (docs/evaluation.md, "Time to quality"): single-large (C, tanh) at a constant
    lr 1.5e-2 for 2,000 epochs (~80 s of training). Over seeds 0/1/2: DTW 0.213/0.231/0.229e-1 and
    26/26/25 letters read, against 0.252/0.236/0.349 and 25/26/24 at lr 1e-2 and 0.202/0.304/0.240,
    26/25/26 at 2e-2. E for 1,200 epochs gave 0.64e-1 and 20/26; cosine lr and the alpha decay did
    not pay at this length; leaky-ReLU reads 26/26 but recognises badly (Top-1 0.13)."""
    return TrainConfig(
        preset="C", seeds=1, epochs=2000, activation="tanh", rule=BPTTConfig(lr=1.5e-2, schedule="constant", warmup=0)
    )


@dataclass
class DemoConfig:
    """What ``cernet demo`` runs: the training (a TrainConfig: its data is the demo's data; the
    paper's protocol is ``training.config.paper_config()`` with 10 trials), then the stages."""

    out: Path = Path("runs/demo")
    train: TrainConfig = field(default_factory=demo_training)
    letters: str | None = None  # a subset of the classes (default: all)
    trials: int = 2  # recognition trials per letter
    variation: str = "human"  # the simulated person's variation (see cernet_backends.sim)
    perturb_letters: str = "bekm"
    perturb_kind: str = "push"  # a push moves the path where a reader sees it (see _PUSH_NOTE)
    perturb_size: float = 0.03
    perturb_backend: str | None = None  # None: the physics body (mujoco) when it is installed, else sim
    rerun: str | None = "save"  # "save": <out>/demo.rrd; "off"; or any --rerun spec
    seed: int = 0  # of every stage: the simulated arm and person, recognition and the first network (first_seed)


# What the disturbance shows, and why a push (issue 41, item 8).
_PUSH_NOTE = (
    "Why a push: it moves the arm itself, so the path leaves the letter while the tip is pushed and "
    "comes back once it is released. What brings it back is the arm's own position control (on the "
    "simulator a 30 ms joint lag against the 50 ms control period; on the physics body its servos), in "
    "closed loop and in open-loop playback alike, so both modes score nearly the same. An observation "
    "offset instead (`cernet perturb --kind offset`) changes only what the model sees; with the default "
    "model's posterior update rates (the paper's Table I) the network's feedback is weak, and a 3 cm "
    "offset moved the closed-loop path by about 0.03 cm: too little to see in a figure."
)


def perturb_backend(cfg: "DemoConfig") -> str:
    """Where the demo pushes the arm: the given backend, else the physics body (mujoco) when it is
    installed (a push there is a force on a body with mass and servos), else the kinematic simulator."""
    if cfg.perturb_backend:
        return cfg.perturb_backend
    from cernet_cli.robot.registry import discover, get_backend_class

    if "mujoco" in discover():
        try:
            if not get_backend_class("mujoco").missing():
                return "mujoco"
        except Exception:  # noqa: BLE001 -- a broken plugin install: the simulator it is
            pass
    return "sim"


def _stage(log, name):
    log(f"[bold cyan]{name}[/]")


def run_demo(cfg: DemoConfig, log: Callable[[str], None] | None = None, reporter=None) -> dict:
    """Train, generate, perturb, recognise, report; returns the summary (also in summary.json).

    ``reporter`` (a ``cernet_cli.progress.Reporter``) shows the progress of every stage; by default
    it goes to ``logging`` (logger ``cernet.progress``), quiet unless logging is configured.
    """
    from cernet_cli.progress import Reporter
    from cernet_cli.robot.loop import session
    from cernet_cli.robot.registry import make_backend
    from cernet_cli.viz.logger import VizConfig, open_viz
    from cernet_cli.viz.sinks import parse_sink

    # the Rerun spec is checked before any work: "save" is <out>/demo.rrd, anything else a --rerun spec
    sink = parse_sink(f"save:{Path(cfg.out) / 'demo.rrd'}" if cfg.rerun == "save" else (cfg.rerun or "off"))
    reporter = reporter or Reporter()
    d = _Demo(cfg, log or reporter.log, reporter)
    mem = d.train()
    vz = open_viz(sink, config=VizConfig(classes=mem.classes, title="cernet demo"))
    body = perturb_backend(cfg)
    with vz:
        with session(make_backend("sim", {"seed": cfg.seed})) as robot:
            d.generate(mem, robot, vz)
        with session(make_backend(body, {"seed": cfg.seed})) as robot:
            d.perturb(mem, robot, body)
    d.recognise(mem)
    return d.finish(sink if vz.enabled else None)


def _rerun_line(sink) -> str:
    if sink is None:
        return "no Rerun recording (--rerun off)"
    if sink.kind == "save":
        return f"`{Path(sink.target).name}` — Rerun recording (`rerun {sink.target}`)"
    return f"the Rerun recording was streamed ({sink}), not saved"


def _weight(h: dict, icfg) -> str:
    """The velocity weight recognition used ('3, fitted with the temperature' when calibration chose it)."""
    w = h.get("velocity_weight")  # the one the cost used (synthesis_batch's hypotheses)
    return ("?" if w is None else f"{w:g}") + (", fitted with the temperature" if icfg.velocity_weight is None else "")


def recogniser_text(rec, icfg) -> str:
    """What recognised the trials, as `cernet infer` runs it, in one sentence for the report."""
    if icfg.method == "past":
        return (
            f"C starts as N(0, 0.1²) noise and is updated by past reconstruction ({icfg.optimizer}, "
            f"alpha_c {icfg.alpha_c:g}, window {icfg.window}, {icfg.iters} iterations per step)."
        )
    from cernet_cli.inference.temperature import describe_temperature

    h = rec.result.hypotheses or {}
    kind = {
        "demos": "one per training demonstration",
        "onehot": "one per class",
        "both": "one per class and per training demonstration",
    }.get(h.get("kind"), str(h.get("kind")))
    cost = f"DTW (band {icfg.band or 'none'})" if icfg.cost == "dtw" else "a grid of re-timings"
    conf = (
        f"calibrated on the training data (temperature {describe_temperature(rec.result.temperature_curve)})"
        if rec.calibrated
        else f"uncalibrated (temperature 1: {rec.uncalibrated_reason})"
    )
    return (
        f"recognition by synthesis, as `cernet infer` runs it by default: {h.get('count', '?')} hypotheses "
        f"({kind}) regenerated by the network, each compared with the observed prefix by {cost} on position and "
        f"velocity (weight {_weight(h, icfg)}); p(class) is the softmax of minus the best cost, {conf}."
    )


class _Demo:
    """The demo's stages, each adding its section to the report and its numbers to the summary."""

    def __init__(self, cfg: DemoConfig, log, reporter):
        from cernet_cli.data.dataset import load_dataset
        from cernet_cli.report.markdown import Report

        self.cfg, self.log, self.reporter = cfg, log, reporter
        self.out = Path(cfg.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.t_start = time.perf_counter()
        from cernet_cli.training.config import resolve

        self.ds = load_dataset(cfg.train.data)
        if cfg.letters:
            self.ds = self.ds.select(list(cfg.letters))
        self.training = tc = resolve(replace(cfg.train, first_seed=cfg.seed), self.ds)  # once: train takes it as it is
        own = {k: str(v) if isinstance(v, Path) else v for k, v in asdict(cfg).items() if k != "train"}
        self.summary: dict = {"config": {**own, "train": tc.to_dict()}}
        self.rep = Report("cernet demo", self.out)
        self.rep.text(
            f"Built-in defaults: data `{tc.data}` ({len(self.ds)} trajectories), the simulated Reachy 2021 "
            f"left arm (`sim` backend), preset {tc.preset}, {len(tc.seed_list())} seed(s) x {tc.epochs} epochs. "
            "Every number below was measured in this run."
        )
        self.hook = None

    def train(self):
        from cernet_cli.model.memory import load_model
        from cernet_cli.model.network import n_params
        from cernet_cli.progress import train_callback
        from cernet_cli.training.loop import train

        tc, rep = self.training, self.rep
        _stage(self.log, f"1/4 train {tc.preset or 'custom'} on {tc.data}")
        from cernet_cli.model.kernels import numba_available, prepare_training_kernel

        if numba_available():  # what `cernet train` shows too: a fresh machine compiles the kernel once
            with self.reporter.busy("train: preparing the compiled training kernel (compiled once per machine)", start=True):
                prepare_training_kernel(len(tc.model_config().nodes), tc.rule_name)
        with self.reporter.steps("train", tc.epochs) as bar:
            res = train(tc, self.ds, out=self.out / "model", progress=train_callback(bar))
        if res.interrupted:
            raise KeyboardInterrupt
        mem = load_model(self.out / "model")
        self.summary["train"] = res.summary()
        rep.heading("1. Training")
        rep.table(
            ["preset", "nodes", "params", "epochs", "min loss (best seed)", "best epoch", "wall (s)"],
            [
                [
                    tc.preset or "custom",
                    mem.config.nodes,
                    n_params(mem.config),
                    res.epochs_done,
                    f"{min(res.min_loss):.3e}",
                    res.best_epoch[int(np.argmin(res.min_loss))],
                    f"{res.wall_s:.1f}",
                ]
            ],
        )
        rep.text("Loss: Eq. 7 averaged over steps and sequences, in the scaled units ([-0.9, 0.9]).")
        self.labels = list(mem.classes)
        from cernet_cli.data.truth import truth_array

        self.R = truth_array(self.ds, self.labels, mem.steps)
        return mem

    def generate(self, mem, robot, vz):
        from cernet_cli.data.dataset import save_dataset
        from cernet_cli.experiments.generate import LiveOptions, generate
        from cernet_cli.metrics.dtw import dtw_table, nearest_letters
        from cernet_cli.report.figures import plot_letters
        from cernet_cli.report.markdown import fmt_pm
        from cernet_cli.viz.loop import LoopViz, chain

        ds, rep, summary, labels, R, out, log = self.ds, self.rep, self.summary, self.labels, self.R, self.out, self.log
        # 2. generate -------------------------------------------------------------------------
        _stage(log, f"2/4 generate {len(labels)} letters in closed loop on the simulator")
        self.hook = hook = LoopViz(vz, robot, truth=ds, mode="closed loop") if vz.enabled else None
        with self.reporter.steps("generate", len(labels) * mem.steps) as bar:
            on_step = chain(lambda l, t, r: bar.update(advance=1, info=f"letter {l}"), hook and hook.on_step)
            g = generate(mem, robot, labels, options=LiveOptions(on_step=on_step, **(hook.future if hook else {})))
        if g.interrupted:
            raise KeyboardInterrupt
        table = dtw_table(g.observed, R, labels)
        open_loop = mem.open_loop(labels)
        table_model = dtw_table(open_loop, R, labels)
        summary["generate"] = {"dtw": table, "dtw_model_alone": table_model, "clipping": g.clipping}
        save_dataset(g.dataset(robot.features.control_period, {"robot": "sim", "source": "cernet demo"}), out / "generated.npz")
        fig_letters = plot_letters(
            ds,
            rep.figure_path("generated.png"),
            title="closed-loop generation on the simulated arm over the training letters",
            overlay=g.dataset(robot.features.control_period),
            labels=("training letter", "generated (closed loop)"),
        )
        rep.heading("2. Closed-loop generation")
        rep.text(
            "Each step the model predicts the next tip position, the simulated arm moves there through IK "
            "and its joint dynamics, and the **measured** position is fed back as the observation."
        )
        rep.table(
            ["", "DTW (x1e-1, mean ± sd over letters)", "paper (sim) for this preset"],
            [
                [
                    "closed loop on the simulator",
                    fmt_pm(table["mean"], table["sd"], 10, 3),
                    fmt_pm(*K.PAPER_DTW_SIM_E1.get(mem.config.preset or "", (None, None)), 1, 2),
                ],
                ["the model alone (open loop, no robot)", fmt_pm(table_model["mean"], table_model["sd"], 10, 3), ""],
            ],
        )
        rep.image(
            fig_letters,
            "Every letter as the simulated arm drew it in closed loop (orange) over the letter the "
            "model was trained on (blue), seen from above, all panels at one scale. Look for orange "
            "lying on blue: same shape, same size, same start (the dot). Bold strokes are the pen on "
            "the table; a letter that drifts or shrinks is where the DTW above is large.",
            alt="generated letters over the training letters",
        )
        named, _ = nearest_letters(g.observed, ds.trajectories, ds.labels)
        ok = sum(a == b for a, b in zip(labels, named))  # does each letter read as itself?
        summary["generate"].update(recognised_as=dict(zip(labels, named)), read_correctly=ok)
        rep.text(
            "Recognised as (the DTW nearest training letter): "
            + "  ".join(f"{a}→{b}" if a == b else f"**{a}→{b}**" for a, b in zip(labels, named))
            + f" — **{ok}/{len(labels)} read correctly**."
        )

    def perturb(self, mem, robot, body: str = "sim"):
        from cernet_cli.experiments.generate import LiveOptions
        from cernet_cli.experiments.perturb import perturb
        from cernet_cli.metrics.recovery import Perturbation
        from cernet_cli.viz.loop import chain

        cfg, ds, summary, labels, log = self.cfg, self.ds, self.summary, self.labels, self.log
        # 3. perturb --------------------------------------------------------------------------
        pl = [l for l in cfg.perturb_letters if l in mem.classes] or labels[:3]
        what = "push" if cfg.perturb_kind == "push" else "observation offset"
        _stage(
            log,
            f"3/4 perturbation: a {cfg.perturb_size * 100:.0f} cm {what} over steps "
            f"{K.PERTURB_START}-{K.PERTURB_END} on {''.join(pl)} ({body} backend)",
        )
        p = Perturbation(kind=cfg.perturb_kind, size=cfg.perturb_size, direction="x")
        # closed loop and open loop, each unperturbed and perturbed: 4 runs of every letter
        with self.reporter.steps("perturb", 4 * len(pl) * mem.steps) as bar:
            if self.hook is not None:
                self.hook.perturbation = p
            pr = perturb(
                {"closed_loop": mem},
                robot,
                pl,
                p,
                truth=ds,
                options=LiveOptions(
                    on_run=self.hook and (lambda mode, pert: self.hook.on_run(f"perturbation, {mode}", pert)),
                    on_step=chain(lambda l, t, r: bar.update(advance=1, info=f"letter {l}"), self.hook and self.hook.on_step),
                    **(self.hook.future if self.hook else {}),
                ),
            )
        summary["perturb"] = {
            "perturbation": p.to_dict(),
            "backend": body,
            **{mode: {"summary": v["summary"], "dtw_unperturbed": v["dtw_unperturbed"]} for mode, v in pr["modes"].items()},
        }
        self._perturb_report(mem, pl, p, pr, body)

    def _perturb_report(self, mem, pl, p, pr, body: str = "sim"):
        from cernet_cli.experiments.generate import Generation
        from cernet_cli.report.figures import perturbation_figure

        rep, labels, R = self.rep, self.labels, self.R
        rep.heading("3. Perturbation")
        size = f"{p.size * 100:.0f} cm along x during steps {p.start}-{p.end}"
        rep.text(
            (
                f"An observation offset of {size}: the model is fed the measured position plus the offset, "
                "the arm is not touched."
                if p.kind == "offset"
                else f"A push of {size} on the {'physics body (MuJoCo)' if body == 'mujoco' else 'kinematic simulator'}: "
                "the arm's tip is pushed, the model goes on."
            )
            + " The model in closed loop beside open-loop playback of the same model, each against its own "
            f"unperturbed run, on {len(pl)} letters ({''.join(pl)})."
        )
        rows = []
        for mode, v in pr["modes"].items():
            s = v["summary"]
            rows.append(
                [
                    mode.replace("_", " "),
                    f"{100 * s['peak_deviation_mean']:.2f}",
                    f"{s['recovery_steps_mean']:.1f}" if s["recovery_steps_mean"] is not None else "–",
                    f"{s['not_recovered']} of {len(pl)}",
                    f"{10 * s['dtw_after_mean']:.3f}",
                    f"{10 * s['dtw_after_unperturbed_mean']:.3f}",
                ]
            )
        rep.table(
            ["mode", "peak deviation (cm)", "steps to recover", "not recovered", "DTW after (x1e-1)", "same, unperturbed"], rows
        )
        m = {mode: 100 * v["summary"]["peak_deviation_mean"] for mode, v in pr["modes"].items()}
        rep.text(
            "Peak deviation and recovery are measured against the same mode's unperturbed run; "
            "'steps to recover' counts from the end of the disturbance until the path is back within "
            "5 mm and stays there (a path that never leaves 5 mm counts 0).",
            _PUSH_NOTE,
            f"In this run the {p.size * 100:.0f} cm {'offset' if p.kind == 'offset' else 'push'} moved the "
            f"closed-loop path by {m.get('closed_loop', float('nan')):.2f} cm at most (mean over the letters) "
            f"and the open-loop one by {m.get('open_loop', float('nan')):.2f} cm.",
        )
        clean, pert = pr["runs"]["closed_loop"]
        i = 0

        def one(gen):
            return Generation(
                [gen.labels[i]],
                gen.observed[i : i + 1],
                gen.predictions[i : i + 1],
                gen.commands[i : i + 1],
                gen.eps[i : i + 1],
                gen.layer_error[i : i + 1],
                gen.closed_loop,
            )

        fig_p = perturbation_figure(
            one(clean),
            one(pert),
            R[labels.index(pl[0])],
            p,
            rep.figure_path("perturbation.png"),
            title=f"letter {pl[0]}, closed loop: {p.size * 100:.0f} cm "
            f"{'observation offset' if p.kind == 'offset' else 'push'}, "
            f"steps {p.start}-{p.end} (shaded)",
        )
        rep.image(
            fig_p,
            f"Letter {pl[0]} in closed loop with and without the disturbance (shaded steps). Left: the "
            + _layers_caption(clean.layer_error.shape[2])
            + " Middle: how far the measured path is from the clean run (cm, red; note the scale) and the "
            "prediction error |eps| (grey, right axis), which jumps while the model is fed the wrong "
            "position. Right: the path seen from above: the perturbed run wide and pale (its disturbed "
            "steps dark), the clean run dashed on top of it, so both show where they coincide.",
            alt=f"layer errors and path of letter {pl[0]} under the disturbance",
        )

    def recognise(self, mem):
        from cernet_cli.baselines.dtw_nn import evaluate as dtw_nn
        from cernet_cli.experiments.recognise import Scoring, recognise, simulated_trials
        from cernet_cli.inference.config import InferConfig
        from cernet_cli.robot.registry import make_backend

        cfg, ds, summary, labels, out, log = self.cfg, self.ds, self.summary, self.labels, self.out, self.log
        # 4. infer ----------------------------------------------------------------------------------
        _stage(log, f"4/4 recognition: {len(labels)} letters x {cfg.trials} trials by the simulated person")
        trial_labels = [l for l in labels for _ in range(cfg.trials)]
        icfg = InferConfig(seed=cfg.seed)
        with self.reporter.busy(f"recognition: the simulated person draws {len(trial_labels)} trials"):
            trials = simulated_trials(mem, ds, trial_labels, make_backend("sim"), cfg.variation, seed=cfg.seed)
        calibration = None
        if icfg.method == "synthesis":  # before the steps' bar, so that its rate and ETA are the steps'
            from cernet_cli.inference.calibration import find_calibration

            with self.reporter.busy("recognition: calibrating the confidences on the training letters (once per model)"):
                calibration, _ = find_calibration(mem, icfg)
        with self.reporter.steps("recognise", mem.steps) as bar:
            rec = recognise(
                mem,
                trials,
                icfg,
                Scoring(truth=ds, dtw=False),
                calibration=calibration,  # None: recognise looks again and says why it is uncalibrated
                progress=lambda d, T: bar.update(d, info=f"{len(trial_labels)} trials, step {d}/{T}"),
            )
        with self.reporter.busy("recognition: DTW nearest-neighbour peer and figures"):
            rec.dtw_nn = dtw_nn(trials.observed, np.array(trials.labels), ds.trajectories.astype(np.float64), list(ds.labels))
            rec.save(out / "recognition")
        stats, nn = rec.stats, rec.dtw_nn
        summary["infer"] = {
            "config": icfg.to_dict(),
            "trials": len(trial_labels),
            "wall_s": rec.result.wall_s,
            "top1": stats["top1"],
            "top2": stats["top2"],
            "accuracy_vs_fraction": stats["accuracy_vs_fraction"],
            "confidence": stats["confidence"],
            "dtw_nn": nn,
            "method": icfg.method,
            "calibrated": rec.calibrated,
            "temperature": rec.result.temperature,
            "temperature_curve": rec.result.temperature_curve,
            "hypotheses": rec.result.hypotheses,
        }
        self._recognise_report(rec, icfg, len(trial_labels))

    def _recognise_report(self, rec, icfg, n_trials):
        from cernet_cli.metrics.recognition import small_sample_notes
        from cernet_cli.report.recognition_figures import captions

        cfg, rep, stats, nn = self.cfg, self.rep, rec.stats, rec.dtw_nn
        rep.heading("4. Online recognition")
        rep.text(
            f"The simulated person draws each letter {cfg.trials} time(s) with '{cfg.variation}' variation while the "
            f"model only observes; {recogniser_text(rec, icfg)}"
        )
        rep.table(
            ["", "Top-1", "Top-2", "trials"],
            [
                ["CERNet (this run)", f"{stats['top1']:.2f}", f"{stats['top2']:.2f}", n_trials],
                ["paper (Reachy, F)", f"{K.PAPER_TOP1:.2f}", f"{K.PAPER_TOP2:.2f}", 260],
            ],
        )
        rep.table(
            ["observed"] + [f"{r['fraction']:.0%}" for r in stats["accuracy_vs_fraction"]],
            [
                ["CERNet Top-1"] + [f"{r['top1']:.2f}" for r in stats["accuracy_vs_fraction"]],
                ["DTW nearest neighbour Top-1"] + [f"{r['top1']:.2f}" for r in nn],
            ],
        )
        notes = small_sample_notes(stats["confidence"])
        if notes:
            rep.text("**Small samples:** " + " ".join(notes))
        caps = captions(stats, n_trials, icfg.method)
        for f in rec.figures:
            rep.image(f, caps.get(f.stem, ""), alt=f.stem.replace("_", " "))

    def finish(self, rerun) -> dict:
        """The report's last section and summary.json; ``rerun``: the Sink the recording went to (or None)."""
        rep, summary, out, t_start = self.rep, self.summary, self.out, self.t_start
        wall = time.perf_counter() - t_start
        summary["wall_s"] = wall
        rep.heading("Files")
        rep.bullets(
            [
                "`model/` — checkpoints (safetensors + JSON)",
                "`generated.npz` — the generated letters (dataset format)",
                "`summary.json` — every number above",
                _rerun_line(rerun),
            ]
        )
        rep.text(f"Total wall time {wall:.0f} s.")
        path = rep.write()
        summary["report"] = str(path.resolve())
        write_json(out / "summary.json", summary)
        return summary


def _layers_caption(n_layers: int) -> str:
    """What the left panel of the perturbation figure shows, for a model of ``n_layers`` layers."""
    if n_layers == 1:
        return (
            "posterior correction |e| of the model's one layer; solid is the perturbed run, dotted the clean "
            "one. Look for the solid curve jumping during the disturbance and rejoining the dotted one after it."
        )
    return (
        "posterior correction |e^n| of each layer; solid is the perturbed run, dotted the clean one. "
        "Look for the layers jumping during the disturbance and rejoining the dotted curves after it."
    )
