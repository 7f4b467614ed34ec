"""The `fmapjax` command: `demo`, `match`, `align`, `preprocess`, `train`, `eval`. Each
command parses, reads, calls the library (`fmapjax.matching` for `match` and `align`),
writes and prints; the work is the library's.

Heavy modules (jax, libigl) load inside each command, so `fmapjax --help` stays instant.
"""

from __future__ import annotations

import argparse
import os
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
    from fmapjax.config import AxiomaticConfig
    from fmapjax.pipeline import match_axiomatic

    print("fmapjax demo: matching two generated limbs (two poses, different triangulations)")
    s1 = synthetic.limb(args.vertices, angle=0.0, seed=1)
    s2 = synthetic.limb(args.vertices + 150, angle=50.0, seed=2)
    gt_21 = synthetic.ground_truth_p2p(s1, s2)
    t0 = time.perf_counter()
    match = match_axiomatic(s1.mesh, s2.mesh, AxiomaticConfig(), cache_dir=_cache(args))
    wall = time.perf_counter() - t0
    m1 = normalise(s1.mesh)
    full = geodesics.source_rows(m1, gt_21)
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
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FmapjaxError(f"{flag}: cannot create the folder {folder} ({exc.strerror})") from None
    if not os.access(folder, os.W_OK):
        raise FmapjaxError(f"{flag}: the folder {folder} is not writable")
    return folder


def _write_map(prefix: Path, p2p_file) -> list[Path]:
    """Write PREFIX.txt (1-based) and PREFIX.npy (0-based), each atomically."""
    import numpy as np

    from fmapjax.files import atomic_write

    txt, npy = prefix.with_name(prefix.name + ".txt"), prefix.with_name(prefix.name + ".npy")
    atomic_write(txt, lambda f: np.savetxt(f, p2p_file + 1, fmt="%d"))
    atomic_write(npy, lambda f: np.save(f, p2p_file))
    return [txt, npy]


def _rotation_arg(text, flag: str):
    """A rotation given on the command line: a JSON 3×3 matrix, or AXIS:DEGREES."""
    import json

    from fmapjax.frames import Alignment
    from fmapjax.mesh import rotation_matrix

    if ":" in text and text.split(":")[0] in ("x", "y", "z"):
        axis, deg = text.split(":")
        try:
            return Alignment(rotation_matrix(axis, float(deg)), 1.0, "manual")
        except ValueError:
            pass
    else:
        try:
            return Alignment.from_json({"rotation": json.loads(text), "confidence": 1.0,
                                        "method": "manual"}, flag)
        except (ValueError, TypeError):
            pass
    raise FmapjaxError(f"{flag} {text!r}: give AXIS:DEGREES (e.g. x:-90) or a JSON "
                       "3×3 matrix")


def _match_jobs(args) -> list[tuple[str, str, Path]]:
    """(SRC, TGT, output prefix) of each pair: SRC TGT [TGT ...] --out PREFIX, or
    --pairs FILE --out FOLDER (one 'SRC TGT' a line, paths relative to FILE's folder;
    outputs FOLDER/SRCSTEM__TGTSTEM)."""
    if args.pairs is None:
        if args.src is None or not args.tgt:
            raise FmapjaxError("give SRC and TGT (or --pairs FILE)")
        prefix = Path(args.out)
        _writable_folder(prefix.parent, f"--out {args.out}")
        stems = [Path(t).stem for t in args.tgt]
        if len(set(stems)) < len(stems):
            raise FmapjaxError(f"TGT: several targets share a file name ({', '.join(stems)}); "
                               "their outputs PREFIX_NAME would collide")
        return [(args.src, t, prefix if len(stems) == 1 else prefix.with_name(
            f"{prefix.name}_{stem}")) for t, stem in zip(args.tgt, stems)]
    if args.src is not None:
        raise FmapjaxError("--pairs FILE lists the meshes: give no SRC or TGT with it")
    listing = Path(args.pairs)
    try:
        lines = listing.read_text().splitlines()
    except OSError as exc:
        raise FmapjaxError(f"--pairs {listing}: cannot read ({exc.strerror})") from None
    folder = _writable_folder(Path(args.out), f"--out {args.out}")
    jobs = []
    for number, line in enumerate(lines, 1):
        words = line.split("#", 1)[0].split()
        if not words:
            continue
        if len(words) != 2:
            raise FmapjaxError(f"{listing}:{number}: expected 'SRC TGT', got {line.strip()!r}")
        src, tgt = (str(listing.parent / w) for w in words)
        jobs.append((src, tgt, folder / f"{Path(src).stem}__{Path(tgt).stem}"))
    if not jobs:
        raise FmapjaxError(f"--pairs {listing}: no pairs in the file")
    if len({out for *_, out in jobs}) < len(jobs):
        raise FmapjaxError(f"--pairs {listing}: a pair is listed twice (or two share file "
                           "names); their outputs would collide")
    return jobs


def _match(args) -> int:
    from fmapjax import matching, pretrained
    from fmapjax.errors import InputError
    from fmapjax.evaluate import plot_transfer
    from fmapjax.mesh import read_mesh

    jobs = _match_jobs(args)  # every argument checked before the first match
    if args.method is None:
        args.method = "partial" if args.partial else "auto"
    if args.adapt < 0:
        raise InputError(f"--adapt {args.adapt}: give a number of steps >= 0")
    if args.adapt and args.method == "axiomatic":
        raise InputError("--adapt: the axiomatic method has no network to adapt")
    if args.method == "partial" and not args.partial:
        raise InputError("--method partial: the partial model's map alone, with --partial")
    for flag, given in (("--frame-angles", args.frame_angles is not None),
                        ("--any-frame", args.any_frame)):
        if given and not args.partial:
            raise InputError(f"{flag}: the partial model's frame search, with --partial")
    rotations = [_rotation_arg(text, flag) if text else None for text, flag in
                 ((args.rotation_src, "--rotation-src"), (args.rotation_tgt, "--rotation-tgt"))]
    meshes = {}  # each file read once, the model loaded once, for every pair
    model = None
    if args.checkpoint and len(args.checkpoint) > 1 and not args.partial:
        raise InputError(f"--checkpoint {' '.join(args.checkpoint)}: one model, except with "
                         "--partial (several partial models, the best map kept)")
    if not args.partial and args.method != "axiomatic" and (args.checkpoint or
                                                             pretrained.available()):
        model = matching.resolve_model(args.checkpoint and args.checkpoint[0])
    if args.partial:
        bad = [flag for flag, given in (("--method", args.method not in
                                         matching.PARTIAL_METHODS),
                                        ("--no-align", args.no_align),
                                        ("--rotation-src", args.rotation_src),
                                        ("--rotation-tgt", args.rotation_tgt),
                                        ("--adapt", args.adapt)) if given]
        if bad:
            raise InputError(f"--partial takes no {', '.join(bad)}: the partial model reads "
                             "the inputs in its own frame")
        model = matching.with_frame_search(matching.resolve_partial_models(args.checkpoint),
                                           args.frame_angles, args.any_frame, "--frame-angles")
    for src, tgt, out in jobs:
        if args.ahead is not None:
            args.ahead.wait((src, tgt))
        for path in (src, tgt):
            if path not in meshes:
                meshes[path] = read_mesh(path)
        if args.partial:
            result = matching.match_partial(meshes[src], meshes[tgt], model, args.zoomout,
                                            _cache(args), log=print, method=args.method)
            method = (f"partial, rank {result.pair.rank}, {result.member}"
                      if result.method == "partial" else result.method)
        else:
            result = matching.match(meshes[src], meshes[tgt], args.method, model,
                                    align_inputs=not args.no_align, rotation_src=rotations[0],
                                    rotation_tgt=rotations[1], zoomout=args.zoomout,
                                    cache_dir=_cache(args), log=print,
                                    adapt=args.adapt if model is not None else 0)
            method = result.method
        written = _write_map(out, result.p2p_21)
        if args.png:
            png = out.with_name(out.name + ".png")
            best = result.p2p_21_fitted if result.p2p_21_refined is None else result.p2p_21_refined
            plot_transfer(png, result.mesh_src, result.mesh_tgt, best)
            written.append(png)
        stages = {k: v for k, v in result.seconds.items() if k != "total"}
        print(f"matched {len(result.p2p_21)} vertices of {tgt} to {src} ({method}) "
              f"in {result.seconds['total']:.2f} s ("
              + ", ".join(f"{k} {v:.2f} s" for k, v in stages.items()) + ")")
        for p in written:
            print(f"  wrote {p}")
    return 0


def _decompose(path: str, k: int, cache_dir: Path) -> None:
    """Store in `cache_dir` the spectrum `matching.match` asks of the mesh file at `path`
    (its first k eigenpairs, the mesh in one piece and at unit area, as `match_axiomatic`
    decomposes it)."""
    from fmapjax.mesh import normalise, one_piece, read_mesh
    from fmapjax.spectral import cached_eigenpairs

    cached_eigenpairs(normalise(one_piece(read_mesh(path))[0]), k, cache_dir)


def _decompose_all(paths: list[str], k: int, cache_dir: Path, done) -> None:
    """The second process of `_SpectraAhead`: `_decompose` each of `paths` in turn, sending
    each path on the connection `done` once it is stored or has failed. Set up before it
    loads numpy: one BLAS thread, so that it and the first process share the two cores
    rather than four spinning threads."""
    for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[name] = "1"
    for path in paths:
        try:
            _decompose(path, k, cache_dir)
        except Exception:
            pass  # the match meets the same failure and reports it
        try:
            done.send(path)
        except OSError:  # the first process is gone
            return
    done.close()


class _SpectraAhead:
    """The spectra of the meshes `fmapjax match` will read, decomposed in a process of its
    own, each into the disk cache, in the order of the pairs: while this process imports
    JAX and loads its programs (~1.5 s, longer than two 5k-vertex meshes' eigenpairs), and
    while it matches the pairs before. `wait` blocks until a pair's are stored; the match
    then reads them from the cache. A mesh the second process fails on (an unreadable file,
    a cache that takes no files) is left to the match, which decomposes it itself or says
    what is wrong with it."""

    def __init__(self, process, reader):
        self._process, self._reader, self._done = process, reader, set()

    @classmethod
    def start(cls, args) -> _SpectraAhead | None:
        """None where nothing is worth doing ahead: another command than `match`, or
        --partial (its own spectra), or a platform where the process cannot be forked
        (spawning one would import as much as this process saves)."""
        if getattr(args, "command", None) != "match" or args.partial or (
                sys.platform != "linux"):
            return None
        import multiprocessing
        import signal

        from fmapjax.config import AxiomaticConfig

        try:
            jobs = _match_jobs(args)
        except FmapjaxError:
            return None  # `main` says what is wrong with the arguments
        paths = list(dict.fromkeys(path for src, tgt, _ in jobs for path in (src, tgt)))
        # The axiomatic candidate's k (128) covers the shipped model's (110): one
        # decomposition a mesh (a model asking for more decomposes again, in the match).
        k, cache = AxiomaticConfig().k_spectrum, _cache(args)
        fork = multiprocessing.get_context("fork")
        reader, writer = fork.Pipe(duplex=False)
        process = fork.Process(target=_decompose_all, args=(paths, k, cache, writer),
                               daemon=True)
        # Forked with Ctrl-C ignored: the first process answers it, and stops this one.
        answer = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            process.start()
        finally:
            signal.signal(signal.SIGINT, answer)
        writer.close()  # this process's copy: the reader then sees the end when the other exits
        return cls(process, reader)

    def wait(self, paths) -> None:
        """Block until each of `paths` is stored or failed, or the second process is gone."""
        while not self._done.issuperset(paths):
            try:
                self._done.add(self._reader.recv())
            except EOFError:  # it ended (or was killed): the match decomposes what is left
                self._done.update(paths)

    def stop(self) -> None:
        """End the second process now (its files are written whole or not at all)."""
        if self._process.is_alive():
            self._process.terminate()
        self._process.join()
        self._reader.close()


def _cache(args) -> Path:
    """The command line's cache folder: --cache-dir, else $FMAPJAX_CACHE or ~/.cache/fmapjax."""
    from fmapjax.files import default_cache_dir

    return Path(args.cache_dir) if args.cache_dir else default_cache_dir()


def _config(args):
    from fmapjax import config as C

    return C.load(getattr(args, "config", None), args.set or [])


def _progress(desc):
    from tqdm import tqdm

    return lambda it: tqdm(it, desc=desc, unit="shape")


def _progress_named(it, desc):
    """A progress bar for `evaluate`'s loops (`progress(iterable, desc)`)."""
    from tqdm import tqdm

    return tqdm(it, desc=desc, unit="pair" if desc == "pairs" else "shape")


def _preprocess(args) -> int:
    import dataclasses

    from tqdm import tqdm

    from fmapjax.data import preprocess

    cfg = _config(args)
    data = dataclasses.replace(cfg.inference_data(), dataset=args.dataset)
    cache = _cache(args)
    t0 = time.perf_counter()
    every = preprocess.jobs(data, args.data_root)
    todo = preprocess.missing(every, data, args.data_root, cache)
    where = (f"on the Dask cluster at {args.scheduler}" if args.scheduler else
             f"on {args.workers} Dask worker processes" if args.workers > 1 else "here")
    print(f"{data.dataset}: {len(every) - len(todo)} of {len(every)} shapes already in "
          f"{cache}; computing {len(todo)} {where} (eigenpairs k={data.k}, and the geodesic "
          "matrix of each test shape)")
    done = preprocess.run(todo, data, args.data_root, cache, args.workers, args.scheduler,
                          lambda it, total: tqdm(it, total=total, desc="shapes", unit="shape"))
    busy = sum(seconds for _, seconds in done)
    print(f"{data.dataset}: ready in {time.perf_counter() - t0:.1f} s "
          f"({busy:.1f} s of work in {len(done)} jobs)")
    return 0


def _partial_pairs(cfg, split: str, args, rank_k: int | None = None):
    """The SHREC'16 partial pairs of `split` for a partial config (`prepare.prepare_shrec16`)."""
    from fmapjax.data import prepare
    from fmapjax.errors import InputError

    if cfg.data.dataset != "SHREC16_partial":
        raise InputError(f"task 'partial' trains on data.dataset = 'SHREC16_partial', got "
                         f"{cfg.data.dataset!r}")
    p = cfg.partial
    return prepare.prepare_shrec16(cfg.data, p.kinds, split, p.seed, p.test_share, p.val_share,
                                   p.rank_cap, args.data_root, _cache(args),
                                   _progress(f"preparing {split}"), rank_k)


def _train(args) -> int:
    from fmapjax import train
    from fmapjax.data import prepare

    if args.devices is not None:
        args.set = [*(args.set or []), f"train.devices={args.devices}"]
    if (args.coordinator or args.processes is not None or args.process_id is not None
            or os.environ.get("JAX_COORDINATOR_ADDRESS") or os.environ.get("FMAPJAX_PROCESSES")):
        train.join_processes(None if args.coordinator == "auto" else args.coordinator,
                             args.processes, args.process_id)
    import jax

    primary = jax.process_index() == 0
    cfg = _config(args)
    run_dir = Path(args.run_dir or Path("runs") / cfg.name)
    if primary:
        run_dir = _writable_folder(run_dir, "--run-dir")
    if cfg.task == "partial":
        shapes = _partial_pairs(cfg, "train", args)
    else:  # with the loss table's geodesic or supervised terms where the loss has them
        shapes = prepare.training_shapes(cfg.data, cfg.loss.extras(), args.data_root,
                                         _cache(args), _progress_named)
    if not primary:  # process 0 writes the run folder's files and reports
        train.fit(cfg, shapes, run_dir, progress=False)
        return 0
    if cfg.data.alignment == "file" and cfg.task == "full":  # keep the rotations the model was trained with
        import shutil

        shutil.copyfile(prepare.alignment_file(cfg.data.dataset), run_dir / "alignments.json")
    if cfg.data.frame_reference:  # the frame `fmapjax match` puts SRC in for this model
        from fmapjax.model import save_frame_reference

        save_frame_reference(run_dir, prepare.frame_reference(cfg.data, args.data_root))
    where = (f" ({jax.process_count()} processes, {jax.device_count()} devices)"
             if jax.process_count() > 1 else "")
    print(f"training {cfg.name} on {len(shapes)} {cfg.data.dataset} shapes "
          f"({cfg.data.split}) into {run_dir}{where}")
    state = train.fit(cfg, shapes, run_dir, progress=True)
    print(f"done: step {int(state.step)}; checkpoints in {run_dir / 'checkpoints'}")
    return 0


def _eval(args) -> int:
    import dataclasses

    from fmapjax import evaluate, model as M
    from fmapjax.errors import InputError

    first = args.checkpoint[0]
    if args.out is None and M.is_saved(first):
        raise InputError(f"{first}: a saved model folder; give --out for the results")
    models = [M.load(c, args.step) for c in args.checkpoint]
    if args.set:  # e.g. --set eval.alpha=3: inference settings other than the model's own
        from fmapjax import config as C

        models = [dataclasses.replace(m, config=C.from_dict(
            C.apply_overrides(C.to_dict(m.config), args.set), "--set")) for m in models]
    model = models[0]
    cfg = model.config
    dataset = args.dataset or cfg.data.dataset
    out = _writable_folder(Path(args.out or Path(first) / f"eval_{dataset}"), "--out")
    if args.adapt < 0:
        raise InputError(f"--adapt {args.adapt}: give a number of steps >= 0")
    if len(models) > 1 and any(m.config.task != "partial" for m in models):
        raise InputError(f"{' '.join(args.checkpoint)}: several models only for partial ones "
                         "(pooled as `fmapjax match --partial` pools them)")
    if cfg.task == "partial":
        if args.adapt:
            raise InputError("--adapt: not available for a partial model")
        return _eval_partial(args, models, out)
    cache = _cache(args)
    test = evaluate.test_pairs(dataclasses.replace(cfg.inference_data(), dataset=dataset),
                               args.split, args.pairs, args.seed, args.data_root, cache,
                               _progress_named)
    if args.path == "files":
        pair_maps = model.pair_maps(test.shapes, _progress_named, args.adapt)
    else:  # as `fmapjax match` runs: the meshes as stored, aligned per pair, chosen
        from fmapjax import matching
        from fmapjax.data import datasets

        raw = {s.name: datasets.load_shape(dataset, s.name, args.data_root) for s in test.shapes}

        def pair_maps(s1, s2):
            r = matching.match(raw[s1.name], raw[s2.name], model=model, cache_dir=cache,
                               adapt=args.adapt)
            extra = {"chosen": r.method, "seconds": round(r.seconds["total"], 2),
                     "rotation_tgt": r.alignment_tgt.method}
            for name, p2p in r.candidates.items():  # each candidate's own error, to judge the choice
                extra[f"error_zoomout_{name}"] = float(evaluate.geodesic_errors(
                    p2p, test.vts[s1.name], test.vts[s2.name], test.dists[s1.name], 1.0).mean())
                extra[f"score_{name}"] = dataclasses.asdict(r.scores[name])
            return r.p2p_21_fitted, r.p2p_21_refined, extra
    rows, before, after = evaluate.pair_errors(test, pair_maps, _progress_named)
    label = f"{cfg.data.dataset}→{dataset}" + (" (fmapjax match)" if args.path == "match" else "")
    report = evaluate.write_report(out, label, {"checkpoint": str(first),
                                                "dataset": dataset, "split": args.split,
                                                "path": args.path, "adapt": args.adapt},
                                   rows, before, after)
    print(f"{label}: {len(rows)} pairs, mean geodesic error x100 {report['mean']:.2f}, "
          f"{report['mean_zoomout']:.2f} after ZoomOut; wrote {out}/errors.json, table.md, "
          "curves.png")
    return 0


def _eval_partial(args, models, out: Path) -> int:
    """`fmapjax eval` of partial models: every SHREC'16 partial shape of the split into its
    class's null shape, scored per vertex (`evaluate.partial_errors`); several models are
    pooled (`matching.pooled_partial`), each pair's kept model in its row."""
    import dataclasses
    import json

    import numpy as np
    from tqdm import tqdm

    from fmapjax import evaluate, geodesics, matching
    from fmapjax.data import datasets
    from fmapjax.mesh import area

    models = matching.resolve_partial_models(list(models))
    names = matching.member_names(models)
    cfg = models[0].config
    infer = dataclasses.replace(cfg, data=cfg.inference_data())
    pairs = _partial_pairs(infer, args.split, args, rank_k=cfg.data.k)
    cache = _cache(args)
    nulls, feats, rows = {}, {}, []
    errors = {kind: ([], []) for kind in cfg.partial.kinds}  # (before, after) per vertex
    for pair in tqdm(pairs, desc="pairs", unit="pair"):
        name, cls = pair.partial.name, datasets.shrec16_class(pair.partial.name)
        if cls not in nulls:  # geodesics on the null mesh as stored, in its own units
            null = datasets.load_shrec16(f"null_{cls}", args.data_root)
            nulls[cls] = (null, geodesics.distance_matrix(null, cache_dir=cache),
                          np.sqrt(area(null)))
            feats[cls] = [m.features(pair.full) for m in models]
        null, dist, sqrt_area = nulls[cls]
        kept, maps, scores = matching.pooled_partial(models, pair, feats_full=feats[cls])
        _, p2p, p2p_zo, frame = maps[kept]
        gt = datasets.load_baryc(name, pair.partial.mesh.n_vertices, null, args.data_root)
        e0, e1 = (evaluate.partial_errors(m, *gt, null.faces, dist, sqrt_area) for m in (p2p, p2p_zo))
        kind = name.split("_")[0]
        errors[kind][0].append(e0)
        errors[kind][1].append(e1)
        rows.append({"shape": name, "kind": kind, "rank": pair.rank,
                     "n_vertices": int(len(p2p)), "error": float(e0.mean()),
                     "error_zoomout": float(e1.mean()),
                     "frame_degrees": None if frame is None else round(frame.degrees, 2),
                     **({"model": names[kept],
                         "scores": {n: dataclasses.asdict(v) for n, v in scores.items()}}
                        if scores else {})})
    summary = {}
    for kind, (before, after) in errors.items():
        if before:
            summary[kind] = {"pairs": len(before),
                             "mean_vertices": float(np.concatenate(before).mean()),
                             "mean_vertices_zoomout": float(np.concatenate(after).mean()),
                             "mean_pairs": float(np.mean([e.mean() for e in before])),
                             "mean_pairs_zoomout": float(np.mean([e.mean() for e in after]))}
    (out / "errors.json").write_text(json.dumps({"checkpoint": " ".join(args.checkpoint),
                                                 "step": args.step, "split": args.split,
                                                 "summary": summary, "pairs": rows}, indent=1))
    lines = ["| SHREC'16 | pairs | fmapjax | + ZoomOut | per-pair mean | + ZoomOut |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {kind} | {v['pairs']} | {v['mean_vertices']:.2f} | "
              f"{v['mean_vertices_zoomout']:.2f} | {v['mean_pairs']:.2f} | "
              f"{v['mean_pairs_zoomout']:.2f} |" for kind, v in summary.items()]
    (out / "table.md").write_text("\n".join(lines) + "\n")
    evaluate.plot_curves({f"{kind}{tag}": evaluate.cumulative_curve(np.concatenate(errors[kind][i]))
                          for kind in summary for i, tag in ((0, ""), (1, " + ZoomOut"))},
                         out / "curves.png", title=f"SHREC'16 partial, {args.split}")
    for kind, v in summary.items():
        print(f"SHREC'16 {kind} ({args.split}): {v['pairs']} pairs, mean geodesic error x100 "
              f"{v['mean_vertices']:.2f}, {v['mean_vertices_zoomout']:.2f} after ZoomOut "
              f"(per-pair means {v['mean_pairs']:.2f}, {v['mean_pairs_zoomout']:.2f})")
    print(f"wrote {out}/errors.json, table.md, curves.png")
    return 0


def _align(args) -> int:
    from fmapjax import frames, matching

    _writable_folder(Path(args.out).parent, f"--out {args.out}")
    results = matching.align_meshes(args.meshes, args.reference, args.checkpoint, args.learned,
                                    args.flip_check, _cache(args), log=print)
    method = f"axiomatic map to {args.reference} (taken as the common frame), robust Kabsch"
    if args.learned:
        method += (f"; refined by Kabsch on the learned map of {args.checkpoint or 'the shipped model'}"
                   + (", half-turn checked by the learned energy" if args.flip_check else "")
                   + "; turned about up where the learned map disagrees with the axiomatic one "
                   "(align.agreement_rotation)")
    frames.save_alignments(args.out, results, meta={"method": method, "ground_truth_used": False})
    print(f"wrote {args.out}")
    return 0


def _grid(args) -> int:
    from fmapjax import grid

    g = grid.load(args.grid)
    runs = _writable_folder(Path(args.runs or Path("runs") / g.name), "--runs")
    cells = [c.strip() for c in args.cells.split(",") if c.strip()] if args.cells else None
    if args.tables:
        result = grid.write_tables(g, runs, tuple(args.set or ()))
    else:
        result = grid.run(g, runs, cells, args.data_root, _cache(args), tuple(args.set or ()),
                          args.stop_after, progress=_progress_named)
    print(grid.markdown(result))
    print(f"wrote {runs / 'tables.md'} and {runs / 'tables.json'}")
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
                                     "per vertex of TGT) and PREFIX.npy (0-based); several "
                                     "TGTs: PREFIX_NAME.txt/.npy each, in one process")
    m.add_argument("src", nargs="?", help="source mesh (.off/.obj/.ply): the matched-to shape")
    m.add_argument("tgt", nargs="*", help="target mesh(es): one output line per vertex; "
                                          "several are matched one after another in one "
                                          "process (spectra, model and compiled programs "
                                          "reused)")
    m.add_argument("--pairs", default=None, metavar="FILE",
                   help="match the pairs listed in FILE instead, one 'SRC TGT' a line (paths "
                        "relative to FILE's folder, # comments), in one process; --out is "
                        "then a folder receiving SRCSTEM__TGTSTEM.txt/.npy")
    m.add_argument("--out", required=True, help="output prefix (with --pairs: a folder)")
    m.add_argument("--method", default=None,
                   choices=["auto", "learned", "axiomatic", "partial"],
                   help="auto (the default for full shapes): with a model (given or shipped), "
                        "both the learned and the axiomatic map, keeping the learned one "
                        "unless the axiomatic one keeps orientation and is both nearer "
                        "orthogonal and more rigid (fmapjax.quality); without one, "
                        "axiomatic. With "
                        "--partial: partial (the default), the partial models' map; auto "
                        "also runs the full-shape matcher when TGT has at least half of "
                        "SRC's area and keeps the better map by orientation kept, then "
                        "geodesic distortion")
    m.add_argument("--checkpoint", action="append", default=None, metavar="MODEL",
                   help="a run folder, a saved model folder or a shipped model's name (default: "
                        "the shipped human model; animals: smal_cpu). With --partial, a "
                        "partial model, repeated for several (default: the two shipped ones): "
                        "each searches TGT's frame and the least distorted map is kept")
    m.add_argument("--zoomout", action=argparse.BooleanOptionalAction, default=True,
                   help="refine with ZoomOut (default on)")
    m.add_argument("--no-align", action="store_true",
                   help="trust the given frames (learned method): no automatic alignment")
    m.add_argument("--rotation-src", default=None, metavar="R",
                   help="rotation for SRC instead of the automatic one: AXIS:DEG or JSON 3x3")
    m.add_argument("--rotation-tgt", default=None, metavar="R", help="likewise for TGT")
    m.add_argument("--png", action="store_true", help="also write PREFIX.png (colour transfer)")
    m.add_argument("--adapt", type=int, default=0, metavar="N",
                   help="test-time adaptation: fine-tune a copy of the network on each pair "
                        "for N steps of its training loss before the learned map (default 0: "
                        "none; the model itself is never changed)")
    m.add_argument("--partial", action="store_true",
                   help="TGT is a part of SRC's surface (a cut, holes, a missing limb), in "
                        "SRC's units: the partial models (the two shipped, or --checkpoint) map "
                        "every vertex of TGT to SRC, the least distorted map kept; inputs in "
                        "the models' frame (for the shipped ones, SHREC'16's: docs/RESULTS.md)")
    m.add_argument("--frame-angles", type=float, nargs="+", default=None, metavar="DEG",
                   help="with --partial: the search for the frame of TGT's network input "
                        "tries TGT as given and turned by ±DEG about x, y and z for each DEG, "
                        "and keeps the least distorted map (fmapjax.pipeline."
                        "search_partial_frame); 0: none, TGT as given; default: the model's "
                        "own (eval.frame_angles)")
    m.add_argument("--any-frame", action="store_true",
                   help="with --partial, for a TGT in an unknown frame: first try it under "
                        "the 24 turns that take the axes onto axes, then the --frame-angles "
                        "turns about the least distorted (eval.frame_any; 36 maps, about twice "
                        "the default search's time)")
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
    pp.add_argument("--workers", type=int, default=1, metavar="N",
                    help="run the shapes as tasks on a local Dask cluster of N processes "
                         "(pip install 'fmapjax[cluster]'); default 1: here")
    pp.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="an existing Dask scheduler (tcp://host:8786) instead; its workers "
                         "must see the data and cache folders at the same paths")
    data_args(pp)
    pp.set_defaults(run=_preprocess)

    t = sub.add_parser("train", help="train a model from a TOML config (experiments/*.toml)")
    t.add_argument("config")
    t.add_argument("--run-dir", default=None, help="default runs/NAME; resumes if present")
    t.add_argument("--devices", type=int, default=None, metavar="N",
                   help="split each batch over N devices (data parallel; train.devices; a "
                        "run resumes on any count)")
    t.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="several processes or hosts (jax.distributed): process 0's address "
                        "(else $JAX_COORDINATOR_ADDRESS), or 'auto' where JAX finds the "
                        "cluster (SLURM, Open MPI); each batch is split over every "
                        "process's devices and process 0 writes the run folder")
    t.add_argument("--processes", type=int, default=None, metavar="P",
                   help="with --coordinator: the number of processes (else $FMAPJAX_PROCESSES)")
    t.add_argument("--process-id", type=int, default=None, metavar="I",
                   help="with --coordinator: this process's index, 0..P-1 "
                        "(else $FMAPJAX_PROCESS_ID)")
    data_args(t)
    t.set_defaults(run=_train)

    g = sub.add_parser("grid", help="train and score every cell of a grid of experiments "
                                    "(experiments/grids/*.toml), skipping finished cells and "
                                    "resuming a stopped one; writes tables.md and tables.json")
    g.add_argument("grid", help="the grid file")
    g.add_argument("--runs", default=None, help="folder of the cells' runs (default runs/NAME)")
    g.add_argument("--cells", default=None, metavar="A,B",
                   help="only these cells (default: all, in the file's order)")
    g.add_argument("--stop-after", type=int, default=None, metavar="STEPS",
                   help="end each cell's training after this many more steps (resumes later)")
    g.add_argument("--tables", action="store_true",
                   help="only write the tables from the scores already there")
    data_args(g)
    g.set_defaults(run=_grid)

    e = sub.add_parser("eval", help="geodesic errors of a trained model on every test pair")
    e.add_argument("checkpoint", nargs="+",
                   help="a run folder (runs/NAME) or a saved model folder "
                        "(fmapjax/pretrained/faust_cpu); several partial models are pooled "
                        "as `fmapjax match --partial` pools them")
    e.add_argument("--dataset", default=None, help="default: the training dataset")
    e.add_argument("--split", default="test")
    e.add_argument("--out", default=None, help="default CHECKPOINT/eval_DATASET")
    e.add_argument("--path", choices=["files", "match"], default="files",
                   help="files: shapes in the frames of the alignment files, the model's maps "
                        "(Table 1); match: each pair as `fmapjax match` runs it (the meshes "
                        "as stored, aligned per pair, the better of the learned and the "
                        "axiomatic map)")
    e.add_argument("--pairs", type=int, default=0, metavar="N",
                   help="score N seeded random pairs of the split instead of all")
    e.add_argument("--seed", type=int, default=0, help="with --pairs: which pairs")
    e.add_argument("--adapt", type=int, default=0, metavar="N",
                   help="as `fmapjax match --adapt`: each pair by a copy of the network "
                        "fine-tuned on it for N steps")
    e.add_argument("--step", type=int, default=None,
                   help="a training run's checkpoint at this step (default: the latest)")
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
    """Keep the compiled programs of `fmapjax.programs.kept` functions between runs in
    CACHE/programs (FMAPJAX_KEEP_PROGRAMS=0: not those), and XLA's of the others (JAX's
    persistent cache) in CACHE/xla, unless JAX_COMPILATION_CACHE_DIR says where
    (JAX_ENABLE_COMPILATION_CACHE=false: off).
    Every program is kept, however quick to compile: a repeated `match` of two
    5000-vertex meshes on the 2-core CPU took 26–29 s without the cache, ~22 s keeping only
    those over JAX's default 1 s, 11–12 s keeping all (docs/RESULTS.md); ~5 MB for the 20
    programs of one match."""
    import jax

    from fmapjax import programs
    from fmapjax.files import default_cache_dir

    root = Path(cache_dir or default_cache_dir())
    if os.environ.get("FMAPJAX_KEEP_PROGRAMS", "1") != "0":
        programs.keep_in(root / "programs")  # no tracing or compiling in a later process
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return
    jax.config.update("jax_compilation_cache_dir", str(root / "xla"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    # JAX's default also turns on XLA's GPU autotuning cache, whose path under the cache
    # folder enters every program's key: a copied or moved cache folder then never hits.
    jax.config.update("jax_persistent_cache_enable_xla_caches", "none")


def main(argv=None, ahead: _SpectraAhead | None = None) -> int:
    """Run one command (argv: the arguments, default sys.argv[1:]); returns the exit status.
    Changes no global state, so a notebook or a test can call it in-process. `ahead`:
    spectra being decomposed in another process, which `match` waits for (`entry`'s)."""
    args = build_parser().parse_args(argv)
    args.ahead = ahead
    try:
        return args.run(args)
    except FmapjaxError as exc:
        print(f"fmapjax {args.command}: error: {exc}", file=sys.stderr)
        return 2


def entry() -> None:
    """The `fmapjax` executable: `main` in a process of its own, which also keeps XLA's
    compiled programs between runs (`_keep_compiled_programs`) and, for `match`, has the
    meshes decomposed in a second process meanwhile (`_SpectraAhead`)."""
    argv = sys.argv[1:]
    args, _ = build_parser().parse_known_args(argv)  # exits here on --help / bad usage
    ahead = _SpectraAhead.start(args)  # before JAX loads: the second process is forked
    try:
        _keep_compiled_programs(args.cache_dir)
        status = main(argv, ahead)
    except KeyboardInterrupt:
        # Every file is written whole or not at all (fmapjax.files), so leave at once: an
        # interpreter's normal exit waits on XLA's running work and can crash inside it.
        print(f"fmapjax {args.command}: interrupted", file=sys.stderr, flush=True)
        if ahead is not None:
            ahead.stop()
        os._exit(130)
    finally:
        if ahead is not None:
            ahead.stop()
    sys.exit(status)


if __name__ == "__main__":
    entry()
