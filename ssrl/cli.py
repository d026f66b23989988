"""The `ssrl` command: thin sub-commands over the experiment layer."""

from __future__ import annotations

import argparse
import shlex
import signal
import sys


def _demo(args: argparse.Namespace) -> int:
    from ssrl.experiments.demo import run_demo

    run_demo(seed=args.seed)
    return 0


def _bench(args: argparse.Namespace) -> int:
    from ssrl.tools.bench import run_benchmarks

    run_benchmarks(args.only or None, args.json)
    return 0


def _task_kwargs(text: str | None) -> dict:
    """--task-kwargs: a JSON object, or @FILE naming a JSON file that holds one."""
    import json

    from ssrl.config import ConfigError

    if not text:
        return {}
    source = "--task-kwargs"
    if text.startswith("@"):
        from pathlib import Path

        source = text[1:]
        text = Path(source).read_text()
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise ConfigError(f"{source}: not JSON ({e})") from None
    if not isinstance(value, dict):
        raise ConfigError(f"{source}: must be a JSON object of task conditions, got {value!r}")
    return value


def _exp1(args: argparse.Namespace) -> int:
    from ssrl.config import ConfigError, FollowerConfig, from_dict
    from ssrl.experiments.exp1 import Exp1Config, run_exp1
    from ssrl.storage import read_json

    follower = FollowerConfig()
    if args.follower_config:
        try:
            follower = from_dict(FollowerConfig, read_json(args.follower_config))
        except ConfigError as e:
            raise ConfigError(f"{args.follower_config}: {e}") from None
    config = Exp1Config(
        schedule=args.schedule,
        trials_per_phase=args.trials_per_phase,
        seed=args.seed,
        followers=tuple(f.strip() for f in args.followers.split(",") if f.strip()),
        checkpoint_every=args.checkpoint_every,
        follower=follower,
        switch_every=_int_list(args.switch_every, "--switch-every"),
        trials_per_k=args.trials_per_k,
        mid_trial_trials=args.mid_trial_trials,
        task_kwargs=_task_kwargs(args.task_kwargs),
    )
    out = args.out or f"runs/exp1-seed{config.seed}"
    summary = run_exp1(config, out, workers=args.workers, fresh=args.fresh)
    print(f"run folder: {out}")
    print(format_exp1_summary(summary))
    return 0


def _summarize(args: argparse.Namespace) -> int:
    from pathlib import Path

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


def _video(args: argparse.Namespace) -> int:
    from ssrl.video import video_main

    return video_main(
        args.run_dir, args.out, args.trials, args.camera, args.width, args.height, args.fps
    )


def _exp2(args: argparse.Namespace) -> int:
    from ssrl.experiments.exp2 import exp2_main

    return exp2_main(
        args.from_dir,
        args.seed,
        args.out,
        args.episodes,
        args.followers,
        args.workers,
        args.fresh,
        checkpoint_every=args.checkpoint_every,
        task_kwargs=_task_kwargs(args.task_kwargs),
    )


def _sweep(args: argparse.Namespace) -> int:
    from ssrl.experiments.sweep import sweep_main

    return sweep_main(
        args.experiment,
        args.seeds,
        args.backend,
        args.address,
        args.out,
        args.workers,
        args.trials_per_phase,
        args.followers,
        fresh=args.fresh,
        schedule=args.schedule,
        switch_every=args.switch_every,
        trials_per_k=args.trials_per_k,
        mid_trial_trials=args.mid_trial_trials,
        episodes=args.episodes,
        exp1_followers=args.exp1_followers,
        from_dir=args.from_dir,
        exp1_sweep=args.exp1_sweep,
    )


def _report(args: argparse.Namespace) -> int:
    from ssrl.experiments.report import per_seed_report, report

    print(per_seed_report(args.run_dirs) if args.per_seed else report(args.run_dirs))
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
            raise SystemExit(
                "ssrl calibrate cusum: --from RUN (an Experiment 1 run folder) or --summary JSON"
            )
        trials = 100 if args.trials is None else args.trials
        return calibrate_cusum_main(args.from_run, trials, args.seed, args.json)
    from ssrl.studies.calibrate import calibrate_main

    return calibrate_main(30 if args.trials is None else args.trials, args.seed)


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
        "a RecurrentPPO Follower: train, evaluate on exp1's trials, tabulate (needs .[sb3])",
    ),
}


def _passthrough(name: str, argv: list[str]) -> int:
    import importlib

    module = importlib.import_module(PASSTHROUGH[name][0])
    return module.main(argv) or 0


def _int_list(text: str | None, flag: str) -> tuple[int, ...]:
    if not text:
        return ()
    try:
        return tuple(int(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"{flag} takes a comma list of integers, got {text!r}") from None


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


def add_play_parser(sub) -> None:
    """`ssrl play`: a person leads through a web page, the Follower infers their goal."""
    p = sub.add_parser("play", help="lead the cart yourself in a web page; the Follower follows")
    p.add_argument("--follower", default="ssrl", help="a registered or 'package.module:Factory'")
    p.add_argument("--from", dest="from_run", help="an Exp1 run folder with the trained Follower")
    p.add_argument("--out", help="the session's new folder (default: play-sessions/<time>)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default: loopback only)")
    p.add_argument("--port", type=int, default=8765)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--schedule", choices=("every", "mid", "free"), default="every")
    p.add_argument("-k", type=int, default=3, help="with --schedule every: trials per goal")
    p.add_argument("--time-limit", type=float, default=20.0, help="seconds per trial")

    def run(args: argparse.Namespace) -> int:
        from ssrl.play.app import play_main

        options = vars(args).copy()
        for name in ("command", "func"):
            options.pop(name, None)
        return play_main(**options)

    p.set_defaults(func=run)


def add_compliance_parser(sub) -> None:
    """`ssrl compliance`: the study of where knowing the goal beats complying with the motion."""
    from ssrl.studies import compliance

    p = sub.add_parser("compliance", help=compliance.__doc__.split("\n")[0])
    compliance.add_arguments(p)
    p.set_defaults(func=compliance.run_from_args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ssrl", description="Situation-Sensitive Reinforcement Learning on a shared cart."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    from ssrl.experiments.exp1 import GOAL_ORDER, Exp1Config
    from ssrl.experiments.exp2 import ALL_FOLLOWERS, Exp2Config
    from ssrl.followers.registry import FOLLOWERS

    e1, e2 = Exp1Config, Exp2Config  # the defaults of every option below are theirs

    p = sub.add_parser("demo", help="the Leader with a copying, idle and straight partner")
    p.add_argument("--seed", type=int, default=0, help="start-pose noise seed (default 0)")
    p.set_defaults(func=_demo)

    p = sub.add_parser("exp1", help="Experiment 1: the Leader switches goal every phase")
    schedule = ",".join(str(GOAL_ORDER.index(g) + 1) for g in e1.schedule)
    p.add_argument(
        "--schedule",
        default=schedule,
        help=f"Leader goals per phase, 1-3 or {', '.join(GOAL_ORDER)} (default {schedule})",
    )
    p.add_argument(
        "--trials-per-phase",
        type=int,
        default=e1.trials_per_phase,
        help=f"trials per phase of the schedule (default {e1.trials_per_phase})",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=e1.seed,
        help=f"seeds the start poses and every Follower (default {e1.seed})",
    )
    p.add_argument(
        "--followers",
        default=",".join(e1.followers),
        help=f"comma list: {', '.join(FOLLOWERS)} or package.module:factory "
        f"(default {','.join(e1.followers)})",
    )
    p.add_argument("--out", help="run folder (default runs/exp1-seed<SEED>)")
    p.add_argument("--workers", type=int, help="parallel processes (default: one per core)")
    p.add_argument(
        "--checkpoint-every",
        type=int,
        default=e1.checkpoint_every,
        help=f"trials per checkpoint (default {e1.checkpoint_every})",
    )
    p.add_argument("--follower-config", help="JSON file of FollowerConfig fields to override")
    p.add_argument(
        "--switch-every",
        help="after the schedule, blocks where the goal changes every k trials (comma list)",
    )
    p.add_argument(
        "--trials-per-k",
        type=int,
        default=e1.trials_per_k,
        help=f"trials in each such block (default {e1.trials_per_k})",
    )
    p.add_argument(
        "--mid-trial-trials",
        type=int,
        default=e1.mid_trial_trials,
        help=f"then trials with a mid-trial goal switch (default {e1.mid_trial_trials})",
    )
    p.add_argument(
        "--fresh",
        action="store_true",
        help="start over: delete what an earlier exp1 run wrote in --out (refused for a "
        "folder that is not an exp1 run)",
    )
    p.add_argument(
        "--task-kwargs",
        help="task conditions as a JSON object, or @FILE of one, e.g. "
        "'{\"release_after\": 2.0}' (tasks/conditions.py; default: the paper's task)",
    )
    p.set_defaults(func=_exp1)

    p = sub.add_parser(
        "exp2", help="Experiment 2: the Leader plans through checkpoints past cliffs"
    )
    p.add_argument(
        "--from",
        dest="from_dir",
        help="a finished Exp1 run folder with the trained follower_*.npz (default: train them "
        f"first, with an Exp1 of {e2.exp1_trials_per_phase} trials per phase, into <out>/exp1)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=e2.seed,
        help=f"seeds the start poses, the Leader's planner and the Followers (default {e2.seed})",
    )
    p.add_argument("--out", help="run folder (default runs/exp2-seed<SEED>)")
    p.add_argument(
        "--episodes",
        type=int,
        default=e2.episodes,
        help=f"the Leader's learning episodes per Follower (default {e2.episodes})",
    )
    p.add_argument(
        "--followers",
        default=",".join(e2.followers),
        help=f"comma list: {', '.join(ALL_FOLLOWERS)} or package.module:factory "
        f"(default {','.join(e2.followers)})",
    )
    p.add_argument("--workers", type=int, help="parallel processes (default: one per core)")
    p.add_argument(
        "--checkpoint-every",
        type=int,
        default=e2.checkpoint_every,
        help=f"episodes per checkpoint (default {e2.checkpoint_every})",
    )
    p.add_argument(
        "--fresh",
        action="store_true",
        help="start over: delete what an earlier exp2 run wrote in --out (refused for a "
        "folder that is not an exp2 run)",
    )
    p.add_argument(
        "--task-kwargs",
        help="task conditions as a JSON object, or @FILE of one, e.g. "
        "'{\"release_after\": 2.0}' (tasks/conditions.py; default: the paper's task)",
    )
    p.set_defaults(func=_exp2)

    p = sub.add_parser("video", help="render trials of a run folder to MP4")
    p.add_argument("run_dir", help="a finished Experiment 1 run folder")
    p.add_argument("--out", help="output folder (default videos/)")
    p.add_argument(
        "--trials",
        help="e.g. ssrl:12,single:40 or 12,40 (default: a success and a failure "
        "per follower and phase)",
    )
    p.add_argument(
        "--camera",
        default="top_down",
        choices=["top_down", "overview", "chase"],
        help="camera (default top_down)",
    )
    p.add_argument("--width", type=int, default=640, help="frame width in pixels (default 640)")
    p.add_argument("--height", type=int, default=480, help="frame height in pixels (default 480)")
    p.add_argument("--fps", type=float, help="default: real time (10 fps)")
    p.set_defaults(func=_video)

    p = sub.add_parser(
        "sweep",
        help="one experiment per seed, aggregated over seeds",
        description="exp1: Experiment 1 per seed in <out>/seed<N>. exp2: per seed, that seed's "
        "own Experiment 1 (in <out>/seed<N>/exp1, or <exp1-sweep>/seed<N>), then Experiment 2 "
        "on it in <out>/seed<N>; --from shares one trained Exp1 run instead.",
    )
    # No choices=: an unknown experiment gets the sweep's own message.
    p.add_argument("experiment", help="the experiment to sweep: exp1 or exp2")
    p.add_argument("--seeds", required=True, help="e.g. 0-15, 0,3,7 or 0-3,8")
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local: a pool of processes; ray: Ray tasks (default local)",
    )
    p.add_argument("--address", help="a Ray cluster: auto, or HOST:PORT (with --backend ray)")
    p.add_argument("--out", help="sweep folder (default runs/sweep-<EXPERIMENT>)")
    p.add_argument("--workers", type=int, help="seeds at once (default: one per core)")
    p.add_argument(
        "--followers",
        help=f"comma-separated, the swept experiment's (default: its own; exp1 "
        f"{','.join(e1.followers)}, exp2 {','.join(e2.followers)})",
    )
    g = p.add_argument_group(
        "Experiment 1 (exp1, and the per-seed Exp1 of exp2; default: Exp1Config's own, or "
        "with --exp1-sweep that sweep's)"
    )
    g.add_argument(
        "--schedule",
        help=f"Leader goals per phase, 1-3 or {', '.join(GOAL_ORDER)} (default {schedule})",
    )
    g.add_argument(
        "--trials-per-phase", type=int, help=f"trials per goal (default {e1.trials_per_phase})"
    )
    g.add_argument(
        "--switch-every",
        help="after the schedule, blocks where the goal changes every k trials (comma list)",
    )
    g.add_argument(
        "--trials-per-k", type=int, help=f"trials in each such block (default {e1.trials_per_k})"
    )
    g.add_argument(
        "--mid-trial-trials",
        type=int,
        help=f"then trials with a mid-trial goal switch (default {e1.mid_trial_trials})",
    )
    g = p.add_argument_group("Experiment 2 (exp2 only)")
    g.add_argument("--episodes", type=int, help=f"Leader episodes per seed (default {e2.episodes})")
    g.add_argument(
        "--exp1-followers",
        help=f"the per-seed Exp1's followers (default {','.join(e1.followers)})",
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
    p.add_argument(
        "--fresh",
        action="store_true",
        help="start over: delete what an earlier sweep of this experiment wrote in --out "
        "(refused for a folder that is not one; never touches --exp1-sweep or --from)",
    )
    p.set_defaults(func=_sweep)

    p = sub.add_parser("report", help="Markdown tables of Experiment 1 or 2 runs over seeds")
    p.add_argument(
        "run_dirs", nargs="+", help="finished run folders of one experiment, or sweep folders"
    )
    p.add_argument(
        "--per-seed",
        action="store_true",
        help="sweep folders only: each seed's success values behind the means, one column a seed",
    )
    p.set_defaults(func=_report)

    p = sub.add_parser(
        "calibrate",
        help="prediction errors behind the recognizer thresholds; `cusum`: the CUSUM's noise "
        "model fitted from a trained run, its false-alarm bound against the measured rate",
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
    p.add_argument(
        "--trials", type=int, default=None, help="trials per goal (default 30; cusum: 100)"
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="start-pose noise seed (default 0; cusum: the i.i.d. resampling seed)",
    )
    p.set_defaults(func=_calibrate)

    p = sub.add_parser("summarize", help="recompute summary.json and figures of a finished run")
    p.add_argument("run_dir", help="a finished Experiment 1 or 2 run folder")
    p.set_defaults(func=_summarize)

    for name, (_, text) in PASSTHROUGH.items():
        p = sub.add_parser(name, help=text, add_help=False)
        p.add_argument("rest", nargs=argparse.REMAINDER, help=f"the options of `ssrl {name} -h`")
        p.set_defaults(func=lambda args, name=name: _passthrough(name, args.rest))

    p = sub.add_parser("bench", help="costs against raw physics, side by side")
    p.add_argument("--only", nargs="*", help="benchmark rows to run (default: all)")
    p.add_argument("--json", help="also write the rows to this JSON file")
    p.set_defaults(func=_bench)
    add_play_parser(sub)
    add_compliance_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Exit codes: 0 done; 2 bad input (options, config or saved files); 1 the machine failed
    us (disk full, folder in use, a worker died); 128 + N stopped by signal N (130: Ctrl-C)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] and argv[0] in PASSTHROUGH:  # their own options, which argparse cannot forward
        return _passthrough(argv[0], argv[1:])
    args = build_parser().parse_args(argv)
    from ssrl.engine.runlock import RunLockedError

    failures: tuple[type[BaseException], ...] = (RunLockedError, OSError)
    if args.command in ("exp1", "exp2"):
        from ssrl.engine.parallel import WorkerDied

        failures += (WorkerDied,)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, FileExistsError) as e:
        print(f"ssrl {args.command}: error: {e}", file=sys.stderr)
        return 2
    except failures as e:
        print(f"ssrl {args.command}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as e:
        # RunInterrupted says what was saved and how to resume; a bare KeyboardInterrupt is a
        # second Ctrl-C (or one outside the trial loop): every file written is still whole.
        signum = getattr(e, "signum", signal.SIGINT)
        if str(e):
            print(f"ssrl {args.command}: {e}", file=sys.stderr)
        else:
            resumable = args.command in ("exp1", "exp2")
            hint = "; run the same command again to resume" if resumable else ""
            print(f"ssrl {args.command}: interrupted{hint}", file=sys.stderr)
        if args.command in ("exp1", "exp2"):
            given = sys.argv[1:] if argv is None else argv
            # --fresh again would throw away what was just saved.
            cmd = " ".join(shlex.quote(a) for a in ["ssrl", *given] if a != "--fresh")
            print(f"to resume: {cmd}", file=sys.stderr)
        return 128 + signum


if __name__ == "__main__":
    sys.exit(main())
