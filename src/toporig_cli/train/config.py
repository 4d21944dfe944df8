"""Training settings, importable without torch so the CLI can show its defaults quickly."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class TrainConfig:
    """Every knob of ``toporig train``; the CLI's defaults come from here."""

    data: Path
    out: Path
    model: str = "toporig"  # "toporig": prior + residual; "paper": the paper's network alone
    stage: int = 1
    init: Path | None = None
    epochs: int = 20
    batch: int = 16  # AU queries per optimizer step (the paper's global batch)
    vertex_budget: int = 48_000  # vertex x AU queries per forward pass, bounds CPU memory/time
    lr: float | None = None  # 5e-4 in stage 1, 1e-4 in stage 2
    lr_min: float = 1e-6
    clip: float = 1.0
    seed: int = 0
    device: str = "cpu"
    threads: int | None = None  # torch CPU threads; 1 is fastest on a loaded machine
    width: int = 128
    dropout: float = 0.3
    val_meshes: int = 12
    checkpoint_minutes: float = 3.0
    max_minutes: float | None = None
    streams: tuple[str, ...] = ("ict", "transfer")
    data_fraction: float = 1.0
    landmarks: bool = True
    fourier: bool = True
    resume: bool = False
    image_pairs: Path | None = None  # stage 2: an image-pairs layout; default renders RUN/image_pairs
    image_meshes: int = 96  # stage 2: training meshes to render image pairs for (0: all)
    extra: dict = field(default_factory=dict)

    def check(self) -> None:
        """Raise DataError for settings that cannot train (before any work starts)."""
        from toporig_cli.errors import DataError

        if self.stage == 2 and not self.init and not self.resume:
            raise DataError("stage 2 starts from a stage-1 checkpoint: pass --init CKPT")

    @property
    def learning_rate(self) -> float:
        return self.lr if self.lr is not None else (5e-4 if self.stage == 1 else 1e-4)
