"""The "What reproduces" table: each claim of the paper's sections 5.2 and 5.3, under each
reading of its baseline, against the committed sweeps (`sweep.json`), with the numbers filled
from them and each verdict computed from a stated rule on those numbers.

`python -m ssrl.experiments.reproduce SWEEP...` prints it; the sweeps are the folders (or
`sweep.json` files) of the Experiment 1 and Experiment 2 sweeps, in any order.

The rule: a comparison of two Followers is settled only where their 95 % t-intervals over seeds
do not overlap ("apart"); where they overlap it is "inside the intervals", whatever the means
say. A claim about one Follower against a fixed mark is settled where the whole interval lies
on one side of the mark.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from ssrl.storage import read_json

RULE = (
    "holds?: computed from the numbers. Two Followers differ only where their 95 % t-intervals "
    "over seeds do not overlap (apart); where they overlap the difference is inside the "
    "intervals. A Follower passes a mark only where its whole interval is on that side."
)
FOLLOWERS_EXP1 = ("ssrl", "single", "single-given", "single-told")
FOLLOWERS_EXP2 = ("ssrl", "ssrl-cusum", "single", "single-given", "single-told", "oracle")


def load_sweeps(paths: Sequence[str | Path]) -> dict[str, dict]:
    """{"exp1": {...}, "exp2": {...}}: each experiment's Followers merged over its sweeps, with
    the seeds they share. Sweeps of one experiment must have the same completed seeds."""
    merged: dict[str, dict] = {}
    for p in paths:
        path = Path(p)
        path = path / "sweep.json" if path.is_dir() else path
        if not path.is_file():
            raise FileNotFoundError(f"{p}: no sweep.json there")
        sweep = read_json(path)
        exp = sweep.get("experiment")
        if exp not in ("exp1", "exp2"):
            raise ValueError(f"{path}: experiment {exp!r} is neither 'exp1' nor 'exp2'")
        seeds = list(sweep["completed_seeds"])
        into = merged.setdefault(exp, {"seeds": seeds, "followers": {}})
        if into["seeds"] != seeds:
            raise ValueError(
                f"{path}: seeds {seeds} differ from the other {exp} sweeps' {into['seeds']}"
            )
        into["followers"].update(sweep["followers"])
    for exp, needed in (("exp1", FOLLOWERS_EXP1), ("exp2", FOLLOWERS_EXP2)):
        if exp not in merged:
            raise ValueError(f"no {exp} sweep among {[str(p) for p in paths]}")
        missing = [f for f in needed if f not in merged[exp]["followers"]]
        if missing:
            raise ValueError(f"the {exp} sweeps lack the Followers {missing}")
    return merged


# -- numbers ----------------------------------------------------------------------------------


def fmt(stat: dict, digits: int = 2, interval: bool = False) -> str:
    """'mean ± sd', with ' [low, high]' when `interval`; 'never' where no seed has a value."""
    if stat.get("mean") is None:
        return "never"
    f = f"{{:.{digits}f}}"
    out = f.format(stat["mean"])
    if stat.get("std") is not None:
        out += " ± " + f.format(stat["std"])
    if interval and stat.get("ci_low") is not None:
        out += f" [{f.format(stat['ci_low'])}, {f.format(stat['ci_high'])}]"
    return out


def compare(a: dict, b: dict) -> str:
    """'above' or 'below' where a's interval lies wholly above or below b's, else 'inside'."""
    if a.get("ci_low") is None or b.get("ci_low") is None:
        return "inside"
    if a["ci_low"] > b["ci_high"]:
        return "above"
    if a["ci_high"] < b["ci_low"]:
        return "below"
    return "inside"


def against(stat: dict, mark: float) -> str:
    """'above' or 'below' where the whole interval is on that side of `mark`, else 'inside'."""
    if stat.get("ci_low") is None:
        return "inside"
    if stat["ci_low"] > mark:
        return "above"
    if stat["ci_high"] < mark:
        return "below"
    return "inside"


def _phase(f: dict, i: int, key: str) -> dict:
    return f["phases"][i][key]


def _block(f: dict, k, key: str) -> dict:
    for b in f["switching"]:
        if b["k"] == k:
            return b[key]
    raise ValueError(f"no switching block k = {k!r} (blocks: {[b['k'] for b in f['switching']]})")


def _min_value(stat: dict) -> float:
    return min(v for v in stat["values"].values() if v is not None)


def _ks(f: dict) -> list:
    return [b["k"] for b in f["switching"]]


def _ks_text(ks: Sequence) -> str:
    """'k = 1, 3 and the mid-trial block' style list of switching blocks."""
    numbers = [str(k) for k in ks if k != "mid"]
    words = [f"k = {', '.join(numbers)}"] if numbers else []
    if "mid" in ks:
        words.append("the mid-trial block")
    return " and ".join(words) if words else "no block"


def _pair(a: dict, b: dict, digits: int = 2) -> str:
    """Two phases' statistics, 'x and y', or 'never' once where neither has a value."""
    if a.get("mean") is None and b.get("mean") is None:
        return "never"
    return f"{fmt(a, digits)} and {fmt(b, digits)}"


def _recovers(f: dict) -> str:
    """'recovers in x and y trials' after the two switches, or 'never recovers'."""
    text = _pair(*(_phase(f, p, "recovery_trials") for p in (1, 2)), 0)
    return "never recovers" if text == "never" else f"recovers in {text} trials"


# -- rows -------------------------------------------------------------------------------------

Row = tuple[str, str, str, str]


def _single_task(e1: dict) -> list[Row]:
    names = ("single", "single-given", "single-told")
    low = min(_min_value(_phase(e1[n], 0, "success_last100")) for n in names)
    verdict = "yes" if low >= 0.9 else "no"
    ours = (
        f"`success_last100` at least {low:.2f} in phase 1 on every seed "
        "(`single`, `single-given`, `single-told`; the mark: 0.9)"
    )
    return [('Simple Q-learning "achieves a single task"', "all three", ours, verdict)]


def _could_not_coordinate(e1: dict) -> list[Row]:
    """Phases 2 and 3 (after the two switches): the claim holds where success_last100 lies
    below 0.5 in both, fails where it lies above 0.5 in both."""
    rows = []
    readings = (
        ("caption (`single`)", "single", ""),
        ("5.2 (`single-given`)", "single-given", ", by construction"),
        ("5.3 (`single-told`)", "single-told", " (it is told)"),
    )
    for i, (reading, name, why) in enumerate(readings):
        f = e1[name]
        s2, s3 = (_phase(f, p, "success_last100") for p in (1, 2))
        sides = {against(s2, 0.5), against(s3, 0.5)}
        verdict = (
            "yes" + why
            if sides == {"below"}
            else "**no**" + why
            if sides == {"above"}
            else "inside the intervals"
        )
        ours = (
            f"`success_last100` {fmt(s2)} and {fmt(s3)} in phases 2 and 3; "
            f"after the two switches it {_recovers(f)}"
        )
        claim = (
            'the baseline "could not coordinate with the Leader after it had changed its goal"'
            if i == 0
            else ""
        )
        rows.append((claim, reading, ours, verdict))
    return rows


def _by_k(a: dict, b: dict, key: str = "success_rate") -> dict[str, list]:
    """The switching blocks grouped by how a's interval lies against b's."""
    out: dict[str, list] = {"above": [], "below": [], "inside": []}
    for k in _ks(a):
        out[compare(_block(a, k, key), _block(b, k, key))].append(k)
    return out


def _k_text(name: str, groups: dict[str, list]) -> str:
    parts = []
    if groups["above"]:
        parts.append(f"SSRL ahead, intervals apart, at {_ks_text(groups['above'])}")
    if groups["below"]:
        parts.append(f"`{name}` ahead, intervals apart, at {_ks_text(groups['below'])}")
    if groups["inside"]:
        parts.append(f"inside the intervals at {_ks_text(groups['inside'])}")
    return "; ".join(parts)


def _k_verdict(groups: dict[str, list]) -> str:
    if groups["above"] and not groups["below"] and not groups["inside"]:
        return "yes at every k"
    parts = []
    if groups["above"]:
        parts.append(f"yes at {_ks_text(groups['above'])}")
    if groups["below"]:
        parts.append(f"no at {_ks_text(groups['below'])}")
    if groups["inside"]:
        parts.append(f"unsettled at {_ks_text(groups['inside'])}")
    return ", ".join(parts)


def _block_verdict(ssrl: dict, other: dict) -> str:
    """Recovery after the two switches (fewer trials is better) and the two phases'
    success_last100: SSRL is better where it is apart and ahead on either."""
    rec = {
        compare(_phase(ssrl, p, "recovery_trials"), _phase(other, p, "recovery_trials"))
        for p in (1, 2)
    }
    succ = {
        compare(_phase(ssrl, p, "success_last100"), _phase(other, p, "success_last100"))
        for p in (1, 2)
    }
    if succ == {"above"} or (rec == {"below"} and "below" not in succ):
        return "yes"
    if rec == {"above"} and succ <= {"inside"}:
        return "no"
    return "unsettled"


def _performs_better(e1: dict) -> list[Row]:
    ssrl = e1["ssrl"]
    rows = []
    readings = (
        ("caption (`single`)", "single", ""),
        ("5.2 (`single-given`)", "single-given", ""),
        ("5.3 (`single-told`)", "single-told", " (it is told)"),
    )
    for i, (reading, name, why) in enumerate(readings):
        f = e1[name]
        block = _block_verdict(ssrl, f)
        groups = _by_k(ssrl, f)
        ours = (
            f"block schedule: after the two switches SSRL {_recovers(ssrl)}, "
            f"`{name}` {_recovers(f)}; "
            "`success_last100` in phases 2 and 3 "
            f"{_pair(*(_phase(ssrl, p, 'success_last100') for p in (1, 2)))} against "
            f"{_pair(*(_phase(f, p, 'success_last100') for p in (1, 2)))}. "
            f"Switching every k trials: {_k_text(name, groups)}; k = 1: "
            f"{fmt(_block(ssrl, 1, 'success_rate'), interval=True)} against "
            f"{fmt(_block(f, 1, 'success_rate'), interval=True)}"
        )
        verdict = f"block schedule: {block}; every k trials: {_k_verdict(groups)}{why}"
        claim = '"SSRL performs better when the Leader changes its intentions"' if i == 0 else ""
        rows.append((claim, reading, ours, verdict))
    return rows


def _predictors(e1: dict) -> list[Row]:
    o = e1["ssrl"]["overall"]
    nmi, purity, n = o["situation_nmi"], o["situation_purity"], o["n_situations"]
    n_text = (
        f"{n['mean']:.0f} situations in every seed" if n["std"] == 0 else f"{fmt(n, 1)} situations"
    )
    verdict = "yes" if against(nmi, 0.9) == "above" else "no"
    ours = (
        f"{n_text}; SSRL's situation and the Leader's goal: NMI {fmt(nmi, 3, True)}, "
        f"purity {fmt(purity, 3)} over all four phases (the mark: NMI above 0.9)"
    )
    claim = '"three predictors were generated that discover the Leader\'s intentions" (Fig. 13)'
    return [(claim, "", ours, verdict)]


def _goals_selected(e1: dict) -> list[Row]:
    f = e1["ssrl"]
    phases = range(len(f["phases"]))
    match = [_phase(f, p, "goal_match") for p in phases]
    good = [p + 1 for p in phases if against(match[p], 0.9) == "above"]
    bad = [p + 1 for p in phases if p + 1 not in good]
    first = [match[p]["mean"] for p in range(3)]
    ours = f"SSRL's goal match {min(first):.2f}-{max(first):.2f} in phases 1-3"
    for p in bad:
        lost = [
            s
            for s, v in _phase(f, p - 1, "success_last100")["values"].items()
            if v is not None and v < 0.5
        ]
        ours += f"; phase {p}: {fmt(match[p - 1], interval=True)}"
        if lost:
            ours += f", `success_last100` below 0.5 in seed(s) {', '.join(lost)}"
    ours += " (the mark: goal match above 0.9)"
    verdict = "yes" if not bad else f"yes in phases {', '.join(map(str, good))}" if good else "no"
    return [('"appropriate internal goals were selected" (Fig. 12)', "", ours, verdict)]


def _exp2_ceiling(e2: dict, n_seeds: int) -> list[Row]:
    ssrl, cusum = e2["ssrl"]["overall"], e2["ssrl-cusum"]["overall"]
    s = ssrl["success_last100"]
    d, dc = ssrl["detection_delay_median"], cusum["detection_delay_median"]
    ident = ssrl["identifiability_delay_median"]
    lag = d["undetected"] > 0 or against(d, ident["ci_high"]) == "above"
    ceiling = against(s, 0.40)
    lag_text = (
        f"its median delay is a never-detected switch in {d['undetected']} seeds of {n_seeds}"
        if d["undetected"]
        else f"its median delay {fmt(d, 0)} steps"
    )
    ours = (
        f"SSRL {fmt(s, interval=True)}; {lag_text} (identifiability {fmt(ident, 0)}, "
        f"`ssrl-cusum` {fmt(dc, 0)} steps; the mark for lag: a median delay never detected in "
        "some seed, or an interval above the identifiability delay's)"
    )
    verdict = (
        f"detection lag {'yes' if lag else 'no'}, the 40 % ceiling "
        + {"above": "no (SSRL's interval is above it)", "below": "yes", "inside": "unsettled"}[
            ceiling
        ]
    )
    claim = "Exp. 2: SSRL's success saturates at about 40 % because detection lags"
    return [(claim, "", ours, verdict)]


def _exp2_discriminate(e2: dict) -> list[Row]:
    ssrl = e2["ssrl"]["overall"]["success_last100"]
    oracle = e2["oracle"]["overall"]["success_last100"]
    rows = []
    readings = (
        ("caption (`single`)", "single", ""),
        ("5.2 (`single-given`)", "single-given", ""),
        ("5.3 (`single-told`)", "single-told", ": this reading is told the move, as `oracle` is"),
    )
    words = {
        "above": "apart, below SSRL",
        "below": "apart, above SSRL",
        "inside": "inside the intervals",
    }
    for i, (reading, name, why) in enumerate(readings):
        s = e2[name]["overall"]["success_last100"]
        side = compare(ssrl, s)
        ours = (
            f"`{name}` {fmt(s, interval=True)} against SSRL's {fmt(ssrl, interval=True)} "
            f"({words[side]})"
        )
        if name == "single-told":
            ours += f"; `oracle` {fmt(oracle, interval=True)}"
        verdict = {"above": "yes", "below": "**no**", "inside": "unsettled"}[side] + why
        claim = (
            "Exp. 2: the Follower that cannot discriminate intentions does worse" if i == 0 else ""
        )
        rows.append((claim, reading, ours, verdict))
    return rows


ROWS: tuple[Callable[[dict], list[Row]], ...] = (
    _single_task,
    _could_not_coordinate,
    _performs_better,
    _predictors,
    _goals_selected,
)


def reproduce_table(sweeps: dict[str, dict]) -> str:
    """The markdown table, its caption line and the rule, from `load_sweeps`' result."""
    e1, e2 = sweeps["exp1"]["followers"], sweeps["exp2"]["followers"]
    seeds = sweeps["exp1"]["seeds"]
    if sweeps["exp2"]["seeds"] != seeds:
        raise ValueError(f"Exp1 seeds {seeds} and Exp2 seeds {sweeps['exp2']['seeds']} differ")
    rows = [r for make in ROWS for r in make(e1)]
    rows += _exp2_ceiling(e2, len(seeds)) + _exp2_discriminate(e2)
    lines = [
        f"Paper against sweeps, {len(seeds)} seeds ({seeds[0]}-{seeds[-1]}): mean ± sample "
        "standard deviation [95 % Student-t interval] over seeds.",
        "",
        "| paper | reading | ours | holds? |",
        "|---|---|---|---|",
    ]
    lines += [f"| {c} | {r} | {o} | {v} |" for c, r, o, v in rows]
    return "\n".join([*lines, "", RULE])


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m ssrl.experiments.reproduce",
        description="the paper's claims against the committed Exp1 and Exp2 sweeps",
    )
    parser.add_argument("sweeps", nargs="+", help="sweep folders or sweep.json files")
    args = parser.parse_args(argv)
    print(reproduce_table(load_sweeps(args.sweeps)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
