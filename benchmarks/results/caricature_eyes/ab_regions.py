"""The per-region landmark ids the caricature scripts score (``detection_cases``)."""
import sys

sys.path.insert(0, "benchmarks")
from detection_cases import landmark_regions  # noqa: E402

R = landmark_regions()
