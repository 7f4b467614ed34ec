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


def _writable_folder(folder: Path, flag: str) -> Path:
    """`folder`, created if need be and checked to take files before any work; errors
    name the command-line `flag` it came from."""
    import os

    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FmapjaxError(f"{flag}: cannot create the folder {folder} ({exc.strerror})") from None
    if not os.access(folder, os.W_OK):
        raise FmapjaxError(f"{flag}: the folder {folder} is not writable")
    return folder


def _write_map(prefix: Path, p2p_file) -> list[Path]:
    """Write PREFIX.txt (1-based) and PREFIX.npy (0-based) atomically."""
    import os

    import numpy as np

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
    vertex of mesh2's file (a vertex left out of mesh2, unreferenced, welded or on another
    piece, takes the match of the kept vertex nearest to it), each a row of mesh1's file."""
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


def _read_input(path, role: str, rest: str):
    """Read an input mesh, in one piece (`mesh.one_piece`); a line says what was done,
    ending with `rest` when a piece was left out."""
    from fmapjax.mesh import one_piece, read_mesh

    mesh, note, left_out = one_piece(read_mesh(path))
    if note:
        print(f"  {role} {path}: {note}" + (f"; {rest}" if left_out else ""))
    return mesh


def _load_model(checkpoint):
    """(params, config, label) from a run folder, a pretrained folder, or the default."""
    from fmapjax import pretrained, train

    if checkpoint is None:
        return (*pretrained.load(), "the shipped pretrained model")
    return (*train.load_params(checkpoint), str(checkpoint))


def _rotation_arg(text):
    """A rotation given on the command line: a JSON 3×3 matrix, or AXIS:DEGREES."""
    import json

    from fmapjax.align import Alignment
    from fmapjax.mesh import rotation_matrix

    if ":" in text and text.split(":")[0] in "xyz":
        axis, deg = text.split(":")
        return Alignment(rotation_matrix(axis, float(deg)), 1.0, "manual")
    try:
        return Alignment.from_json({"rotation": json.loads(text), "confidence": 1.0,
                                    "method": "manual"}, "--rotation")
    except (ValueError, TypeError):
        raise FmapjaxError(f"--rotation {text!r}: give AXIS:DEGREES (e.g. x:-90) or a JSON "
                           "3×3 matrix") from None


def _colour_png(path, mesh1, mesh2, p2p_21):
    """Write a picture of a colour map on SRC (by position) carried to TGT by the map."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    v1 = mesh1.vertices
    colour = (v1 - v1.min(0)) / np.ptp(v1, axis=0)
    fig = plt.figure(figsize=(8, 4), dpi=110)
    for i, (m, c, title) in enumerate(((mesh1, colour, "source"),
                                       (mesh2, colour[p2p_21], "target (transferred)"))):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        xyz = m.vertices[:, [0, 2, 1]]  # up (+y) drawn vertically
        ax.scatter(xyz[:, 0], xyz[:, 1], xyz[:, 2], c=c, s=1.5)
        ax.set_box_aspect(np.ptp(xyz, axis=0))
        ax.set_title(title)
        ax.set_axis_off()
        ax.view_init(elev=10, azim=-60)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _match(args) -> int:
    import numpy as np

    from fmapjax import align
    from fmapjax.pipeline import AxiomaticConfig, match_axiomatic

    prefix = Path(args.out)
    _writable_folder(prefix.parent, f"--out {args.out}")
    src = _read_input(args.src, "SRC", "the map lands on it only")
    tgt = _read_input(args.tgt, "TGT", "the other pieces' vertices take the match of "
                                       "their nearest vertex on it")
    t0 = time.perf_counter()
    method = args.method
    if method == "auto":
        from fmapjax import pretrained

        method = "learned" if (args.checkpoint or pretrained.available()) else "axiomatic"
    seconds = {}
    if method == "axiomatic":
        match = match_axiomatic(src, tgt, AxiomaticConfig(), refine=args.zoomout,
                                cache_dir=args.cache_dir)
        p2p, seconds = match.best, match.seconds
        shown1, shown2 = src, tgt
    else:
        import dataclasses

        from fmapjax.data.prepare import prepare_shape
        from fmapjax.pipeline import learned_features, match_features

        params, cfg, label = _load_model(args.checkpoint)
        print(f"model: {label} (trained on {cfg.data.dataset}; inputs centred, unit area for "
              f"the spectrum, area {cfg.data.net_area} for the network, as in training)")
        if args.no_align:
            a_src = a_tgt = align.IDENTITY
        else:
            a_src = (_rotation_arg(args.rotation_src) if args.rotation_src
                     else align.geometric_rotation(src))
            if args.rotation_tgt:
                a_tgt = _rotation_arg(args.rotation_tgt)
            else:  # axiomatic fit to SRC, the whole-body fit on the learned map, the check
                a_tgt = align.reference_rotation(tgt, src, a_src, "SRC", cache_dir=args.cache_dir)
                a_tgt = align.learned_rotation(tgt, a_tgt, src, a_src, (params, cfg), "SRC",
                                               cache_dir=args.cache_dir)
                a_tgt = align.agreement_rotation(tgt, a_tgt, [("SRC", src, a_src)], (params, cfg),
                                                 cache_dir=args.cache_dir)[0]
        for name, a in (("SRC", a_src), ("TGT", a_tgt)):
            print(f"  {name} rotation ({a.method}, confidence {a.confidence:.2f}): "
                  f"{np.round(a.rotation, 3).tolist()}")
        seconds["align"] = time.perf_counter() - t0
        k_zo = cfg.eval.zoomout_k if args.zoomout else None
        data = dataclasses.replace(cfg.data, k=max(cfg.data.k, k_zo or 0))
        t1 = time.perf_counter()
        s1 = prepare_shape("SRC", src, a_src, data, args.cache_dir)
        s2 = prepare_shape("TGT", tgt, a_tgt, data, args.cache_dir)
        seconds["spectrum"] = time.perf_counter() - t1
        t1 = time.perf_counter()
        f1 = learned_features(cfg.net, params, s1.xyz, cfg.eval.orders)
        f2 = learned_features(cfg.net, params, s2.xyz, cfg.eval.orders)
        _, p2p0, p2p_zo = match_features(f1, s1, f2, s2, cfg.data.k, cfg.eval.mask,
                                         cfg.eval.alpha, k_zo, cfg.eval.zoomout_step)
        seconds["match"] = time.perf_counter() - t1
        p2p = p2p0 if p2p_zo is None else p2p_zo
        shown1, shown2 = s1.mesh, s2.mesh
    wall = time.perf_counter() - t0
    p2p_file = to_file_indices(p2p, src, tgt)
    written = _write_map(prefix, p2p_file)
    if args.png:
        png = prefix.with_name(prefix.name + ".png")
        _colour_png(png, shown1, shown2, p2p)
        written.append(png)
    print(f"matched {len(p2p_file)} vertices of {args.tgt} to {args.src} ({method}) in "
          f"{wall:.2f} s (" + ", ".join(f"{k} {v:.2f} s" for k, v in seconds.items()) + ")")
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
    run_dir = _writable_folder(Path(args.run_dir or Path("runs") / cfg.name), "--run-dir")
    shapes = prepare.prepare(cfg.data, None, args.data_root, args.cache_dir,
                             _progress("preparing"))
    if cfg.data.alignment == "file":  # keep the rotations the model was trained with
        import shutil

        run_dir.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(prepare.alignment_file(cfg.data.dataset), run_dir / "alignments.json")
    print(f"training {cfg.name} on {len(shapes)} {cfg.data.dataset} shapes "
          f"({cfg.data.split}) into {run_dir}")
    state = train.fit(cfg, shapes, run_dir, progress=True)
    print(f"done: step {int(state.step)}; checkpoints in {run_dir / 'checkpoints'}")
    return 0


def _eval(args) -> int:
    import dataclasses
    import json

    import numpy as np

    from fmapjax import evaluate, geodesics, pipeline, pretrained, train
    from fmapjax.data import datasets, prepare
    from fmapjax.errors import InputError

    if args.out is None and pretrained.available(args.checkpoint):
        raise InputError(f"{args.checkpoint}: a saved model folder; give --out for the results")
    params, cfg = train.load_params(args.checkpoint)
    dataset = args.dataset or cfg.data.dataset
    out = _writable_folder(Path(args.out or Path(args.checkpoint) / f"eval_{dataset}"), "--out")
    data = dataclasses.replace(cfg.data, dataset=dataset,
                               k=max(cfg.data.k, cfg.eval.zoomout_k))
    shapes = prepare.prepare(data, args.split, args.data_root, args.cache_dir,
                             _progress("preparing"))
    vts = {s.name: datasets.load_vts(dataset, s.name, s.mesh.n_vertices, args.data_root,
                                     s.mesh.kept) for s in shapes}
    feats = {s.name: pipeline.learned_features(cfg.net, params, s.xyz, cfg.eval.orders)
             for s in _progress("features")(shapes)}
    dists = {s.name: geodesics.distance_matrix(s.mesh, cache_dir=args.cache_dir)
             for s in _progress("geodesics")(shapes[:-1])}  # shape 1 of some pair
    rows, all_before, all_after = [], [], []
    pairs = [(a, b) for i, a in enumerate(shapes) for b in shapes[i + 1:]]
    from tqdm import tqdm

    for s1, s2 in tqdm(pairs, desc="pairs", unit="pair"):
        _, p2p, p2p_zo = pipeline.match_features(
            feats[s1.name], s1, feats[s2.name], s2, cfg.data.k, cfg.eval.mask, cfg.eval.alpha,
            cfg.eval.zoomout_k, cfg.eval.zoomout_step)
        dist1 = dists[s1.name]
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

    _writable_folder(Path(args.out).parent, f"--out {args.out}")
    fitted = "the rotation is fitted on it"
    reference = _read_input(args.reference, "reference", fitted)
    model = _load_model(args.checkpoint)[:2] if args.learned else None
    ref_name = Path(args.reference).name
    results = {}
    for path in args.meshes:
        mesh = _read_input(path, "mesh", fitted)
        a = align.reference_rotation(mesh, reference, align.IDENTITY, ref_name, args.cache_dir)
        if model is not None:
            a = align.learned_rotation(mesh, a, reference, align.IDENTITY, model, ref_name,
                                       flip_check=args.flip_check, cache_dir=args.cache_dir)
            a = align.agreement_rotation(mesh, a, [(ref_name, reference, align.IDENTITY)],
                                         model, cache_dir=args.cache_dir)[0]
        results[Path(path).stem] = a
        print(f"{path}: {a.method}, confidence {a.confidence:.2f}, "
              f"rotation {a.rotation.round(3).tolist()}")
    method = f"axiomatic map to {args.reference} (taken as the common frame), robust Kabsch"
    if model is not None:
        method += (f"; refined by Kabsch on the learned map of {args.checkpoint or 'the shipped model'}"
                   + (", half-turn checked by the learned energy" if args.flip_check else "")
                   + "; turned about up where the learned map disagrees with the axiomatic one "
                   "(align.agreement_rotation)")
    align.save_alignments(args.out, results, meta={"method": method, "ground_truth_used": False})
    print(f"wrote {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fmapjax", description="Deep functional maps in JAX: "
                                "non-rigid 3D shape correspondence.")
    p.add_argument("--version", action="version", version=f"fmapjax {__version__}")
    p.add_argument("--cache-dir", default=None,
                   help="where spectra, geodesics and compiled programs are cached "
                        "(default $FMAPJAX_CACHE or ~/.cache/fmapjax)")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="match two generated shapes and print the measured error")
    d.add_argument("--vertices", type=int, default=3000)
    d.set_defaults(run=_demo)

    m = sub.add_parser("match", help="match two meshes: writes PREFIX.txt (1-based, one line "
                                     "per vertex of TGT) and PREFIX.npy (0-based)")
    m.add_argument("src", help="source mesh (.off/.obj/.ply): the matched-to shape")
    m.add_argument("tgt", help="target mesh: one output line per vertex")
    m.add_argument("--out", required=True, help="output prefix")
    m.add_argument("--method", default="auto", choices=["auto", "learned", "axiomatic"],
                   help="auto: learned when a checkpoint is given or shipped, else axiomatic")
    m.add_argument("--checkpoint", default=None,
                   help="a run folder or pretrained folder (default: the shipped model)")
    m.add_argument("--zoomout", action=argparse.BooleanOptionalAction, default=True,
                   help="refine with ZoomOut (default on)")
    m.add_argument("--no-align", action="store_true",
                   help="trust the given frames (learned method): no automatic alignment")
    m.add_argument("--rotation-src", default=None, metavar="R",
                   help="rotation for SRC instead of the automatic one: AXIS:DEG or JSON 3x3")
    m.add_argument("--rotation-tgt", default=None, metavar="R", help="likewise for TGT")
    m.add_argument("--png", action="store_true", help="also write PREFIX.png (colour transfer)")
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
    e.add_argument("checkpoint", help="a run folder (runs/NAME) or a saved model folder "
                                      "(fmapjax/pretrained/faust_cpu)")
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
    a.add_argument("--learned", action="store_true",
                   help="refine each rotation by a whole-body fit on the learned map to the "
                        "reference (align.learned_rotation), then check it against the "
                        "axiomatic map (align.agreement_rotation)")
    a.add_argument("--flip-check", action="store_true",
                   help="with --learned: also try the half turn about up, keep the lower energy "
                        "(right on FAUST_r, unreliable on SCAPE_a: docs/RESULTS.md)")
    a.add_argument("--checkpoint", default=None,
                   help="with --learned: a run folder or saved model (default: the shipped one)")
    a.set_defaults(run=_align)
    return p


def _keep_compiled_programs(cache_dir) -> None:
    """Keep XLA's compiled programs between runs (JAX's persistent cache) in CACHE/xla,
    unless JAX_COMPILATION_CACHE_DIR says where (JAX_ENABLE_COMPILATION_CACHE=false: off).
    Every program is kept, however quick to compile: a repeated `match` of two
    5000-vertex meshes on the 2-core CPU took 26–29 s without the cache, ~22 s keeping only
    those over JAX's default 1 s, 11–12 s keeping all (docs/RESULTS.md); ~2 MB a mesh size."""
    import os

    import jax

    from fmapjax.spectral import default_cache_dir

    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return
    jax.config.update("jax_compilation_cache_dir",
                      str(Path(cache_dir or default_cache_dir()) / "xla"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    _keep_compiled_programs(args.cache_dir)
    try:
        return args.run(args)
    except FmapjaxError as exc:
        print(f"fmapjax {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
