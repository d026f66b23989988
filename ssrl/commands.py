"""The sub-commands of `ssrl`: each one's parser (`_add_<name>`) and what it runs.

A sub-command's options that are config fields are generated from the config dataclass
(`ssrl.options`): their defaults and help live on the dataclass. The options of a run, not of
its config (--out, --workers, --fresh), are written once, in `_run_options`. Another
sub-command is one more `_add_<name>` and one more entry of COMMANDS.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from pathlib import Path

from ssrl.options import add_options, checked, list_type, options_of, positive_int

EXTRAS = {
    "torch": ("sb3", "PyTorch"),
    "stable_baselines3": ("sb3", "Stable-Baselines3"),
    "sb3_contrib": ("sb3", "sb3-contrib"),
    "gymnasium": ("gym", "Gymnasium"),
    "pettingzoo": ("pettingzoo", "PettingZoo"),
    "ray": ("ray", "Ray"),
    "aiohttp": ("play", "aiohttp"),
}


def install_hint(extra: str) -> str:
    """The one spelling of an extra's install command."""
    return f"pip install 'ssrl[{extra}]'"


# Sub-commands that parse their own options: `ssrl NAME ...` runs the module's main(argv).
PASSTHROUGH = {
    "physics-study": (
        "ssrl.studies.physics",
        "the timestep and contact study: each set-up's cost and fidelity-test errors",
    ),
    "detect-sweep": (
        "ssrl.studies.detect_sweep",
        "median detection delay against false switches per knob of each detector (a replay)",
    ),
    "noise-floor": (
        "ssrl.studies.noise_floor",
        "the earliest detection open to the Follower's noisy yaw-rate sensor with true models",
    ),
    "identifiability": (
        "ssrl.studies.identifiability",
        "identifiability delays of the Leader's switches at tol/10, tol, 10 tol, and their cost",
    ),
    "deeprl": (
        "ssrl.studies.deeprl",
        f"a RecurrentPPO Follower: train, evaluate on exp1's trials, tabulate "
        f"(needs {install_hint('sb3')})",
    ),
    "deeprl-compare": (
        "ssrl.studies.deeprl_compare",
        "RecurrentPPO over training seeds against the Exp1 Followers: the same trials, "
        "sample efficiency on one schedule, a probe of its state for the goal",
    ),
}


# -- checks shared by the sub-commands ------------------------------------------------------


def out_folder(out: str | None, default: str, flag: str = "--out") -> str:
    """The output folder: `out` or `default`, refused when it or a folder above it is a file."""
    folder = out or default
    for part in [Path(folder), *Path(folder).parents]:
        if part.exists():
            if not part.is_dir():
                where = "" if part == Path(folder) else f" ({part})"
                raise NotADirectoryError(f"{flag} {folder}: is a file, not a folder{where}")
            break
    return folder


def check_followers(names: Sequence[str], flag: str, ours: Sequence[str] = ()) -> None:
    """Resolves every Follower name now (imports a user's module), before any trial runs."""
    from ssrl.config import ConfigError
    from ssrl.followers.registry import resolve_follower

    for name in names:
        if name in ours:
            continue
        try:
            resolve_follower(name)
        except ConfigError as e:
            raise ConfigError(f"{flag}: {e}") from None


# -- the sub-commands -------------------------------------------------------------------------


def _demo(args: argparse.Namespace) -> int:
    from ssrl.experiments.demo import run_demo

    run_demo(seed=args.seed)
    return 0


def _bench(args: argparse.Namespace) -> int:
    if args.summary:
        from ssrl.storage import read_json
        from ssrl.tools.bench import format_summary

        print(format_summary(read_json(args.summary)))
        return 0
    from ssrl.tools.bench import run_benchmarks

    run_benchmarks(args.only or None, args.json)
    return 0


def _read_follower_config(path: str):
    """--follower-config FILE: a JSON object of FollowerConfig fields (the rest default)."""
    from ssrl.config import ConfigError, FollowerConfig, from_dict
    from ssrl.storage import read_json

    try:
        return from_dict(FollowerConfig, read_json(path))
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None


def _exp1(args: argparse.Namespace) -> int:
    from ssrl.config import FollowerConfig
    from ssrl.experiments.exp1 import Exp1Config, run_exp1

    follower = FollowerConfig()
    if args.follower_config:
        follower = _read_follower_config(args.follower_config)
    (options,) = [o for o in options_of(args) if o.cls is Exp1Config]
    config = options.build(args, follower=follower)
    check_followers(config.followers, "--followers")
    out = out_folder(args.out, f"runs/exp1-seed{config.seed}")
    summary = run_exp1(config, out, workers=args.workers, fresh=args.fresh)
    print(f"run folder: {out}")
    print(format_exp1_summary(summary))
    return 0


def _exp2(args: argparse.Namespace) -> int:
    from ssrl.experiments.exp2 import EXP2_FOLLOWERS, format_exp2_summary, run_exp2

    (options,) = options_of(args)
    config = options.build(args)
    check_followers(config.followers, "--followers", ours=EXP2_FOLLOWERS)
    out = out_folder(args.out, f"runs/exp2-seed{config.seed}")
    summary = run_exp2(config, out, workers=args.workers, fresh=args.fresh)
    print(f"run folder: {out}")
    print(format_exp2_summary(summary))
    return 0


def _exp2_eval(args: argparse.Namespace) -> int:
    from ssrl.config import ConfigError
    from ssrl.studies.exp2_eval import exp2_eval_main

    if args.summary:
        from ssrl.storage import read_json
        from ssrl.studies.exp2_eval import format_eval

        if args.run_dirs:
            raise ConfigError("--summary prints saved evaluations: give no run folders with it")
        print(format_eval([read_json(f) for f in args.summary], args.summary))
        return 0
    if not args.run_dirs:
        raise ConfigError("give the finished Experiment 2 run folders to evaluate (or --summary)")
    (options,) = options_of(args)
    return exp2_eval_main(args.run_dirs, options.build(args), args.beside)


def _sweep(args: argparse.Namespace) -> int:
    from ssrl.experiments.sweep import exit_code, format_sweep, run_sweep

    options: dict = {}
    for o in options_of(args):
        options.update(o.given(args))
    if args.follower_config:
        options["follower"] = _read_follower_config(args.follower_config)
    out = out_folder(args.out, f"runs/sweep-{args.experiment}")
    sweep = run_sweep(
        args.experiment,
        args.seeds,
        out,
        backend=args.backend,
        address=args.address,
        workers=args.workers,
        followers=args.followers,
        fresh=args.fresh,
        exp1_followers=args.exp1_followers,
        exp1_sweep=args.exp1_sweep,
        from_dir=args.from_dir,
        **options,
    )
    print(f"sweep folder: {out}")
    print(format_sweep(sweep))
    return exit_code(sweep)


def _sweep_flags(args: argparse.Namespace) -> dict[str, str]:
    # Exp1Config.followers is the sweep's --followers in an exp1 sweep, --exp1-followers in exp2.
    exp1 = "--followers" if args.experiment == "exp1" else "--exp1-followers"
    return {"Exp1Config.followers": exp1, "Exp2Config.followers": "--followers"}


def _video(args: argparse.Namespace) -> int:
    from ssrl.video import video_main

    return video_main(
        args.run_dir, args.out, args.trials, args.camera, args.width, args.height, args.fps
    )


def _summarize(args: argparse.Namespace) -> int:
    from ssrl.storage import read_json

    run_dir = Path(args.run_dir)
    config_path = run_dir / "config.json"
    if not config_path.exists():
        raise FileNotFoundError(f"{run_dir} is no run folder: it has no config.json")
    if read_json(config_path).get("experiment", "exp1") == "exp2":
        from ssrl.experiments import exp2

        summary = exp2.finish_exp2(run_dir, exp2.load_config(run_dir))
        print(exp2.format_exp2_summary(summary))
        return 0
    from ssrl.experiments.exp1 import finish_exp1, load_config

    summary = finish_exp1(run_dir, load_config(run_dir))
    print(format_exp1_summary(summary))
    return 0


def _report(args: argparse.Namespace) -> int:
    from ssrl.experiments.report import headline_report, per_seed_report, report

    for d in args.run_dirs:
        if not Path(d).exists():
            raise FileNotFoundError(f"{d}: no such folder")
        if not Path(d).is_dir() and Path(d).name != "sweep.json":
            raise NotADirectoryError(f"{d}: is a file, not a run or sweep folder")
    if args.per_seed and args.headline:
        raise ValueError("--per-seed and --headline are two views; give one")
    merge = args.merge
    if args.headline:
        print(headline_report(args.run_dirs, merge))
    elif args.per_seed:
        print(per_seed_report(args.run_dirs, merge))
    else:
        print(report(args.run_dirs, merge))
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    if args.mode == "cusum":
        from ssrl.studies.calibrate_cusum import calibrate_cusum_main

        if args.summary is not None:
            from ssrl.storage import read_json
            from ssrl.studies.calibrate_cusum import format_summary

            print(format_summary(read_json(args.summary)))
            return 0
        if args.from_run is None:
            raise ValueError("cusum needs --from RUN (an Experiment 1 run folder) or --summary")
        trials = 100 if args.trials is None else args.trials
        return calibrate_cusum_main(args.from_run, trials, args.seed, args.json)
    from ssrl.studies.calibrate import calibrate_main

    return calibrate_main(30 if args.trials is None else args.trials, args.seed)


def run_passthrough(name: str, argv: list[str]) -> int:
    import importlib

    module = importlib.import_module(PASSTHROUGH[name][0])
    return module.main(argv) or 0


def format_exp1_summary(summary: dict) -> str:
    lines = [
        f"{'follower':<13}{'phase':>6} {'leader goal':<12}{'success':>8}{'last100':>8}"
        f"{'recovery':>9}{'goal match':>11}{'purity':>8}{'situations':>11}"
    ]
    for name, f in summary["followers"].items():
        for p in f["phases"]:
            rec = "-" if p["recovery_trials"] is None else str(p["recovery_trials"])
            pur = p.get("situation_purity")
            lines.append(
                f"{name:<13}{p['phase'] + 1:>6} {p['leader_goal']:<12}{p['success_rate']:>8.2f}"
                f"{p['success_last100']:>8.2f}{rec:>9}{p['goal_match']:>11.2f}"
                f"{'-' if pur is None else f'{pur:.3f}':>8}"
                f"{p.get('n_situations', '-')!s:>11}"
            )
    for e in summary.get("switching", []):
        if e is summary["switching"][0]:
            lines.append(
                f"\n{'follower':<13}{'k':>6}{'success':>9}{'goal match':>11}{'purity':>8}"
                f"{'delay median':>14}{'delay p90':>11}"
            )
        pur, med, p90 = (
            e.get(k) for k in ("situation_purity", "detection_delay_median", "detection_delay_p90")
        )
        lines.append(
            f"{e['follower']:<13}{e['k']!s:>6}{e['success_rate']:>9.2f}{e['goal_match']:>11.2f}"
            f"{'-' if pur is None else f'{pur:.3f}':>8}{'-' if med is None else med:>14}"
            f"{'-' if p90 is None else p90:>11}"
        )
    return "\n".join(lines)


# -- the parser ---------------------------------------------------------------------------------


def _run_options(p: argparse.ArgumentParser, what: str, default_out: str, units: str) -> None:
    """--out, --workers and --fresh: how a run is made, not what it computes."""
    p.add_argument("--out", metavar="DIR", help=f"{what} folder (default {default_out})")
    p.add_argument(
        "--workers",
        type=positive_int,
        metavar="N",
        help=f"{units} at once, >= 1 (default: one per core)",
    )
    p.add_argument(
        "--fresh",
        action="store_true",
        help=f"start over: delete what an earlier {what} wrote in --out (refused for a folder "
        f"that is not one)",
    )


Adder = Callable[[argparse._SubParsersAction], None]


def _add_demo(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="the Leader with a copying, idle and straight partner",
        description="One trial per goal of the PD Leader with three scripted partners: one that "
        "copies the Leader, one that idles, one that drives straight.",
    )
    p.add_argument("--seed", type=int, default=0, help="start-pose noise seed (default 0)")
    p.set_defaults(func=_demo)


def _add_exp1(sub) -> None:
    from ssrl.experiments.exp1 import Exp1Config
    from ssrl.followers.registry import FOLLOWERS

    p = sub.add_parser(
        "exp1",
        help="Experiment 1: the Leader switches goal every phase",
        description="Experiment 1: every Follower plays the same trials while the Leader pushes "
        "the cart to one goal per phase, then (--switch-every, --mid-trial-trials) switches goal "
        "every k trials or inside trials. A run folder resumes where it stopped.",
    )
    fields = ("schedule", "trials_per_phase", "seed", "followers", "checkpoint_every")
    fields += ("switch_every", "trials_per_k", "mid_trial_trials", "task_kwargs")
    add_options(p, Exp1Config, fields, notes={"followers": f"Ours: {', '.join(FOLLOWERS)}."})
    p.add_argument(
        "--follower-config", metavar="JSON", help="JSON file of FollowerConfig fields to override"
    )
    _run_options(p, "exp1 run", "runs/exp1-seed<SEED>", "Followers")
    p.set_defaults(func=_exp1)


def _add_exp2(sub) -> None:
    from ssrl.experiments.exp2 import ALL_FOLLOWERS, Exp2Config

    p = sub.add_parser(
        "exp2",
        help="Experiment 2: the Leader plans through checkpoints past cliffs",
        description="Experiment 2: the Leader learns a path through checkpoints past cliffs "
        "with each Follower trained in an Experiment 1 (--from, or one trained first).",
    )
    fields = ("seed", "episodes", "followers", "checkpoint_every", "from_dir")
    notes = {"followers": f"Ours: {', '.join(ALL_FOLLOWERS)}."}
    add_options(
        p, Exp2Config, (*fields, "exp1_trials_per_phase"), flags={"from_dir": "--from"}, notes=notes
    )
    _run_options(p, "exp2 run", "runs/exp2-seed<SEED>", "Followers")
    p.set_defaults(func=_exp2)


def _add_exp2_eval(sub) -> None:
    from ssrl.studies.exp2_eval import Exp2EvalConfig

    p = sub.add_parser(
        "exp2-eval",
        help="Experiment 2 paired: every Follower with one frozen Leader, common random numbers",
        description="Every Follower of finished Experiment 2 runs plays the same evaluation "
        "episodes with a frozen Leader (one common planner, or each Follower's own), the same "
        "start poses and random streams, and no learning carried between episodes; writes "
        "eval-<reading>.json in each run folder and prints each Follower's success and its "
        "paired difference to --reference.",
    )
    p.add_argument(
        "run_dirs", nargs="*", help="finished Experiment 2 run folders, or sweep folders of them"
    )
    fields = ("episodes", "leader", "leader_from", "epsilon", "state", "followers", "reference")
    add_options(p, Exp2EvalConfig, fields)
    p.add_argument(
        "--beside",
        action="append",
        default=[],
        metavar="DIR",
        help="a finished run (or sweep) of the same experiment and seed(s) with other "
        "Followers: those named in --followers join the evaluation (repeatable)",
    )
    p.add_argument(
        "--summary",
        nargs="+",
        metavar="FILE",
        help="print the tables of saved evaluations (eval-*.json); runs nothing",
    )
    p.set_defaults(func=_exp2_eval)


def _add_sweep(sub) -> None:
    from ssrl.experiments.exp1 import Exp1Config
    from ssrl.experiments.exp2 import Exp2Config
    from ssrl.experiments.sweep import EXP1_OPTIONS, parse_seeds

    p = sub.add_parser(
        "sweep",
        help="one experiment per seed, aggregated over seeds",
        description="exp1: Experiment 1 per seed in <out>/seed<N>. exp2: per seed, that seed's "
        "own Experiment 1 (in <out>/seed<N>/exp1, or <exp1-sweep>/seed<N>), then Experiment 2 "
        "on it in <out>/seed<N>; --from shares one trained Exp1 run instead.",
    )
    # No choices=: an unknown experiment gets the sweep's own message.
    p.add_argument("experiment", help="the experiment to sweep: exp1 or exp2")
    p.add_argument(
        "--seeds", required=True, type=checked(parse_seeds), help="e.g. 0-15, 0,3,7 or 0-3,8"
    )
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local: a pool of processes; ray: Ray tasks (default local)",
    )
    p.add_argument("--address", help="a Ray cluster: auto, or HOST:PORT (with --backend ray)")
    _run_options(p, "sweep", "runs/sweep-<EXPERIMENT>", "seeds")
    e1, e2 = ",".join(Exp1Config.followers), ",".join(Exp2Config.followers)
    p.add_argument(
        "--followers",
        type=list_type(str),
        help=f"comma list, the swept experiment's (default: its own; exp1 {e1}, exp2 {e2})",
    )
    g = p.add_argument_group(
        "Experiment 1 (exp1, and the per-seed Exp1 of exp2; left out: Exp1Config's own, or "
        "with --exp1-sweep that sweep's)"
    )
    add_options(g, Exp1Config, EXP1_OPTIONS, defaults=False)
    g.add_argument(
        "--follower-config",
        metavar="JSON",
        help="JSON file of FollowerConfig fields to override, for every seed's learners",
    )
    g = p.add_argument_group("Experiment 2 (exp2 only)")
    add_options(g, Exp2Config, ("episodes",), defaults=False)
    g.add_argument(
        "--exp1-followers",
        type=list_type(str),
        help=f"the per-seed Exp1's Followers (default {e1})",
    )
    g.add_argument(
        "--exp1-sweep",
        help="an exp1 sweep folder: seed N's Exp1 is DIR/seed<N>, reused when finished, "
        "trained (or resumed) there otherwise",
    )
    g.add_argument(
        "--from",
        dest="from_dir",
        help="one finished Exp1 run folder shared by every seed (no Exp1 is trained)",
    )
    p.set_defaults(func=_sweep, flag_aliases=_sweep_flags)


def _add_video(sub) -> None:
    from ssrl.video.scene import CAMERAS
    from ssrl.video.trial import VideoOptions

    p = sub.add_parser(
        "video",
        help="render trials of a run folder to MP4",
        description="Re-simulates trials of a finished Experiment 1 run and writes one MP4 per "
        "trial: the cart, the goals, the path, and what the Follower believes. Without "
        "--trials, a success and a failure per Follower and phase (it says how many first).",
    )
    p.add_argument("run_dir", help="a finished Experiment 1 run folder")
    p.add_argument("--out", help="output folder (default videos/)")
    fields = ("trials", "camera", "width", "height", "fps")
    add_options(p, VideoOptions, fields, choices={"camera": CAMERAS})
    p.set_defaults(func=_video)


def _add_report(sub) -> None:
    p = sub.add_parser(
        "report",
        help="Markdown tables of Experiment 1 or 2 runs over seeds",
        description="Markdown tables over finished runs of one experiment (mean, min-max over "
        "seeds) or over sweep folders; a missing value is written '-'.",
    )
    p.add_argument(
        "run_dirs", nargs="+", help="finished run folders of one experiment, or sweep folders"
    )
    p.add_argument(
        "--per-seed",
        action="store_true",
        help="sweep folders only: each seed's success values behind the means, one column a seed",
    )
    p.add_argument(
        "--headline",
        action="store_true",
        help="sweep folders only: one table of success (Exp1: per k; Exp2: over the last 100 "
        "episodes), paired differences to the best reactive Follower and to oracle, detection "
        "delay and false switches",
    )
    p.add_argument(
        "--merge",
        action="store_true",
        help="sweep folders only: read sweeps of one experiment that differ only in their "
        "Followers (same seeds, same conditions) as one sweep, paired seed by seed",
    )
    p.set_defaults(func=_report)


def _add_calibrate(sub) -> None:
    p = sub.add_parser(
        "calibrate",
        help="prediction errors behind the recognizer thresholds, or the CUSUM's noise model",
        description="recognizer: the mean squared error of each goal's predictor on each goal's "
        "data, behind the recognizer's thresholds. cusum: the CUSUM's noise model fitted from a "
        "trained run, its false-alarm bound against the measured rate.",
    )
    p.add_argument(
        "mode",
        nargs="?",
        choices=("recognizer", "cusum"),
        default="recognizer",
        help="recognizer (default): the error matrix; cusum: needs --from",
    )
    p.add_argument(
        "--from",
        dest="from_run",
        help="cusum: an Experiment 1 run folder with follower_ssrl.npz (only read)",
    )
    p.add_argument(
        "--json", help="cusum: also write the summary (configs, numbers) to this JSON file"
    )
    p.add_argument(
        "--summary", help="cusum: print the table of a summary written by --json, run nothing"
    )
    p.add_argument("--trials", type=positive_int, help="trials per goal (default 30; cusum: 100)")
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="start-pose noise seed (default 0; cusum: the i.i.d. resampling seed)",
    )
    p.set_defaults(func=_calibrate)


def _add_summarize(sub) -> None:
    p = sub.add_parser(
        "summarize",
        help="recompute summary.json and figures of a finished run",
        description="Recomputes summary.json and the figures of a finished Experiment 1 or 2 "
        "run from its trial files, and prints the summary.",
    )
    p.add_argument("run_dir", help="a finished Experiment 1 or 2 run folder")
    p.set_defaults(func=_summarize)


def _add_bench(sub) -> None:
    p = sub.add_parser(
        "bench",
        help="costs against raw physics, side by side",
        description="Each benchmark row times our code against raw physics (or another bare "
        "baseline) side by side in one process and prints the ratio.",
    )
    p.add_argument("--only", nargs="*", help="benchmark rows to run (default: all)")
    p.add_argument("--json", help="also write the rows to this JSON file")
    p.add_argument(
        "--summary", metavar="FILE", help="print the table a --json file holds; runs nothing"
    )
    p.set_defaults(func=_bench)


def _add_play(sub) -> None:
    text = "lead the cart yourself in a web page; the Follower follows"
    p = sub.add_parser(
        "play",
        help=text,
        description="A person leads the cart through a web page while a Follower infers their "
        f"goal; every finished trial is saved as it ends (needs {install_hint('play')}).",
    )
    p.add_argument("--follower", default="ssrl", help="a registered or 'package.module:Factory'")
    p.add_argument("--from", dest="from_run", help="an Exp1 run folder with the trained Follower")
    p.add_argument("--out", help="the session's new folder (default: play-sessions/<time>)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default: loopback only)")
    p.add_argument("--port", type=int, default=8765, help="port to bind (default 8765)")
    p.add_argument("--seed", type=int, default=0, help="start-pose seed (default 0)")
    p.add_argument(
        "--schedule",
        choices=("every", "mid", "free"),
        default="every",
        help="how the goals change (default every)",
    )
    p.add_argument("-k", type=int, default=3, help="with --schedule every: trials per goal")
    p.add_argument("--time-limit", type=float, default=20.0, help="seconds per trial")

    def run(args: argparse.Namespace) -> int:
        from ssrl.play.app import play_main

        names = ("follower", "from_run", "out", "host", "port", "seed", "schedule", "k")
        return play_main(**{n: getattr(args, n) for n in names}, time_limit=args.time_limit)

    p.set_defaults(func=run)


def _add_compliance(sub) -> None:
    from ssrl.studies import compliance

    text = compliance.__doc__.split("\n")[0]
    p = sub.add_parser("compliance", help=text, description=text)
    compliance.add_arguments(p)
    p.set_defaults(func=compliance.run_from_args)


def _add_passthrough(sub) -> None:
    for name, (_, text) in PASSTHROUGH.items():
        p = sub.add_parser(name, help=text, description=text, add_help=False)
        p.add_argument("rest", nargs=argparse.REMAINDER, help=f"the options of `ssrl {name} -h`")
        p.set_defaults(func=lambda args, name=name: run_passthrough(name, args.rest))


# One line per sub-command: its parser. Another sub-command is one more entry.
COMMANDS: tuple[Adder, ...] = (
    _add_demo,
    _add_exp1,
    _add_exp2,
    _add_exp2_eval,
    _add_video,
    _add_sweep,
    _add_report,
    _add_calibrate,
    _add_summarize,
    _add_passthrough,
    _add_bench,
    _add_play,
    _add_compliance,
)
