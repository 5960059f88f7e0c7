"""selfpose: a robot system that labels its own training data for 6D object pose estimation.

The folder layout follows the loop (see DESIGN.md): ``objects`` (the catalog of
models), ``render`` (the system's renderer), ``world`` (the simulated cell behind
the robot interfaces), then perception, estimation, interaction, collect, data,
train and evaluate.
"""

import os as _os

# Rendering (llvmpipe), physics and PyTorch share a laptop's few cores. OpenMP's
# default busy-waiting makes PyTorch up to 20× slower whenever another busy
# thread or process is on the same cores (measured here: a 0.14 s training step
# took 6.9 s next to one other process); passive waiting costs nothing when
# alone. Only a default: an explicit OMP_WAIT_POLICY wins, and it has no effect
# if torch was imported before selfpose.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
