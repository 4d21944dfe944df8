"""Build a training set: per identity one ICT-topology sample and transferred remeshed samples.

Layout written (``data/dataset.py`` reads and checks the sample files)::

    DIR/manifest.json            format, settings, controls, stream-2 drops, splits, samples
    DIR/samples/<id>.npz         one mesh with its 45 learned targets and landmarks
    DIR/ict_template_landmarks.npz   the ICT template's landmark embedding (ICT triangles)

Streams (each sample's ``targets`` says how its deltas were made):

* ``ict`` (``targets: ict``): the identity on ICT topology (parts, neck cut, back of head vary).
* ``transfer``: the identity remeshed by pymeshlab (2k-30k vertices, mostly 3k-12k).
  ``targets: exact`` (90%): remeshed with the mouth opened, every vertex carried back to the
  neutral through its known surface point, deltas barycentric on the ICT triangles (exact).
  ``targets: transfer`` (10%): the neutral remeshed as is (lips may fuse), deltas transferred as
  in App. A (``data/transfer.py``); ``controls.STREAM2_DROPPED`` are masked out there.

Every sample file is written atomically and verified on resume, so a killed build restarts where
it stopped. Samples are deterministic in (seed, identity).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from toporig_cli.controls import ICT_NAMES, LEARNED
from toporig_cli.core.files import atomic_write_text
from toporig_cli.core.weld import WELD_TOLERANCE, merge_coincident
from toporig_cli.data import identities as idn
from toporig_cli.data import remesh as rm
from toporig_cli.data import transfer as tr
from toporig_cli.data.transfer_error import write_transfer_report
from toporig_cli.data import variants as var
from toporig_cli.data.dataset import FORMAT, check_sample, save_sample
from toporig_cli.data.ict import ICTModel, load_ict
from toporig_cli.data.sample_landmarks import (detect_or_fallback, embedding_points,
                                              template_embedding)
from toporig_cli.errors import DataError, ToporigError

log = logging.getLogger(__name__)

LEARNED_IDX = np.array([ICT_NAMES.index(n) for n in LEARNED])


def stream2_dropped_default() -> tuple[str, ...]:
    """The controls left out of stream 2 (``controls.STREAM2_DROPPED`` once measured)."""
    from toporig_cli import controls

    return tuple(getattr(controls, "STREAM2_DROPPED", ()))


@dataclass
class BuildSettings:
    """Everything that changes the samples (recorded in the manifest)."""

    identities: int = 100
    seed: int = 0
    transfer_per_identity: int = 1
    coeff_scale: float = 1.0
    warp_prob: float = 0.8
    warp_strength: float = 1.0
    remesh_lo: int = 3000
    remesh_hi: int = 12000
    open_remesh_prob: float = 0.9
    val_fraction: float = 0.1
    test_fraction: float = 0.1
    landmarks: bool = True
    transfer_error_identities: int = 2

    def key(self) -> str:
        return hashlib.sha256(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:16]


def split_of(seed: int, identity: int, val: float, test: float) -> str:
    """Deterministic split of an identity ("train" / "val" / "test"), independent of N."""
    u = np.random.default_rng([seed, identity, 7919]).random()
    return "test" if u < test else "val" if u < test + val else "train"


# ---------------------------------------------------------------------------------------------
# One sample

def weld_sample(vertices: np.ndarray, faces: np.ndarray, deltas: np.ndarray,
                eye: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Merge coincident vertices (first copy wins), drop degenerate and unused geometry."""
    labels = merge_coincident(vertices, 2.0 * WELD_TOLERANCE)
    _, first, inv = np.unique(labels, return_index=True, return_inverse=True)
    f = inv[faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    keep_src = first
    used = np.zeros(len(first), bool)
    used[f] = True
    remap = np.cumsum(used) - 1
    idx = keep_src[used]
    return vertices[idx], remap[f], deltas[:, idx], eye[idx]


def _pack(vertices: np.ndarray, faces: np.ndarray, deltas: np.ndarray, eye: np.ndarray,
          place: idn.Placement, control_mask: np.ndarray, lm: tuple) -> dict[str, np.ndarray]:
    up = place.up
    h = vertices @ up
    return {
        "vertices": vertices.astype(np.float32),
        "faces": faces.astype(np.int32),
        "deltas": deltas.astype(np.float16),
        "control_mask": control_mask.astype(bool),
        "landmarks": np.asarray(lm[0], np.float32),
        "landmark_face": np.asarray(lm[1], np.int32),
        "landmark_bary": np.asarray(lm[2], np.float32),
        "up": up.astype(np.float32),
        "forward": place.forward.astype(np.float32),
        "head_height": np.float32(h.max() - h.min()),
        "eye_mask": eye.astype(bool),
    }


class IdentityBuilder:
    """Builds every sample of one identity; holds the model and the template embedding."""

    def __init__(self, model: ICTModel, settings: BuildSettings, out: Path,
                 embedding: dict[str, np.ndarray], dropped: tuple[str, ...]):
        self.model = model
        self.s = settings
        self.out = out
        self.emb = embedding
        self.groups = var.vertex_groups(model)
        self.dropped = dropped
        self.mask2 = np.array([n not in dropped for n in LEARNED])
        jaw = model.expression("jawOpen")
        self.side = tr.source_lip_sides(jaw, int(model.landmarks68[66]))

    def sample_ids(self, identity: int) -> list[str]:
        ids = [f"{identity:06d}_ict"]
        ids += [f"{identity:06d}_transfer{j}" if j else f"{identity:06d}_transfer"
                for j in range(self.s.transfer_per_identity)]
        return ids

    def build(self, identity: int) -> list[dict]:
        """Write (or verify) the identity's samples; returns their manifest records."""
        ids = self.sample_ids(identity)
        records = [r for r in (self._existing(i, identity) for i in ids) if r is not None]
        if len(records) == len(ids):
            return records
        rng = np.random.default_rng([self.s.seed, identity])
        m = self.model
        person = idn.sample_identity(m, rng, self.s.coeff_scale, self.s.warp_strength,
                                     self.s.warp_prob)
        lm_ict_frame = embedding_points(person.neutral, m.triangles, self.emb)
        records = []
        # stream 1: ICT topology
        spec = var.random_spec(rng)
        variant = var.make_variant(m, spec)
        place = idn.random_placement(rng)
        vid = variant.vertex_ids
        t0 = time.perf_counter()
        v, f, d, eye = weld_sample(place.points(person.neutral[vid]), variant.faces,
                                   place.vectors(person.deltas[LEARNED_IDX][:, vid]),
                                   self.groups[vid] == var.GROUP_ID["eyeballs"])
        lm = detect_or_fallback(v, f, place.up, place.forward, place.points(lm_ict_frame),
                                self.s.landmarks)
        arrays = _pack(v, f, d, eye, place, np.ones(len(LEARNED), bool), lm)
        records.append(self._write(ids[0], identity, "ict", arrays,
                                   {"variant": spec.describe(), "targets": "ict",
                                    "placement": place.describe(),
                                    "landmarks": lm[3], "identity_params": person.params},
                                   time.perf_counter() - t0))
        # stream 2: remeshed + transferred
        for sid in ids[1:]:
            t0 = time.perf_counter()
            spec2 = var.random_spec(rng)
            rspec = rm.random_remesh_spec(rng, self.s.remesh_lo, self.s.remesh_hi)
            if rspec.op in ("isotropic", "adaptive"):  # strips of lashes do not survive it
                spec2 = var.VariantSpec(tuple(g for g in spec2.groups if g != "eyelashes"),
                                        spec2.neck_cut_y, spec2.back_cut_z)
            variant2 = var.make_variant(m, spec2)
            vid2 = variant2.vertex_ids
            src_v = person.neutral[vid2]
            open_amount = float(rng.uniform(0.3, 0.7)) if rng.random() < self.s.open_remesh_prob \
                else 0.0
            src_d = person.deltas[LEARNED_IDX][:, vid2]
            if open_amount > 0:
                # remesh with the mouth open so lips get their own vertices (as artists model
                # them), then carry every vertex back to the neutral through its surface point:
                # its targets are then known exactly (barycentric on the ICT triangles)
                jaw = open_amount * person.deltas[ICT_NAMES.index("jawOpen")][vid2]
                nv, nf, face, bary = tr.provenance_remesh(src_v, variant2.faces,
                                                          self.groups[vid2],
                                                          jaw.astype(np.float64), rspec)
                deltas = tr.barycentric_truth(src_d, variant2.faces, face, bary)
                mode, gauss_frac, incompatible = "exact", 0.0, 0
                mask = np.ones(len(LEARNED), bool)
            else:
                # remesh the neutral as is (lips may fuse) and transfer as in App. A
                nv, nf = rm.remesh(src_v, variant2.faces, rspec)
                deltas, corr = tr.transfer(src_v, variant2.faces, src_d, self.groups[vid2],
                                           nv, nf, LEARNED, src_side=self.side[vid2],
                                           landmarks68=person.neutral[m.landmarks68])
                face = corr.face
                mode = "transfer"
                gauss_frac = float((corr.gaussian > 0).mean())
                incompatible = int((~corr.compatible).sum())
                mask = self.mask2
            tgt_group = self.groups[vid2][variant2.faces[face, 0]]
            eye2 = tgt_group == var.GROUP_ID["eyeballs"]
            place2 = idn.random_placement(rng)
            learned = deltas * mask[:, None, None]
            v2, f2, d2, eye2 = weld_sample(place2.points(nv), nf, place2.vectors(learned), eye2)
            lm2 = detect_or_fallback(v2, f2, place2.up, place2.forward,
                                     place2.points(lm_ict_frame), self.s.landmarks)
            arrays = _pack(v2, f2, d2, eye2, place2, mask, lm2)
            records.append(self._write(
                sid, identity, "transfer", arrays,
                {"variant": spec2.describe(), "remesh": rspec.describe(),
                 "remesh_jaw_open": open_amount, "targets": mode,
                 "placement": place2.describe(), "landmarks": lm2[3],
                 "gaussian_fraction": gauss_frac, "incompatible": incompatible},
                time.perf_counter() - t0))
        return records

    def _path(self, sid: str) -> Path:
        return self.out / "samples" / f"{sid}.npz"

    def _existing(self, sid: str, identity: int) -> dict | None:
        path = self._path(sid)
        meta_path = path.with_suffix(".json")
        if not (path.is_file() and meta_path.is_file()):
            return None
        try:
            rec = json.loads(meta_path.read_text())
            data = path.read_bytes()
            if hashlib.sha256(data).hexdigest() != rec["sha256"]:
                raise DataError("sha256 mismatch")
            return rec
        except (OSError, ValueError, KeyError, DataError) as exc:
            log.warning("%s: invalid (%s); rebuilding", path, exc)
            return None

    def _write(self, sid: str, identity: int, stream: str, arrays: dict, info: dict,
               seconds: float) -> dict:
        check_sample(arrays, sid)
        path = self._path(sid)
        digest = save_sample(path, arrays)
        rec = {"id": sid, "identity": identity, "stream": stream,
               "file": f"samples/{sid}.npz", "num_vertices": int(len(arrays["vertices"])),
               "num_faces": int(len(arrays["faces"])), "sha256": digest,
               "bytes": path.stat().st_size, "seconds": round(seconds, 3), **info}
        atomic_write_text(path.with_suffix(".json"), json.dumps(rec))
        return rec


# ---------------------------------------------------------------------------------------------
# Orchestration

_worker: IdentityBuilder | None = None


def _init_worker(ict: str | None, settings: BuildSettings, out: str, emb: dict,
                 dropped: tuple[str, ...]) -> None:
    global _worker
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _worker = IdentityBuilder(load_ict(ict), settings, Path(out), emb, dropped)


def _run_one(identity: int) -> tuple[int, list[dict] | None, str | None, float]:
    assert _worker is not None
    t0 = time.perf_counter()
    try:
        return identity, _worker.build(identity), None, time.perf_counter() - t0
    except (ToporigError, ValueError, np.linalg.LinAlgError) as exc:
        return identity, None, f"{type(exc).__name__}: {exc}", time.perf_counter() - t0


def build_dataset(ict: str | os.PathLike | None, out: Path, settings: BuildSettings,
                  jobs: int = 1, on_progress: Callable[[int, int, str], None] | None = None,
                  transfer_error_file: Path | None = None, time_limit: float | None = None,
                  manifest_every: int = 20) -> dict:
    """Build (or resume) a data directory; returns the manifest written to ``out``.

    The manifest is rewritten every ``manifest_every`` identities, so a partial build is
    usable while it runs. With ``time_limit`` (seconds), no new identity starts after it.
    """
    out = Path(out)
    (out / "samples").mkdir(parents=True, exist_ok=True)
    model = load_ict(ict)
    dropped = stream2_dropped_default()
    emb_path = out / "ict_template_landmarks.npz"
    if emb_path.is_file():
        with np.load(emb_path, allow_pickle=False) as z:
            emb = {"face": z["face"], "bary": z["bary"]}
    else:
        emb = template_embedding(model, settings.landmarks)
        save_sample(emb_path, emb)
    ids = list(range(settings.identities))
    records: list[dict] = []
    failures: dict[int, str] = {}
    seconds: list[float] = []
    done = 0
    t_start = time.perf_counter()

    def handle(result: tuple[int, list[dict] | None, str | None, float]) -> None:
        nonlocal done
        identity, recs, err, sec = result
        done += 1
        if recs is None:
            failures[identity] = err or "unknown"
            log.warning("identity %d failed: %s", identity, err)
        else:
            records.extend(recs)
            seconds.append(sec)
        if on_progress:
            on_progress(done, len(ids), f"{sec:.1f}s/id")
        if manifest_every and done % manifest_every == 0:
            write_manifest(out, settings, model, sorted(records, key=lambda r: r["id"]),
                           failures, dropped, time.perf_counter() - t_start,
                           transfer_error_file)

    def expired() -> bool:
        return time_limit is not None and time.perf_counter() - t_start > time_limit

    args = (None if ict is None else str(ict), settings, str(out), emb, dropped)
    if jobs <= 1:
        _init_worker(*args)
        for i in ids:
            if expired():
                log.warning("time limit reached after %d identities", done)
                break
            handle(_run_one(i))
    else:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        with ctx.Pool(jobs, initializer=_init_worker, initargs=args) as pool:
            for res in pool.imap_unordered(_run_one, ids, chunksize=1):
                handle(res)
                if expired():
                    log.warning("time limit reached after %d identities", done)
                    pool.terminate()
                    break
    records.sort(key=lambda r: r["id"])
    te = out / "transfer_error.json"
    if settings.transfer_error_identities > 0 and not te.is_file():
        if on_progress:
            on_progress(done, len(ids), "measuring transfer error")
        write_transfer_report(model, out, LEARNED, dropped,
                              identities=settings.transfer_error_identities)
    transfer_error_file = te if te.is_file() else transfer_error_file
    manifest = write_manifest(out, settings, model, records, failures, dropped,
                              time.perf_counter() - t_start, transfer_error_file)
    return manifest


def write_manifest(out: Path, settings: BuildSettings, model: ICTModel, records: list[dict],
                   failures: dict[int, str], dropped: tuple[str, ...], wall: float,
                   transfer_error_file: Path | None = None) -> dict:
    """Write ``manifest.json`` atomically (also copies the transfer-error report if given)."""
    identities = sorted({r["identity"] for r in records})
    splits: dict[str, list[int]] = {"train": [], "val": [], "test": []}
    for i in identities:
        splits[split_of(settings.seed, i, settings.val_fraction, settings.test_fraction)].append(i)
    keep = ("id", "identity", "stream", "targets", "file", "num_vertices", "num_faces", "sha256",
            "bytes", "seconds", "landmarks")
    samples = [{k: r[k] for k in keep if k in r} for r in records]
    by_stream = {s: sum(1 for r in records if r["stream"] == s) for s in ("ict", "transfer")}
    fallback = [r["id"] for r in records if r.get("landmarks") != "detector"]
    manifest = {
        "format": FORMAT,
        "settings": asdict(settings),
        "controls": list(LEARNED),
        "stream2_dropped": list(dropped),
        "splits": splits,
        "samples": samples,
        "landmark_fallback": fallback,
        "failures": {str(k): v for k, v in sorted(failures.items())},
        "counts": {"identities": len(identities), "samples": len(records), **by_stream,
                   "failed_identities": len(failures),
                   "landmark_fallback": len(fallback),
                   "bytes": int(sum(r.get("bytes", 0) for r in records)),
                   "vertices_mean": float(np.mean([r["num_vertices"] for r in records]))
                   if records else 0.0},
        "timing": {"wall_seconds_last_run": round(wall, 1),
                   "sample_seconds_total": round(sum(r.get("seconds", 0) for r in records), 1)},
        "hashes": {"settings": settings.key(),
                   "ict_source": str(model.source) if model.source else None,
                   "samples": hashlib.sha256("".join(r["sha256"] for r in records)
                                             .encode()).hexdigest()},
    }
    if transfer_error_file is not None and transfer_error_file.is_file():
        manifest["transfer_error"] = json.loads(transfer_error_file.read_text()).get("summary")
    atomic_write_text(out / "manifest.json", json.dumps(manifest, indent=1))
    return manifest
