"""Evaluation against ground truth (the oracle in simulation, labels for synthetic data): metrics and reports.

Only evaluation, tests and benchmarks may receive ground truth; the pipeline never does.
"""
