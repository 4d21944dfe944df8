"""The viewer: a viser server showing one or more rigs of the same head, driven by sliders.

Dimension letters: K = 53 ICT controls, N vertices of one primitive.

- One slider per ICT control that any loaded rig has (target names mapped with
  ``controls.to_ict_name``, so ICT and ARKit spellings both work), in one folder per region
  (brow, eye, cheek, jaw, mouth, nose). Presets (``view.presets``), a reset button, a
  neutral/expression toggle, a shading choice (the asset's texture or vertex colors when it has
  them, plain, or a displacement heat map) and a readout of the last update time and the
  largest displacement.
- Morph weights are evaluated on the server (``morphs.apply_morphs``) and the deformed
  vertices are pushed: plain shading updates a viser mesh's vertices in place; texture and heat
  map resend a small GLB per primitive (``view.glb``).
- Several rigs (``--compare``) are laid side by side along +x, labelled, driven by the same
  sliders. The scene is Y-up (glTF), the camera looks at the faces from +Z.

viser is imported here only; this module is imported lazily by ``toporig view``.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from toporig_cli.animate.anim import target_mix
from toporig_cli.controls import BY_NAME, ICT_NAMES, to_ict_name
from toporig_cli.errors import InputError
from toporig_cli.view.glb import display_texture, heat_colors, mesh_glb
from toporig_cli.view.morphs import MorphPrimitive, apply_morphs, read_morphs
from toporig_cli.view.presets import PRESETS, preset_weights

log = logging.getLogger(__name__)

REGIONS = ("brow", "eye", "cheek", "jaw", "mouth", "nose")
SHADING = ("Texture", "Plain", "Heat map")
_ICT_INDEX = {n: i for i, n in enumerate(ICT_NAMES)}
GLB_SWAP_S = 0.5
"""Seconds an old GLB node stays after its replacement was sent (hides the client's reload)."""


@dataclass
class RigView:
    """One loaded rig: its primitives, how their targets map to ICT controls, its x offset."""

    label: str
    prims: list[MorphPrimitive]
    offset: np.ndarray  # (3,)
    mixes: list[np.ndarray] = field(default_factory=list)  # per primitive (K_p, K)
    textures: list[tuple[bytes, str] | None] = field(default_factory=list)
    handles: list[Any] = field(default_factory=list)
    kinds: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        for p in self.prims:
            self.mixes.append(target_mix(p.names))
            self.textures.append(display_texture(p.texture) if p.texture else None)

    def controls(self) -> set[str]:
        used = np.zeros(len(ICT_NAMES), bool)
        for mix in self.mixes:
            used |= mix.any(axis=0)
        return {ICT_NAMES[i] for i in np.flatnonzero(used)}

    def prim_weights(self, i: int, weights: np.ndarray) -> np.ndarray:
        """(K_p,) weights of primitive i's targets from (K,) ICT weights."""
        return self.mixes[i] @ weights


def load_rigs(paths: list[Path]) -> list[RigView]:
    """Read every rig and lay them side by side along x (gap: 20% of the widest).

    Raises:
        InputError: unreadable files, or no rig has a target named after a control.
    """
    loaded = [read_morphs(p) for p in paths]
    widths = []
    for prims in loaded:
        pts = np.concatenate([p.positions for p in prims])
        widths.append((pts.min(0), pts.max(0)))
    step = 1.2 * max(float(hi[0] - lo[0]) for lo, hi in widths)
    rigs = [RigView(label=Path(p).name, prims=prims, offset=np.array([i * step, 0.0, 0.0]))
            for i, (p, prims) in enumerate(zip(paths, loaded))]
    if not any(r.controls() for r in rigs):
        raise InputError(f"{paths[0]}: no morph target is named after an ICT/ARKit control; "
                         "nothing to drive (rig it first with `toporig rig`)")
    return rigs


class Viewer:
    """The running viewer (see the module docstring). Thread-safe ``set_weights``."""

    def __init__(self, rigs: list[RigView], host: str = "127.0.0.1", port: int = 8080,
                 verbose: bool = False, expanded: tuple[str, ...] = ("jaw",)) -> None:
        import viser

        self.rigs = rigs
        self.weights = np.zeros(len(ICT_NAMES))
        self.expression = True
        has_texture = any(t is not None for r in rigs for t in r.textures) or \
            any(p.colors is not None for r in rigs for p in r.prims)
        self.shading = "Texture" if has_texture else "Plain"
        self.last_update_s = 0.0
        self.updates = 0
        self._lock = threading.Lock()
        self._dirty = False
        self._busy = False
        self._quiet = False
        self._serial = 0
        self.server = viser.ViserServer(host=host, port=port, label="toporig view",
                                        verbose=verbose)
        self.port = self.server.get_port()
        self._setup_scene()
        self._setup_gui(has_texture, expanded)
        self.redraw()

    # -- scene -------------------------------------------------------------------------------
    def _setup_scene(self) -> None:
        s = self.server
        s.scene.set_up_direction("+y")
        pts = np.concatenate([p.positions + r.offset for r in self.rigs for p in r.prims])
        lo, hi = pts.min(0), pts.max(0)
        center, extent = (lo + hi) / 2, float(np.max(hi - lo))
        s.initial_camera.position = tuple(center + np.array([0.0, 0.0, 1.2 * extent + 1e-6]))
        s.initial_camera.look_at = tuple(center)
        s.initial_camera.up = (0.0, 1.0, 0.0)
        if len(self.rigs) > 1:
            for r in self.rigs:
                rp = np.concatenate([p.positions for p in r.prims])
                top = np.array([(rp[:, 0].min() + rp[:, 0].max()) / 2, rp[:, 1].max(),
                                rp[:, 2].max()]) + r.offset
                s.scene.add_label(f"/labels/{r.label}", r.label, position=tuple(top))
        self.center, self.extent = center, extent

    def _kind(self, rig: RigView, i: int) -> str:
        if self.shading == "Heat map":
            return "heat"
        if self.shading == "Texture" and (rig.textures[i] is not None or
                                          rig.prims[i].colors is not None):
            return "texture"
        return "plain"

    def redraw(self) -> float:
        """Evaluate every rig at the current weights and push it; returns the seconds taken."""
        t0 = time.perf_counter()
        weights = self.weights if self.expression else np.zeros_like(self.weights)
        evaluated = []
        vmax = 0.0
        for r in self.rigs:
            for i, p in enumerate(r.prims):
                w = r.prim_weights(i, weights)
                verts = apply_morphs(p.positions, p.deltas, w)
                disp = np.linalg.norm(verts - p.positions, axis=1)
                vmax = max(vmax, float(disp.max()) if len(disp) else 0.0)
                evaluated.append((r, i, p, verts, disp))
        with self.server.atomic():
            for r, i, p, verts, disp in evaluated:
                self._push(r, i, p, verts, disp, vmax)
        self.vmax = vmax
        self.last_update_s = time.perf_counter() - t0
        self.updates += 1
        if hasattr(self, "readout"):
            self.readout.content = (f"update {1000 * self.last_update_s:.0f} ms (server) · "
                                    f"max displacement {vmax:.3g}")
        return self.last_update_s

    def _push(self, r: RigView, i: int, p: MorphPrimitive, verts: np.ndarray, disp: np.ndarray,
              vmax: float) -> None:
        kind = self._kind(r, i)
        name = f"/rigs/{r.label.replace('/', '_')}/{i}"
        while len(r.handles) <= i:
            r.handles.append(None)
            r.kinds.append("")
        h = r.handles[i]
        if h is not None and r.kinds[i] != kind:
            h.remove()
            h = None
        if kind == "plain":
            if h is None:
                rgb = tuple(int(round(255 * c)) for c in p.color[:3])
                h = self.server.scene.add_mesh_simple(name, verts, p.triangles, color=rgb,
                                                      side="double", position=tuple(r.offset),
                                                      cast_shadow=False, receive_shadow=False)
            else:
                h.vertices = verts.astype(np.float32)
        else:
            data = mesh_glb(verts, p.triangles, uv=p.uv, texture=r.textures[i],
                            colors=heat_colors(disp, vmax) if kind == "heat" else
                            (p.colors if r.textures[i] is None else None),
                            base_color=p.color)
            # double-buffered: the client drops a GLB node while it parses new glb_data, so a
            # new node is added and the old one removed once the new one has had time to load
            self._serial += 1
            new = self.server.scene.add_glb(f"{name}_{self._serial}", data,
                                            position=tuple(r.offset), cast_shadow=False,
                                            receive_shadow=False)
            if h is not None:
                timer = threading.Timer(GLB_SWAP_S, h.remove)
                timer.daemon = True
                timer.start()
            h = new
        r.handles[i], r.kinds[i] = h, kind

    def request_redraw(self) -> None:
        """Redraw now, or once more after the redraw in progress (coalesces slider bursts)."""
        if self._quiet:
            return
        with self._lock:
            if self._busy:
                self._dirty = True
                return
            self._busy = True
        try:
            while True:
                self.redraw()
                with self._lock:
                    if not self._dirty:
                        self._busy = False
                        return
                    self._dirty = False
        except BaseException:
            with self._lock:
                self._busy = False
            raise

    # -- gui ---------------------------------------------------------------------------------
    def _setup_gui(self, has_texture: bool, expanded: tuple[str, ...]) -> None:
        gui = self.server.gui
        present = set().union(*(r.controls() for r in self.rigs))
        self.sliders: dict[str, Any] = {}
        with gui.add_folder("View"):
            self.toggle = gui.add_checkbox("Show expression", True,
                                           hint="Off: the neutral head, sliders kept.")
            choices = SHADING if has_texture else SHADING[1:]
            self.shading_dd = gui.add_dropdown("Shading", choices, initial_value=self.shading)
            self.readout = gui.add_markdown("")
        with gui.add_folder("Presets"):
            self.preset_dd = gui.add_dropdown("Preset", tuple(PRESETS),
                                              initial_value="Smile + blink")
            apply_btn = gui.add_button("Apply preset")
            reset_btn = gui.add_button("Reset all")
        for region in REGIONS:
            names = [n for n in ICT_NAMES if n in present and BY_NAME[n].region == region]
            if not names:
                continue
            with gui.add_folder(region.capitalize(), expand_by_default=region in expanded):
                for n in names:
                    s = gui.add_slider(n, min=0.0, max=1.0, step=0.01, initial_value=0.0)
                    s.on_update(self._slider_cb(n))
                    self.sliders[n] = s
        self.toggle.on_update(lambda _e: self._set_expression(self.toggle.value))
        self.shading_dd.on_update(lambda _e: self._set_shading(self.shading_dd.value))
        apply_btn.on_click(lambda _e: self.set_weights(preset_weights(self.preset_dd.value),
                                                       reset=True))
        reset_btn.on_click(lambda _e: self.set_weights({}, reset=True))

    def _slider_cb(self, name: str) -> Any:
        def cb(_event: Any) -> None:
            self.weights[_ICT_INDEX[name]] = float(self.sliders[name].value)
            self.request_redraw()
        return cb

    def _set_expression(self, on: bool) -> None:
        self.expression = bool(on)
        self.request_redraw()

    def _set_shading(self, mode: str) -> None:
        if mode not in SHADING:
            raise ValueError(f"unknown shading {mode!r}")
        self.shading = mode
        self.request_redraw()

    def set_weights(self, values: dict[str, float], reset: bool = False) -> float:
        """Set controls (ICT or ARKit names; unknown names are ignored with a warning), move the
        sliders to match, redraw once; returns the redraw seconds."""
        self._quiet = True
        try:
            if reset:
                self.weights[:] = 0.0
            for name, v in values.items():
                ict = to_ict_name(name)
                if ict is None:
                    log.warning("unknown control %r ignored", name)
                    continue
                self.weights[_ICT_INDEX[ict]] = float(v)
            for n, s in self.sliders.items():
                s.value = float(self.weights[_ICT_INDEX[n]])
        finally:
            self._quiet = False
        t0 = time.perf_counter()
        self.request_redraw()
        return time.perf_counter() - t0

    def set_shading(self, mode: str) -> None:
        """Programmatic shading switch (also moves the dropdown)."""
        self._quiet = True
        try:
            self.shading_dd.value = mode
        finally:
            self._quiet = False
        self._set_shading(mode)

    def close(self) -> None:
        self.server.stop()


def serve(paths: list[Path], host: str = "127.0.0.1", port: int = 8080,
          verbose: bool = False, expanded: tuple[str, ...] = ("jaw",)) -> Viewer:
    """Load the rigs and start the viewer (returns at once; the server runs in threads).
    ``expanded``: regions whose slider folders start open."""
    return Viewer(load_rigs(paths), host=host, port=port, verbose=verbose, expanded=expanded)
