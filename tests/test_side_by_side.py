"""Networks trained side by side in worker processes: the same checkpoints as one after another, codebooks built, errors raised here."""

from __future__ import annotations

import os
from functools import partial

import pytest
import torch

from selfpose.data.synthetic import SyntheticConfig
from selfpose.objects.catalog import Catalog
from selfpose.perception.autoencoder import AutoencoderConfig
from selfpose.perception.checkpoint import load_checkpoint
from selfpose.perception.codebook import codebook_path
from selfpose.perception.models import load_autoencoder
from selfpose.perception.rotation_grid import RotationGrid
from selfpose.train.perception import autoencoder_checkpoint, perception_jobs, profile_models, segmentation_checkpoint
from selfpose.train.profiles import AutoencoderTraining, CodebookSettings, Profile, SegmentationTraining
from selfpose.train.side_by_side import TrainJob, side_by_side_workers, train_side_by_side

pytestmark = pytest.mark.trains_networks

TINY_SCENES = SyntheticConfig(width=64, height=48, objects_per_scene=(1, 2), distractors_per_scene=(0, 1), camera_distance=(0.35, 0.5), pool_size=4)
PROFILE = Profile(
    name="tiny", objects=("foam_brick", "cracker_box"),
    segmentation=SegmentationTraining(steps=12, batch_size=2, width=8, stages=2, checkpoint_every=100, precision="fp32", prefetch=False, synthetic=TINY_SCENES),
    autoencoder=AutoencoderTraining(steps=12, batch_size=4, net=AutoencoderConfig(roi_size=32, code_dim=16, width=8), checkpoint_every=100, precision="fp32"),
    codebook=CodebookSettings(step_deg=45.0),
)


def _states(profile, models, cache):
    paths = [segmentation_checkpoint(profile, models, cache), *(autoencoder_checkpoint(profile, m, cache) for m in models)]
    return [load_checkpoint(p, kind) for p, kind in zip(paths, ["segmentation", *["autoencoder"] * len(models)])]


def test_networks_trained_side_by_side_equal_those_trained_one_after_another(tmp_path, cache):
    models = profile_models(PROFILE, Catalog(cache))
    jobs = perception_jobs(PROFILE, models, tmp_path / "apart")
    assert [j.title for j in jobs] == ["segmentation (2 objects)", "auto-encoder foam_brick", "auto-encoder cracker_box"]
    train_side_by_side(jobs, workers=2, progress=False)
    assert perception_jobs(PROFILE, models, tmp_path / "apart") == []  # every network trained to its steps: nothing left to start
    for m in models:  # each worker built its auto-encoder's codebook into the cache
        net, _ = load_autoencoder(autoencoder_checkpoint(PROFILE, m, tmp_path / "apart"))
        assert codebook_path(tmp_path / "apart", m, net, RotationGrid(PROFILE.codebook.step_deg)).is_file()

    threads = torch.get_num_threads()
    torch.set_num_threads(max(1, (os.cpu_count() or 1) // 2))  # each of the two workers' share of the cores
    try:
        train_side_by_side(perception_jobs(PROFILE, models, tmp_path / "together"), workers=1, progress=False)
    finally:
        torch.set_num_threads(threads)
    for a, b in zip(_states(PROFILE, models, tmp_path / "apart"), _states(PROFILE, models, tmp_path / "together")):
        assert a.step == b.step == 12
        for k in a.model:
            torch.testing.assert_close(a.model[k], b.model[k], rtol=0, atol=0)


def test_a_worker_ends_when_the_process_that_started_it_is_killed(tmp_path):
    """The training pool's worker, busy in a long job, ends within seconds of its parent's SIGKILL (no orphan left training)."""
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "parent.py"
    script.write_text(
        "import multiprocessing, os, queue, signal, sys, time\n"
        "from concurrent.futures import ProcessPoolExecutor\n"
        "from selfpose.train.side_by_side import _start_worker\n"
        "if __name__ == '__main__':\n"
        "    ctx = multiprocessing.get_context('spawn')\n"
        "    pool = ProcessPoolExecutor(max_workers=1, mp_context=ctx, initializer=_start_worker, initargs=(1, ctx.Queue(), os.getpid()))\n"
        "    print(pool.submit(os.getpid).result(), flush=True)\n"
        "    pool.submit(time.sleep, 120)  # the worker is busy, as in a long training job\n"
        "    time.sleep(1)\n"
        "    os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    log = tmp_path / "parent.log"
    with log.open("w") as out:  # a file, not a pipe: the worker shares it, and a pipe would stay open while the worker lives
        parent = subprocess.run([sys.executable, str(script)], stdout=out, stderr=subprocess.STDOUT, timeout=120)
    assert parent.returncode == -signal.SIGKILL, log.read_text()
    worker = int(log.read_text().split()[0])

    def alive(pid: int) -> bool:
        try:
            with open(f"/proc/{pid}/stat") as f:
                return f.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has ended
        except FileNotFoundError:
            return False

    deadline = time.monotonic() + 10
    while alive(worker) and time.monotonic() < deadline:
        time.sleep(0.2)
    ended = not alive(worker)
    if not ended:
        os.kill(worker, signal.SIGKILL)
    assert ended, "the worker outlived its parent by 10 s"


def test_a_worker_whose_parent_died_while_it_started_ends_at_once():
    """A worker told a parent that is no longer its parent (it died while the worker started) does not wait on, adopted, for good."""
    import subprocess
    import sys
    import time

    code = "import os, time\nfrom selfpose.train.side_by_side import exit_with_parent\nexit_with_parent(os.getppid() + 1)\ntime.sleep(60)\n"
    t0 = time.monotonic()
    done = subprocess.run([sys.executable, "-c", code], timeout=50)
    assert done.returncode == 1 and time.monotonic() - t0 < 30
    alive = subprocess.run([sys.executable, "-c", code.replace("os.getppid() + 1", "os.getppid()").replace("time.sleep(60)", "time.sleep(0.5)")],
                           timeout=50)
    assert alive.returncode == 0  # its own parent alive: it goes on


def _fails(*, renderer, progress, on_step):
    on_step(1)
    raise ValueError("this job cannot train")


def _returns(value, *, renderer, progress, on_step):
    on_step(2)
    return value


def test_results_come_back_in_job_order_and_a_failing_job_raises_here():
    jobs = [TrainJob("a", 2, partial(_returns, "first")), TrainJob("b", 2, partial(_returns, "second"))]
    assert train_side_by_side(jobs, workers=2, progress=False) == ["first", "second"]
    with pytest.raises(ValueError, match="cannot train"):
        train_side_by_side([TrainJob("a", 2, partial(_returns, 1)), TrainJob("bad", 1, _fails)], workers=2, progress=False)
    assert train_side_by_side([], workers=2) == []
    assert side_by_side_workers(5, cores=2) == 2 and side_by_side_workers(1, cores=16) == 1
