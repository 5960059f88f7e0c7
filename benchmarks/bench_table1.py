"""Table I at every share of the real data, on a finished run of the main job.

    .venv/bin/python benchmarks/bench_table1.py --run out --shares 0.2 0.4 0.6 0.8 1.0

The quick profile's main job runs Table I at synthetic and +100% only (its
45-minute budget); this fine-tunes the other shares from the run's
synthetic-only networks on the run's collected scenes (nested shares, as
``selfpose run --profile paper`` does), scores every set on the run's held-out
scenes, prints the table and rewrites the run's ``results/table1.json`` (then
``selfpose report RUN`` shows it). Use the cache the run used (``SELFPOSE_CACHE``).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

from selfpose.evaluate.experiments import table1
from selfpose.evaluate.heldout import HeldoutSettings
from selfpose.evaluate.job import SimulatedRun
from selfpose.pipeline.job import RUN_FILE, MainJob, RunSettings


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="a run folder of `selfpose run` (its run.json)")
    ap.add_argument("--shares", type=float, nargs="+", default=[0.2, 0.4, 0.6, 0.8, 1.0])
    args = ap.parse_args()

    raw = json.loads((args.run / RUN_FILE).read_text())
    s = raw["settings"]
    settings = RunSettings(**{**s, "shares": tuple(s["shares"]), "particle_counts": tuple(s["particle_counts"]), "heldout": HeldoutSettings(**s["heldout"])})
    job = MainJob(args.run, SimulatedRun.harness(), raw["profile"], settings=settings, say=print)
    job.settings = replace(settings, shares=tuple(sorted(set(args.shares))))  # this script's shares; run.json keeps the run's
    t0 = time.perf_counter()
    job._splits()
    section = table1(args.run, job.harness.labelled_sets(), job.heldout_root, say=print)
    print(f"\n{section.tables[0].title} ({time.perf_counter() - t0:.0f} s)")
    table = section.tables[0]
    print(" | ".join(table.columns))
    for row in table.rows:
        print(" | ".join(c if isinstance(c, str) else "–" if c is None else f"{c:.3f}" for c in row))


if __name__ == "__main__":
    main()
