"""Per ICT-stream sample of a build (seed 1 by default): the ICT id of each welded vertex, regenerated as ``toporig data build`` makes the sample."""
import numpy as np
from toporig_cli.data import identities as idn, variants as var
from toporig_cli.data.build import WELD_TOLERANCE
from toporig_cli.core.weld import merge_coincident
def ict_ids(m, identity, seed=1):
    rng = np.random.default_rng([seed, identity])
    person = idn.sample_identity(m, rng, 1.0, 1.0, 0.8)
    spec = var.random_spec(rng)
    variant = var.make_variant(m, spec)
    place = idn.random_placement(rng)
    vid = variant.vertex_ids
    verts = place.points(person.neutral[vid])
    labels = merge_coincident(verts, 2.0 * WELD_TOLERANCE)
    _, first, inv = np.unique(labels, return_index=True, return_inverse=True)
    f = inv[variant.faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    used = np.zeros(len(first), bool); used[f] = True
    return vid[first[used]], spec
