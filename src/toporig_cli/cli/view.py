"""``toporig view RIGGED.glb [--compare OTHER.glb ...]``: a local browser viewer with sliders.

viser (the ``view`` extra) is imported only when the command runs, so ``toporig --help`` stays
fast and works without it.
"""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path
from typing import Annotated

import typer

from toporig_cli.cli.app import app
from toporig_cli.cli.common import console, console_err
from toporig_cli.errors import InputError, Interrupted, ToporigError

MISSING_VISER = ("`toporig view` needs the optional viser package: "
                 "pip install \"toporig-cli[view]\" (or pip install \"viser>=1.0\")")


class ViewerMissing(ToporigError):
    """The ``view`` extra (viser) is not installed."""

    exit_code = 7


@app.command("view")
def view_cli(
    rigged: Annotated[Path, typer.Argument(help="A rigged .glb/.gltf (from `toporig rig`).",
                                           dir_okay=False)],
    compare: Annotated[list[Path] | None, typer.Option(
        "--compare", help="Another rig of the same head, shown beside it (repeatable).",
        dir_okay=False)] = None,
    port: Annotated[int, typer.Option(help="Port to serve on (the next free one if taken).",
                                      min=1, max=65535)] = 8080,
    host: Annotated[str, typer.Option(
        help="Address to bind; the default serves this machine only.")] = "127.0.0.1",
) -> None:
    """Serve a local page (viser, three.js, works offline) showing RIGGED with one slider per
    control, grouped by region, plus presets (smile + blink, surprise, disgust, visemes), a reset
    button, a neutral/expression toggle, texture / plain / displacement heat-map shading and
    side-by-side comparison with --compare rigs. Weights are evaluated on the server. Open the
    printed URL in a browser; Ctrl-C stops the server.

    Example: toporig view head_rigged.glb --compare head_transfer.glb --port 8080
    """
    if importlib.util.find_spec("viser") is None:
        # printed here, not raised as a ToporigError: app.main() renders error text as rich
        # markup, which swallows "[view]"; and it drops typer.Exit codes (standalone_mode=False)
        console_err.print(f"error: {MISSING_VISER}", markup=False, highlight=False,
                          soft_wrap=True)
        raise SystemExit(ViewerMissing.exit_code)
    paths = [rigged, *(compare or [])]
    for p in paths:
        if not p.is_file():
            raise InputError(f"{p}: file not found")
    if host not in ("127.0.0.1", "localhost", "::1"):
        console_err.print(f"[yellow]warning:[/] serving on {host}: other machines can reach the "
                          "viewer", highlight=False)
    from toporig_cli.view.server import serve

    viewer = serve(paths, host=host, port=port)
    console.print(f"toporig view: http://{host}:{viewer.port}  ({len(paths)} rig(s), "
                  f"{sum(len(p.triangles) for r in viewer.rigs for p in r.prims)} triangles, "
                  f"first update {1000 * viewer.last_update_s:.0f} ms); Ctrl-C to stop",
                  highlight=False)
    try:
        while True:
            time.sleep(1.0)
    except (KeyboardInterrupt, Interrupted):  # Ctrl-C (or SIGTERM) is how the viewer stops
        pass
    finally:
        viewer.close()
