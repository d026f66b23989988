"""Detection delay against false switches, per detector and sensitivity knob (`ssrl detect-sweep`).

Every detector here only reads the predictors' per-step errors, so none needs learning re-run:
the trials of one evaluation block of a trained Experiment 1 run (by default the k = 1
switching block of its `ssrl` Follower) are re-simulated once from their recorded actions
(`replay.replay_trial`, bit for bit), the a-priori squared error of every established
predictor of the trained Follower (`follower_<f>.npz`, frozen: no predictor learns, none is
allocated) is computed on each transition, and each detector setting runs over that one error
stream. So it is an open-loop replay: the cart's path is the recorded Follower's, whatever a
detector would have selected, and the delays are the detectors' alone, not the team's.

Delays and false switches follow the one rule of every table (`ssrl.experiments.detection`):
here nothing selects a goal, so the belief per step is the trained switching network's greedy
goal of the detector's situation, the goal it would most probably select; a detection is the
first step from which that belief stays on the new goal for `detection.HOLD_STEPS` steps or to
the next switch (inf if none; the median by `metrics.delay_stats`), a false switch a change of
it to a goal the Leader does not hold, per 100 control steps. The detectors and their knobs:

* `ssrl`: argmin of the exponentially averaged error, rate `decay` (eq. 5's sigma does not
  move the argmax, so it is no knob of the selection);
* `ssrl-cusum`: Page's CUSUM (`followers.cusum`), `threshold` (nats) and `sigma`;
* `mmrl`: Doya et al.'s responsibilities (`followers.mmrl`), `sigma` (temperature) and
  `alpha`, floor 1e-4;
* `ssrl-bocpd`: `followers.bocpd.BocpdDetector`, `hazard` and `threshold`.

Crossed (`--predictors-from RUN --predictors FOLLOWER`): the path stays the replayed
Follower's, and the predictors, the situation -> goal map and the initial selection are another
trained Follower's of the same trials (the same seed, trial indices and Leader goals, else it
is refused), so that a closed-loop Follower's path and its predictors can be told apart
(`crossed_table`, `--crossed-summary`).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from ssrl.engine.replay import RunData, replay_trial
from ssrl.experiments.detection import detect
from ssrl.experiments.metrics import delay_stats
from ssrl.followers.bocpd import BocpdConfig, BocpdDetector
from ssrl.followers.modular import predictor_features
from ssrl.provenance import stamp
from ssrl.storage import atomic_write_json

# The default grid: each knob swept with the detector's others at their defaults.
GRID: dict[str, dict[str, list[float]]] = {
    "ssrl": {"decay": [0.01, 0.02, 1 / 30, 0.05, 0.1, 0.2, 0.5, 1.0]},
    "ssrl-cusum": {
        "threshold": [0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0],
        "sigma": [0.02, 0.03, 0.05, 0.1, 0.2],
    },
    "mmrl": {
        "sigma": [0.02, 0.05, 0.1, 0.2, 0.4],
        "alpha": [0.0, 0.5, 0.8, 0.95, 0.99],
    },
    "ssrl-bocpd": {
        "hazard": [1e-5, 1e-4, 1e-3, 1e-2, 0.05, 0.2],
        "threshold": [0.5, 0.7, 0.9, 0.99, 0.999],
    },
}
DEFAULTS: dict[str, dict[str, float]] = {
    "ssrl": {"decay": 1 / 30},
    "ssrl-cusum": {"threshold": 8.0, "sigma": 0.05, "drift": 1.0},
    "mmrl": {"sigma": 0.1, "alpha": 0.8},
    "ssrl-bocpd": {"hazard": BocpdConfig.hazard, "threshold": BocpdConfig.threshold},
}


# -- the error stream -------------------------------------------------------------------------


def block_trials(run: RunData, follower: str, block: str) -> list[int]:
    """The trial indices of `follower`'s `block` in `run`, in order (errors name what exists)."""
    rows = run.rows.get(follower)
    if rows is None:
        raise ValueError(f"no follower {follower!r} in {run.run_dir}; has {list(run.rows)}")
    trials = [int(r["trial"]) for r in rows if r.get("block") == block]
    if not trials:
        blocks = sorted({str(r.get("block")) for r in rows})
        raise ValueError(f"{run.run_dir}: {follower} has no block {block!r}; has {blocks}")
    return trials


def block_record(run: RunData, follower: str, block: str) -> dict:
    """What makes a block's trials the same trials in two runs: the run's seed (the start
    poses), the trial indices and, per trial, the Leader's recorded goal at its start and at
    every step."""
    trials = block_trials(run, follower, block)
    st = run.steps(follower)
    offsets = st["step_offsets"]
    goals = [st["leader_goal"][int(offsets[t]) : int(offsets[t + 1])] for t in trials]
    return {
        "name": f"{follower} of {run.run_dir}",
        "seed": int(run.config.seed),
        "trials": trials,
        "start_goals": [str(run.row(follower, t)["leader_goal"]) for t in trials],
        "leader_goals": [np.asarray(g, dtype=np.int64) for g in goals],
    }


def check_same_trials(path: Mapping, predictors: Mapping) -> None:
    """Refuses, naming both, two block records (`block_record`) that are not the same trials.

    Two Followers' trials of the same plan end at different steps (each ends when its own cart
    arrives or the time is up), so the Leader's goals are compared over the steps both have."""
    a, b = path["name"], predictors["name"]
    if path["seed"] != predictors["seed"]:
        raise ValueError(
            f"the path ({a}, seed {path['seed']}) and the predictors ({b}, seed "
            f"{predictors['seed']}) come from different seeds: not the same trials"
        )
    if list(path["trials"]) != list(predictors["trials"]):
        ta, tb = list(path["trials"]), list(predictors["trials"])
        raise ValueError(
            f"the path ({a}: trials {ta[0]}..{ta[-1]}, {len(ta)}) and the predictors ({b}: "
            f"trials {tb[0]}..{tb[-1]}, {len(tb)}) have different block trials"
        )
    pairs = zip(
        path["trials"],
        path["start_goals"],
        predictors["start_goals"],
        path["leader_goals"],
        predictors["leader_goals"],
        strict=True,
    )
    for t, sa, sb, ga, gb in pairs:
        n = min(len(ga), len(gb))
        if sa != sb or not np.array_equal(ga[:n], gb[:n]):
            raise ValueError(
                f"trial {t}: the Leader's recorded goals differ between the path ({a}) and the "
                f"predictors ({b}): not the same trials"
            )


def error_stream(
    run_dir: str | os.PathLike,
    follower: str = "ssrl",
    block: str = "k=1",
    predictors_from: str | os.PathLike | None = None,
    predictors: str | None = None,
) -> dict:
    """Re-simulates `block`'s trials of `follower` and returns the frozen trained predictors'
    errors on every transition: `errors` (samples, K), one sample per control step (the step's
    action and the next observation), `leader_goal` per step, `trial_offsets`, the greedy goal
    of each situation (`situation_goal`), the recorded selection before the block and the run's
    `seed`.

    The predictors, the situation -> goal map and the initial selection are those of
    `predictors` (default `follower`) in `predictors_from` (default `run_dir`): another trained
    Follower's on this Follower's path, which tells the path from the predictors apart. The
    initial selection is then that Follower's own recorded situation at the block's first step;
    its block must be the same trials (`check_same_trials`)."""
    from ssrl.experiments.exp2 import load_exp2_follower

    run = RunData(run_dir)
    trials = block_trials(run, follower, block)
    if predictors_from is None and predictors is None:
        pred_run, pred_name = run, follower  # today's stream, bit for bit
    else:
        pred_run = run if predictors_from is None else RunData(predictors_from)
        pred_name = follower if predictors is None else predictors
        check_same_trials(
            block_record(run, follower, block), block_record(pred_run, pred_name, block)
        )
    trained = load_exp2_follower(pred_run.run_dir / f"follower_{pred_name}.npz")
    preds = trained.recognizer.predictors
    weights = np.concatenate([p.weights for p in preds], axis=1)  # (features, K)
    situation_goal = np.argmax(np.asarray(trained.switching.weights)[: len(preds)], axis=1)
    st = run.steps(follower)
    errors, goals, offsets = [], [], [0]
    for t in trials:
        obs: list[tuple[np.ndarray, float, float]] = []

        def on_step(physics, view, obs=obs):
            obs.append((physics.position(), physics.heading(), physics.yaw_rate()))

        rep = replay_trial(run, follower, t, on_step=on_step)
        if not np.allclose(rep.path, rep.recorded_path, atol=1e-4):
            raise RuntimeError(f"trial {t}: the replay left the recorded path")
        a, b = int(st["step_offsets"][t]), int(st["step_offsets"][t + 1])
        actions = st["action"][a:b]
        steps = min(b - a, len(obs) - 1)
        origin = obs[0][0]
        phi = np.array(
            [predictor_features(obs[i][0], obs[i][1], origin, actions[i]) for i in range(steps)]
        )
        y = np.array([obs[i + 1][2] for i in range(steps)])
        errors.append((y[:, None] - phi @ weights) ** 2)
        goals.append(st["leader_goal"][a : a + steps].astype(np.int64))
        offsets.append(offsets[-1] + steps)
    # The selection before the block is the predictors' Follower's: its indices are theirs.
    pst = pred_run.steps(pred_name)
    first = int(pst["step_offsets"][trials[0]])
    return {
        "errors": np.concatenate(errors),
        "leader_goal": np.concatenate(goals),
        "trial_offsets": np.array(offsets),
        "situation_goal": situation_goal,
        "initial_situation": int(pst["situation"][first]),
        "avg_errors": np.asarray(trained.recognizer.avg_errors[: len(preds)], dtype=np.float64),
        "trials": trials,
        "seed": int(run.config.seed),  # the path's run: the start poses of these trials
    }


# -- the detectors over a stream --------------------------------------------------------------
# Each returns the selected situation at every step: the selection before that step's sample.


def run_ssrl(errors: np.ndarray, initial: int, avg: np.ndarray, decay: float) -> np.ndarray:
    e_bar = avg.copy() if avg.size == errors.shape[1] else errors[0].copy()
    out = np.empty(len(errors), np.int64)
    sel = initial
    for i, e in enumerate(errors):
        out[i] = sel
        e_bar += decay * (e - e_bar)
        sel = int(np.argmin(e_bar))
    return out


def run_cusum(
    errors: np.ndarray, initial: int, threshold: float, sigma: float, drift: float = 1.0
) -> np.ndarray:
    out = np.empty(len(errors), np.int64)
    stat = np.zeros(errors.shape[1])
    scale = 2.0 * sigma * sigma
    j = initial
    for i, e in enumerate(errors):
        out[i] = j
        stat = np.maximum(0.0, stat + (e[j] - e) / scale - drift)
        stat[j] = 0.0
        k = int(np.argmax(stat))
        if stat[k] > threshold:
            j = k
            stat[:] = 0.0
    return out


def run_mmrl(
    errors: np.ndarray, initial: int, sigma: float, alpha: float, floor: float = 1e-4
) -> np.ndarray:
    k = errors.shape[1]
    out = np.empty(len(errors), np.int64)
    r = np.full(k, floor)
    r[initial] = 1.0
    r /= r.sum()
    sel = initial
    for i, e in enumerate(errors):
        out[i] = sel
        log_r = alpha * np.log(r) - e / (2.0 * sigma**2)
        r = np.exp(log_r - log_r.max())
        r /= r.sum()
        r = np.maximum(r, floor)
        r /= r.sum()
        sel = int(np.argmax(r))
    return out


def run_bocpd(errors: np.ndarray, initial: int, **knobs: float) -> np.ndarray:
    det = BocpdDetector(BocpdConfig(**knobs))
    out = np.empty(len(errors), np.int64)
    j = initial
    for i, e in enumerate(errors):
        out[i] = j
        j = det.step(e.tolist(), j)
    return out


def select(stream: Mapping, detector: str, knobs: Mapping[str, float]) -> np.ndarray:
    e, j0 = stream["errors"], stream["initial_situation"]
    if not 0 <= j0 < e.shape[1]:
        j0 = 0
    if detector == "ssrl":
        return run_ssrl(e, j0, stream["avg_errors"], **knobs)
    if detector == "ssrl-cusum":
        return run_cusum(e, j0, **knobs)
    if detector == "mmrl":
        return run_mmrl(e, j0, **knobs)
    if detector == "ssrl-bocpd":
        return run_bocpd(e, j0, **knobs)
    raise ValueError(f"unknown detector {detector!r}; choose from {sorted(GRID)}")


def score(stream: Mapping, selected: np.ndarray) -> dict:
    """Median and p90 delay, undetected switches and false switches per 100 steps."""
    lg = stream["leader_goal"]
    belief = np.asarray(stream["situation_goal"])[selected]
    switch_steps = (np.flatnonzero(lg[1:] != lg[:-1]) + 1).tolist()
    found = detect(belief, lg, switch_steps)
    delays = found.delays
    stats = delay_stats(delays)
    n_false = found.false_switches
    return {
        "delay_median": stats["median"],
        "delay_p90": stats["p90"],
        "n_switches": stats["n_switches"],
        "undetected": stats["undetected"],
        "false_switch_rate": 100.0 * n_false / max(len(selected), 1),
        "purity": float(np.mean(belief == lg)),
    }


def sweep(stream: Mapping, grid: Mapping[str, Mapping[str, Sequence[float]]] = GRID) -> dict:
    out = {}
    for detector, knobs in grid.items():
        rows = []
        for knob, values in knobs.items():
            for v in values:
                setting = {**DEFAULTS[detector], knob: float(v)}
                if detector == "ssrl-bocpd":
                    setting = {knob: float(v), **{k: s for k, s in setting.items() if k != knob}}
                t0 = time.perf_counter()
                sel = select(stream, detector, setting)
                rows.append(
                    {
                        "knob": knob,
                        "value": float(v),
                        "setting": setting,
                        **score(stream, sel),
                        "seconds": round(time.perf_counter() - t0, 3),
                    }
                )
        out[detector] = rows
    return out


def identifiability_floor(run_dir: Path, follower: str, block: str) -> float | None:
    """`identifiability_delay_median` of the block in the run's summary.json, where present."""
    path = Path(run_dir) / "summary.json"
    if not path.exists():
        return None
    k: int | str = int(block[2:]) if block.startswith("k=") else block
    for e in json.loads(path.read_text()).get("switching", []):
        if e.get("follower") == follower and e.get("k") == k:
            v = e.get("identifiability_delay_median")
            return None if v is None else float(v)
    return None


def best_table(result: Mapping, max_false: float = 0.5) -> str:
    """Markdown: per detector, the setting with the shortest median delay among those with at
    most `max_false` false switches per 100 steps (ties: fewer false switches)."""
    lines = [
        f"| detector | best setting (≤ {max_false:g} false / 100 steps) | delay median | "
        "delay p90 | false switches / 100 steps | undetected |",
        "|---|---|---|---|---|---|",
    ]
    for detector, rows in result["detectors"].items():
        ok = [r for r in rows if r["delay_median"] is not None]
        ok = [r for r in ok if r["false_switch_rate"] <= max_false]
        if not ok:
            lines.append(f"| `{detector}` | none | — | — | — | — |")
            continue
        r = min(ok, key=lambda r: (r["delay_median"], r["false_switch_rate"]))
        setting = ", ".join(f"{k} {v:g}" for k, v in r["setting"].items())
        p90 = "—" if r["delay_p90"] is None else f"{r['delay_p90']:g}"
        lines.append(
            f"| `{detector}` | {setting} | {r['delay_median']:g} | {p90} | "
            f"{r['false_switch_rate']:.2f} | {r['undetected']} of {r['n_switches']} |"
        )
    return "\n".join(lines)


def default_row(rows: Sequence[Mapping], detector: str) -> Mapping | None:
    """The first of a detector's rows whose setting is its default (DEFAULTS), else None."""
    for r in rows:
        if r["setting"] == DEFAULTS[detector]:
            return r
    return None


def crossed_table(results: Sequence[Mapping]) -> str:
    """Markdown: per (path, predictors, seed), the number of predictors K and each detector's
    false switches per 100 steps and median delay at its default setting, from
    detect_sweep.json results; per (path, predictors) with more than one seed, their means. The
    path is the Follower whose trials were replayed (`follower`), the predictors the one whose
    predictors gave the errors (`predictors`)."""
    detectors = [d for d in DEFAULTS if any(d in r["detectors"] for r in results)]
    cells: dict[tuple[str, str], dict[int, Mapping]] = {}
    for r in results:
        if r.get("seed") is None:
            raise ValueError(f"the sweep of {r['from']} records no seed (made before crossing)")
        cell = (r["follower"], r.get("predictors", r["follower"]))
        if r["seed"] in cells.setdefault(cell, {}):
            raise ValueError(f"path {cell[0]}, predictors {cell[1]}, seed {r['seed']} twice")
        cells[cell][r["seed"]] = r

    def values(r: Mapping, detector: str) -> tuple[float | None, float | None]:
        row = default_row(r["detectors"].get(detector, []), detector)
        return (None, None) if row is None else (row["false_switch_rate"], row["delay_median"])

    def fmt(rate: float | None, delay: float | None, digits: int) -> str:
        if rate is None:
            return "—"
        return f"{rate:.2f} / " + ("—" if delay is None else f"{delay:.{digits}f}")

    def setting(detector: str) -> str:
        return ", ".join(f"{k} {v:.3g}" for k, v in DEFAULTS[detector].items())

    lines = [
        "At each detector's default setting: false switches per 100 steps / median delay "
        "(control steps).",
        "",
        "| path | predictors | seed | K | "
        + " | ".join(f"`{d}` ({setting(d)})" for d in detectors)
        + " |",
        "|---|---|---|---|" + "---|" * len(detectors),
    ]
    for (path, preds), by_seed in sorted(cells.items()):
        head = f"| `{path}` | `{preds}` |"
        for seed in sorted(by_seed):
            row = [fmt(*values(by_seed[seed], d), 0) for d in detectors]
            k = by_seed[seed]["n_predictors"]
            lines.append(f"{head} {seed} | {k} | " + " | ".join(row) + " |")
        if len(by_seed) > 1:
            row = []
            for d in detectors:
                got = [values(r, d) for r in by_seed.values()]
                rates = [x for x, _ in got if x is not None]
                delays = [y for _, y in got if y is not None]
                if len(rates) < len(got) or len(delays) < len(got):
                    row.append("—")  # a mean over fewer seeds than the row names would mislead
                else:
                    row.append(fmt(float(np.mean(rates)), float(np.mean(delays)), 1))
            lines.append(f"{head} mean | | " + " | ".join(row) + " |")
    return "\n".join(lines)


def plot(result: Mapping, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5))
    markers = "os^Dvx"
    for c, (detector, rows) in enumerate(result["detectors"].items()):
        for m, knob in enumerate(dict.fromkeys(r["knob"] for r in rows)):
            pts = [r for r in rows if r["knob"] == knob and r["delay_median"] is not None]
            if not pts:
                continue
            ax.plot(
                [r["false_switch_rate"] for r in pts],
                [r["delay_median"] for r in pts],
                marker=markers[m % len(markers)],
                color=f"C{c}",
                label=f"{detector}: {knob}",
            )
    floor = result.get("identifiability_delay_median")
    if floor is not None:
        ax.axhline(floor, color="k", ls="--", lw=1, label="identifiability delay (median)")
    ax.axvline(0.5, color="0.6", ls=":", lw=1, label="0.5 false switches / 100 steps")
    ax.set_xscale("symlog", linthresh=0.1)
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_xlim(left=0.0)
    ax.set_ylim(bottom=0.0)
    ax.set_xlabel("false switches per 100 control steps")
    ax.set_ylabel("median detection delay (control steps)")
    name = Path(result["from"]).name
    title = f"{result['block']} block of {name} ({result['follower']}'s trials"
    preds = (result.get("predictors_from", result["from"]), result.get("predictors"))
    if preds[1] is not None and preds != (result["from"], result["follower"]):
        title += f", {preds[1]}'s predictors from {Path(preds[0]).name}"
    ax.set_title(title + "), open loop")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def detect_sweep(
    run_dir: str | os.PathLike,
    out: str | os.PathLike,
    follower: str = "ssrl",
    block: str = "k=1",
    grid: Mapping[str, Mapping[str, Sequence[float]]] | None = None,
    trials: int | None = None,
    log: Callable[[str], None] = print,
    predictors_from: str | os.PathLike | None = None,
    predictors: str | None = None,
) -> dict:
    """Writes detect_sweep.json and detect_sweep.png into `out` (never into a run). The path is
    `follower`'s of `run_dir`; the predictors are `predictors`' of `predictors_from` (defaults:
    the same), as `error_stream` takes them; the JSON records both."""
    run_dir, out = Path(run_dir), Path(out)
    pred_dir = run_dir if predictors_from is None else Path(predictors_from)
    for folder in (run_dir, pred_dir):
        if out.resolve() == folder.resolve():
            raise ValueError(f"--out must not be the run folder {folder} (runs are read only)")
    t0 = time.perf_counter()
    stream = error_stream(run_dir, follower, block, predictors_from, predictors)
    if trials is not None:
        n = int(stream["trial_offsets"][min(trials, len(stream["trials"]))])
        stream = {
            **stream,
            "errors": stream["errors"][:n],
            "leader_goal": stream["leader_goal"][:n],
            "trial_offsets": stream["trial_offsets"][: min(trials, len(stream["trials"])) + 1],
            "trials": stream["trials"][:trials],
        }
    t_replay = time.perf_counter() - t0
    n_trials, n_steps = len(stream["trials"]), len(stream["errors"])
    log(f"replayed {n_trials} trials ({n_steps} steps) in {t_replay:.1f} s")
    detectors = sweep(stream, GRID if grid is None else grid)
    result = {
        # The path: whose trials were replayed; the predictors: whose frozen predictors, goal
        # map and initial selection gave the errors (the same Follower unless crossed).
        "from": str(run_dir),
        "follower": follower,
        "predictors_from": str(pred_dir),
        "predictors": follower if predictors is None else predictors,
        "seed": stream["seed"],
        "block": block,
        "trials": len(stream["trials"]),
        "steps": int(len(stream["errors"])),
        "n_predictors": int(stream["errors"].shape[1]),
        "definition": __doc__.split("\n\n", 1)[1].split("* `ssrl`")[0].strip(),
        "defaults": DEFAULTS,
        "identifiability_delay_median": identifiability_floor(run_dir, follower, block),
        "detectors": detectors,
        "seconds_replay": round(t_replay, 1),
        "seconds_total": None,
    }
    result["seconds_total"] = round(time.perf_counter() - t0, 1)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(
        out / "detect_sweep.json", stamp(result, out, paths=("from", "predictors_from"))
    )
    plot(result, out / "detect_sweep.png")
    for detector, rows in detectors.items():
        for r in rows:
            d = "-" if r["delay_median"] is None else f"{r['delay_median']:.0f}"
            log(
                f"{detector:11s} {r['knob']:9s} {r['value']:<8g} delay {d:>4s}  "
                f"false/100 {r['false_switch_rate']:6.2f}  undetected {r['undetected']}"
            )
    log(best_table(result))
    log(f"wrote {out / 'detect_sweep.json'} and detect_sweep.png in {result['seconds_total']} s")
    return result


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(
        prog="ssrl detect-sweep",
        description="median detection delay against false switches per 100 steps, for each "
        "detector's sensitivity knob, as an open-loop replay of a trained Exp1 run",
    )
    parser.add_argument("--from", dest="run", help="a trained Exp1 run folder (the path)")
    parser.add_argument("--out", help="folder for detect_sweep.json and .png")
    parser.add_argument("--follower", default="ssrl", help="whose trials and predictors (ssrl)")
    parser.add_argument("--block", default="k=1", help="the evaluation block (default k=1)")
    parser.add_argument("--trials", type=int, help="only the block's first N trials")
    parser.add_argument(
        "--predictors-from",
        metavar="RUN",
        help="take the predictors, goal map and initial selection from this run folder (same "
        "seed and options; default: --from)",
    )
    parser.add_argument(
        "--predictors",
        metavar="FOLLOWER",
        help="whose predictors, goal map and initial selection (default: --follower)",
    )
    parser.add_argument(
        "--crossed-summary",
        nargs="+",
        metavar="DIR",
        help="instead: the markdown table, per path, predictors and seed, of each detector's "
        "default setting over these folders' detect_sweep.json",
    )
    args = parser.parse_args(argv)
    if args.crossed_summary:
        from ssrl.storage import read_json

        print(
            crossed_table([read_json(Path(d) / "detect_sweep.json") for d in args.crossed_summary])
        )
        return 0
    if args.run is None or args.out is None:
        parser.error("--from RUN and --out DIR are required (or --crossed-summary DIR...)")
    if args.trials is not None and args.trials < 1:
        parser.error(f"--trials must be >= 1, got {args.trials}")
    detect_sweep(
        args.run,
        args.out,
        args.follower,
        args.block,
        trials=args.trials,
        predictors_from=args.predictors_from,
        predictors=args.predictors,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
