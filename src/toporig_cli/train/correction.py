"""Train the prior's template-space correction (``model.correction``) on a built data set.

Every training sample's prior is computed from the landmarks detected on that sample's own
mesh at build time, with ``rig``'s code path (``prior.expressions.transfer_expressions`` and
the bundled template), so the correction learns the errors that happen at inference.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from toporig_cli.controls import LEARNED
from toporig_cli.data.dataset import DataDir
from toporig_cli.eval.protocol import split_records
from toporig_cli.model.correction import SHRINK, CorrectionFit, TemplateCorrection
from toporig_cli.prior.expressions import transfer_expressions
from toporig_cli.prior.template import Template, bundled_template


def fit_correction(data: DataDir, split: str = "train", limit: int | None = None,
                   template: Template | None = None, shrink: float = SHRINK,
                   on_progress: Callable[[int, int, str], None] | None = None
                   ) -> TemplateCorrection:
    """The shrunk mean prior error over ``split``'s samples (both streams; the first ``limit``
    identities)."""
    tmpl = template if template is not None else bundled_template()
    records = split_records(data, split, limit)
    fit = CorrectionFit(LEARNED, len(tmpl.vertices))
    for i, record in enumerate(records):
        sample = data.load(record)
        prior = transfer_expressions(np.asarray(sample.vertices, np.float64),
                                     np.asarray(sample.faces, np.int64),
                                     np.asarray(sample.landmarks, np.float64), LEARNED, tmpl)
        fit.add(prior, tmpl.faces, sample.deltas, sample.control_mask)
        if on_progress is not None:
            on_progress(i + 1, len(records), sample.id)
    return fit.finish(shrink, {"data": str(data.root), "split": split,
                               "identities": len({int(r["identity"]) for r in records}),
                               "template": tmpl.name})
