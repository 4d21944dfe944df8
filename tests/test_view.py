"""``toporig view``: morph reading/evaluation, presets, the missing-extra message, and the real
viewer in headless Chromium (tools/browser/drive.mjs, playwright-core + Debian's chromium)."""

from __future__ import annotations

import importlib.util
import io
import json
import os
import shutil
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rig_assets import head_targets, make_rigged_head, uv_sphere
from toporig_cli.animate.anim import target_mix
from toporig_cli.cli.app import app
from toporig_cli.controls import ICT_NAMES
from toporig_cli.view.morphs import apply_morphs, displacement, read_morphs
from toporig_cli.view.presets import PRESETS, preset_weights

ROOT = Path(__file__).resolve().parents[1]
DRIVER = ROOT / "tools" / "browser" / "drive.mjs"
CHROMIUM = os.environ.get("CHROMIUM", "/usr/bin/chromium")


@pytest.fixture(scope="module")
def rigged(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_rigged_head(tmp_path_factory.mktemp("view") / "head.glb", 24, 32)


def test_apply_morphs_matches_naive_sum() -> None:
    rng = np.random.default_rng(1)
    base = rng.normal(size=(50, 3)).astype(np.float32)
    deltas = rng.normal(size=(12, 50, 3)).astype(np.float32)
    for w in (np.zeros(12), np.eye(12)[3] * 0.7, rng.uniform(0, 1, 12)):
        naive = base.astype(np.float64).copy()
        for k in range(12):
            for v in range(50):
                naive[v] += w[k] * deltas[k, v]
        np.testing.assert_allclose(apply_morphs(base, deltas, w), naive, atol=1e-5)
    np.testing.assert_allclose(displacement(deltas, np.eye(12)[0]),
                               np.linalg.norm(deltas[0], axis=1), rtol=1e-6)
    with pytest.raises(ValueError):
        apply_morphs(base, deltas, np.zeros(11))


def test_read_morphs_round_trip(rigged: Path) -> None:
    (prim,) = read_morphs(rigged)
    pos, tri, uv = uv_sphere(24, 32)
    np.testing.assert_allclose(prim.positions, pos, atol=1e-5)
    np.testing.assert_array_equal(prim.triangles, tri)
    np.testing.assert_allclose(prim.deltas, head_targets(pos), atol=1e-5)
    assert prim.names == ICT_NAMES
    assert prim.texture is not None and prim.uv is not None


def test_presets_and_target_mix() -> None:
    w = preset_weights("Surprise")
    assert w["browInnerUp_L"] == w["browInnerUp_R"] == 0.9 and w["jawOpen"] == 0.45
    assert all(preset_weights(n) for n in PRESETS)
    assert any(n.startswith("Viseme") for n in PRESETS)
    mix = target_mix(["browInnerUp", "eyeBlinkLeft", "jawOpen", "tongueOut", "foo"])
    weights = np.zeros(len(ICT_NAMES))
    weights[[ICT_NAMES.index("browInnerUp_L"), ICT_NAMES.index("eyeBlink_L")]] = [1.0, 0.5]
    np.testing.assert_allclose(mix @ weights, [0.5, 0.5, 0, 0, 0])


def test_missing_viser_is_one_clear_line(rigged: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "viser" else real(name, *a))
    res = CliRunner().invoke(app, ["view", str(rigged)])
    assert res.exit_code != 0
    assert "pip install \"toporig-cli[view]\"" in res.output
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parent)}
    code = ("import importlib.util, sys; f = importlib.util.find_spec; "
            "importlib.util.find_spec = lambda n, *a: None if n == 'viser' else f(n, *a); "
            "from toporig_cli.cli.app import main; sys.argv = ['toporig', 'view', sys.argv[1]]; "
            "main()")
    proc = subprocess.run(["python", "-c", code, str(rigged)], capture_output=True, text=True,
                          env=env, timeout=60)
    assert proc.returncode != 0
    assert proc.stderr.strip().count("\n") == 0 and "toporig-cli[view]" in proc.stderr


def test_cli_does_not_import_viser() -> None:
    proc = subprocess.run(["python", "-c", "import sys, toporig_cli.cli.app; "
                           "print('viser' in sys.modules)"], capture_output=True, text=True,
                          timeout=60)
    assert proc.stdout.strip() == "False", proc.stderr


@pytest.mark.skipif(importlib.util.find_spec("viser") is None, reason="viser not installed")
def test_viewer_compare_presets_and_shading(rigged: Path, tmp_path: Path) -> None:
    from toporig_cli.view.server import serve

    other = make_rigged_head(tmp_path / "arkit.glb", 24, 32, textured=False,
                             names=tuple(n if n != "browInnerUp_L" else "browInnerUpLeft"
                                         for n in ICT_NAMES))
    viewer = serve([rigged, other], port=_free_port())
    try:
        a, b = viewer.rigs
        assert b.offset[0] > 20.0 * 1.19 and a.offset[0] == 0  # sphere width 20, 20% gap
        assert set(viewer.sliders) == set(ICT_NAMES)
        assert [k for k in ("Texture", "Plain", "Heat map") if k == viewer.shading] == ["Texture"]
        assert b.kinds == ["plain"] and a.kinds == ["texture"]  # b has no texture
        viewer.set_weights(preset_weights("Surprise"), reset=True)
        assert viewer.sliders["browInnerUp_R"].value == pytest.approx(0.9)
        assert viewer.vmax > 0
        viewer.set_shading("Heat map")
        assert a.kinds == b.kinds == ["heat"]
        viewer.set_weights({}, reset=True)
        assert viewer.vmax == 0 and not viewer.weights.any()
        viewer.set_weights({"jawOpen": 1.0})
        moved = viewer.vmax
        viewer._set_expression(False)
        assert viewer.vmax == 0 and viewer.weights[ICT_NAMES.index("jawOpen")] == 1.0
        viewer._set_expression(True)
        assert viewer.vmax == pytest.approx(moved)
    finally:
        viewer.close()


@pytest.mark.skipif(importlib.util.find_spec("viser") is None, reason="viser not installed")
def test_view_command_serves_and_stops(rigged: Path, tmp_path: Path) -> None:
    import signal
    import urllib.request

    port = _free_port()
    proc = subprocess.Popen(["toporig", "view", str(rigged), "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert proc.stdout is not None
        deadline = time.time() + 60
        line = ""
        while time.time() < deadline and "toporig view: http" not in line:
            line = proc.stdout.readline()
            assert line or proc.poll() is None, "toporig view exited early"
        assert f"http://127.0.0.1:{port}" in line, line
        page = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=20).read()
        assert b"<html" in page.lower()
    finally:
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=30)
    assert rc == 0


def test_view_refuses_a_mesh_without_targets(tmp_path: Path) -> None:
    from toporig_cli.core.asset import Asset, Primitive
    from toporig_cli.export.gltf import write_gltf

    pos, tri, uv = uv_sphere(8, 8)
    asset = Asset(path=tmp_path / "src.obj", format="obj",
                  primitives=[Primitive(positions=pos, triangles=tri, uv=uv)])
    plain = tmp_path / "plain.glb"
    write_gltf(asset, [np.zeros((0, len(pos), 3))], [], plain)
    from toporig_cli.errors import InputError
    from toporig_cli.view.server import load_rigs

    with pytest.raises(InputError, match="no morph target"):
        load_rigs([plain])


# -- the real viewer in a real browser ---------------------------------------------------------

def _browser_skip_reason() -> str | None:
    try:
        import viser  # noqa: F401
    except ImportError:
        return "viser is not installed (pip install \"toporig-cli[view]\")"
    if shutil.which("node") is None:
        return "node is not installed"
    if not Path(CHROMIUM).exists():
        return f"no Chromium at {CHROMIUM} (apt-get install chromium)"
    if not (ROOT / "tools" / "browser" / "node_modules" / "playwright-core").is_dir():
        return "playwright-core is not installed (npm ci --prefix tools/browser)"
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Browser:
    """The JSON-lines driver of tools/browser/drive.mjs."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen(["node", str(DRIVER)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                     text=True, cwd=DRIVER.parent,
                                     env={**os.environ, "CHROMIUM": CHROMIUM})

    def __call__(self, cmd: str, **kw: object) -> dict:
        assert self.proc.stdin and self.proc.stdout
        self.proc.stdin.write(json.dumps({"cmd": cmd, **kw}) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        assert line, f"browser driver died during {cmd}"
        res = json.loads(line)
        assert res["ok"], res
        if os.environ.get("TOPORIG_BROWSER_TRACE"):
            print(f"browser {cmd}: {res.get('ms', '')} ms {res.get('shots', '')}", flush=True)
        return res

    def close(self) -> None:
        try:
            self("close")
        finally:
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def _image(path: Path) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(path.read_bytes())).convert("RGB"), np.int16)


def _silhouette(img: np.ndarray) -> tuple[int, int, int, int]:
    """Bounding box (y0, y1, x0, x1) of non-background pixels (the background is near white)."""
    mask = (np.abs(img - 255).sum(axis=2) > 60)
    ys, xs = np.nonzero(mask)
    assert len(ys) > 500, "the head was not rendered"
    return int(ys.min()), int(ys.max()), int(xs.min()), int(xs.max())


DISMISS = ("document.querySelectorAll('.mantine-Notification-closeButton, "
           "[class*=Notification] button').forEach(b => b.click())")


@pytest.mark.skipif(_browser_skip_reason() is not None, reason=str(_browser_skip_reason()))
def test_viewer_in_headless_chromium(rigged: Path, tmp_path: Path) -> None:
    from toporig_cli.view.server import serve

    viewer = serve([rigged], port=_free_port())
    browser = Browser()
    try:
        assert viewer.server.get_port() == viewer.port
        t0 = time.perf_counter()
        browser("open", url=f"http://127.0.0.1:{viewer.port}/", width=800, height=560)
        browser("wait_canvas", timeout_ms=60000)
        browser("eval", js=DISMISS)
        clip = {"x": 0, "y": 0, "width": 460, "height": 560}  # left of the GUI panel
        browser("wait_stable", path=str(tmp_path / "neutral.png"), clip=clip, interval_ms=500,
                timeout_ms=60000)
        before = _image(tmp_path / "neutral.png")
        y0, y1, x0, x1 = _silhouette(before)
        h, w = y1 - y0, x1 - x0
        assert h > 100 and w > 100, (h, w)
        # move jawOpen through the viewer's slider state (what a slider drag calls)
        viewer.sliders["jawOpen"].value = 1.0
        for _ in range(50):
            if viewer.weights[ICT_NAMES.index("jawOpen")] == 1.0:
                break
            time.sleep(0.05)
        assert viewer.weights[ICT_NAMES.index("jawOpen")] == 1.0
        browser("wait_change", clip=clip, path=str(tmp_path / "changed.png"), timeout_ms=30000)
        browser("wait_stable", path=str(tmp_path / "jaw.png"), clip=clip, interval_ms=500,
                timeout_ms=60000)
        after = _image(tmp_path / "jaw.png")
        diff = np.abs(after - before).sum(axis=2) > 30
        mouth = diff[y0 + int(0.6 * h):min(y1 + int(0.4 * h), diff.shape[0]),
                     x0 + w // 4:x1 - w // 4]
        top = diff[y0:y0 + int(0.3 * h), x0 + w // 4:x1 - w // 4]
        assert mouth.mean() > 0.05, f"mouth region barely changed ({mouth.mean():.3f})"
        assert top.mean() < 0.2 * mouth.mean(), (top.mean(), mouth.mean())
        assert time.perf_counter() - t0 < 110
    finally:
        browser.close()
        viewer.close()
