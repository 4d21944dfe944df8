"""``toporig view``: a local browser viewer (viser) of rigged heads with one slider per control.

``morphs`` (reading targets back, ``apply_morphs``) needs only numpy; ``server`` imports viser
lazily, so the package imports without the ``view`` extra.
"""

from toporig_cli.view.morphs import MorphPrimitive, apply_morphs, read_morphs

__all__ = ["MorphPrimitive", "apply_morphs", "read_morphs"]
