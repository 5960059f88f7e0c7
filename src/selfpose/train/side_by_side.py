"""Training several networks side by side: worker processes that share the cores, one progress bar over every step.

A profile's networks train independently of one another (the segmentation
network, one auto-encoder per object), so :func:`train_side_by_side` hands them
to a pool of worker processes (Python's :class:`~concurrent.futures.ProcessPoolExecutor`,
spawned), each with its share of torch's threads: on 2 cores, two workers of
one thread. A small network's step barely uses a second thread (an
auto-encoder's step: 10.2 steps/s with two threads, 9.4 with one, Intel Xeon), so
two networks at once do nearly twice the work; the segmentation network's batch
worker (:mod:`selfpose.train.prefetch`) renders beside its training process.
Ray is not used: it is for many cells and machines (:mod:`selfpose.collect.parallel`);
here a few jobs of one process share one machine's cores.

Jobs are picklable callables (module-level functions with their arguments bound),
called as ``work(renderer=..., progress=..., on_step=...)``; their results come back
in job order. Each worker keeps one :class:`~selfpose.render.renderer.Renderer`.
Every job resumes from its own checkpoint as it does alone, so an interrupted
run goes on where each job stopped. Results are those of training the same jobs
one after another with the same threads per process.
"""

from __future__ import annotations

import multiprocessing
import os
import queue
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class TrainJob:
    """One network's training: ``title`` and ``steps`` for the progress bar; ``work(renderer=, progress=, on_step=)`` does it.

    ``on_step(step)`` is told the steps done (every few steps) where the job runs in a worker, whose own bar is off.
    """

    title: str
    steps: int
    work: Callable[..., Any]


def side_by_side_workers(jobs: int, cores: int | None = None) -> int:
    """Worker processes for ``jobs`` jobs: one per core, at most one per job (1: train in this process)."""
    return max(1, min(int(jobs), cores or os.cpu_count() or 1))


def train_side_by_side(jobs: Sequence[TrainJob], *, workers: int | None = None, progress: bool = True, renderer=None,
                       title: str = "train networks") -> list[Any]:
    """Run ``jobs`` over ``workers`` processes (None: :func:`side_by_side_workers`); their results in job order.

    With one worker (or one job) every job runs here, one after another, each with its own progress
    bar, on ``renderer`` (None: one of its own). When a job fails, the jobs not started yet are
    cancelled, those running finish (their checkpoints saved), and its error is raised here.
    """
    from selfpose.render.renderer import Renderer

    jobs = list(jobs)
    if not jobs:
        return []
    workers = side_by_side_workers(len(jobs)) if workers is None else max(1, min(int(workers), len(jobs)))
    if workers == 1:
        own = renderer is None
        renderer = renderer or Renderer()
        try:
            return [job.work(renderer=renderer, progress=progress, on_step=None) for job in jobs]
        finally:
            if own:
                renderer.release()
    from tqdm import tqdm

    context = multiprocessing.get_context("spawn")
    steps = context.Queue()
    threads = max(1, (os.cpu_count() or 1) // workers)
    done = [0] * len(jobs)
    bar = tqdm(total=sum(j.steps for j in jobs), desc=f"{title} ({len(jobs)} jobs, {workers} processes)", unit="step", disable=not progress)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_start_worker, initargs=(threads, steps, os.getpid()))
    try:
        futures = [pool.submit(_run_job, i, job) for i, job in enumerate(jobs)]
        pending, shown = set(futures), ""
        while pending:
            finished, pending = wait(pending, timeout=0.5, return_when=FIRST_EXCEPTION)
            _drain(steps, done, bar)
            for f in finished:
                f.result()  # raises a job's error here
            running = ", ".join(job.title for job, n, future in zip(jobs, done, futures) if n and not future.done())
            if running != shown:
                shown = running
                bar.set_postfix_str(running, refresh=False)  # shown with the next step's update
        _drain(steps, done, bar)
        return [f.result() for f in futures]
    except BaseException:
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    finally:
        pool.shutdown(wait=True)
        bar.close()


def _drain(steps, done: list[int], bar) -> None:
    while True:
        try:
            i, step = steps.get_nowait()
        except queue.Empty:
            return
        bar.update(max(step - done[i], 0))
        done[i] = max(done[i], step)


# -- in a worker process ----------------------------------------------------------------------------

_worker: dict[str, Any] = {}  # a worker process's own state (its renderer, the step queue), set by the pool's initializer


def _start_worker(threads: int, steps, parent: int) -> None:
    import torch

    exit_with_parent(parent)
    torch.set_num_threads(threads)
    _worker["steps"] = steps


def exit_with_parent(parent: int, poll_s: float = 1.0) -> None:
    """End this worker process once the process that started it is gone (killed, say), instead of training on unseen.

    A pool's worker notices its parent's death only between jobs, and a job may be a
    quarter of an hour of training. Checkpoints are written atomically, so ending
    mid-step leaves the last one whole; the run resumes from it. ``parent``: the pid of
    the process that started this one, as that process gave it (this one's own
    ``os.getppid()`` would be whatever adopted it, had the parent died while it started);
    where it is no longer this one's parent, this one ends at once.
    """
    import threading
    import time

    if os.getppid() != parent:
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _run_job(index: int, job: TrainJob) -> Any:
    from selfpose.render.renderer import Renderer

    if "renderer" not in _worker:
        _worker["renderer"] = Renderer()
    report = _worker["steps"]
    return job.work(renderer=_worker["renderer"], progress=False, on_step=lambda step: report.put((index, step)))
