"""Stage-2 image supervision of one training mesh, from an image-pairs folder
(``data.image_pairs``): MediaPipe eyelid landmarks on the neutral and expressed images, dense
optical flow between them (OpenCV's DIS, our classical stand-in for WAFT), and the
neutral render's per-pixel face id and barycentrics that turn predicted vertex motion into
predicted flow. Blinks get the synthetic full-closure target instead of an image.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from toporig_cli.controls import BLINKS, BY_NAME, EYE_IMAGE_SUPERVISED, LEARNED
from toporig_cli.data.dataset import Sample
from toporig_cli.errors import DataError
from toporig_cli.data.image_pairs import CAMERA_FILE, NEUTRAL_FILE, read_camera, read_image
from toporig_cli.core.geometry import k_ring
from toporig_cli.landmarks.detect import LEFT_EYE_RING, RIGHT_EYE_RING, shared_detector
from toporig_cli.landmarks.lift import lift_pixels
from toporig_cli.landmarks.render import RayTarget, render
from toporig_cli.train.image_losses import (CORNER_ROWS, EYELID_SET, FLOW_SIZE,
                                            LAMBDA_EYELID_BLINK, LAMBDA_EYELID_IMAGE, PAIR_ROWS,
                                            blink_targets, lid_gaps, project)
from toporig_cli.train.samples import TrainingMesh

REGION_HOPS = 8
CHEEK_HOPS = 12
DEPTH_HOPS = 8
COINCIDENT_TOL = 1e-6
FRONT_RADIUS = 0.12  # eye widths: how far a lid landmark may be moved onto the lid
FRONT_DEPTH = 0.25  # eye widths: surfaces this far behind the nearest one are behind the opening
MIN_KNOWN_CLOSURE = 0.3  # a lid pair the known blink closes less than this missed the lids
RINGS = {"right": RIGHT_EYE_RING, "left": LEFT_EYE_RING}


@dataclass
class EyeTarget:
    """One control's image target: motion (20, 2) and gap reduction (10,) in eye widths; flow
    (N, 2) in pixels of the 128 grid at the pixels ``pixels`` (indices into the mesh's pixel anchors);
    the supervised region's complement ``outside`` and the depth region ``depth`` (V,) bool;
    ``pair_weight`` (10,): 0 leaves a lid pair (and its two points) out of the eyelid terms."""

    row: int
    blink: bool
    motion: np.ndarray
    gap: np.ndarray
    pixels: np.ndarray
    flow: np.ndarray
    outside: np.ndarray
    depth: np.ndarray
    pair_weight: np.ndarray

    @property
    def weight(self) -> float:
        return LAMBDA_EYELID_BLINK if self.blink else LAMBDA_EYELID_IMAGE


@dataclass
class MeshImages:
    """Projection data of one training mesh plus its per-control targets.

    Attributes:
        to_camera: (3, 3) normalized canonical displacement -> camera-space displacement.
        eyelid_cam: (24, 3) neutral camera-space eyelid points; eyelid_face/bary (24,)/(24, 3).
        pixel_cam, pixel_face, pixel_bary: the same for the 128 x 128 neutral render's hits.
        vertex_depth: (V,) neutral camera-space depth of every vertex.
        focal: focal length in image widths; aspect: height / width; eye_width: neutral
        projected eye width (image widths).
        group, groups: coincident-vertex ids for synchronization.
    """

    to_camera: np.ndarray
    eyelid_cam: np.ndarray
    eyelid_face: np.ndarray
    eyelid_bary: np.ndarray
    pixel_cam: np.ndarray
    pixel_face: np.ndarray
    pixel_bary: np.ndarray
    vertex_depth: np.ndarray
    focal: float
    aspect: float
    eye_width: float
    group: np.ndarray
    groups: int
    targets: list[EyeTarget]


def eye_width(points: np.ndarray) -> float:
    """Mean corner-to-corner width of the two eyes in eyelid-set points (24, 2)."""
    c = points[20:24]
    return float(0.5 * (np.linalg.norm(c[0] - c[1]) + np.linalg.norm(c[2] - c[3])))


def image_motion(q0: np.ndarray, q1: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    """Target (motion (20, 2), gap reduction (10,)) from eyelid-set points of two images."""
    m = q1 - q0
    corner = 0.5 * (m[CORNER_ROWS[:, 0]] + m[CORNER_ROWS[:, 1]])
    pairs = torch.from_numpy(PAIR_ROWS)
    gaps = lid_gaps(torch.from_numpy(np.stack([q0, q1])), pairs).numpy()
    return (m[:20] - corner) / width, (gaps[0] - gaps[1]) / width


def dense_flow(a: np.ndarray, b: np.ndarray, size: int = FLOW_SIZE) -> np.ndarray:
    """Optical flow a -> b (RGB images of equal size) pooled to (size, size, 2), in pixels of
    the pooled grid."""
    import cv2

    ga, gb = (cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in (a, b))
    flow = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM).calc(ga, gb, None)
    h, w = flow.shape[:2]
    f = h // size
    return flow[: f * size, : f * size].reshape(size, f, size, f, 2).mean((1, 3)) * (size / w)


def coincident_groups(vertices: np.ndarray, tol: float = COINCIDENT_TOL) -> tuple[np.ndarray, int]:
    """(V,) group id of each vertex (equal ids: same position within ``tol``), and the count."""
    keys = np.round(np.asarray(vertices, np.float64) / tol).astype(np.int64)
    _, group = np.unique(keys, axis=0, return_inverse=True)
    group = group.reshape(-1)
    return group.astype(np.int64), int(group.max()) + 1


def control_regions(mesh: TrainingMesh, ring_vertices: dict[str, np.ndarray], name: str
                    ) -> tuple[np.ndarray, np.ndarray] | None:
    """(outside the supervised region, depth region) vertex masks for one eye-region control,
    grown from its eye's ring landmarks; None without any."""
    seeds = ring_vertices[BY_NAME[name].side]
    if not len(seeds):
        return None
    v = mesh.num_vertices
    hops = CHEEK_HOPS if name.startswith("cheek") else REGION_HOPS
    return ~k_ring(mesh.faces, v, seeds, hops), k_ring(mesh.faces, v, seeds, DEPTH_HOPS)


def _anchor_points(world: np.ndarray, faces: np.ndarray, face: np.ndarray,
                   bary: np.ndarray) -> np.ndarray:
    return np.einsum("nk,nkc->nc", bary, world[faces[face]])


def snap_to_front(depth: np.ndarray, pixels: np.ndarray, radius: float,
                  tolerance: float) -> np.ndarray:
    """Move each image point (N, 2) to the nearest pixel centre within ``radius`` pixels whose
    depth is within ``tolerance`` of the nearest surface there. A lid landmark sits on the lid
    margin, but its ray can pass through the eye opening onto the socket behind; this puts it
    back on the lid. depth: (H, W), inf where empty."""
    h, w = depth.shape
    r = max(1, int(np.ceil(radius)))
    out = np.asarray(pixels, np.float64).copy()
    for i, (u, v) in enumerate(out):  # a few dozen landmarks, not vertices
        c0, r0 = int(np.floor(u)), int(np.floor(v))
        rows = slice(max(0, r0 - r), min(h, r0 + r + 1))
        cols = slice(max(0, c0 - r), min(w, c0 + r + 1))
        window = depth[rows, cols]
        if not np.isfinite(window).any():
            continue
        vv, uu = np.mgrid[rows, cols]
        d2 = (uu + 0.5 - u) ** 2 + (vv + 0.5 - v) ** 2
        front = (window <= window.min() + tolerance) & (d2 <= radius * radius)
        if not front.any() or front[min(max(r0 - rows.start, 0), window.shape[0] - 1),
                                    min(max(c0 - cols.start, 0), window.shape[1] - 1)]:
            continue
        k = np.argmin(np.where(front, d2, np.inf))
        out[i] = (uu.flat[k] + 0.5, vv.flat[k] + 0.5)
    return out


def lift_to_skin(world: np.ndarray, faces: np.ndarray, eye_mask: np.ndarray, camera,
                 pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lift image points (N, 2) onto the lids of the mesh's skin (faces touching no eyeball
    vertex): points whose ray falls through the eye opening are first snapped to the nearest
    front surface (``snap_to_front``). Returns (face (N,) into ``faces``, -1 on a miss; bary
    (N, 3))."""
    skin = np.flatnonzero(~eye_mask[faces].any(axis=1))
    target = RayTarget(world, faces[skin])
    depth = render(None, None, camera, target=target).depth
    corners = np.asarray(pixels, np.float64)[-4:]  # EYE_CORNERS: right outer, inner, left ...
    eye_px = 0.5 * (np.linalg.norm(corners[0] - corners[1])
                    + np.linalg.norm(corners[2] - corners[3]))
    finite = depth[np.isfinite(depth)]
    eye_world = eye_px * float(np.median(finite)) / camera.focal if len(finite) else 0.0
    snapped = snap_to_front(depth, pixels, FRONT_RADIUS * eye_px, FRONT_DEPTH * eye_world)
    lift = lift_pixels(target, camera, snapped)
    face, bary = lift.face.copy(), lift.bary.copy()
    missed = ~lift.valid  # e.g. a grazing lid margin: keep the ray's own hit
    if missed.any():
        again = lift_pixels(target, camera, np.asarray(pixels, np.float64)[missed])
        face[missed], bary[missed] = again.face, again.bary
    return np.where(face >= 0, skin[np.maximum(face, 0)], -1), bary


def lid_closure(delta: np.ndarray, faces: np.ndarray, to_camera: np.ndarray,
                eyelid_cam: np.ndarray, focal: float, aspect: float, face: np.ndarray,
                bary: np.ndarray) -> np.ndarray:
    """(10,) fraction of each projected lid pair's gap that the normalized displacement
    ``delta`` (V, 3) closes (1 = closed), at the eyelid anchors (face, bary)."""
    d = np.asarray(delta, np.float64) @ to_camera
    moved = eyelid_cam + np.einsum("nk,nkc->nc", bary, d[faces[face]])
    p0 = project(torch.from_numpy(eyelid_cam), focal, aspect)
    p1 = project(torch.from_numpy(moved), focal, aspect)
    pairs = torch.from_numpy(PAIR_ROWS)
    g0, g1 = lid_gaps(p0, pairs), lid_gaps(p1, pairs)
    return (1.0 - g1 / g0.clamp(min=1e-9)).numpy()


def mesh_images(mesh: TrainingMesh, sample: Sample, folder: Path) -> MeshImages | None:
    """The image supervision of one mesh from its pair folder, or None when the neutral image
    has no detectable face or an eyelid landmark does not land on the mesh."""
    camera = read_camera(folder / CAMERA_FILE)
    world = sample.vertices.astype(np.float64)
    det = shared_detector()
    neutral_rgb = read_image(folder / NEUTRAL_FILE)
    q0_all = det.detect(neutral_rgb)
    if q0_all is None:
        return None
    if neutral_rgb.shape[:2] != (camera.height, camera.width):
        raise DataError(f"{folder / NEUTRAL_FILE}: {neutral_rgb.shape[1]}x{neutral_rgb.shape[0]}"
                        f" pixels, but camera.json says {camera.width}x{camera.height}")
    # anchors are lifted from this image, so mesh and image agree at rest
    ring_ids = np.concatenate([RINGS[s] for s in ("right", "left")])
    ids = np.concatenate([ring_ids, EYELID_SET])  # the eyelid set's corners last
    n_ring = len(ring_ids)
    face, bary = lift_to_skin(world, mesh.faces, sample.eye_mask, camera, q0_all[ids, :2])
    lmk_face, lmk_bary = face[n_ring:], bary[n_ring:]
    if (lmk_face < 0).any():
        return None
    ring_face, ring_bary = face[:n_ring], bary[:n_ring]
    ring_vertices = {}
    for s, part in (("right", slice(0, len(RINGS["right"]))),
                    ("left", slice(len(RINGS["right"]), None))):
        f, b = ring_face[part], ring_bary[part]
        ring_vertices[s] = mesh.faces[f[f >= 0], np.argmax(b[f >= 0], axis=1)]
    q0 = q0_all[EYELID_SET, :2] / neutral_rgb.shape[1]
    target = RayTarget(world, mesh.faces)
    small = render(None, None, camera.resized(FLOW_SIZE, FLOW_SIZE), target=target)
    pixel_face, pixel_bary = small.hit_face, small.hit_bary
    pixel_world = _anchor_points(world, mesh.faces, pixel_face, pixel_bary)
    eyelid_world = _anchor_points(world, mesh.faces, lmk_face, lmk_bary)
    eyelid_cam, pixel_cam = camera.to_camera(eyelid_world), camera.to_camera(pixel_world)
    focal, aspect = camera.focal / camera.width, camera.height / camera.width
    p0 = project(torch.from_numpy(eyelid_cam), focal, aspect).numpy()
    to_camera = (mesh.inputs.scale * mesh.inputs.frame) @ camera.rotation.T
    w_mesh = eye_width(p0)
    targets: list[EyeTarget] = []
    for name in EYE_IMAGE_SUPERVISED:
        path = folder / f"{name}.png"
        if name not in BLINKS and not path.exists():
            continue
        regions = control_regions(mesh, ring_vertices, name)
        if regions is None:
            continue
        outside, depth = regions
        pixels, flow = np.zeros(0, np.int64), np.zeros((0, 2))
        pair_weight = np.ones(10)
        if name in BLINKS:
            side = slice(0, 5) if BY_NAME[name].side == "right" else slice(5, 10)
            m, g = blink_targets(torch.from_numpy(p0), torch.from_numpy(PAIR_ROWS[side]),
                                 torch.tensor(w_mesh))
            motion, gap = m.numpy()[:20], np.zeros(10)
            gap[side] = g.numpy()
            if mesh.supervised[LEARNED.index(name)]:
                # a pair whose anchors missed the lids (the known blink leaves it open) is out
                known = lid_closure(mesh.targets[LEARNED.index(name)], mesh.faces, to_camera,
                                    eyelid_cam, focal, aspect, lmk_face, lmk_bary)
                pair_weight[side] = (known[side] > MIN_KNOWN_CLOSURE).astype(np.float64)
                if not pair_weight[side].any():
                    continue
        else:
            rgb = read_image(path)
            if rgb.shape != neutral_rgb.shape:
                raise DataError(f"{path}: {rgb.shape[1]}x{rgb.shape[0]} pixels, but "
                                f"{NEUTRAL_FILE} is {neutral_rgb.shape[1]}x{neutral_rgb.shape[0]}")
            q1_all = det.detect(rgb)
            if q1_all is None:
                continue
            motion, gap = image_motion(q0, q1_all[EYELID_SET, :2] / rgb.shape[1], eye_width(q0))
            inside = ~outside[mesh.faces[pixel_face]].all(axis=1)
            pixels = np.flatnonzero(inside)
            flow = dense_flow(neutral_rgb, rgb).reshape(-1, 2)[small.hit[pixels]]
        targets.append(EyeTarget(row=LEARNED.index(name), blink=name in BLINKS, motion=motion,
                                 gap=gap, pixels=pixels, flow=flow, outside=outside,
                                 depth=depth, pair_weight=pair_weight))
    group, groups = coincident_groups(mesh.inputs.normalized)
    return MeshImages(to_camera=to_camera, eyelid_cam=eyelid_cam, eyelid_face=lmk_face,
                      eyelid_bary=lmk_bary, pixel_cam=pixel_cam, pixel_face=pixel_face,
                      pixel_bary=pixel_bary, vertex_depth=camera.to_camera(world)[:, 2],
                      focal=focal, aspect=aspect,
                      eye_width=w_mesh, group=group, groups=groups, targets=targets)
