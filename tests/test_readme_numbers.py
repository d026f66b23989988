"""The numbers of the README and the docs are what the commands print: each block is regenerated
and compared."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from docs_text import README, docs_text

from ssrl.experiments.demo import run_demo


def _block_after(marker: str, text: str | None = None) -> str:
    """The first fenced block after `marker` in `text` (default: the README and the docs)."""
    text = docs_text() if text is None else text
    start = text.index(marker)
    m = re.search(r"```(?:text)?\n(.*?)```", text[start:], re.S)  # printed output, maybe `text`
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
# Sweeps of other Followers on the same seeds and conditions, shown as one (`ssrl report
# --merge`): the benchmark's own Followers, then the simplest baselines beside them.
MERGED = [
    (
        "sweep-exp1-release",
        "sweep-exp1-release-baselines",
        "sweep-exp1-release-detectors",
        "sweep-exp1-release-readings",
    ),
    (
        "sweep-exp2-release-shown",
        "sweep-exp2-release-shown-detectors",
        "sweep-exp2-release-shown-readings",
    ),
    ("sweep-exp2-release", "sweep-exp2-release-detectors", "sweep-exp2-release-readings"),
]
EXP2_SHOWN = [RESULTS / name for name in MERGED[1]]
EXP2_RELEASE = [RESULTS / name for name in MERGED[2]]
BENCHMARK = [RESULTS / name for name in MERGED[0]]


def _group(path: Path) -> list[Path]:
    for group in MERGED:
        if path.parent.name in group:
            return [RESULTS / name for name in group]
    return [path.parent]


@pytest.mark.parametrize("path", SWEEPS, ids=[p.parent.name for p in SWEEPS])
def test_each_sweep_table_is_what_ssrl_report_prints(path):
    from ssrl.experiments.report import report

    # Aggregates and per-seed values only: about 50 kB per Follower at 4 seeds.
    assert path.stat().st_size < 600_000, f"{path} is too large to be aggregates only"
    group = _group(path)
    printed = report(group, merge=len(group) > 1)
    assert printed in docs_text(), (
        f"the README's tables of {path.parent.name} differ from `ssrl report "
        f"{' '.join(str(p.relative_to(README.parent)) for p in group)}`:\n" + printed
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


# Under show and release, over training seeds: `ssrl deeprl-compare table --summary
# docs/results/deeprl-release.json`.
def test_the_deep_rl_release_tables_are_what_ssrl_deeprl_compare_table_prints():
    from ssrl.storage import read_json
    from ssrl.studies.deeprl_compare import table

    summary = read_json(RESULTS / "deeprl-release.json")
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


def _figures(text: str) -> list[str]:
    """The numbers written in `text`: decimals and integers, thousands commas dropped."""
    return [m.replace(",", "") for m in re.findall(r"(?<![\w.])\d[\d,]*(?:\.\d+)?", text)]


def _quoted_numbers_are_printed(prose: str, printed: str) -> list[str]:
    """The decimals and the integers of 100 or more in `prose` that no number of `printed`
    gives at the prose's precision (small integers are counts and marks, not quotations)."""
    values = [float(x) for x in _figures(printed)]
    missing = []
    for x in _figures(prose):
        digits = len(x.split(".")[1]) if "." in x else 0
        if digits == 0 and float(x) < 100:
            continue
        if not any(round(v, digits) == float(x) for v in values):
            missing.append(x)
    return missing


def test_the_cusum_calibration_bullets_quote_only_what_the_summary_prints():
    from ssrl.storage import read_json
    from ssrl.studies.calibrate_cusum import format_summary

    text = docs_text()
    start = text.index("- **σ = 0.05 is not the problem; the shape is.**")
    prose = text[start : text.index("What a fitted model does", start)]
    printed = format_summary(read_json(RESULTS / "cusum-calibration.json"))
    assert _quoted_numbers_are_printed(prose, printed) == []


def test_a_number_the_summary_does_not_print_is_found():
    assert _quoted_numbers_are_printed("runs 181 and 0.058, e⁸ 2×", "181 0.0580") == []
    assert _quoted_numbers_are_printed("a run of 1994 steps, 0.57", "1993 0.5") == ["1994", "0.57"]


# Every quoted number of the science pages' prose is one a held command prints. Loose on
# purpose (a number may match any cell of any held output), it catches a number typed into
# the prose that no committed file gives; the tests above hold each table cell by cell.
SCIENCE_PAGES = ("reproduce", "experiment1", "switching", "experiment2", "deeprl", "benchmark")
# Numbers of the set-up, not of a result: schedule and trial counts, a commit, a year (Adams &
# MacKay 2007), the prior's per-goal switch probability, an offset of the arena, RecurrentPPO's
# rollout, batch and checkpoint sizes; the trials per phase of the small SSRLs of the paired,
# frozen reading; the benchmark's trials per switching block.
SET_UP = {
    "1000",
    "3000",
    "5494890",
    "2007",
    "0.005",
    "4.95",
    "500",
    "1024",
    "256",
    "50000",
    "4000",
    "600",
    "150",
    "6000",  # trials of the k = 1 block on which the Exp1 learners learn RecurrentPPO's schedule
}


def _held_outputs() -> str:
    from ssrl.experiments.report import headline_report, report
    from ssrl.experiments.reproduce import load_sweeps, reproduce_table
    from ssrl.storage import read_json
    from ssrl.studies import detect_sweep as ds
    from ssrl.studies.calibrate_cusum import format_summary
    from ssrl.studies.deeprl import table
    from ssrl.studies.deeprl_compare import table as compare_table
    from ssrl.studies.identifiability import format_tolerance, paired_table, summary_table
    from ssrl.studies.noise_floor import summary_table as nf_summary

    ident = sorted(
        (read_json(f) for f in IDENT_COMPARE.glob("seed-*.json")), key=lambda r: r["seed"]
    )
    crossed = sorted((RESULTS / "detect-crossed").glob("*/detect_sweep.json"))
    paired = [read_json(f) for f in sorted(IDENT_PAIRED.glob("seed-*.json"))]
    from ssrl.studies.exp2_eval import format_eval

    evals = [sorted((RESULTS / name).glob("seed*.json")) for name in EXP2_EVALS]
    return "\n".join(
        [
            *(format_eval([read_json(f) for f in e], [f.name for f in e]) for e in evals),
            paired_table(paired),
            *(report([p.parent]) for p in SWEEPS),
            headline_report(BENCHMARK, merge=len(BENCHMARK) > 1),
            headline_report(EXP2_RELEASE, merge=True),
            headline_report(EXP2_SHOWN, merge=True),
            *(
                nf_summary([read_json(f) for f in sorted((RESULTS / n).glob("seed-*.json"))])
                for n in NOISE_FLOORS
            ),
            summary_table(ident),
            table(read_json(RESULTS / "deeprl.json")),
            compare_table(read_json(RESULTS / "deeprl-release.json")),
            format_summary(read_json(RESULTS / "cusum-calibration.json")),
            format_tolerance(read_json(RESULTS / "identifiability-tolerance.json")),
            ds.best_table(read_json(RESULTS / "detect-sweep-exp1-switch-seed0/detect_sweep.json")),
            ds.crossed_table([read_json(f) for f in crossed]),
            reproduce_table(load_sweeps([RESULTS / s for s in REPRODUCE_SWEEPS])),
        ]
    )


def test_the_science_pages_prose_quotes_only_numbers_a_held_command_prints():
    printed = _held_outputs()
    for page in SCIENCE_PAGES:
        text = (README.parent / "docs" / f"{page}.md").read_text()
        text = re.sub(r"```.*?```", "", text, flags=re.S)  # commands and printed blocks
        prose = "\n".join(line for line in text.splitlines() if not line.startswith("|"))
        missing = set(_quoted_numbers_are_printed(prose, printed)) - SET_UP
        assert not missing, f"docs/{page}.md quotes numbers no held command prints: {missing}"


COMPLIANCE = sorted(RESULTS.glob("compliance*/summary.json"))


@pytest.mark.parametrize("path", COMPLIANCE, ids=[p.parent.name for p in COMPLIANCE])
def test_the_compliance_tables_are_what_ssrl_compliance_summary_prints(path):
    """docs/compliance.md: `ssrl compliance --summary docs/results/<grid>/summary.json` for
    each committed grid (the conditions; sensor noise)."""
    from ssrl.storage import read_json
    from ssrl.studies.compliance_report import summary_table

    printed = summary_table(read_json(path))
    assert printed in docs_text(), printed
    assert f"ssrl compliance --summary {path.relative_to(README.parent)}" in docs_text()


def test_the_readme_headline_is_what_ssrl_report_headline_prints():
    """README.md's results table: `ssrl report --headline --merge` of the benchmark's sweeps
    under show and release, also on docs/benchmark.md with Experiment 2's."""
    from ssrl.experiments.report import headline_report

    printed = headline_report(BENCHMARK, merge=len(BENCHMARK) > 1)
    assert printed in README.read_text(), printed
    assert printed in (README.parent / "docs" / "benchmark.md").read_text(), printed
    for group in (EXP2_RELEASE, EXP2_SHOWN):
        exp2 = headline_report(group, merge=len(group) > 1)
        assert exp2 in (README.parent / "docs" / "benchmark.md").read_text(), exp2


# The paired, frozen reading beside the learning one: `ssrl identifiability --paired-summary`
# over the committed --compare JSON files, learning on first, then frozen, each in seed order.
IDENT_PAIRED = RESULTS / "ident-paired"


def test_the_paired_ideal_observer_table_is_what_ssrl_identifiability_paired_summary_prints():
    from ssrl.storage import read_json
    from ssrl.studies.identifiability import paired_table

    files = [
        f
        for reading in ("learning", "frozen")
        for f in sorted(IDENT_PAIRED.glob(f"seed-*-{reading}.json"))
    ]
    assert files, f"no --compare JSON committed under {IDENT_PAIRED}"
    for f in files:  # per-trial records of two k, not per-step data
        assert f.stat().st_size < 60_000, f"{f} is too large to commit"
    printed = paired_table([read_json(f) for f in files])
    assert printed in docs_text(), (
        "the docs' paired ideal-observer table differs from `ssrl identifiability "
        "--paired-summary "
        + " ".join(str(f.relative_to(README.parent)) for f in files)
        + "`:\n"
        + printed
    )


# The noise-aware floors: the benchmark's (docs/benchmark.md) and the paper task's
# (docs/switching.md), each `ssrl noise-floor --summary` over its eight seeds.
NOISE_FLOORS = {
    "noise-floor-release": "benchmark.md",
    "noise-floor-exp1-switch": "switching.md",
}


@pytest.mark.parametrize("name", sorted(NOISE_FLOORS))
def test_the_noise_floor_table_is_what_ssrl_noise_floor_summary_prints(name):
    from ssrl.storage import read_json
    from ssrl.studies.noise_floor import summary_table

    files = sorted((RESULTS / name).glob("seed-*.json"))
    assert len(files) == 8
    printed = summary_table([read_json(f) for f in files])
    assert printed in (README.parent / "docs" / NOISE_FLOORS[name]).read_text(), printed


def test_the_decay_probe_table_is_what_ssrl_report_prints():
    """docs/benchmark.md: `ssrl report` over the three runs of SSRL with a short window."""
    from ssrl.experiments.report import report

    runs = [RESULTS / "ssrl-decay-release" / f"seed{s}" for s in range(3)]
    printed = report(runs)
    assert printed in (README.parent / "docs" / "benchmark.md").read_text(), printed


# -- the speed table: `ssrl bench --summary` over the committed bench JSON ------------------------

BENCH = RESULTS / "bench" / "bench.json"


def test_the_benchmarks_table_is_what_ssrl_bench_summary_prints():
    from ssrl.storage import read_json
    from ssrl.tools.bench import format_summary

    text = (README.parent / "BENCHMARKS.md").read_text()
    marker = "ssrl bench --summary docs/results/bench/bench.json"
    assert _block_after(marker, text) == format_summary(read_json(BENCH))


def test_the_readme_states_the_paper_scale_run_the_bench_estimates():
    from ssrl.storage import read_json

    rows = {r["key"]: r for r in read_json(BENCH)["rows"]}
    paper = rows["exp1_paper"]
    minutes = f"{paper['measured'] / 60:.0f} min"
    ratio = f"{paper['ratio']:.2f}x"
    line = next(ln for ln in README.read_text().splitlines() if ln.startswith("| `ssrl exp1` |"))
    assert f"about {minutes} per Follower per 4000 trials, {ratio} its physics" in line


# Experiment 2 under one frozen Leader (`ssrl exp2-eval`), one JSON per seed: the benchmark's
# told Followers under show and release (benchmark.md), and every Follower of the paper task's
# sweep (experiment2.md).
EXP2_EVALS = ("exp2-eval-release-shown", "exp2-eval-paper")


@pytest.mark.parametrize("name", EXP2_EVALS)
def test_the_frozen_leader_evaluation_is_what_exp2_eval_summary_prints(name):
    from ssrl.storage import read_json
    from ssrl.studies.exp2_eval import format_eval

    files = sorted((RESULTS / name).glob("seed*.json"))
    assert len(files) == 8
    labels = [f"docs/results/{name}/{f.name}" for f in files]
    printed = format_eval([read_json(f) for f in files], labels)
    marker = f"ssrl exp2-eval --summary docs/results/{name}/seed*.json"
    assert _block_after(marker) == printed


# BENCHMARKS.md's repeats table: the ratios of each repeated bench run (docs/results/bench/
# repeats/run-N.json, then the committed bench.json), row by row.
REPEAT_ROWS = {
    "Experiment 1 run per control step": 0,
    "paper-scale": 1,
    "SSRL decision": 2,
    "env.step()": 3,
}


def test_the_bench_repeats_table_is_what_the_repeat_files_hold():
    from ssrl.storage import read_json

    files = sorted(
        (BENCH.parent / "repeats").glob("run-*.json"), key=lambda f: int(f.stem.split("-")[1])
    )
    assert files, "no repeated bench runs committed"
    text = (README.parent / "BENCHMARKS.md").read_text()
    for i, path in enumerate([*files, BENCH], start=1):
        bench = read_json(path)
        cells = [""] * len(REPEAT_ROWS)
        for row in bench["rows"]:
            for prefix, col in REPEAT_ROWS.items():
                if row["name"].startswith(prefix):
                    cells[col] = f"{row['ratio']:.3f}"
        label = f"{i} (committed)" if path == BENCH else str(i)
        code = bench["provenance"]["commit"][:7]
        line = f"| {label} | {code} | " + " | ".join(cells) + " |"
        assert line in text, line
