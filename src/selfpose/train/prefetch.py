"""Training batches made ahead in a worker process, so that rendering overlaps the network's step.

On a CPU a training step is two halves that leave each other's cores idle:
rendering and augmenting the batch (llvmpipe and single-threaded NumPy) and
the network's forward and backward pass (PyTorch). :class:`Prefetcher` runs
the first half for the next steps in a worker process with its own renderer
while the current step trains.

A batch source is a function of the step index only, so a prefetched run
trains on exactly the batches an in-process run would (a test checks it).
The source is described by a picklable *factory*: called with a renderer, it
returns the function ``step index -> batch``.

The worker is ``python -m selfpose.train.prefetch`` talking over a pipe, not a
``multiprocessing`` child: spawned children re-import the caller's main
module, which fails in scripts without an ``if __name__ == "__main__"``
guard, and forked ones would inherit this process's GL and OpenMP state.
"""

from __future__ import annotations

import os
import pickle
import queue
import struct
import subprocess
import sys
import threading
import traceback
from collections.abc import Callable
from typing import Any, BinaryIO

import numpy as np
import torch

BatchSource = Callable[[int], Any]
SourceFactory = Callable[[Any], BatchSource]
"""Called with a :class:`~selfpose.render.renderer.Renderer`, returns ``step index -> batch``."""


class PrefetchError(RuntimeError):
    """The worker process failed; the message carries its traceback."""


class _TensorArray:
    """A tensor in transit: its data as an array, turned back into a tensor on arrival."""

    def __init__(self, array: np.ndarray):
        self.array = array


def to_numpy(batch: Any) -> Any:
    """``batch`` (dicts, tuples, lists of tensors and arrays) with each tensor wrapped as an array (cheap to send)."""
    if isinstance(batch, torch.Tensor):
        return _TensorArray(batch.numpy())
    if isinstance(batch, dict):
        return {k: to_numpy(v) for k, v in batch.items()}
    if isinstance(batch, (tuple, list)):
        return type(batch)(to_numpy(v) for v in batch)
    return batch


def to_torch(batch: Any) -> Any:
    """The inverse of :func:`to_numpy`: tensors come back as tensors, arrays stay arrays."""
    if isinstance(batch, _TensorArray):
        return torch.from_numpy(batch.array)
    if isinstance(batch, dict):
        return {k: to_torch(v) for k, v in batch.items()}
    if isinstance(batch, (tuple, list)):
        return type(batch)(to_torch(v) for v in batch)
    return batch


def _send(stream: BinaryIO, obj: Any) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(struct.pack("<Q", len(data)))
    stream.write(data)
    stream.flush()


def _receive(stream: BinaryIO) -> Any:
    header = stream.read(8)
    if len(header) < 8:
        raise EOFError
    (n,) = struct.unpack("<Q", header)
    data = stream.read(n)
    if len(data) < n:
        raise EOFError
    return pickle.loads(data)


class Prefetcher:
    """``prefetcher(i)`` is ``factory(renderer)(i)``, computed ahead in a worker process.

    Steps are expected in order from ``start``; asking for another index
    restarts the worker there. Tensors come back as tensors, arrays as arrays.
    The worker's error output goes to this process's stderr. Use as a context
    manager or call :meth:`close`.
    """

    def __init__(self, factory: SourceFactory, start: int = 0, ahead: int = 2):
        self.factory = factory
        self.ahead = max(int(ahead), 1)
        self._proc: subprocess.Popen | None = None
        self._start(int(start))

    def _start(self, start: int) -> None:
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "selfpose.train.prefetch"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=dict(os.environ)
        )
        self._next = start
        try:
            _send(self._proc.stdin, {"sys_path": list(sys.path)})  # plain data first, so the worker can import what the factory needs
            _send(self._proc.stdin, {"factory": self.factory, "start": start, "ahead": self.ahead})
        except BrokenPipeError:
            pass  # the worker died at start; the first batch request reports it

    def __call__(self, index: int) -> Any:
        index = int(index)
        if self._proc is None or index != self._next:
            self.close()
            self._start(index)
        try:
            kind, payload = _receive(self._proc.stdout)
        except EOFError:
            code = self._proc.wait()
            self.close()
            raise PrefetchError(f"the batch worker process exited (code {code}) before step {index}; its error output is above") from None
        if kind == "error":
            self.close()
            raise PrefetchError(f"the batch worker failed at step {index}:\n{payload}")
        self._next = index + 1
        return to_torch(payload)

    def close(self) -> None:
        if self._proc is None:
            return
        self._proc.kill()  # it holds nothing to save: a GL context and batches not yet asked for
        self._proc.wait()
        for stream in (self._proc.stdin, self._proc.stdout):
            try:
                stream.close()
            except OSError:
                pass
        self._proc = None

    def __enter__(self) -> Prefetcher:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass


def serve() -> None:
    """The worker: read the factory from stdin, write ``("batch", batch)`` frames to stdout.

    It exits when its stdin closes (the training process closed it or is gone).
    """
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # stray prints go to stderr, not into the batch stream
    inp = sys.stdin.buffer
    try:
        sys.path[:] = _receive(inp)["sys_path"]
        job = _receive(inp)
    except BaseException:
        _send(out, ("error", traceback.format_exc()))
        return
    threading.Thread(target=_exit_on_eof, args=(inp,), daemon=True).start()
    torch.set_num_threads(1)  # the batch code barely uses torch; leave the cores to the training process
    ready: queue.Queue = queue.Queue(maxsize=job["ahead"])
    writer = threading.Thread(target=_write, args=(ready, out), daemon=True)
    writer.start()
    try:
        from selfpose.render.renderer import Renderer

        with Renderer() as renderer:
            source = job["factory"](renderer)
            i = job["start"]
            while True:
                ready.put(("batch", to_numpy(source(i))))
                i += 1
    except BaseException:
        ready.put(("error", traceback.format_exc()))
        writer.join()


def _write(ready: queue.Queue, out: BinaryIO) -> None:
    try:
        while True:
            item = ready.get()
            _send(out, item)
            if item[0] == "error":
                return
    except OSError:
        os._exit(0)  # the training process is gone


def _exit_on_eof(inp: BinaryIO) -> None:
    inp.read()
    os._exit(0)


if __name__ == "__main__":
    from selfpose.train.prefetch import serve as _serve  # the module by its real name, so pickled classes resolve

    _serve()
