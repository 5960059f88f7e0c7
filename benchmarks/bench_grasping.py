"""The grasping experiment (paper Table II) with real networks: clutter cleared into the bin, judged by the world.

    .venv/bin/python benchmarks/bench_grasping.py                       # the quick profile's synthetic-only networks, 6 x 5 trials
    .venv/bin/python benchmarks/bench_grasping.py --models quick-synthetic quick-r1 --out out/run   # two sets, Table II in out/run/results

``--models`` names registered model sets (:mod:`selfpose.train.registry`); each
runs the same scenes and seeds and becomes one row. A set learned from
synthetic data only is labelled "synthetic only", any other "fine-tuned".
``--truth`` adds a row with true poses (the world's oracle as the estimator):
what the grasping and the drop achieve when estimation is perfect. Prints the
table and the failures by reason; ``--json`` prints everything as
JSON instead; ``--out RUN_DIR`` writes the report section
``RUN_DIR/results/grasping.json``. The protocol is in
:mod:`selfpose.evaluate.grasping`.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time

from selfpose.evaluate.grasping import GraspingSettings, TruthEstimator, grasping_section, grasping_trials
from selfpose.evaluate.results import Section, write_section
from selfpose.objects.catalog import Catalog
from selfpose.train.perception import load_set, register_synthetic, resolve_set, synthetic_set_name
from selfpose.train.profiles import get_profile


def set_label(model_set) -> str:
    kind = "synthetic only" if model_set.data.get("kind", "synthetic") == "synthetic" else "fine-tuned"
    return f"{kind} ({model_set.name})"


def print_section(section: Section) -> None:
    for table in section.tables:
        print(f"\n{table.title}")
        widths = [max(len(str(c)), *(len(_cell(r[i])) for r in table.rows)) for i, c in enumerate(table.columns)]
        print("  ".join(str(c).ljust(w) for c, w in zip(table.columns, widths)))
        for row in table.rows:
            print("  ".join(_cell(x).ljust(w) for x, w in zip(row, widths)))
        if table.note:
            print(f"({table.note})")


def _cell(x) -> str:
    return "-" if x is None else f"{x:.2f}" if isinstance(x, float) else str(x)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--models", nargs="+", default=None, help="registered model sets, one row each (default: the profile's synthetic-only set)")
    ap.add_argument("--scenes", type=int, default=6)
    ap.add_argument("--objects-per-scene", type=int, default=5)
    ap.add_argument("--trials", type=int, default=None, help="stop after this many trials per set")
    ap.add_argument("--budget", type=float, default=45.0, help="seconds of wall clock to initialize the target")
    ap.add_argument("--obstacle-budget", type=float, default=10.0, help="seconds of each neighbour's initialization per call")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="run folder: writes results/grasping.json")
    ap.add_argument("--truth", action="store_true", help="also a row with true poses (the world's oracle as the estimator): the trials' ceiling")
    ap.add_argument("--no-networks", action="store_true", help="no network rows (with --truth: the ceiling alone)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    profile = get_profile(args.profile)
    catalog = Catalog()
    settings = GraspingSettings(scenes=args.scenes, objects_per_scene=args.objects_per_scene, trials=args.trials, init_budget_s=args.budget,
                                obstacle_budget_s=args.obstacle_budget,
                                seed=args.seed, objects=tuple(profile.objects))
    results = []

    def report(trial):
        if not args.json:
            print(f"  scene {trial.scene} {trial.object:<16} {trial.reason:<14} init {trial.init_s:5.1f} s  grasp {trial.grasp_s:5.1f} s", flush=True)

    if args.truth:
        results.append(grasping_trials(None, catalog, settings, label="true poses", estimator=TruthEstimator, progress=report))
    for name in [] if args.no_networks else args.models or [synthetic_set_name(profile)]:
        # the synthetic-only set is recorded once trained; record it here if training ran before the registry
        model_set = register_synthetic(profile, catalog) if name == synthetic_set_name(profile) else resolve_set(profile, name, catalog)
        perception = load_set(model_set, catalog)
        if not args.json:
            print(f"{set_label(model_set)}: {settings.scenes} scenes of {settings.objects_per_scene}", flush=True)
        results.append(grasping_trials(perception, catalog, settings, label=set_label(model_set), progress=report))

    machine = f"{platform.machine()}, {os.cpu_count()} cores, {platform.python_version()}"
    section = grasping_section(results, note=f"Measured {time.strftime('%Y-%m-%d')} on {machine}, CPU only.")
    if args.out or args.json:
        path = write_section(args.out or tempfile.mkdtemp(prefix="bench_grasping-"), section)
    if args.json:  # the section as written (JSON has no NaN: the writer turns them into null)
        print(json.dumps({"machine": machine, "section": json.loads(path.read_text())}, indent=1))
    else:
        print_section(section)
        print("\nwall: " + ", ".join(f"{r.label} {r.wall_s:.0f} s" for r in results))


if __name__ == "__main__":
    main()
