"""The trained correction of the prior in the template's space: what the prior gets wrong on
average, per template point and control, learned from the training heads.

The prior carries the template's deltas to each head vertex from the template point it matched
(``Prior.face`` / ``Prior.bary``). Its error there (the reference minus the prior, taken into
the template's frame) has a part that repeats from head to head: the detector's landmarks sit
a little off the same way on every face, the stiff warp and the registration slide the same
way, the averaging around folds rounds the same ridges. ``CorrectionFit`` averages that error
onto the template's vertices over a training split; ``TemplateCorrection.term`` adds it back at
the matched points. The average is shrunk toward zero where few heads saw a vertex
(``SHRINK``), so an untrained or rarely seen point adds nothing. On the training data about a
tenth of the prior's squared error is this repeated part; the rest differs per head and stays
for the network's residual.

Dimension letters: K controls, N template vertices, V head vertices, T template triangles.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from toporig_cli.prior.expressions import Prior
from toporig_cli.prior.surface import at_points

SHRINK = 300.0
"""Pseudo-count of zero error added to every template vertex's average: the bary weight of
about a hundred heads' vertices. Chosen on the built val split: 200 to 800 all beat the prior
on both streams; less helps ICT's own topology, more helps remeshed heads."""
FILE = "prior_correction.safetensors"
FORMAT = "toporig-prior-correction/1"
SUMS_FILE = "correction_sums.safetensors"
SUMS_FORMAT = "toporig-correction-sums/1"


@dataclass(frozen=True)
class TemplateCorrection:
    """Attributes:
        deltas: (K, N, 3) float32 mean error per template vertex, template units and frame.
        controls: ICT names of the K rows.
        meta: what it was trained on (data, samples, shrink, template vertices).
    """

    deltas: np.ndarray
    controls: tuple[str, ...]
    meta: dict

    def term(self, prior: Prior, template_faces: np.ndarray) -> np.ndarray:
        """(K', V, 3) float32 to add to ``prior.deltas``: the correction at each vertex's
        matched template point, in the head's frame (zero for controls without a row)."""
        if prior.to_template is None:
            raise ValueError("the prior has no template frame")
        out = np.zeros(np.shape(prior.deltas), np.float32)
        rows = {c: i for i, c in enumerate(self.controls)}
        corners = np.asarray(template_faces)[prior.face]
        table = self.deltas
        if corners.size and corners.max() >= table.shape[1]:  # parts appended after the fit
            table = np.pad(table, ((0, 0), (0, int(corners.max()) + 1 - table.shape[1]), (0, 0)))
        ks = [k for k, name in enumerate(prior.controls) if name in rows]
        if ks:
            at = at_points(table[[rows[prior.controls[k]] for k in ks]], corners, prior.bary,
                           np.float64)
            out[ks] = prior.to_template.inverse().apply_vectors(at)
        return out

    def restricted(self, controls: tuple[str, ...], meta: dict | None = None
                   ) -> TemplateCorrection:
        """Only the rows of ``controls`` (the others then add nothing), ``meta`` added."""
        rows = [self.controls.index(c) for c in controls]
        return TemplateCorrection(self.deltas[rows], tuple(controls), {**self.meta,
                                                                      **(meta or {})})

    def save(self, path: Path) -> None:
        from safetensors.numpy import save_file

        from toporig_cli.core.files import atomic_path

        with atomic_path(Path(path)) as tmp:
            # safetensors writes the raw buffer: a strided view would come back scrambled
            save_file({"deltas": np.ascontiguousarray(self.deltas, np.float16)}, str(tmp),
                      metadata={"format": FORMAT, "controls": json.dumps(self.controls),
                                "meta": json.dumps(self.meta)})


_BUNDLED: dict[str, TemplateCorrection | None] = {}


def load_correction(path: Path | None = None) -> TemplateCorrection | None:
    """The correction in ``path``; the bundled one when None (loaded once per process; None if
    none is bundled). Tensors and JSON metadata only (safetensors), never pickle."""
    if path is None:
        if "bundled" not in _BUNDLED:
            bundled = Path(str(resources.files("toporig_cli.weights") / FILE))
            _BUNDLED["bundled"] = _read(bundled) if bundled.is_file() else None
        return _BUNDLED["bundled"]
    return _read(Path(path))


def _read(path: Path) -> TemplateCorrection:
    from safetensors import SafetensorError, safe_open

    from toporig_cli.errors import WeightsError

    if not path.is_file():
        raise WeightsError(f"{path}: no such prior correction file")
    try:
        with safe_open(str(path), framework="numpy") as f:
            info = f.metadata() or {}
            if info.get("format") != FORMAT:
                raise WeightsError(f"{path}: not a TopoRig prior correction")
            deltas = f.get_tensor("deltas").astype(np.float32)
            controls = tuple(json.loads(info["controls"]))
            meta = json.loads(info.get("meta", "{}"))
    except (SafetensorError, OSError, KeyError, json.JSONDecodeError) as exc:
        raise WeightsError(f"{path}: cannot load the prior correction ({exc})") from None
    if deltas.ndim != 3 or deltas.shape[0] != len(controls) or deltas.shape[2] != 3:
        raise WeightsError(f"{path}: prior correction of shape {deltas.shape}")
    return TemplateCorrection(deltas, controls, meta)


def corrected_deltas(prior: Prior, correction: TemplateCorrection | None = None) -> np.ndarray:
    """(K, V, 3) float32: the prior's deltas plus ``correction`` (default: the bundled one; the
    prior's own deltas when none is bundled). This is the corrective network's step 0, what its
    residual is added to."""
    from toporig_cli.errors import WeightsError
    from toporig_cli.prior.template import LASHES, bundled_template

    corr = correction if correction is not None else load_correction()
    if corr is None:
        return np.asarray(prior.deltas, np.float32)
    tmpl = bundled_template()
    n = corr.deltas.shape[1]
    if n > len(tmpl.vertices) or (tmpl.group[n:] != LASHES).any():  # lashes add nothing
        raise WeightsError(f"the prior correction has {corr.deltas.shape[1]} template vertices, "
                           f"the template {len(tmpl.vertices)}: refit it with `toporig train "
                           "--model correction`")
    return (prior.deltas + corr.term(prior, tmpl.faces)).astype(np.float32)


class CorrectionFit:
    """Accumulates the prior's error over training heads onto the template's vertices."""

    def __init__(self, controls: tuple[str, ...], num_template_vertices: int) -> None:
        """``num_template_vertices``: the template's first N vertices get a correction; points
        matched on triangles past them (the lash cards) count for none."""
        self.controls = tuple(controls)
        self.num = np.zeros((len(controls), num_template_vertices, 3))
        self.den = np.zeros((len(controls), num_template_vertices))
        self.samples = 0

    def add(self, prior: Prior, template_faces: np.ndarray, reference: np.ndarray,
            supervised: np.ndarray) -> None:
        """One head: ``reference`` (K, V, 3) true deltas in the head's frame for
        ``self.controls`` (the prior's must match), ``supervised`` (K,) bool."""
        if tuple(prior.controls) != self.controls:
            raise ValueError("the prior's controls differ from the fit's")
        err = prior.to_template.apply_vectors(np.asarray(reference, np.float64) - prior.deltas)
        corners = np.asarray(template_faces)[prior.face].ravel()  # (3V,)
        n = self.num.shape[1]
        w = np.where(corners < n, prior.bary.ravel(), 0.0)  # points past n (lash cards) add none
        corners = np.minimum(corners, n - 1)
        den = np.bincount(corners, weights=w, minlength=n)
        for k in np.flatnonzero(supervised):
            wk = (w[:, None] * np.repeat(err[k], 3, axis=0))
            for c in range(3):
                self.num[k, :, c] += np.bincount(corners, weights=wk[:, c], minlength=n)
            self.den[k] += den
        self.samples += 1

    def merge(self, other: CorrectionFit) -> None:
        """Add another fit's sums (a worker's share of the samples)."""
        self.num += other.num
        self.den += other.den
        self.samples += other.samples

    def save(self, path: Path, meta: dict | None = None) -> None:
        """The sums (safetensors), so ``finish`` can be rerun with another shrink without a
        new pass over the heads."""
        from safetensors.numpy import save_file

        from toporig_cli.core.files import atomic_path

        with atomic_path(Path(path)) as tmp:
            save_file({"num": np.ascontiguousarray(self.num), "den": np.ascontiguousarray(self.den)},
                      str(tmp),
                      metadata={"format": SUMS_FORMAT, "controls": json.dumps(self.controls),
                                "samples": str(self.samples), "meta": json.dumps(meta or {})})

    @classmethod
    def load(cls, path: Path) -> tuple[CorrectionFit, dict]:
        """(the fit, its meta) from ``save``'s file; tensors and JSON only, never pickle."""
        from safetensors import SafetensorError, safe_open

        from toporig_cli.errors import WeightsError

        try:
            with safe_open(str(path), framework="numpy") as f:
                info = f.metadata() or {}
                if info.get("format") != SUMS_FORMAT:
                    raise WeightsError(f"{path}: not the sums of a prior correction fit")
                num, den = f.get_tensor("num"), f.get_tensor("den")
                controls = json.loads(info["controls"])
                if num.ndim != 3 or not isinstance(controls, list):
                    raise ValueError(f"sums of shape {num.shape}")
                fit = cls(tuple(str(c) for c in controls), num.shape[1])
                fit.samples = int(info["samples"])
                meta = json.loads(info.get("meta", "{}"))
        except (SafetensorError, OSError, KeyError, ValueError) as exc:
            raise WeightsError(f"{path}: cannot load the correction sums ({exc})") from None
        if num.shape != fit.num.shape or den.shape != fit.den.shape:
            raise WeightsError(f"{path}: sums of shapes {num.shape} and {den.shape}")
        fit.num, fit.den = num.astype(np.float64), den.astype(np.float64)
        return fit, meta

    def finish(self, shrink: float = SHRINK, meta: dict | None = None) -> TemplateCorrection:
        """The shrunk mean error (``SHRINK``)."""
        weight = self.den[..., None] + shrink
        mean = np.divide(self.num, weight, out=np.zeros_like(self.num), where=weight > 0)
        return TemplateCorrection(mean.astype(np.float32), self.controls,
                                  {"samples": self.samples, "shrink": shrink,
                                   "template_vertices": int(self.num.shape[1]), **(meta or {})})
