"""selfpose: a robot system that labels its own training data for 6D object pose estimation.

The folder layout follows the loop (see DESIGN.md): ``objects`` (the catalog of
models), ``render`` (the system's renderer), ``world`` (the simulated cell behind
the robot interfaces), then perception, estimation, interaction, collect, data,
train and evaluate.
"""

import os as _os

# PyTorch's OpenMP threads wait for work by spinning, then sleep. How long they
# spin matters on a laptop's few cores, shared with llvmpipe's and the batch
# worker's threads. Measured on 2 cores (2026-12-14, the quick profile):
# sleeping at once (OMP_WAIT_POLICY=PASSIVE, this package's default until
# then) made a segmentation network step 1.8× slower (140 vs 77 ms, with 8×
# more page faults) and training steps 15–25% slower; a short spin of 10,000
# iterations was as fast as spinning forever when alone, and faster than
# 1,000 or 30,000 with the batch worker beside it. Only a default: an explicit
# OMP_WAIT_POLICY or GOMP_SPINCOUNT wins, and none of this applies if torch
# was imported before selfpose.
if "OMP_WAIT_POLICY" not in _os.environ:
    _os.environ.setdefault("GOMP_SPINCOUNT", "10000")

__version__ = "0.1.0"
