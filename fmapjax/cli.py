"""The `fmapjax` command: `demo`, `match`.

Heavy modules (jax, libigl) load inside each command, so `fmapjax --help` stays instant.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from fmapjax import __version__
from fmapjax.errors import FmapjaxError


def _demo(args) -> int:
    import numpy as np

    from fmapjax import evaluate, geodesics
    from fmapjax.data import synthetic
    from fmapjax.mesh import area, normalise
    from fmapjax.pipeline import AxiomaticConfig, match_axiomatic

    print("fmapjax demo: matching two generated limbs (two poses, different triangulations)")
    s1 = synthetic.limb(args.vertices, angle=0.0, seed=1)
    s2 = synthetic.limb(args.vertices + 150, angle=50.0, seed=2)
    gt_21 = synthetic.ground_truth_p2p(s1, s2)
    t0 = time.perf_counter()
    match = match_axiomatic(s1.mesh, s2.mesh, AxiomaticConfig(), cache_dir=args.cache_dir)
    wall = time.perf_counter() - t0
    m1 = normalise(s1.mesh)
    dist1 = geodesics.distances(m1, np.unique(gt_21))
    full = np.zeros((m1.n_vertices, m1.n_vertices), np.float32)
    full[np.unique(gt_21)] = dist1
    corr2 = np.arange(s2.mesh.n_vertices)
    sa = np.sqrt(area(m1))
    before = evaluate.geodesic_errors(match.p2p_21, gt_21, corr2, full, sa).mean()
    after = evaluate.geodesic_errors(match.p2p_21_zo, gt_21, corr2, full, sa).mean()
    print(f"  shapes: {s1.mesh.n_vertices} and {s2.mesh.n_vertices} vertices")
    print(f"  mean geodesic error x100: {before:.2f} before ZoomOut, {after:.2f} after")
    print(f"  time: {wall:.1f} s (" + ", ".join(f"{k} {v:.2f} s" for k, v in
                                               match.seconds.items()) + ")")
    return 0


def _write_map(prefix: Path, p2p_file) -> list[Path]:
    """Write PREFIX.txt (1-based) and PREFIX.npy (0-based) atomically."""
    import os

    import numpy as np

    prefix.parent.mkdir(parents=True, exist_ok=True)
    txt, npy = prefix.with_name(prefix.name + ".txt"), prefix.with_name(prefix.name + ".npy")
    for path, write in ((txt, lambda f: np.savetxt(f, p2p_file + 1, fmt="%d")),
                        (npy, lambda f: np.save(f, p2p_file))):
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            write(f)
        os.replace(tmp, path)
    return [txt, npy]


def to_file_indices(p2p_21, mesh1, mesh2):
    """Map a p2p_21 on validated meshes back to the rows of their files: one entry per
    vertex of mesh2's file (a dropped, unreferenced vertex takes its nearest kept vertex's
    match), each a row of mesh1's file."""
    import numpy as np
    from scipy.spatial import cKDTree

    out = np.asarray(p2p_21, dtype=np.int64)
    if mesh1.kept is not None:
        out = mesh1.kept[out]
    if mesh2.kept is not None:
        import igl

        all_v, _ = igl.read_triangle_mesh(mesh2.name)
        nearest = cKDTree(mesh2.vertices).query(all_v)[1]
        out = out[nearest]
    return out


def _match(args) -> int:
    from fmapjax.mesh import read_mesh
    from fmapjax.pipeline import AxiomaticConfig, match_axiomatic

    src, tgt = read_mesh(args.src), read_mesh(args.tgt)
    t0 = time.perf_counter()
    if args.method != "axiomatic":
        raise FmapjaxError(f"--method {args.method}: only 'axiomatic' is available")
    match = match_axiomatic(src, tgt, AxiomaticConfig(), refine=not args.no_zoomout,
                            cache_dir=args.cache_dir)
    wall = time.perf_counter() - t0
    written = _write_map(Path(args.out), to_file_indices(match.best, src, tgt))
    print(f"matched {tgt.n_vertices} vertices of {args.tgt} to {args.src} in {wall:.2f} s ("
          + ", ".join(f"{k} {v:.2f} s" for k, v in match.seconds.items()) + ")")
    for p in written:
        print(f"  wrote {p}")
    return 0


def _config(args):
    from fmapjax import config as C

    return C.load(getattr(args, "config", None), args.set or [])


def _progress(desc):
    from tqdm import tqdm

    return lambda it: tqdm(it, desc=desc, unit="shape")


def _preprocess(args) -> int:
    import dataclasses

    from fmapjax import geodesics
    from fmapjax.data import prepare

    cfg = _config(args)
    data = dataclasses.replace(cfg.data, dataset=args.dataset,
                               k=max(cfg.data.k, cfg.eval.zoomout_k))
    t0 = time.perf_counter()
    shapes = prepare.prepare(data, "all", args.data_root, args.cache_dir,
                             _progress("eigenpairs"))
    test = set(_names(data.dataset, "test", args.data_root))
    for s in _progress("geodesics")([s for s in shapes if s.name in test]):
        geodesics.distance_matrix(s.mesh, cache_dir=args.cache_dir)
    print(f"{data.dataset}: {len(shapes)} shapes (k={data.k}) and {len(test)} geodesic "
          f"matrices ready in {time.perf_counter() - t0:.1f} s")
    return 0


def _names(dataset, split, root):
    from fmapjax.data import datasets

    return datasets.shape_names(dataset, split, root)


def _train(args) -> int:
    from fmapjax import train
    from fmapjax.data import prepare

    cfg = _config(args)
    shapes = prepare.prepare(cfg.data, None, args.data_root, args.cache_dir,
                             _progress("preparing"))
    run_dir = Path(args.run_dir or Path("runs") / cfg.name)
    print(f"training {cfg.name} on {len(shapes)} {cfg.data.dataset} shapes "
          f"({cfg.data.split}) into {run_dir}")
    state = train.fit(cfg, shapes, run_dir, progress=True)
    print(f"done: step {int(state.step)}; checkpoints in {run_dir / 'checkpoints'}")
    return 0


def _eval(args) -> int:
    import dataclasses
    import json

    import numpy as np

    from fmapjax import evaluate, geodesics, pipeline, train
    from fmapjax.data import datasets, prepare

    params, cfg = train.load_params(args.checkpoint)
    dataset = args.dataset or cfg.data.dataset
    data = dataclasses.replace(cfg.data, dataset=dataset,
                               k=max(cfg.data.k, cfg.eval.zoomout_k))
    shapes = prepare.prepare(data, args.split, args.data_root, args.cache_dir,
                             _progress("preparing"))
    vts = {s.name: datasets.load_vts(dataset, s.name, s.mesh.n_vertices, args.data_root)
           for s in shapes}
    feats = {s.name: pipeline.learned_features(cfg.net, params, s.xyz)
             for s in _progress("features")(shapes)}
    out = Path(args.out or Path(args.checkpoint) / f"eval_{dataset}")
    out.mkdir(parents=True, exist_ok=True)
    rows, all_before, all_after = [], [], []
    pairs = [(a, b) for i, a in enumerate(shapes) for b in shapes[i + 1:]]
    from tqdm import tqdm

    for s1, s2 in tqdm(pairs, desc="pairs", unit="pair"):
        _, p2p, p2p_zo = pipeline.match_features(
            feats[s1.name], s1.evecs_trans, s1.evecs, feats[s2.name], s2.evecs_trans,
            s2.evecs, cfg.data.k, cfg.eval.zoomout_k, cfg.eval.zoomout_step)
        dist1 = geodesics.distance_matrix(s1.mesh, cache_dir=args.cache_dir)
        e0 = evaluate.geodesic_errors(p2p, vts[s1.name], vts[s2.name], dist1, 1.0)
        e1 = evaluate.geodesic_errors(p2p_zo, vts[s1.name], vts[s2.name], dist1, 1.0)
        all_before.append(e0)
        all_after.append(e1)
        rows.append({"shape1": s1.name, "shape2": s2.name, "error": float(e0.mean()),
                     "error_zoomout": float(e1.mean())})
    before = float(np.mean([r["error"] for r in rows]))
    after = float(np.mean([r["error_zoomout"] for r in rows]))
    label = f"{cfg.data.dataset}→{dataset}"
    (out / "errors.json").write_text(json.dumps({"checkpoint": str(args.checkpoint),
                                                 "dataset": dataset, "split": args.split,
                                                 "mean": before, "mean_zoomout": after,
                                                 "pairs": rows}, indent=1))
    (out / "table.md").write_text(
        f"| method | {label} |\n|---|---|\n| fmapjax | {before:.2f} |\n"
        f"| fmapjax + ZoomOut | {after:.2f} |\n")
    evaluate.plot_curves({"learned": evaluate.cumulative_curve(np.concatenate(all_before)),
                          "learned + ZoomOut": evaluate.cumulative_curve(np.concatenate(all_after))},
                         out / "curves.png", title=f"{label}, {len(rows)} pairs")
    print(f"{label}: {len(rows)} pairs, mean geodesic error x100 {before:.2f}, "
          f"{after:.2f} after ZoomOut; wrote {out}/errors.json, table.md, curves.png")
    return 0


def _align(args) -> int:
    from fmapjax import align
    from fmapjax.mesh import read_mesh

    reference = read_mesh(args.reference)
    ref_alignment = align.IDENTITY
    results = {}
    for path in args.meshes:
        a = align.reference_rotation(read_mesh(path), reference, ref_alignment,
                                     Path(args.reference).name, args.cache_dir)
        results[Path(path).stem] = a
        print(f"{path}: confidence {a.confidence:.2f}, rotation {a.rotation.round(3).tolist()}")
    align.save_alignments(args.out, results, meta={
        "method": f"axiomatic map to {args.reference} (taken as the common frame), "
                  "robust Kabsch", "ground_truth_used": False})
    print(f"wrote {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fmapjax", description="Deep functional maps in JAX: "
                                "non-rigid 3D shape correspondence.")
    p.add_argument("--version", action="version", version=f"fmapjax {__version__}")
    p.add_argument("--cache-dir", default=None,
                   help="where spectra and geodesics are cached (default $FMAPJAX_CACHE "
                        "or ~/.cache/fmapjax)")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="match two generated shapes and print the measured error")
    d.add_argument("--vertices", type=int, default=3000)
    d.set_defaults(run=_demo)

    m = sub.add_parser("match", help="match two meshes: writes PREFIX.txt (1-based, one line "
                                     "per vertex of TGT) and PREFIX.npy (0-based)")
    m.add_argument("src", help="source mesh (.off/.obj/.ply): the matched-to shape")
    m.add_argument("tgt", help="target mesh: one output line per vertex")
    m.add_argument("--out", required=True, help="output prefix")
    m.add_argument("--method", default="axiomatic", choices=["axiomatic"])
    m.add_argument("--no-zoomout", action="store_true", help="skip ZoomOut refinement")
    m.set_defaults(run=_match)

    def data_args(q):
        q.add_argument("--data-root", default=None,
                       help="folder holding the datasets (default $FMAPJAX_DATA)")
        q.add_argument("--set", action="append", metavar="SECTION.FIELD=VALUE",
                       help="override a config field, e.g. --set train.steps=2000")

    pp = sub.add_parser("preprocess", help="eigenpairs for every shape and geodesic matrices "
                                           "for test shapes of a dataset, into the cache")
    pp.add_argument("dataset")
    pp.add_argument("--config", default=None)
    data_args(pp)
    pp.set_defaults(run=_preprocess)

    t = sub.add_parser("train", help="train a model from a TOML config (experiments/*.toml)")
    t.add_argument("config")
    t.add_argument("--run-dir", default=None, help="default runs/NAME; resumes if present")
    data_args(t)
    t.set_defaults(run=_train)

    e = sub.add_parser("eval", help="geodesic errors of a trained model on every test pair")
    e.add_argument("checkpoint", help="a run folder (runs/NAME)")
    e.add_argument("--dataset", default=None, help="default: the training dataset")
    e.add_argument("--split", default="test")
    e.add_argument("--out", default=None, help="default CHECKPOINT/eval_DATASET")
    data_args(e)
    e.set_defaults(run=_eval)

    a = sub.add_parser("align", help="per-shape rotations into the frame of a reference mesh, "
                                     "from meshes alone")
    a.add_argument("meshes", nargs="+")
    a.add_argument("--reference", required=True)
    a.add_argument("--out", required=True, help="alignment JSON file to write")
    a.set_defaults(run=_align)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except FmapjaxError as exc:
        print(f"fmapjax {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
