"""Image pairs for stage-2 supervision: a neutral view of a training head and, per eye-region
control, the same view showing the expression (the paper's edited images).

Layout of an image-pairs directory (``toporig train --stage 2 --image-pairs DIR``)::

    DIR/<sample id>/camera.json     the pinhole camera, in the sample's own coordinates
    DIR/<sample id>/neutral.png     the neutral head through that camera
    DIR/<sample id>/<control>.png   the same framing showing one control, e.g. eyeBlink_L.png

``<sample id>`` is a sample of the data directory being trained (``samples/<id>.npz``).
``write_rendered_pairs`` fills the layout from a data set's reliable targets (ICT-topology
samples and remeshed samples whose targets are carried exactly). Any ``<control>.png`` can be
replaced by an edited image of ``neutral.png`` with the same framing (what the paper makes with
an image editor); a missing one is simply not supervised. Blinks need no image: their target is
a synthetic full closure built from the mesh itself.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from toporig_cli.controls import BLINKS, EYE_IMAGE_SUPERVISED, LEARNED
from toporig_cli.core.files import atomic_write_bytes, atomic_write_text
from toporig_cli.data.dataset import DataDir, Sample
from toporig_cli.errors import DataError
from toporig_cli.landmarks.pipeline import decode_image, encode_png
from toporig_cli.landmarks.camera import Camera, frame_mesh
from toporig_cli.landmarks.render import RayTarget, render

IMAGE_SIZE = 512
FACE_MARGIN = 1.5
CAMERA_FILE = "camera.json"
NEUTRAL_FILE = "neutral.png"
RELIABLE_TARGETS = ("ict", "exact")


def pair_camera(sample: Sample, size: int = IMAGE_SIZE) -> Camera:
    """The frontal camera framed on the sample's found landmarks (the face fills the image)."""
    found = np.isfinite(sample.landmarks).all(axis=1)
    focus = sample.landmarks[found] if found.sum() >= 100 else None
    return frame_mesh(sample.vertices, sample.up, sample.forward, width=size, height=size,
                      margin=FACE_MARGIN, focus=focus)


def camera_to_json(camera: Camera) -> str:
    return json.dumps({"eye": camera.eye.tolist(), "rotation": camera.rotation.tolist(),
                       "fov_deg": camera.fov_deg, "width": camera.width,
                       "height": camera.height}, indent=1)


def read_camera(path: Path) -> Camera:
    """A camera written by ``camera_to_json``."""
    try:
        d = json.loads(path.read_text())
        cam = Camera(eye=np.asarray(d["eye"], np.float64).reshape(3),
                     rotation=np.asarray(d["rotation"], np.float64).reshape(3, 3),
                     fov_deg=float(d["fov_deg"]), width=int(d["width"]), height=int(d["height"]))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DataError(f"{path}: unreadable camera ({exc})") from None
    if not (np.isfinite(cam.eye).all() and np.isfinite(cam.rotation).all()):
        raise DataError(f"{path}: camera has non-finite values")
    return cam


def read_image(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB."""
    try:
        img = decode_image(path.read_bytes())
    except OSError as exc:
        raise DataError(f"{path}: unreadable ({exc})") from None
    if img is None:
        raise DataError(f"{path}: not a readable image")
    return img


def render_pair_images(sample: Sample, camera: Camera,
                       controls: tuple[str, ...]) -> dict[str, np.ndarray]:
    """``{"neutral": rgb, control: rgb, ...}`` rendered from the sample's own targets."""
    target = RayTarget(sample.vertices, sample.faces)
    images = {"neutral": render(None, None, camera, target=target).rgb}
    for c in controls:
        moved = sample.vertices + sample.deltas[LEARNED.index(c)].astype(np.float32)
        images[c] = render(moved, sample.faces, camera).rgb
    return images


def write_rendered_pairs(data: DataDir, out: Path, records: list[dict],
                         controls: tuple[str, ...] = EYE_IMAGE_SUPERVISED,
                         reference: DataDir | None = None, on_progress=None) -> list[str]:
    """Render the layout for ``records`` whose targets are reliable; returns the sample ids
    written (existing sample folders are kept, so a killed run resumes). ``reference``: a data
    directory holding the same samples at full resolution in the same coordinates (the source
    of a ``toporig data coarsen`` copy), rendered instead so the detector sees fine lids."""
    todo = tuple(c for c in controls if c not in BLINKS)
    written = []
    for i, rec in enumerate(records):
        if rec.get("targets", "ict" if rec["stream"] == "ict" else "transfer") not in RELIABLE_TARGETS:
            continue
        folder = out / rec["id"]
        if not (folder / CAMERA_FILE).exists():
            sample = data.load(rec)
            cam = pair_camera(sample)
            images = render_pair_images(reference.load(rec["id"]) if reference else sample, cam,
                                        todo)
            folder.mkdir(parents=True, exist_ok=True)
            for name, rgb in images.items():
                atomic_write_bytes(folder / f"{name}.png", encode_png(rgb))
            atomic_write_text(folder / CAMERA_FILE, camera_to_json(cam))  # written last: done
        written.append(rec["id"])
        if on_progress:
            on_progress(i + 1, len(records))
    return written


def coarsened_source(data: DataDir) -> DataDir | None:
    """The full-resolution data directory a coarsened copy was made from, if it still exists."""
    source = data.manifest.get("settings", {}).get("coarsened", {}).get("from")
    if not source:
        return None
    for path in (Path(source), data.root.parent / Path(source).name):
        if (path / "manifest.json").exists():
            return DataDir(path)
    return None


def pair_folders(root: Path) -> dict[str, Path]:
    """Sample id -> folder for every complete pair folder under ``root``."""
    if not root.is_dir():
        raise DataError(f"{root}: no image-pairs directory")
    return {p.name: p for p in sorted(root.iterdir())
            if (p / CAMERA_FILE).exists() and (p / NEUTRAL_FILE).exists()}
