"""Collection over many simulated cells at once, on Ray: one actor per cell, one BOP dataset.

``selfpose collect --workers N [--address ADDR]`` runs here; without ``--workers``
the collection runs in one process (:meth:`Collector.run`) and no Ray process starts.

- **Cells.** Each worker is a Ray actor that opens its own cell once (world,
  renderer, networks, the collector) from a picklable factory
  (``open_cell(worker) -> context manager of a WorkerCell``), so nothing heavy
  travels between processes; only scene indices go out and scene records come back.
- **Scenes by index.** The curriculum's setups are *chains*: a fresh setup and
  the scenes its interactions make, each what the previous one left on the
  table, so a chain runs in one cell, scene after scene. Chains go, in index
  order, to whichever cell is free. A chain's objects are planned when it is
  dispatched, from the labels of the scenes merged by then (in one process: of
  every scene before it), so ``fewest_labels`` still puts out what is labelled least.
- **One dataset.** A worker writes scene ``i`` into its own staging dataset
  ``<out>/.cells/<i>/``; the driver moves each finished scene into ``<out>``
  (:meth:`BopWriter.adopt_scene`: the next scene id, object ids mapped by name,
  one ``models/``), the per-frame ablation's scene beside it under id ``i`` as
  one process writes it, the scene's side files through ``on_merged`` (the main
  job's truth logs), then appends its record to the one run log. The records
  come back in the order scenes finish; :func:`read_run_log` users sort by index.
- **Nothing lost, nothing twice.** A worker killed mid-scene is restarted by
  Ray, which runs the scene again: the new cell is a new world, so the scene
  starts from a fresh setup, in a staging folder wiped first. A scene reaches
  the dataset only whole, by one rename, after its worker returned it; a
  driver killed at any point resumes from the run log and the finished scene
  folders like one process does, and redoes what it had not merged.
"""

from __future__ import annotations

import os
import resource
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from contextlib import AbstractContextManager, nullcontext
from dataclasses import asdict, dataclass
from pathlib import Path

from selfpose.collect.errors import CollectError
from selfpose.collect.loop import SCENE_RECORD, Collector, CollectSettings, CollectSummary, SceneRecord, _append_log, _record_bytes, _recover_records
from selfpose.data.bop import DEFAULT_SPLIT, scene_name
from selfpose.data.bop_writer import BopWriter

STAGING = ".cells"  # under the dataset root: one staging dataset per scene in progress


@dataclass
class WorkerCell:
    """What a worker's factory opens: the cell's collector, and where a scene's side files go (``begin_scene(folder)``, optional)."""

    collector: Collector
    begin_scene: Callable[[Path], None] | None = None


CellFactory = Callable[[int], AbstractContextManager[WorkerCell]]  # picklable: worker index → its opened cell


def chains(settings: CollectSettings, finished: set[int]) -> list[list[int]]:
    """The scene indices still to collect, grouped into chains that must run in one cell (a fresh setup and what its interactions make).

    A scene after one that is finished (a resumed run) starts a chain of its own from a fresh setup.
    """
    out: list[list[int]] = []
    for index in range(settings.scenes):
        if index in finished:
            continue
        _, fresh = settings.curriculum.plan(["_"] * 2, index, settings.seed)  # whether a setup starts here does not depend on the objects
        if fresh or not out or out[-1][-1] != index - 1:
            out.append([index])
        else:
            out[-1].append(index)
    return out


class _Cell:
    """A Ray actor's body: one cell, opened once, collecting the scenes it is handed into their staging folders."""

    def __init__(self, open_cell: CellFactory, worker: int, threads: int):
        import torch

        t0 = time.perf_counter()
        torch.set_num_threads(max(1, threads))
        self.worker = worker
        self._context = open_cell(worker)
        self.cell = self._context.__enter__()
        if self.cell.collector.renderer is None:  # one renderer for the cell's masks and fusion, kept across its scenes
            from selfpose.render.renderer import Renderer

            self.cell.collector.renderer = Renderer()
        self.scenes = 0  # scenes this process collected: the first starts from a fresh setup (a restarted worker is a new world)
        self.startup_s = round(time.perf_counter() - t0, 1)  # opening the cell: world, renderer, networks

    def scene(self, index: int, names: list[str], fresh: bool, staging: str, objects: list[str], per_frame: bool) -> dict:
        cpu0 = _cpu_seconds()
        staging = Path(staging)
        shutil.rmtree(staging, ignore_errors=True)  # what a killed try of this scene left
        staging.mkdir(parents=True)
        collector = self.cell.collector
        models = {n: collector.models[n] for n in objects}
        with BopWriter(staging / "dataset", models, renderer=collector.renderer) as writer, \
                (BopWriter(staging / "ablation", models, renderer=collector.renderer) if per_frame else nullcontext()) as ablation:
            if self.cell.begin_scene is not None:
                self.cell.begin_scene(staging)
            record = collector.collect_scene(index, names, fresh or self.scenes == 0, writer, ablation)
        self.scenes += 1
        return {"record": asdict(record), "worker": self.worker, "pid": os.getpid(), "startup_s": self.startup_s, "cpu_s": round(_cpu_seconds() - cpu0, 1),
                "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}


def _cpu_seconds() -> float:
    """CPU time (user + system, every thread) of this process so far."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def collect_parallel(open_cell: CellFactory, settings: CollectSettings, out: str | os.PathLike, objects: Sequence[str], models: Mapping, *,
                     workers: int, address: str | None = None, cpus_per_worker: float | None = None, per_frame_out: str | os.PathLike | None = None,
                     on_merged: Callable[[Path, SceneRecord], None] | None = None, progress: bool = True) -> CollectSummary:
    """Collect ``settings.scenes`` scenes of ``objects`` over ``workers`` cells on Ray into the one BOP dataset ``out`` (resuming it).

    ``models``: name → object model of every object (the dataset's ``models/``).
    ``address``: a running Ray cluster's (default: a local one on this machine's cores,
    ``cpus_per_worker`` each, default the cores shared out; on a cluster 2).
    ``per_frame_out``: the per-frame ablation dataset, as :meth:`Collector.run` writes it.
    ``on_merged(staging, record)``: called for each scene before it is moved in (side
    files its cell wrote under ``staging``). Returns the run's summary with each
    record's ``cell`` (worker, pid, the cell's startup seconds, the scene's CPU seconds, peak memory).
    """
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # offline: Ray sends no usage report
    import ray
    from tqdm import tqdm

    if workers < 1:
        raise CollectError(f"--workers must be at least 1, got {workers}")
    objects = list(objects)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    staging_root = out / STAGING
    shutil.rmtree(staging_root, ignore_errors=True)  # scenes a killed driver had not merged are collected again
    writer = BopWriter(out, {n: models[n] for n in objects}, renderer=None)
    ablation = BopWriter(per_frame_out, {n: models[n] for n in objects}, renderer=None) if per_frame_out is not None else None
    done = _recover_records(out, writer)
    summary = CollectSummary()
    for r in done:
        summary.add(r)
    todo = chains(settings, {r.index for r in done})
    bar = tqdm(total=settings.scenes, initial=settings.scenes - sum(map(len, todo)), desc=f"collect on {workers} cells", unit="scene", disable=not progress)
    if not todo:
        bar.close()
        return summary

    started = not ray.is_initialized()
    if started:
        cores = os.cpu_count() or 1
        if address:
            ray.init(address=address, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(num_cpus=cores, include_dashboard=False, log_to_driver=False, configure_logging=False)
        cpus = cpus_per_worker or (2.0 if address else cores / workers)
    else:
        cpus = cpus_per_worker or 1.0
    actor = ray.remote(max_restarts=-1, max_task_retries=-1)(_Cell)
    cells = [actor.options(num_cpus=cpus).remote(open_cell, k, int(cpus)) for k in range(min(workers, len(todo)))]
    idle = list(range(len(cells)))
    inflight: dict = {}  # object ref → (cell, chain, position in the chain)

    def submit(cell: int, chain: list[int], pos: int) -> None:
        index = chain[pos]
        names, fresh = settings.curriculum.plan(objects, index, settings.seed, summary.instances)
        ref = cells[cell].scene.remote(index, names, fresh or pos == 0, str(staging_root / scene_name(index)), objects, per_frame_out is not None)
        inflight[ref] = (cell, chain, pos)

    t0 = time.perf_counter()
    try:
        while todo or inflight:
            while idle and todo:
                submit(idle.pop(0), todo.pop(0), 0)
            ready, _ = ray.wait(list(inflight), num_returns=1)
            cell, chain, pos = inflight.pop(ready[0])
            result = ray.get(ready[0])
            record = _merge(result, staging_root / scene_name(chain[pos]), out, writer, ablation, on_merged)
            summary.add(record)
            if pos + 1 < len(chain):
                submit(cell, chain, pos + 1)
            else:
                idle.append(cell)
                while idle and todo:
                    submit(idle.pop(0), todo.pop(0), 0)
            bar.update()
            bar.set_postfix(images=summary.images, instances=summary.instance_count, busy=f"{len(inflight)}/{len(cells)}",
                            per_hour=round(summary.images * 3600 / max(time.perf_counter() - t0, 1e-9)))
    finally:
        bar.close()
        for c in cells:
            ray.kill(c)
        if started:
            ray.shutdown()
    shutil.rmtree(staging_root, ignore_errors=True)
    return summary


def _merge(result: dict, staging: Path, out: Path, writer: BopWriter, ablation: BopWriter | None,
           on_merged: Callable[[Path, SceneRecord], None] | None) -> SceneRecord:
    """Move one scene a worker returned from its staging folder into the dataset, then log it (see the module docstring for the order)."""
    record = SceneRecord(**result["record"])
    record.cell = {k: result[k] for k in ("worker", "pid", "startup_s", "cpu_s", "peak_rss_mb")}
    if ablation is not None and (staging / "ablation" / DEFAULT_SPLIT / scene_name(record.index)).is_dir():
        shutil.rmtree(ablation.split_dir / scene_name(record.index), ignore_errors=True)  # written by a driver killed before the main scene moved
        ablation.adopt_scene(staging / "ablation", record.index, record.index)
    if on_merged is not None:
        on_merged(staging, record)
    if record.scene_id is not None:
        source = record.scene_id
        record.scene_id = writer.next_scene_id()
        writer.adopt_scene(staging / "dataset", source, record.scene_id, extra={SCENE_RECORD: _record_bytes(record)})
    _append_log(out, record)
    shutil.rmtree(staging, ignore_errors=True)
    return record
