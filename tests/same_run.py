"""One check that two run folders hold the same results: what the tests of resuming,
interrupting and killing runs compare a run with against an uninterrupted reference."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ssrl.engine import records


def assert_same_run(run: Path, ref: Path, step_records: bool = True) -> None:
    """trials.csv byte for byte; summary.json equal in everything but its provenance (which
    process, command line and code made the file, not what it says: a run resumed from the
    command line and one made in-process differ there and nowhere else); every Follower's
    step records array for array; and no temporary file left behind.
    """
    assert not list(run.rglob(".*.tmp")), "temporary files left behind"
    assert (run / "trials.csv").read_bytes() == (ref / "trials.csv").read_bytes(), "trials.csv"
    a, b = (json.loads((d / "summary.json").read_text()) for d in (run, ref))
    a.pop("provenance", None), b.pop("provenance", None)
    assert a == b, "summary.json"
    if not step_records:
        return
    for p in ref.glob("trials_*.csv"):
        label = p.stem[len("trials_") :]
        sa, sb = records.read_steps(run, label), records.read_steps(ref, label)
        assert sa.keys() == sb.keys()
        for k in sa:
            np.testing.assert_array_equal(sa[k], sb[k], err_msg=f"{label}: {k}")
