"""Blender reads what toporig writes: a rig of examples/head.glb and its animation, imported with
Blender's own glTF importer (headless, ``blender -b --factory-startup``). CI installs Debian's
blender (``.ci/run``); elsewhere these skip with a reason."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from toporig_cli.cli.app import app

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "head.glb"
pytestmark = pytest.mark.skipif(shutil.which("blender") is None,
                                reason="blender is not installed (Debian: apt-get install "
                                       "blender python3-numpy)")

PRELUDE = """
import bpy, json, sys
import numpy
if not hasattr(numpy, "bool"):  # Debian's Blender 3.4 importer still says np.bool (numpy 1.24)
    numpy.bool = bool
bpy.ops.wm.read_factory_settings(use_empty=True)
argv = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.import_scene.gltf(filepath=argv[0])
"""

RIG_REPORT = PRELUDE + """
probe = json.load(open(argv[1]))
out = {}
for ob in bpy.data.objects:
    if ob.type != "MESH":
        continue
    me = ob.data
    info = {"vertices": len(me.vertices), "materials": [], "keys": [], "moves": {}}
    for m in me.materials:
        nodes = m.node_tree.nodes if m is not None and m.use_nodes else []
        info["materials"].append({"name": m.name if m else None, "images": [
            n.image.name for n in nodes if n.type == "TEX_IMAGE" and n.image is not None]})
    keys = me.shape_keys
    if keys is not None:
        info["keys"] = [k.name for k in keys.key_blocks]
        mw = ob.matrix_world
        basis = numpy.array([tuple(mw @ v.co) for v in keys.key_blocks[0].data])
        for side, points in probe["points"].items():
            p = numpy.asarray(points, float)
            p = numpy.c_[p[:, 0], -p[:, 2], p[:, 1]]  # glTF Y-up -> Blender Z-up
            d2 = ((basis[None] - p[:, None]) ** 2).sum(-1)
            near = d2.argmin(1)
            if numpy.sqrt(d2.min(1)).max() > probe["tolerance"]:
                continue
            for name in probe["keys"]:
                kb = keys.key_blocks.get(name + side)
                if kb is not None:
                    co = numpy.array([tuple(mw @ kb.data[int(i)].co) for i in near])
                    info["moves"][name + side] = float(
                        numpy.linalg.norm(co - basis[near], axis=1).max())
    out[ob.name] = info
json.dump(out, open(argv[2], "w"))
"""

ANIM_REPORT = PRELUDE + """
scene = bpy.context.scene
out = {}
for ob in bpy.data.objects:
    keys = getattr(ob.data, "shape_keys", None)
    if keys is None:
        continue
    act = keys.animation_data.action if keys.animation_data else None
    values = {}
    if act is not None:
        frames = sorted({k.co[0] for fc in act.fcurves for k in fc.keyframe_points})
        for f in frames:
            scene.frame_set(int(round(f)))
            values[str(round(f, 3))] = {k.name: k.value for k in keys.key_blocks
                                         if k.name in ("jawOpen", "eyeLookDown_L")}
    out[ob.name] = {"action": act.name if act else None, "values": values}
json.dump(out, open(argv[1], "w"))
"""


def _blender(script: str, *args: Path, tmp: Path) -> dict:
    path = tmp / "blender_script.py"
    path.write_text(script)
    report = tmp / "blender_report.json"
    proc = subprocess.run(["blender", "-b", "--factory-startup", "--python", str(path), "--",
                           *map(str, args), str(report)], capture_output=True, text=True,
                          timeout=300)
    assert report.is_file(), proc.stdout[-3000:] + proc.stderr[-3000:]
    return json.loads(report.read_text())


@pytest.fixture(scope="module")
def rigged(tmp_path_factory: pytest.TempPathFactory):
    """examples/head.glb rigged by the bundled weights (real detection), and its RigResult."""
    from toporig_cli.io import load_asset
    from toporig_cli.export.rig_run import write_rig
    from toporig_cli.rig.pipeline import rig_asset

    out = tmp_path_factory.mktemp("blender") / "head_rigged.glb"
    asset = load_asset(EXAMPLE)
    result = rig_asset(asset)
    write_rig(asset, result, out, validate=False)
    return out, result


def _upper_lids(result) -> dict[str, list]:
    """Per eye ("_L"/"_R"), skin vertices of the upper lid: within 1.4 radii of the eyeball
    centre, above and in front of it, not the eye's own vertices."""
    v, up, fwd = result.welded.vertices, result.landmarks.up, result.landmarks.forward
    eye_ids = set(result.eye_vertices.tolist())
    lids = {}
    for e in result.info["eyes"]:
        c, r = np.asarray(e["center"]), e["radius"]
        rel = v - c
        pick = np.flatnonzero((np.linalg.norm(rel, axis=1) < 1.4 * r) & (rel @ up > 0.45 * r)
                              & (rel @ fwd > 0.5 * r))
        pick = [i for i in pick.tolist() if i not in eye_ids]
        assert pick, e
        lids["_L" if e["side"] == "left" else "_R"] = v[pick].tolist()
    return lids


def test_blender_imports_the_rig(rigged, tmp_path: Path):
    """The skin keeps its material and gets Basis + the 53 targets as shape keys, in order; the
    inserted parts come with their own materials; eyeLook moves the upper lid (lid follow:
    fails until the prior's eyeLook skin motion is wired into the rig)."""
    out, result = rigged
    probe = tmp_path / "probe.json"
    probe.write_text(json.dumps({"points": _upper_lids(result), "tolerance": 1e-3,
                                 "keys": ["eyeLookDown", "eyeLookUp"]}))
    objects = _blender(RIG_REPORT, out, probe, tmp=tmp_path)
    skin = [o for o in objects.values() if o["vertices"] >= len(result.welded.vertices) - 10
            and o["keys"]]
    assert len(skin) == 1, {k: (o["vertices"], len(o["keys"])) for k, o in objects.items()}
    skin = skin[0]
    assert skin["keys"] == ["Basis", *result.names] and len(result.names) == 53
    assert [m["name"] for m in skin["materials"]] == ["head"]  # the input's own material
    extra_materials = {m["name"].split(".")[0] for o in objects.values() if o is not skin
                       for m in o["materials"]}
    assert {x.name for x in result.extras} <= extra_materials
    for side in ("_L", "_R"):
        radius = next(e["radius"] for e in result.info["eyes"]
                      if ("_L" if e["side"] == "left" else "_R") == side)
        for key in ("eyeLookDown", "eyeLookUp"):
            moved = skin["moves"].get(key + side)
            assert moved is not None, (key + side, skin["moves"])
            assert moved > 0.05 * radius, f"{key}{side} moves the upper lid {moved:.4f}"


def test_blender_plays_the_animation(rigged, tmp_path: Path):
    """toporig animate on the rig: Blender puts the action on the shape keys and, evaluated at
    each key frame, the shape-key values are the capture's (jawOpen 0, 1, 0.25 at 0, 0.5, 1 s;
    24 fps scene)."""
    out, _ = rigged
    cap = tmp_path / "take.json"
    cap.write_text(json.dumps({"times": [0.0, 0.5, 1.0],
                               "weights": {"jawOpen": [0, 1, 0.25],
                                           "eyeLookDown_L": [0.5, 0, 1]}}))
    anim = tmp_path / "anim.glb"
    res = CliRunner().invoke(app, ["animate", str(out), str(cap), "-o", str(anim)])
    assert res.exit_code == 0, res.output
    objects = _blender(ANIM_REPORT, anim, tmp=tmp_path)
    animated = [o for o in objects.values() if o["action"] is not None]
    assert animated, objects
    for o in animated:  # the skin and the inserted parts play the same curves
        frames = sorted(o["values"], key=float)
        assert [float(f) for f in frames] == pytest.approx([0.0, 12.0, 24.0], abs=0.01)
        jaw = [o["values"][f]["jawOpen"] for f in frames]
        assert jaw == pytest.approx([0.0, 1.0, 0.25], abs=1e-4)
        look = [o["values"][f]["eyeLookDown_L"] for f in frames]
        assert look == pytest.approx([0.5, 0.0, 1.0], abs=1e-4)
    skin_keys = max(len(o["values"][min(o["values"], key=float)]) for o in animated)
    assert skin_keys == 2


def test_blender_shows_the_inserted_iris(tmp_path: Path):
    """An inserted eyeball's material reaches Blender with its iris texture (an image node),
    beside the head's own material."""
    from rig_assets import uv_sphere

    from toporig_cli.core.asset import Asset, Material, Primitive
    from toporig_cli.export.gltf import write_gltf
    from toporig_cli.rig.eyeball import eyeball_mesh

    pos, tri, uv = uv_sphere(24, 32)
    asset = Asset(path=tmp_path / "head.obj", format="obj",
                  primitives=[Primitive(positions=pos, triangles=tri, uv=uv, material=0)],
                  materials=[Material(name="skin", base_color=(0.9, 0.7, 0.6, 1.0))])
    up, fwd = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    balls = []
    for side, x in (("L", 3.0), ("R", -3.0)):
        ball = eyeball_mesh(np.array([x, 3.0, 7.0]), 1.2, fwd, up)
        ball.name = f"eyeball_{side}"
        ball.deltas = np.zeros((1, len(ball.positions), 3), np.float32)
        balls.append(ball)
    out = tmp_path / "eyes.glb"
    write_gltf(asset, [np.zeros((1, len(pos), 3))], ["eyeLookUp_L"], out, extra_primitives=balls)
    probe = tmp_path / "probe.json"
    probe.write_text(json.dumps({"points": {}, "tolerance": 1e-3, "keys": []}))
    objects = _blender(RIG_REPORT, out, probe, tmp=tmp_path)
    materials = {m["name"].split(".")[0]: m["images"] for o in objects.values()
                 for m in o["materials"]}
    assert "skin" in materials
    for side in ("L", "R"):
        assert len(materials[f"eyeball_{side}"]) == 1, materials
