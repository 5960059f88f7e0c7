"""The loop run as a job: its stages in order, resumable (:mod:`selfpose.pipeline.job`)."""
