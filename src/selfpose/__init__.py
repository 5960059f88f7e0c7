"""selfpose: a robot system that labels its own training data for 6D object pose estimation.

The folder layout follows the loop (see DESIGN.md): ``objects`` (the catalog of
models), ``render`` (the system's renderer), ``world`` (the simulated cell behind
the robot interfaces), then perception, estimation, interaction, collect, data,
train and evaluate.
"""

__version__ = "0.1.0"
