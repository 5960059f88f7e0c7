"""Training logs: one JSON line per logged step, and loss curves as PNG."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


class TrainingLog:
    """Appends ``{"step": n, name: value, ...}`` lines to ``path`` (kept across resumes)."""

    def __init__(self, path: str | Path, resume_from_step: int = 0):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists():
            # Drop entries after the step we resume from (they belong to the interrupted tail).
            kept = [r for r in self.read() if r["step"] <= resume_from_step]
            self.path.write_text("".join(json.dumps(r) + "\n" for r in kept))

    def log(self, step: int, **values: float) -> None:
        with open(self.path, "a") as f:
            f.write(json.dumps({"step": int(step), **{k: float(v) for k, v in values.items()}}) + "\n")

    def read(self) -> list[dict]:
        if not self.path.exists():
            return []
        return [json.loads(line) for line in self.path.read_text().splitlines() if line.strip()]

    def plot(self, png: str | Path, title: str = "") -> Path:
        """Loss curves (log scale, smoothed) of every logged quantity, one line each."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        rows = self.read()
        fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
        keys = sorted({k for r in rows for k in r if k != "step"})
        for key in keys:
            pts = [(r["step"], r[key]) for r in rows if key in r]
            steps, vals = np.array(pts).T if pts else (np.array([]), np.array([]))
            if len(vals) == 0:
                continue
            k = max(1, len(vals) // 50)
            smooth = np.convolve(vals, np.ones(k) / k, mode="valid")
            ax.plot(steps, vals, alpha=0.25)
            ax.plot(steps[k - 1 :], smooth, label=key, color=ax.lines[-1].get_color())
        ax.set_xlabel("step")
        ax.set_ylabel("loss")
        if rows and all(r[k] > 0 for r in rows for k in r if k != "step"):
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend()
        ax.set_title(title)
        fig.tight_layout()
        png = Path(png)
        png.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(png)
        plt.close(fig)
        return png
