"""Test assets built in code (nothing binary is committed).

- :func:`make_glb`: two meshes under nested node transforms. Mesh "head" has two primitives
  (a cylinder split in halves, so the border vertices are duplicated across primitives, and a
  UV seam where the cylinder closes); mesh "cap" hangs under a rotated/scaled parent via a
  ``matrix`` child. Options add an existing morph target with a weights animation, a skin,
  an embedded or external texture, KHR_mesh_quantization attributes and a sparse accessor.
- :func:`make_obj`: quads, a pentagon, two materials, shared ``v`` with different ``vt``
  (a UV seam), an .mtl and a PNG texture.
- :func:`make_ply`: binary (little/big endian) or ascii, vertex colors and UVs, quads.
"""

from __future__ import annotations

import base64
import io
import json
import struct
from pathlib import Path

import numpy as np


def png_bytes(size: int = 4, color: tuple[int, int, int] = (200, 120, 90)) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (size, size), color).save(buf, format="PNG")
    return buf.getvalue()


def cylinder(nu: int = 8, nv: int = 4, u0: float = 0.0, u1: float = 1.0, radius: float = 1.0,
             height: float = 2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A cylinder patch from angle fraction u0 to u1 as a (nu+1) x (nv+1) vertex grid.

    Returns positions (N, 3), uv (N, 2), normals (N, 3), triangles (F, 3). With u0=0, u1=1
    the last column repeats the first one's positions with u=1 instead of 0 (a UV seam).
    """
    u = np.linspace(u0, u1, nu + 1)
    v = np.linspace(0.0, 1.0, nv + 1)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    ang = 2 * np.pi * uu.reshape(-1)
    pos = np.c_[radius * np.cos(ang), height * vv.reshape(-1), radius * np.sin(ang)]
    if np.isclose(u1 - u0, 1.0):
        pos[-(nv + 1):] = pos[:nv + 1]  # exact copies across the seam
    nrm = np.c_[np.cos(ang), np.zeros_like(ang), np.sin(ang)]
    uv = np.c_[uu.reshape(-1), 1.0 - vv.reshape(-1)]
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a = (i * (nv + 1) + j).reshape(-1)
    b, c, d = a + nv + 1, a + nv + 2, a + 1
    tri = np.concatenate([np.c_[a, d, c], np.c_[a, c, b]])
    return pos, uv, nrm, tri.astype(np.int64)


def split_cylinder(nu: int = 8, nv: int = 3) -> list[tuple[np.ndarray, ...]]:
    """A closed cylinder (UV seam at u=0/1) cut into two primitives by angle; the vertices of
    the two cut lines are duplicated across the primitives. [(pos, uv, nrm, tri)] * 2."""
    pos, uv, nrm, tri = cylinder(nu, nv)
    col = (np.arange(len(tri)) % (nu * nv)) // nv
    out = []
    for mask in (col < nu // 2, col >= nu // 2):
        used = np.unique(tri[mask])
        remap = np.full(len(pos), -1)
        remap[used] = np.arange(len(used))
        out.append((pos[used], uv[used], nrm[used], remap[tri[mask]]))
    return out


class GltfBuilder:
    """Minimal hand-rolled glTF assembly (independent of the code under test)."""

    def __init__(self) -> None:
        self.doc: dict = {"asset": {"version": "2.0", "generator": "toporig tests"},
                          "bufferViews": [], "accessors": [], "meshes": [], "nodes": []}
        self.blob = bytearray()

    def view(self, data: bytes, target: int | None = None, stride: int | None = None) -> int:
        self.blob += b"\x00" * ((-len(self.blob)) % 4)
        view = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data)}
        if target:
            view["target"] = target
        if stride:
            view["byteStride"] = stride
        self.blob += data
        self.doc["bufferViews"].append(view)
        return len(self.doc["bufferViews"]) - 1

    def accessor(self, arr: np.ndarray, kind: str, ctype: int = 5126, normalized: bool = False,
                 target: int | None = 34962, minmax: bool = False) -> int:
        dt = {5126: "<f4", 5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5125: "<u4"}
        a = np.ascontiguousarray(arr).astype(dt[ctype])
        n = len(a)
        flat = a.reshape(n, -1)
        width = flat.shape[1]
        raw = flat
        if ctype in (5120, 5121, 5122, 5123) and target == 34962:
            # vertex attributes: each element must be 4-byte aligned -> pad columns
            esize = np.dtype(dt[ctype]).itemsize * width
            pad = (-esize) % 4 // np.dtype(dt[ctype]).itemsize
            raw = np.c_[flat, np.zeros((n, pad), flat.dtype)] if pad else flat
        stride = raw.shape[1] * raw.itemsize if raw is not flat else None
        acc = {"bufferView": self.view(np.ascontiguousarray(raw).tobytes(), target, stride),
               "componentType": ctype, "count": n, "type": kind}
        if normalized:
            acc["normalized"] = True
        if minmax:
            acc["min"] = flat.min(0).tolist()
            acc["max"] = flat.max(0).tolist()
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def sparse_accessor(self, base: np.ndarray, idx: np.ndarray, values: np.ndarray,
                        minmax: bool = True) -> int:
        """A float VEC3 accessor = base with rows ``idx`` replaced by ``values``."""
        full = base.astype(np.float32).copy()
        full[idx] = values
        acc = {"bufferView": self.view(base.astype("<f4").tobytes(), 34962),
               "componentType": 5126, "count": len(base), "type": "VEC3",
               "sparse": {"count": len(idx),
                          "indices": {"bufferView": self.view(idx.astype("<u2").tobytes()),
                                      "componentType": 5123},
                          "values": {"bufferView": self.view(values.astype("<f4").tobytes())}}}
        if minmax:
            acc["min"], acc["max"] = full.min(0).tolist(), full.max(0).tolist()
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def glb(self) -> bytes:
        doc = dict(self.doc)
        doc["buffers"] = [{"byteLength": len(self.blob)}]
        js = json.dumps(doc).encode()
        js += b" " * ((-len(js)) % 4)
        blob = bytes(self.blob) + b"\x00" * ((-len(self.blob)) % 4)
        body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack(
            "<II", len(blob), 0x004E4942) + blob
        return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body

    def gltf(self, bin_name: str | None = None) -> tuple[bytes, bytes]:
        """(.gltf JSON, .bin bytes); the buffer is a data: URI when ``bin_name`` is None."""
        doc = dict(self.doc)
        if bin_name is None:
            uri = "data:application/octet-stream;base64," + base64.b64encode(
                bytes(self.blob)).decode()
        else:
            uri = bin_name
        doc["buffers"] = [{"byteLength": len(self.blob), "uri": uri}]
        return json.dumps(doc, indent=1).encode(), bytes(self.blob)


def head_nodes() -> tuple[list[dict], np.ndarray, np.ndarray]:
    """Node list of make_glb and the world matrices of node 1 (head) and node 3 (cap)."""
    q = np.array([0.0, np.sin(np.pi / 8), 0.0, np.cos(np.pi / 8)])  # 45 deg about +Y
    root = {"name": "root", "translation": [0.5, -1.0, 2.0], "rotation": q.tolist(),
            "scale": [2.0, 2.0, 2.0], "children": [1, 2]}
    head = {"name": "head", "mesh": 0, "translation": [0.0, 0.25, 0.0]}
    mid = {"name": "mid", "rotation": [np.sin(np.pi / 6), 0, 0, np.cos(np.pi / 6)],
           "scale": [1.0, 0.5, 1.5], "children": [3]}
    cap_m = np.array([[1, 0, 0, 0.1], [0, 0, -1, 2.2], [0, 1, 0, -0.3], [0, 0, 0, 1.0]])
    cap = {"name": "cap", "mesh": 1, "matrix": cap_m.T.reshape(-1).tolist()}
    nodes = [root, head, mid, cap]

    def trs(n: dict) -> np.ndarray:
        if "matrix" in n:
            return np.asarray(n["matrix"]).reshape(4, 4).T
        x, y, z, w = n.get("rotation", [0, 0, 0, 1])
        r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        m = np.eye(4)
        m[:3, :3] = r @ np.diag(n.get("scale", [1, 1, 1]))
        m[:3, 3] = n.get("translation", [0, 0, 0])
        return m

    return nodes, trs(root) @ trs(head), trs(root) @ trs(mid) @ trs(cap)


def make_glb(folder: Path, name: str = "head.glb", *, existing_target: bool = False,
             skin: bool = False, texture: str | None = "embedded", quantized: bool = False,
             sparse: bool = False, binary: bool = True) -> Path:
    """Write the multi-primitive test asset; returns its path (see the module docstring).

    texture: "embedded" (bufferView), "external" (``tex.png`` beside it), "data" (data: URI)
    or None.
    """
    b = GltfBuilder()
    nodes, _, _ = head_nodes()
    b.doc["nodes"] = [dict(n) for n in nodes]
    b.doc["scenes"] = [{"nodes": [0]}]
    b.doc["scene"] = 0
    # mesh 0: cylinder halves -> two primitives sharing the border columns (seam + split)
    head_prims = []
    halves = split_cylinder()
    for k, (pos, uv, nrm, tri) in enumerate(halves):
        attrs = {}
        if quantized and k == 0:
            attrs["POSITION"] = b.accessor(np.round(pos * 1000), "VEC3", 5122, minmax=True)
            attrs["NORMAL"] = b.accessor(np.round(nrm * 127), "VEC3", 5120, normalized=True)
            attrs["TEXCOORD_0"] = b.accessor(np.round(uv * 65535), "VEC2", 5123, normalized=True)
        elif sparse and k == 1:
            base = pos.copy()
            base[0] = 0.0  # the sparse entry restores vertex 0
            attrs["POSITION"] = b.sparse_accessor(base, np.array([0]), pos[:1].astype(np.float32))
            attrs["NORMAL"] = b.accessor(nrm, "VEC3")
            attrs["TEXCOORD_0"] = b.accessor(uv, "VEC2")
        else:
            attrs["POSITION"] = b.accessor(pos, "VEC3", minmax=True)
            attrs["NORMAL"] = b.accessor(nrm, "VEC3")
            attrs["TEXCOORD_0"] = b.accessor(uv, "VEC2")
        prim = {"attributes": attrs, "indices": b.accessor(tri.reshape(-1), "SCALAR", 5123,
                                                           target=34963),
                "material": k}
        if skin:
            attrs["JOINTS_0"] = b.accessor(np.zeros((len(pos), 4)), "VEC4", 5121)
            attrs["WEIGHTS_0"] = b.accessor(np.tile([1.0, 0, 0, 0], (len(pos), 1)), "VEC4")
        if existing_target:
            delta = np.zeros_like(pos)
            delta[:, 1] = 0.1
            prim["targets"] = [{"POSITION": b.accessor(delta, "VEC3", minmax=True)}]
        head_prims.append(prim)
    mesh0: dict = {"name": "head", "primitives": head_prims}
    if existing_target:
        mesh0["weights"] = [0.25]
        mesh0["extras"] = {"targetNames": ["jawOpen_existing"], "author": "tests"}
    pos, uv, nrm, tri = cylinder(6, 2, 0.0, 0.75, radius=0.5, height=0.5)
    cap_prim = {"attributes": {"POSITION": b.accessor(pos, "VEC3", minmax=True),
                               "TEXCOORD_0": b.accessor(uv, "VEC2")},
                "indices": b.accessor(tri.reshape(-1).astype(np.uint32), "SCALAR", 5125,
                                      target=34963), "material": 1}
    b.doc["meshes"] = [mesh0, {"name": "cap", "primitives": [cap_prim]}]
    b.doc["materials"] = [{"name": "skin", "pbrMetallicRoughness": {"baseColorFactor":
                                                                    [1, 0.8, 0.7, 1]}},
                          {"name": "cloth", "doubleSided": True}]
    b.doc["extensionsUsed"] = ["KHR_materials_emissive_strength"]
    b.doc["materials"][1]["extensions"] = {"KHR_materials_emissive_strength":
                                           {"emissiveStrength": 2.0}}
    b.doc["materials"][1]["emissiveFactor"] = [0.1, 0.1, 0.1]
    if quantized:
        b.doc["extensionsUsed"].append("KHR_mesh_quantization")
        b.doc["extensionsRequired"] = ["KHR_mesh_quantization"]
        b.doc["nodes"][1]["scale"] = [1e-3, 1e-3, 1e-3]
    if texture:
        png = png_bytes()
        if texture == "embedded":
            img = {"bufferView": b.view(png), "mimeType": "image/png"}
        elif texture == "external":
            (folder / "tex.png").write_bytes(png)
            img = {"uri": "tex.png"}
        else:
            img = {"uri": "data:image/png;base64," + base64.b64encode(png).decode()}
        b.doc["images"] = [img]
        b.doc["samplers"] = [{"magFilter": 9729, "minFilter": 9729}]
        b.doc["textures"] = [{"source": 0, "sampler": 0}]
        b.doc["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"] = {"index": 0}
    if existing_target:
        times = b.accessor(np.array([0.0, 1.0]), "SCALAR", target=None, minmax=True)
        values = b.accessor(np.array([0.0, 1.0]), "SCALAR", target=None)
        b.doc["animations"] = [{"name": "blink", "samplers": [{"input": times,
                                                               "output": values}],
                                "channels": [{"sampler": 0, "target": {"node": 1,
                                                                       "path": "weights"}}]}]
    if skin:
        ibm = np.linalg.inv(np.eye(4))
        b.doc["nodes"].append({"name": "joint0"})
        b.doc["nodes"][0]["children"].append(4)
        b.doc["skins"] = [{"joints": [4], "inverseBindMatrices": b.accessor(
            np.tile(ibm.T.reshape(-1), (1, 1)), "MAT4", target=None)}]
        b.doc["nodes"][1]["skin"] = 0
    out = folder / name
    if binary:
        out.write_bytes(b.glb())
    else:
        js, blob = b.gltf(bin_name=out.with_suffix(".bin").name)
        out.write_bytes(js)
        out.with_suffix(".bin").write_bytes(blob)
    return out


OBJ_TEXT = """# toporig test OBJ: quads, a pentagon, two materials, a UV seam
mtllib head.mtl
o head
v 0 0 0
v 1 0 0
v 2 0 0
v 0 1 0
v 1 1 0
v 2 1 0
v 0 2 0
v 1 2 0
v 2 2 0
v 3 1.5 0.5
vt 0 0
vt 0.5 0
vt 1 0
vt 0 0.5
vt 0.5 0.5
vt 1 0.5
vt 0 1
vt 0.5 1
vt 1 1
vt 0.9 0.9
vt 0.1 0.1
vn 0 0 1
g front
usemtl skin
f 1/1/1 2/2/1 5/5/1 4/4/1
f 2/2/1 3/3/1 6/6/1 5/5/1
f 4/4/1 5/5/1 8/8/1 7/7/1
usemtl cloth
f 5/11/1 6/6/1 9/9/1 8/8/1
f 3/3/1 10/10/1 9/9/1 5/5/1 -9/-1/1
usemtl skin
f 4/4/1 8/8/1 7/7/1
"""

MTL_TEXT = """newmtl skin
Kd 0.9 0.7 0.6
map_Kd textures/skin.png
newmtl cloth
Kd 0.2 0.3 0.8
d 0.5
"""


def make_obj(folder: Path, name: str = "head.obj", text: str = OBJ_TEXT,
             mtl: str | None = MTL_TEXT) -> Path:
    """Write the OBJ test asset (+ head.mtl + textures/skin.png); returns the OBJ path."""
    out = folder / name
    out.write_text(text)
    if mtl is not None:
        (folder / "head.mtl").write_text(mtl)
        (folder / "textures").mkdir(exist_ok=True)
        (folder / "textures" / "skin.png").write_bytes(png_bytes(color=(10, 200, 30)))
    return out


def ply_mesh() -> tuple[np.ndarray, list[list[int]], np.ndarray, np.ndarray]:
    """Positions (N, 3), polygons (quads + triangles), uchar colors (N, 4), uv (N, 2)."""
    pos, uv, _, tri = cylinder(6, 3)
    quads = [[a, b, c, d] for a, b, c, d in zip(tri[: len(tri) // 2, 0], tri[len(tri) // 2:, 2],
                                                tri[: len(tri) // 2, 2], tri[: len(tri) // 2, 1])]
    polys = quads[:-3] + [list(t) for t in tri[len(tri) // 2 - 3: len(tri) // 2]] + \
        [list(t) for t in tri[-3:]]
    rng = np.random.default_rng(0)
    colors = rng.integers(0, 256, (len(pos), 4)).astype(np.uint8)
    return pos, polys, colors, uv


def make_ply(folder: Path, name: str = "head.ply", encoding: str = "binary_little_endian",
             uniform: bool = False) -> Path:
    """Write the PLY test asset (colors + s,t UVs); ``uniform`` keeps only quads."""
    pos, polys, colors, uv = ply_mesh()
    if uniform:
        polys = [p for p in polys if len(p) == 4]
    header = (f"ply\nformat {encoding} 1.0\ncomment toporig test\nelement vertex {len(pos)}\n"
              "property float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\n"
              "property uchar alpha\nproperty float s\nproperty float t\n"
              f"element face {len(polys)}\nproperty list uchar int vertex_indices\n"
              "end_header\n")
    out = folder / name
    if encoding == "ascii":
        rows = [" ".join([*(f"{x:.9g}" for x in p), *(str(int(c)) for c in col),
                          *(f"{x:.9g}" for x in t)]) for p, col, t in zip(pos, colors, uv)]
        rows += [" ".join(map(str, [len(f), *f])) for f in polys]
        out.write_text(header + "\n".join(rows) + "\n")
        return out
    e = "<" if encoding == "binary_little_endian" else ">"
    vdt = np.dtype([("x", e + "f4"), ("y", e + "f4"), ("z", e + "f4"), ("r", "u1"), ("g", "u1"),
                    ("b", "u1"), ("a", "u1"), ("s", e + "f4"), ("t", e + "f4")])
    rec = np.zeros(len(pos), vdt)
    for k, name_ in enumerate("xyz"):
        rec[name_] = pos[:, k]
    for k, name_ in enumerate("rgba"):
        rec[name_] = colors[:, k]
    rec["s"], rec["t"] = uv[:, 0], uv[:, 1]
    faces = b"".join(struct.pack(e + "B" + "i" * len(f), len(f), *f) for f in polys)
    out.write_bytes(header.encode() + rec.tobytes() + faces)
    return out
