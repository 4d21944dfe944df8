"""Labelled contact sheets of a rig: the neutral and every target, rendered on the CPU.

Dimension letters: K targets, V welded vertices, F faces, H x W pixels of one cell.

Each cell is ``landmarks.render`` of the deformed head (welded mesh + added parts) at weight 1,
seen from the front and framed on the face; with ``heatmap`` the head is coloured by the
displacement magnitude of that target (dark blue 0 -> red at the cell's maximum, printed in the
label).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from toporig_cli.controls import POSED_OVER, rest_pose
from toporig_cli.landmarks.camera import frame_mesh
from toporig_cli.landmarks.render import (DEFAULT_BASE_COLOR, RayTarget, render,
                                          render_heatmap_colors)
from toporig_cli.rig.cavity import EYE_LOOPS, INNER_LIP_LOOP, landmark_loop

CELL = 200
COLUMNS = 8
LABEL_H = 22


def contact_sheet(vertices: np.ndarray, faces: np.ndarray, deltas: np.ndarray,
                  names: Sequence[str], up: np.ndarray, forward: np.ndarray, *,
                  focus: np.ndarray | None = None, vertex_colors: np.ndarray | None = None,
                  uv: np.ndarray | None = None, texture: np.ndarray | None = None,
                  heatmap: bool = False, cell: int = CELL, columns: int = COLUMNS,
                  title: str | None = None, unit_scale: float | None = None,
                  rests: Sequence[np.ndarray | None] | None = None) -> np.ndarray:
    """Render the neutral plus each of K targets into one labelled grid; a target with a rest
    pose (``rests``: (V, 3) or None each, ``posed_targets``) is shown posed over it.

    Args:
        vertices: (V, 3) neutral positions; faces: (F, 3).
        deltas: (K, V, 3) displacements; names: (K,) labels.
        up, forward: (3,) head axes (the camera looks at the face).
        focus: (N, 3) points to frame (default: all vertices), e.g. the landmarks.
        vertex_colors: (V, 3|4) colours; uv (F, 3, 2) per-corner + texture (H, W, 3): see
            ``render``.
        heatmap: colour each cell by |delta| instead.
        unit_scale: multiply magnitudes by this for the heat-map labels (None: no number).
    Returns:
        (rows * (cell + LABEL_H), columns * cell, 3) uint8 RGB.
    """
    import cv2

    v0 = np.asarray(vertices, np.float64)
    k = len(names)
    rests = [None] * k if rests is None else rests
    cam = frame_mesh(v0, up, forward, width=cell, height=cell, margin=1.15, focus=focus)
    labels = ["neutral"] + list(names)
    columns = max(1, min(columns, k + 1))
    rows = -(-(k + 1) // columns)
    sheet = np.full((rows * (cell + LABEL_H), columns * cell, 3), 255, np.uint8)
    top = 0
    if title:
        head = np.full((LABEL_H + 6, sheet.shape[1], 3), 255, np.uint8)
        cv2.putText(head, title, (6, LABEL_H - 2), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1,
                    cv2.LINE_AA)
        sheet = np.concatenate([head, sheet])
        top = head.shape[0]
    for i, label in enumerate(labels):
        d = np.zeros_like(v0) if i == 0 else np.asarray(deltas[i - 1], np.float64)
        if i > 0 and rests[i - 1] is not None:
            d = d + rests[i - 1]
        kwargs: dict = {}
        if heatmap:
            mag = np.linalg.norm(d, axis=1)
            vmax = float(mag.max()) if i > 0 else 1.0
            kwargs["vertex_colors"] = (render_heatmap_colors(mag, vmax=max(vmax, 1e-12))
                                       if i > 0 else np.tile((DEFAULT_BASE_COLOR * 255)
                                                             .astype(np.uint8), (len(v0), 1)))
            if i > 0 and unit_scale is not None:
                label = f"{label} {vmax * unit_scale:.1f}mm"
        else:
            kwargs = dict(vertex_colors=vertex_colors, uv=uv, texture=texture)
        img = render(None, None, cam, target=RayTarget(v0 + d, faces), **kwargs).rgb
        r, c = divmod(i, columns)
        y, x = top + r * (cell + LABEL_H), c * cell
        sheet[y + LABEL_H:y + LABEL_H + cell, x:x + cell] = img
        cv2.putText(sheet, label, (x + 4, y + LABEL_H - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.42,
                    (0, 0, 0), 1, cv2.LINE_AA)
    return sheet


def posed_targets(names: Sequence[str], deltas: np.ndarray, sel: Sequence[int]
                  ) -> tuple[list[str], list[np.ndarray | None]]:
    """Labels and rest poses of the targets ``sel`` of ``names`` (K,) / ``deltas`` (K, V, 3):
    a control defined over another (``controls.POSED_OVER``) is labelled "mouthClose + jawOpen"
    and posed over its base (``controls.rest_pose``), the others are as they are."""
    rests = [rest_pose(names[i], names, deltas) for i in sel]
    labels = [names[i] if r is None else f"{names[i]} + {POSED_OVER[names[i]]}"
              for i, r in zip(sel, rests)]
    return labels, rests


def combined_mesh(vertices: np.ndarray, faces: np.ndarray, deltas: np.ndarray,
                  extras: Sequence, colors: np.ndarray | None = None,
                  corner_uv: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """The welded mesh plus added parts as one mesh: vertices (V', 3), faces (F', 3), deltas
    (K, V', 3), RGBA colours (V', 4) and per-corner uv (F', 3, 2) (NaN on added parts)."""
    vs, fs, ds = [np.asarray(vertices, np.float64)], [np.asarray(faces)], [deltas]
    base = np.r_[DEFAULT_BASE_COLOR, 1.0]
    cs = [np.asarray(colors, np.float64)[:, :4] if colors is not None and colors.shape[1] >= 4
          else (np.c_[colors, np.ones(len(colors))] if colors is not None
                else np.tile(base, (len(vertices), 1)))]
    off = len(vertices)
    k = deltas.shape[0]
    for x in extras:
        vs.append(np.asarray(x.positions, np.float64))
        fs.append(np.asarray(x.triangles) + off)
        ds.append(x.deltas if x.deltas is not None else np.zeros((k, len(x.positions), 3)))
        cs.append(_part_colors(x))
        off += len(x.positions)
    uv = None
    if corner_uv is not None:
        extra_f = sum(len(x.triangles) for x in extras)
        uv = np.concatenate([corner_uv, np.full((extra_f, 3, 2), np.nan)])
    return (np.concatenate(vs), np.concatenate(fs), np.concatenate(ds, axis=1),
            np.concatenate(cs), uv)


def _part_colors(x) -> np.ndarray:
    """(N, 4) RGBA per vertex of an added part: its vertex colours, else its texture sampled at
    the vertices' uv (the renderer takes one texture, the head's), else its base colour."""
    from toporig_cli.landmarks.pipeline import decode_image
    from toporig_cli.landmarks.render import sample_texture

    if x.colors is not None:
        return np.asarray(x.colors, np.float64)
    image = decode_image(x.texture) if x.texture is not None and x.uv is not None else None
    if image is not None:
        uv = np.c_[x.uv[:, 0], 1.0 - x.uv[:, 1]]  # glTF (v down) -> v up
        return np.c_[sample_texture(image, uv)[:, :3], np.ones(len(uv))]
    return np.tile(np.asarray(x.base_color, np.float64), (len(x.positions), 1))


def rig_contact_sheet(mesh, result, landmarks, shading: dict | None = None,
                      heatmap: bool = False, names: Sequence[str] | None = None,
                      title: str | None = None) -> np.ndarray:
    """Contact sheet of a ``RigResult`` on its welded mesh (+ added parts), optionally only the
    targets in ``names``."""
    shading = shading or {}
    sel = [i for i, n in enumerate(result.names) if names is None or n in names]
    v, f, d, col, uv = combined_mesh(mesh.vertices, mesh.faces, result.deltas, result.extras,
                                     shading.get("vertex_colors"), shading.get("uv"))
    labels, rests = posed_targets(result.names, d, sel)
    tex = shading.get("texture") if uv is not None else None
    focus = landmarks.points[landmarks.valid] if landmarks is not None else None
    return contact_sheet(v, f, d[sel], labels, landmarks.up, landmarks.forward, focus=focus,
                         vertex_colors=col, uv=uv, texture=tex, heatmap=heatmap, title=title,
                         rests=rests)


def read_rigged(path) -> tuple:
    """A rigged glTF/GLB read back: (asset, welded mesh, names (K,), (K, V, 3) world deltas
    per welded vertex). Targets are taken from every primitive whose mesh has ``K``
    ``extras.targetNames`` matching the first such mesh's; other primitives stay still."""
    from toporig_cli.core.weld import weld
    from toporig_cli.errors import InputError
    from toporig_cli.io import load_asset
    from toporig_cli.io.gltf import read_accessor

    asset = load_asset(path)
    doc = asset.meta.get("gltf_json")
    if doc is None:
        raise InputError(f"{path}: not a glTF/GLB file; preview reads `toporig rig` output")
    buffers = asset.meta.get("gltf_buffers", [])
    names = None
    for m in doc.get("meshes", []):
        tn = (m.get("extras") or {}).get("targetNames") if isinstance(m.get("extras"), dict) \
            else None
        if tn:
            names = list(tn)
            break
    if not names:
        raise InputError(f"{path}: no morph targets with mesh.extras.targetNames")
    mesh = weld(asset)
    deltas = np.zeros((len(names), len(mesh.vertices), 3))
    for p, cmap in zip(asset.primitives, mesh.corner_maps):
        m = doc["meshes"][p.mesh_index]
        prim = m["primitives"][p.primitive_index]
        tn = (m.get("extras") or {}).get("targetNames") if isinstance(m.get("extras"), dict) \
            else None
        targets = prim.get("targets") or []
        if tn != names or len(targets) != len(names):
            continue
        lin = p.world[:3, :3]
        for j, t in enumerate(targets):
            if "POSITION" in t:
                d = read_accessor(doc, buffers, t["POSITION"], asset.path).astype(np.float64)
                deltas[j, cmap] = d @ lin.T
    return asset, mesh, names, deltas


def glb_contact_sheet(path, names: Sequence[str] | None = None, heatmap: bool = False,
                      up: np.ndarray | None = None, forward: np.ndarray | None = None, *,
                      cell: int = CELL, columns: int = COLUMNS) -> np.ndarray:
    """Contact sheet of a rigged file (``read_rigged``): landmarks are detected to frame the
    face (and find up/forward unless given)."""
    from toporig_cli.errors import InputError
    from toporig_cli.landmarks.pipeline import asset_shading, detect_landmarks_full

    asset, mesh, all_names, deltas = read_rigged(path)
    sel = [i for i, n in enumerate(all_names) if names is None or n in names]
    if names is not None and not sel:
        raise InputError(f"{path}: none of {', '.join(names)} is a target here "
                         f"(it has {', '.join(all_names[:6])}, ...)")
    shading = asset_shading(asset, mesh)
    det = detect_landmarks_full(mesh.vertices, mesh.faces, up=up, forward=forward, **shading)
    lm = det.landmarks
    uv = shading.get("uv")
    labels, rests = posed_targets(all_names, deltas, sel)
    return contact_sheet(mesh.vertices, mesh.faces, deltas[sel], labels, lm.up, lm.forward,
                         focus=lm.points[lm.valid], vertex_colors=shading.get("vertex_colors"),
                         uv=uv, texture=shading.get("texture") if uv is not None else None,
                         heatmap=heatmap, title=str(getattr(path, "name", path)), cell=cell,
                         columns=columns, rests=rests)


def opening_mask(camera, points: np.ndarray, extra_loops: Sequence[np.ndarray] = ()
                 ) -> np.ndarray:
    """(H, W) bool: the pixels inside the projected inner-lip and lid-margin loops of the (L, 3)
    landmark ``points`` (a loop with a missing point is left out), and inside any (M, 3) world
    ``extra_loops`` (e.g. the rims of holes)."""
    import cv2

    mask = np.zeros((camera.height, camera.width), np.uint8)
    loops = [landmark_loop(points, ids) for ids in (INNER_LIP_LOOP,) + EYE_LOOPS]
    for p in loops + [np.asarray(q, np.float64) for q in extra_loops]:
        if len(p) < 3:
            continue
        uv = camera.project(p)
        if np.isfinite(uv).all():
            cv2.fillPoly(mask, [np.round(uv - 0.5).astype(np.int32)], 1)
    return mask.astype(bool)


def neutral_difference(vertices: np.ndarray, faces: np.ndarray, extras: Sequence,
                       landmarks, *, size: int = 512, vertex_colors: np.ndarray | None = None,
                       yaw_deg: float = 0.0, pitch_deg: float = 0.0,
                       extra_loops: Sequence[np.ndarray] = ()) -> dict:
    """Render the neutral head with and without the added parts (front camera framed on the
    landmarks, as the contact sheet does) and count the pixels that differ.

    Returns {"differ": pixels that differ, "outside": those outside the eye and mouth openings
    (``opening_mask``), "opening": pixels inside the openings, "mask": (H, W) bool of the
    differing pixels outside}."""
    v0 = np.asarray(vertices, np.float64)
    focus = landmarks.points[landmarks.valid]
    cam = frame_mesh(v0, landmarks.up, landmarks.forward, yaw_deg, width=size, height=size,
                     margin=1.15, focus=focus, pitch_deg=pitch_deg)
    zero = np.zeros((0, len(v0), 3))
    still = [replace(x, deltas=None) for x in extras]
    v, f, _, col, _ = combined_mesh(v0, faces, zero, still, vertex_colors)
    bare = render(None, None, cam, target=RayTarget(v0, faces), vertex_colors=col[:len(v0)]).rgb
    full = render(None, None, cam, target=RayTarget(v, f), vertex_colors=col).rgb
    differ = (bare != full).any(2)
    inside = opening_mask(cam, landmarks.points, extra_loops)
    outside = differ & ~inside
    return {"differ": int(differ.sum()), "outside": int(outside.sum()),
            "opening": int(inside.sum()), "mask": outside}
