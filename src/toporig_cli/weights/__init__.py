"""Shipped model weights (safetensors + JSON sidecar)."""
