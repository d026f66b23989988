"""The numbers of the README and the docs are what the commands print: each block is regenerated
and compared."""

from __future__ import annotations

import re

import pytest
from docs_text import README, docs_text

from ssrl.experiments.demo import run_demo


def _block_after(marker: str) -> str:
    """The first fenced block after `marker` in the README or the docs."""
    text = docs_text()
    start = text.index(marker)
    m = re.search(r"```\n(.*?)```", text[start:], re.S)
    assert m, f"no fenced block after {marker!r}"
    return m.group(1).strip()


def test_the_demo_table_is_what_ssrl_demo_prints():
    lines: list[str] = []
    run_demo(print_fn=lines.append)
    printed = "\n".join(lines[:10])
    assert _block_after("`ssrl demo` prints") == printed


# -- the results tables: `ssrl report` over the committed summaries under docs/results/ --------

RESULTS = README.parent / "docs" / "results"


def test_the_cusum_calibration_is_what_ssrl_calibrate_cusum_prints():
    from ssrl.storage import read_json
    from ssrl.studies.calibrate_cusum import format_summary

    summary = read_json(RESULTS / "cusum-calibration.json")
    assert _block_after("ssrl calibrate cusum --summary") == format_summary(summary)


def test_the_short_cusum_calibration_puts_the_student_t_below_the_bound():
    """The README's caveat: with 20 trials per goal the Student-t's measured run is below e^h."""
    from ssrl.storage import read_json

    summary = read_json(RESULTS / "cusum-calibration-trials20.json")
    assert summary["trials_per_goal"] == 20
    row = summary["models"]["student-t"]
    assert row["measured_arl"] < row["wald_bound"]
    assert "the plain Student-t measures a\n  run below e⁸" in docs_text()


# Committed sweeps (docs/results/<sweep>/sweep.json): each one's `ssrl report` is in the README
# verbatim, and the file stays small enough to commit (aggregates and per-seed values only).
SWEEPS = sorted(RESULTS.glob("*/sweep.json"))


@pytest.mark.parametrize("path", SWEEPS, ids=[p.parent.name for p in SWEEPS])
def test_each_sweep_table_is_what_ssrl_report_prints(path):
    from ssrl.experiments.report import report

    # Aggregates and per-seed values only: about 50 kB per Follower at 4 seeds.
    assert path.stat().st_size < 600_000, f"{path} is too large to be aggregates only"
    printed = report([path.parent])
    assert printed in docs_text(), (
        f"the README's tables of {path.parent.name} differ from `ssrl report "
        f"{path.parent.relative_to(README.parent)}`:\n" + printed
    )


# The ideal observer beside the oracle at k = 1, 3, 10: `ssrl identifiability --summary` over
# the committed --compare JSON files (one per seed), in seed order.
IDENT_COMPARE = RESULTS / "ident-compare"


def test_the_ideal_observer_table_is_what_ssrl_identifiability_summary_prints():
    from ssrl.storage import read_json
    from ssrl.studies.identifiability import summary_table

    files = list(IDENT_COMPARE.glob("seed-*.json"))
    assert files, f"no --compare JSON committed under {IDENT_COMPARE}"
    results = sorted((read_json(f) for f in files), key=lambda r: r["seed"])
    printed = summary_table(results)
    assert printed in docs_text(), (
        "the README's ideal-observer table differs from `ssrl identifiability --summary "
        + " ".join(str(f.relative_to(README.parent)) for f in sorted(files))
        + "`:\n"
        + printed
    )


# The deep-RL comparison: `ssrl deeprl table --summary docs/results/deeprl.json`.
def test_the_deep_rl_table_is_what_ssrl_deeprl_table_prints():
    from ssrl.storage import read_json
    from ssrl.studies.deeprl import table

    summary = read_json(RESULTS / "deeprl.json")
    assert table(summary) in docs_text()


def test_the_first_experiment_table_is_what_ssrl_report_prints():
    """docs/first-experiment.md: `ssrl report docs/results/first-experiment` (one committed run)."""
    from ssrl.experiments.report import report

    printed = report([RESULTS / "first-experiment"])
    assert printed.startswith("One run, seed 0.")
    assert printed in docs_text(), printed


# The "What reproduces" table: `python -m ssrl.experiments.reproduce` over the committed Exp1
# and Exp2 sweeps, numbers and verdicts included.
REPRODUCE_SWEEPS = ("sweep-exp1-switch", "sweep-exp1-readings", "sweep-exp2", "sweep-exp2-readings")


def test_the_reproduce_table_is_what_ssrl_experiments_reproduce_prints():
    from ssrl.experiments.reproduce import load_sweeps, reproduce_table

    printed = reproduce_table(load_sweeps([RESULTS / s for s in REPRODUCE_SWEEPS]))
    page = (README.parent / "docs" / "reproduce.md").read_text()
    assert printed in page, (
        "docs/reproduce.md's table differs from `python -m ssrl.experiments.reproduce "
        + " ".join(f"docs/results/{s}" for s in REPRODUCE_SWEEPS)
        + "`:\n"
        + printed
    )


# The identifiability delay's tolerance study: `ssrl identifiability --tolerance-summary` over
# the committed JSON that its `--json` wrote.
def test_the_tolerance_study_is_what_ssrl_identifiability_tolerance_summary_prints():
    from ssrl.storage import read_json
    from ssrl.studies.identifiability import format_tolerance

    study = read_json(RESULTS / "identifiability-tolerance.json")
    assert study["commit"], "the tolerance study records no commit"
    printed = format_tolerance(study)
    assert (
        _block_after("--tolerance-summary docs/results/identifiability-tolerance.json` prints")
        == printed
    )
