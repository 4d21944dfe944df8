"""TopoRig CLI: topology-preserving facial auto-rigging (the TopoRig paper, as a tool)."""

__version__ = "0.1.0"
