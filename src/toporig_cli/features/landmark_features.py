"""The 58-dim per-vertex input feature of the paper (§3.2, App. B).

z_i = [normalized position (3), unit normal (3), K_L = 8 nearest landmarks x (offset 3,
distance 1, index / 467) (40), Fourier encoding of the position with 2 bands (12)].
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

K_LANDMARKS = 8
FOURIER_BANDS = 2
INDEX_NORMALIZER = 467.0
FEATURE_DIM = 3 + 3 + 5 * K_LANDMARKS + 3 * 2 * FOURIER_BANDS  # 58

# MediaPipe landmark ids of the three regions that region dropout removes (App. B):
# the subject's left eye, right eye (contours + iris) and the mouth (lips).
LEFT_EYE = np.array([263, 249, 390, 373, 374, 380, 381, 382, 362, 466, 388, 387, 386, 385, 384,
                     398, 473, 474, 475, 476, 477])
RIGHT_EYE = np.array([33, 7, 163, 144, 145, 153, 154, 155, 133, 246, 161, 160, 159, 158, 157,
                      173, 468, 469, 470, 471, 472])
MOUTH = np.array([61, 146, 91, 181, 84, 17, 314, 405, 321, 375, 291, 185, 40, 39, 37, 0, 267,
                  269, 270, 409, 78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308, 191, 80, 81,
                  82, 13, 312, 311, 310, 415])
DROPOUT_REGIONS = (LEFT_EYE, RIGHT_EYE, MOUTH)


def fourier_encoding(x: np.ndarray, bands: int = FOURIER_BANDS) -> np.ndarray:
    """(V, 3) -> (V, 6 * bands): [sin(2^k pi x), cos(2^k pi x)] for k < bands."""
    freqs = np.pi * 2.0 ** np.arange(bands)
    angles = x[:, None, :] * freqs[None, :, None]  # (V, bands, 3)
    return np.concatenate([np.sin(angles), np.cos(angles)], axis=1).reshape(len(x), -1)


def landmark_relative(positions: np.ndarray, landmarks: np.ndarray | None,
                      k: int = K_LANDMARKS) -> np.ndarray:
    """(V, 5k) landmark feature of normalized (V, 3) positions and (L, 3) normalized landmarks.

    NaN landmarks are skipped. With fewer than ``k`` usable landmarks (modality dropout, a
    failed detection) the feature is all zeros, keeping the input size fixed.
    """
    out = np.zeros((len(positions), 5 * k), np.float64)
    if landmarks is None:
        return out
    ids = np.flatnonzero(np.isfinite(landmarks).all(axis=1))
    if len(ids) < k:
        return out
    dist, nn = cKDTree(landmarks[ids]).query(positions, k=k)
    offsets = landmarks[ids][nn] - positions[:, None, :]  # (V, k, 3)
    index = ids[nn] / INDEX_NORMALIZER
    return np.concatenate([offsets, dist[..., None], index[..., None]], axis=2).reshape(len(positions), -1)


def vertex_features(positions: np.ndarray, normals: np.ndarray,
                    landmarks: np.ndarray | None) -> np.ndarray:
    """(V, 58) float32 feature from normalized positions, unit normals and normalized landmarks."""
    z = np.concatenate([positions, normals, landmark_relative(positions, landmarks),
                        fourier_encoding(positions)], axis=1)
    return z.astype(np.float32)


def drop_landmarks(landmarks: np.ndarray, rng: np.random.Generator,
                   modality_p: float = 0.15, region_p: float = 0.10) -> np.ndarray | None:
    """Training-time landmark dropout: all landmarks with ``modality_p``, else one region
    (left eye, right eye or mouth) with ``region_p`` (App. B)."""
    if rng.random() < modality_p:
        return None
    if rng.random() < region_p:
        landmarks = landmarks.copy()
        landmarks[DROPOUT_REGIONS[rng.integers(len(DROPOUT_REGIONS))]] = np.nan
    return landmarks
