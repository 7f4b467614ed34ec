"""The default matcher against re-triangulated targets (issue 23).

    python benchmarks/remeshing.py [--model PATH] [--pairs 5] [--datasets FAUST_r SCAPE_a]
                                   [--variants ...] [--out runs/remeshing.json]
    python benchmarks/remeshing.py --features [--model PATH]

Seeded test pairs (SRC, TGT) of each dataset; TGT re-triangulated several ways
(`fmapjax.remesh`); each variant matched to SRC as stored by `fmapjax.match` (default
'auto': learned and axiomatic, automatic alignment, ZoomOut), which also returns the
learned-only and axiomatic-only maps (its candidates), so the three are scored from one run.

Scoring (ground truth used only here): each ground-truth point of TGT is read at the
variant's vertex nearest to it (`remesh.nearest_vertices` of the clean positions); mean
geodesic error x100 on unit-area SRC. That reading carries an offset of its own: the
variant's vertex lies up to half an edge from the point (mean 0.4 on the anisotropic and
8k copies of FAUST_r, 0 on the flips and noise, whose vertices stay), which a perfect map
cannot remove. So each variant is also compared with the original's default map read
through the same offset ("original, read there"): at the original's vertex nearest each
variant vertex read. And with ZoomOut started from the ground truth ("ZoomOut from the
truth": the functional map at the model's k of the true map, each vertex of the variant
taking the SRC match of its nearest ground-truth point, refined as the default refines):
what the refinement gives on that variant from a perfect start, read the same way.

--features: the stability of the network's features under re-triangulation, as the
model's inference computes them (eval.points) and the other way: the distance of the
features at corresponding points of TGT and each variant, relative to the spatially
varying part of TGT's features (`relative_gap`), over 3 TGT shapes.
"""
import argparse
import dataclasses
import json
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import common  # noqa: E402

VARIANTS = ("original", "anisotropic", "iso2k", "iso8k", "iso20k", "flips", "noise")
ap = argparse.ArgumentParser()
ap.add_argument("--model", default=None, help="a saved model or run folder (default: shipped)")
ap.add_argument("--pairs", type=int, default=5, help="seeded test pairs per dataset")
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--datasets", nargs="+", default=["FAUST_r", "SCAPE_a"])
ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
ap.add_argument("--features", action="store_true", help="feature stability instead")
ap.add_argument("--out", default=None, help="write the rows as JSON here")
ap.add_argument("--points", default=None, choices=("vertices", "surface"),
                help="the network's input at inference (default: the model's eval.points)")
args = ap.parse_args()
warnings.simplefilter("ignore")

import numpy as np  # noqa: E402

from fmapjax import evaluate, geodesics, matching, mesh as M, model as MD, remesh  # noqa: E402
from fmapjax.data import datasets as D  # noqa: E402
from fmapjax.errors import MeshError  # noqa: E402
from fmapjax.frames import IDENTITY, rotation_angle  # noqa: E402

root = common.data_root()
model = MD.load(args.model)
if args.points:
    model = dataclasses.replace(model, config=dataclasses.replace(
        model.config, eval=dataclasses.replace(model.config.eval, points=args.points)))


def variant(name: str, mesh: M.Mesh, seed: int) -> tuple[M.Mesh, np.ndarray]:
    """(TGT re-triangulated, its vertices' clean positions on TGT's surface)."""
    rng = np.random.default_rng(seed)
    if name == "original":
        out = mesh
    elif name == "anisotropic":  # 4000 faces, then one side refined twice: 16x denser there
        out = remesh.anisotropic(remesh.manifold(mesh), 4000, axis=0, times=2)
    elif name.startswith("iso"):
        out = remesh.isotropic(remesh.manifold(mesh), int(name[3:-1]) * 1000)
    elif name == "flips":
        out = remesh.flip_edges(mesh, 0.3, rng)
    else:  # noise: 10% of the mean edge length, the rows unchanged
        return remesh.jitter(mesh, 0.1, rng), mesh.vertices
    return out, out.vertices


def test_pairs(dataset: str) -> list[tuple[str, str]]:
    names = D.shape_names(dataset, "test", root)
    pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]]
    pick = np.random.default_rng(args.seed).choice(len(pairs), min(args.pairs, len(pairs)),
                                                   replace=False)
    return [pairs[i] for i in sorted(pick)]


def zoomout_from_truth(src: M.Mesh, copy: M.Mesh, corr1: np.ndarray, corr2: np.ndarray) -> np.ndarray:
    """p2p_21 (copy's vertices → SRC's, 0-based) of the default's ZoomOut started from the
    true map's functional map at the model's k; corr1, corr2: the ground truth's rows."""
    import jax.numpy as jnp

    from fmapjax import zoomout

    options = model.config.eval
    s1, s2 = (model.prepare(n, m, IDENTITY, k=options.zoomout_k)
              for n, m in (("src", src), ("copy", copy)))
    C12 = common.truth_fmap(s1, s2, corr1, corr2, model.config.data.k)
    e1, e2, et2 = (jnp.asarray(a) for a in (s1.evecs, s2.evecs, s2.evecs_trans))
    return np.asarray(zoomout.zoomout(C12, e1, e2, et2, options.zoomout_k,
                                      options.zoomout_step)[1])


def relative_gap(fa: np.ndarray, fb: np.ndarray) -> float:
    """‖fa − fb‖ at corresponding rows relative to the spatially varying part of fa
    (constant offsets removed), as tests/test_pointnet2.py measures it."""
    fa, fb = fa - fa.mean(0), fb - fb.mean(0)
    return float(np.linalg.norm(fa - fb) / np.linalg.norm(fa))


def features_table():
    import dataclasses

    shown = model.config.eval.points
    other = "vertices" if shown == "surface" else "surface"
    models = {p: dataclasses.replace(model, config=dataclasses.replace(
        model.config, eval=dataclasses.replace(model.config.eval, points=p)))
        for p in (shown, other)}
    print(f"| {model.label} | " + " | ".join(f"{p} input" for p in models) + " |")
    print("|---|" + "---|" * len(models))
    rows = []
    for dataset in args.datasets:
        names = sorted({n for pair in test_pairs(dataset) for n in pair})[:3]
        for v in args.variants[1:]:
            gaps = {p: [] for p in models}
            for name in names:
                tgt = D.load_shape(dataset, name, root)
                # the files' frames are not needed: the same rotation for both copies
                copy, clean = variant(v, tgt, 0)
                rows_on_copy = remesh.nearest_vertices(tgt.vertices, clean)
                for p, m in models.items():
                    fa = np.asarray(m.features(m.prepare("a", tgt, IDENTITY)))
                    fb = np.asarray(m.features(m.prepare("b", copy, IDENTITY)))
                    gaps[p].append(relative_gap(fa, fb[rows_on_copy]))
            row = {"dataset": dataset, "variant": v, **{p: float(np.mean(g)) for p, g in gaps.items()}}
            rows.append(row)
            print(f"| {dataset} {v} | " + " | ".join(f"{row[p]:.3f}" for p in models) + " |",
                  flush=True)
    return rows


def match_table():
    rows = []
    print("| dataset | variant | TGT vertices | default | learned | axiomatic | "
          "ZoomOut from the truth | chosen | TGT frame | frame vs original, deg | s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for dataset in args.datasets:
        for src_name, tgt_name in test_pairs(dataset):
            src = D.load_shape(dataset, src_name, root)
            tgt = D.load_shape(dataset, tgt_name, root)
            vts1 = D.load_vts(dataset, src_name, src.n_vertices, root, src.kept)
            vts2 = D.load_vts(dataset, tgt_name, tgt.n_vertices, root, tgt.kept)
            dist1 = geodesics.source_rows(M.normalise(src), vts1)
            frame_of_original = None
            for v in args.variants:
                try:
                    copy, clean = variant(v, tgt, 0)
                except MeshError as exc:
                    print(f"| {dataset} {src_name}→{tgt_name} | {v} | skipped: {exc} |")
                    continue
                corr2 = remesh.nearest_vertices(tgt.vertices[vts2], clean)
                t = time.perf_counter()
                r = matching.match(src, copy, model=model)
                wall = time.perf_counter() - t
                err = {name: float(evaluate.geodesic_errors(p2p, vts1, corr2, dist1, 1.0).mean())
                       for name, p2p in (("default", r.p2p_21_refined), *r.candidates.items(),
                                         ("zoomout_from_truth",
                                          zoomout_from_truth(src, copy, vts1, corr2)))}
                if v == "original":
                    frame_of_original = r.alignment_tgt.rotation
                    map_of_original = r.p2p_21_refined
                if frame_of_original is not None:
                    at_original = remesh.nearest_vertices(clean[corr2], tgt.vertices)
                    err["original_read_there"] = float(evaluate.geodesic_errors(
                        map_of_original, vts1, at_original, dist1, 1.0).mean())
                # how differently the chain turned this copy from the original (the
                # rotations act on the same surface, so they compare directly)
                turn = (rotation_angle(r.alignment_tgt.rotation @ frame_of_original.T)
                        if frame_of_original is not None else float("nan"))
                row = {"dataset": dataset, "src": src_name, "tgt": tgt_name, "variant": v,
                       "n_tgt": copy.n_vertices, **err, "chosen": r.method,
                       "tgt_frame": f"{r.alignment_tgt.method} {r.alignment_tgt.confidence:.2f}",
                       "frame_vs_original": turn, "seconds": round(wall, 1),
                       # what the chooser read of each candidate, to test other rules on
                       "scores": {n: dataclasses.asdict(sc) for n, sc in r.scores.items()}}
                rows.append(row)
                if args.out:  # as it goes: a later failure keeps what was measured
                    Path(args.out).write_text(json.dumps(rows, indent=1))
                print(f"| {dataset} {src_name}→{tgt_name} | {v} | {copy.n_vertices} | "
                      f"{err['default']:.2f} | {err['learned']:.2f} | {err['axiomatic']:.2f} | "
                      f"{err['zoomout_from_truth']:.2f} | {r.method} | {row['tgt_frame']} | {turn:.1f} | {wall:.0f} |", flush=True)
    print("\n| dataset | variant | default mean (worst) | learned | axiomatic | "
          "default / original | original, read there | default / that | "
          "ZoomOut from the truth | its / original's | default / it | "
          "largest frame change, deg |\n|---|---|---|---|---|---|---|---|---|---|---|---|")
    for dataset in args.datasets:
        base, truth_base = (np.mean([r[k] for r in rows if r["dataset"] == dataset
                                     and r["variant"] == "original"] or [np.nan])
                            for k in ("default", "zoomout_from_truth"))
        for v in args.variants:
            sel = [r for r in rows if r["dataset"] == dataset and r["variant"] == v]
            if not sel:
                continue
            mean = {k: np.mean([r.get(k, np.nan) for r in sel])
                    for k in ("default", "learned", "axiomatic", "original_read_there",
                              "zoomout_from_truth")}
            worst = max(r["default"] for r in sel)
            print(f"| {dataset} | {v} | {mean['default']:.2f} ({worst:.2f}) | "
                  f"{mean['learned']:.2f} | {mean['axiomatic']:.2f} | "
                  f"{mean['default'] / base:.2f} | {mean['original_read_there']:.2f} | "
                  f"{mean['default'] / mean['original_read_there']:.2f} | "
                  f"{mean['zoomout_from_truth']:.2f} | {mean['zoomout_from_truth'] / truth_base:.2f} | "
                  f"{mean['default'] / mean['zoomout_from_truth']:.2f} | "
                  f"{max(r['frame_vs_original'] for r in sel):.1f} |")
    return rows


print(f"benchmarks/remeshing.py {' '.join(sys.argv[1:])}; model {model.label}; {common.machine()}")
rows = features_table() if args.features else match_table()
if args.out:
    Path(args.out).write_text(json.dumps(rows, indent=1))
