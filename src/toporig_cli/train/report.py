"""Loss and validation curves of a run, from its JSONL log, as a PNG."""

from __future__ import annotations

import json
from pathlib import Path

from toporig_cli.core.files import atomic_path


def plot_curves(log: Path, out: Path) -> None:
    """Training loss (smoothed) and validation MAE/Q95 against zero displacement."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = [json.loads(line) for line in Path(log).read_text().splitlines() if line.strip()]
    steps = [r for r in rows if "total" in r]
    vals = [r for r in rows if "val" in r and r["val"]]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    if steps:
        x = np.array([r["step"] for r in steps])
        for key in ("total", "vtx"):
            y = np.array([r[key] for r in steps])
            k = max(1, len(y) // 50)
            a.plot(x[k - 1:], np.convolve(y, np.ones(k) / k, mode="valid"), label=key)
        a.set_yscale("log")
        a.set_xlabel("step")
        a.set_title("training loss")
        a.legend()
    if vals:
        x = [r["step"] for r in vals]
        for metric, style in (("mae_mm", "-"), ("q95_mm", "--")):
            b.plot(x, [r["val"]["all"]["model"][metric] for r in vals], style, label=f"model {metric}")
            b.plot(x, [r["val"]["all"]["zero"][metric] for r in vals], style, color="gray",
                   label=f"zero {metric}")
        b.set_yscale("log")
        b.set_xlabel("step")
        b.set_title("validation (mm at 240 mm head height)")
        b.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)
