"""``toporig view`` update latency on a 100k-face head, and the example screenshot.

Head: the code-built sphere head of tests/rig_assets.py at 224 x 224 (100,352 triangles,
50,625 vertices, 53 targets, a 256 px texture). Prints, per shading mode (plain: viser mesh
vertices updated in place; texture and heat map: one GLB resent per update):
- server: seconds from a slider change to the messages being queued (apply_morphs, normals and
  GLB encoding where needed), median over a sweep of jawOpen values, one slider moved and a
  10-control preset;
- browser: seconds from the change until headless Chromium (SwiftShader software WebGL, so a
  pessimistic bound; a GPU browser renders 100k faces in a few ms) shows different pixels,
  polled by screenshots (each screenshot itself costs ~0.1-1 s here, so this is coarse).

With ``--screenshot RIG.glb [--compare OTHER.glb]`` it also writes examples/viewer.png: the
given rig(s) with a few sliders moved.

Run: python benchmarks/bench_view.py [--skip-browser] [--screenshot RIG.glb ...]
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from rig_assets import make_rigged_head  # noqa: E402
from test_view import DISMISS, Browser  # noqa: E402

from toporig_cli.view.server import serve  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def server_latency(viewer, mode: str, n: int = 15) -> dict[str, float]:
    viewer.set_shading(mode)
    one, preset = [], []
    for i in range(n):
        one.append(viewer.set_weights({"jawOpen": (i % 10) / 10 + 0.05}, reset=True))
    mix = {"jawOpen": 0.3, "mouthSmile_L": 0.5, "mouthSmile_R": 0.5, "eyeBlink_L": 1,
           "eyeBlink_R": 1, "browInnerUp_L": 0.4, "browInnerUp_R": 0.4, "noseSneer_L": 0.2,
           "noseSneer_R": 0.2, "cheekSquint_L": 0.3}
    for i in range(n):
        preset.append(viewer.set_weights({k: v * (0.5 + (i % 5) / 10) for k, v in mix.items()},
                                         reset=True))
    return {"one_slider_s": statistics.median(one), "ten_controls_s": statistics.median(preset)}


def browser_latency(viewer, browser: Browser, mode: str, n: int = 3) -> dict[str, float]:
    """Median seconds from a slider change to (a) the page receiving the update over the
    websocket, (b) the rendered pixels changing (coarse: screenshot polling)."""
    viewer.set_shading(mode)
    clip = {"x": 0, "y": 0, "width": 900, "height": 800}
    browser("wait_stable", clip=clip, interval_ms=400, timeout_ms=240000)
    arrive, pixels = [], []
    for i in range(n):
        t_ms = time.time() * 1000
        t0 = time.perf_counter()
        viewer.set_weights({"jawOpen": 0.2 + 0.2 * i}, reset=True)
        res = browser("wait_change", clip=clip, timeout_ms=240000, poll_ms=5)
        assert res["changed"], "no change seen"
        pixels.append(time.perf_counter() - t0)
        big = [f for f in browser("ws_frames", since=t_ms)["frames"] if f[1] > 10000]
        if big:
            arrive.append((big[-1][0] - t_ms) / 1000)
        browser("wait_stable", clip=clip, interval_ms=400, timeout_ms=240000)
    return {"websocket_s": statistics.median(arrive) if arrive else float("nan"),
            "pixels_s": statistics.median(pixels)}


def screenshot(paths: list[Path], out: Path) -> None:
    viewer = serve(paths, port=_port(), expanded=("brow", "cheek", "jaw"))
    browser = Browser()
    try:
        browser("open", url=f"http://127.0.0.1:{viewer.port}/", width=1400, height=1000)
        browser("wait_canvas", timeout_ms=60000)
        browser("eval", js=DISMISS)
        viewer.set_weights({"jawOpen": 0.3, "mouthSmile_L": 0.8, "mouthSmile_R": 0.8,
                            "mouthUpperUp_L": 0.3, "eyeBlink_L": 0.6, "browInnerUp_L": 0.7,
                            "browInnerUp_R": 0.7, "cheekSquint_L": 0.4, "cheekSquint_R": 0.4})
        browser("wait_stable", path=str(out), interval_ms=800, timeout_ms=90000)
    finally:
        browser.close()
        viewer.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--skip-browser", action="store_true")
    ap.add_argument("--screenshot-only", action="store_true")
    ap.add_argument("--screenshot", type=Path, default=None)
    ap.add_argument("--compare", type=Path, action="append", default=[])
    ap.add_argument("--out", type=Path, default=ROOT / "examples" / "viewer.png")
    args = ap.parse_args()
    results: dict[str, object] = {}
    if args.screenshot_only:
        screenshot([args.screenshot, *args.compare], args.out)
        print("wrote", args.out)
        return
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        head = make_rigged_head(Path(tmp) / "head100k.glb", 224, 224)
        results["build_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        viewer = serve([head], port=_port())
        results["load_s"] = time.perf_counter() - t0
        p = viewer.rigs[0].prims[0]
        results["triangles"], results["vertices"] = len(p.triangles), len(p.positions)
        try:
            for mode in ("Plain", "Texture", "Heat map"):
                results[f"server_{mode}"] = server_latency(viewer, mode)
                print(mode, results[f"server_{mode}"], flush=True)
            if not args.skip_browser:
                browser = Browser()
                try:
                    browser("open", url=f"http://127.0.0.1:{viewer.port}/", width=1280,
                            height=800)
                    browser("wait_canvas", timeout_ms=60000)
                    browser("eval", js=DISMISS)
                    for mode in ("Plain", "Texture"):
                        results[f"browser_{mode}"] = browser_latency(viewer, browser, mode)
                        print(mode, "browser", results[f"browser_{mode}"], flush=True)
                finally:
                    browser.close()
        finally:
            viewer.close()
    print(json.dumps(results, indent=1))
    if args.screenshot:
        screenshot([args.screenshot, *args.compare], args.out)
        print("wrote", args.out)


if __name__ == "__main__":
    main()
