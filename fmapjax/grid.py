"""A grid of experiments: cells that differ from one base config in a few settings, trained
on one budget, scored on the same test sets, and the tables they fill (the paper's
minimum-ingredients study: `experiments/ablation.toml`, `notebooks/ablation.ipynb`).

A grid file is TOML:

    name = "ablation"
    base = "faust_cpu.toml"            # a config file, relative to the grid file
    set = ["train.steps=1200"]         # the budget and settings every cell shares
    note = "..."                       # printed with the tables
    [tables]                           # table name → its title
    ablation = "..."
    [[eval]]                           # a test set: name, dataset, split, pairs (0: all), seed
    name = "F"
    dataset = "FAUST_r"
    [[cell]]                           # name, its own settings, its row in each table
    name = "E1"
    set = ["loss.orthogonality=0", "loss.laplacian=0"]
    rows = { ablation = "E1" }

`run` trains each cell in RUNS/NAME (`train.fit`: a killed cell resumes from its last
checkpoint and ends as an uninterrupted run would), scores its final step on every test set
(RUNS/NAME/eval_SET/errors.json, table.md, curves.png: `evaluate.write_report`), skips a
cell whose scores for that step are written, and writes RUNS/tables.md and tables.json.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from fmapjax import config as C, evaluate, model as M, train
from fmapjax.data import prepare
from fmapjax.errors import InputError
from fmapjax.files import atomic_write_text


@dataclasses.dataclass(frozen=True)
class EvalSet:
    """A test set: `pairs` pairs (0: every pair) of `dataset`'s `split`, drawn with `seed`,
    matched with the cell's inference settings changed by `overrides` (`eval.*` fields
    only, e.g. the fmap layer that reads the maps); `label`: its column in the tables
    (default: name)."""

    name: str
    dataset: str
    split: str = "test"
    pairs: int = 0
    seed: int = 0
    overrides: tuple = ()
    label: str = ""

    @property
    def column(self) -> str:
        return self.label or self.name


@dataclasses.dataclass(frozen=True)
class Cell:
    """One experiment: `overrides` on top of the grid's; `rows`: table name → row label."""

    name: str
    overrides: tuple = ()
    rows: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class Grid:
    name: str
    base: Path
    overrides: tuple
    evals: tuple
    cells: tuple
    tables: dict
    note: str = ""

    def cell(self, name: str) -> Cell:
        for c in self.cells:
            if c.name == name:
                return c
        raise InputError(f"grid {self.name!r} has no cell {name!r} "
                         f"(cells: {', '.join(c.name for c in self.cells)})")

    def config(self, cell: Cell, extra: tuple = ()) -> C.ExperimentConfig:
        """The cell's `ExperimentConfig`: the base, the grid's settings, the cell's, then
        `extra` (e.g. a quick mode's smaller budget)."""
        return C.load(self.base, [*self.overrides, *cell.overrides, *extra,
                                  f'name="{cell.name}"'])


def _fields(cls, data: dict, where: str) -> dict:
    names = {f.name for f in dataclasses.fields(cls)} - {"overrides"}
    unknown = set(data) - names - {"set"}
    if unknown:
        raise InputError(f"{where}: unknown field(s) {', '.join(sorted(unknown))}")
    out = {k: v for k, v in data.items() if k != "set"}
    if "set" in data:
        out["overrides"] = tuple(data["set"])
    return out


def load(path) -> Grid:
    """Read a grid file; errors name the file and the entry. Every cell's config is built
    once here, so a bad setting fails before anything trains."""
    path = Path(path)
    data = C.read_toml(path, "grid file")
    for key in ("name", "base", "cell", "eval"):
        if key not in data:
            raise InputError(f"{path}: needs {key!r}")
    unknown = set(data) - {"name", "base", "set", "note", "tables", "eval", "cell"}
    if unknown:
        raise InputError(f"{path}: unknown field(s) {', '.join(sorted(unknown))}")
    try:
        evals = tuple(EvalSet(**_fields(EvalSet, e, f"{path}: eval {i + 1}"))
                      for i, e in enumerate(data["eval"]))
        cells = tuple(Cell(**_fields(Cell, c, f"{path}: cell {i + 1}"))
                      for i, c in enumerate(data["cell"]))
    except TypeError as exc:  # a required field left out
        raise InputError(f"{path}: {exc}") from None
    for ev in evals:
        if any(not o.startswith("eval.") for o in ev.overrides):
            raise InputError(f"{path}: eval {ev.name!r} may change eval.* settings only, "
                             f"got {list(ev.overrides)}")
    tables = dict(data.get("tables", {}))
    for c in cells:
        for table in c.rows:
            if table not in tables:
                raise InputError(f"{path}: cell {c.name!r} fills table {table!r}, which "
                                 "[tables] does not name")
    for kind, items in (("cell", cells), ("eval", evals)):
        names = [x.name for x in items]
        if len(set(names)) != len(names):
            raise InputError(f"{path}: two {kind}s share a name ({', '.join(names)})")
    grid = Grid(data["name"], (path.parent / data["base"]).resolve(),
                tuple(data.get("set", ())), evals, cells, tables, data.get("note", ""))
    for c in cells:
        try:
            grid.config(c)
        except InputError as exc:
            raise InputError(f"{path}: cell {c.name!r}: {exc}") from None
    return grid


def _scores_path(runs: Path, cell: Cell, ev: EvalSet) -> Path:
    return runs / cell.name / f"eval_{ev.name}" / "errors.json"


def scores(grid: Grid, cell: Cell, runs, extra: tuple = ()) -> dict:
    """eval name → the errors.json of the cell's final step (absent if not written yet)."""
    steps = grid.config(cell, extra).train.steps
    out = {}
    for ev in grid.evals:
        path = _scores_path(Path(runs), cell, ev)
        if path.is_file():
            report = json.loads(path.read_text())
            if report.get("step") == steps:
                out[ev.name] = report
    return out


def run(grid: Grid, runs, cells=None, root=None, cache_dir=None, extra: tuple = (),
        stop_after: int | None = None, progress=None, log=print) -> dict:
    """Train and score `cells` (names; default all) of `grid` in folder `runs`, skipping
    each cell already scored on every test set at its final step, then write the tables
    (`write_tables`) and return them. `extra`: settings applied after the cells' own (the
    same for every cell, e.g. a quick mode's budget). `stop_after`: end each cell's
    training after that many more steps (as a kill would; it resumes on the next call).
    `log(message)` reports progress and `progress(iterable, desc)` wraps the loops (and
    switches on training's own bar) at the caller's edge."""
    runs = Path(runs)
    chosen = [grid.cell(n) for n in cells] if cells else list(grid.cells)
    prepared, tests = {}, {}
    wrap = progress
    for cell in chosen:
        cfg = grid.config(cell, extra)
        if len(scores(grid, cell, runs, extra)) == len(grid.evals):
            log(f"{cell.name}: done (step {cfg.train.steps}), skipped")
            continue
        extras = cfg.loss.extras()
        key = (cfg.data, extras)
        if key not in prepared:
            prepared[key] = prepare.training_shapes(cfg.data, extras, root, cache_dir)
        log(f"{cell.name}: training to step {cfg.train.steps} in {runs / cell.name}")
        state = train.fit(cfg, prepared[key], runs / cell.name, progress=progress is not None,
                          stop_after=stop_after)
        if int(state.step) < cfg.train.steps:
            log(f"{cell.name}: stopped at step {int(state.step)}; run again to resume")
            continue
        trained = M.load(runs / cell.name)
        for ev in grid.evals:
            if ev.name in scores(grid, cell, runs, extra):
                continue
            model = dataclasses.replace(trained, config=C.from_dict(
                C.apply_overrides(C.to_dict(trained.config), list(ev.overrides)),
                f"eval {ev.name}"))
            data = dataclasses.replace(cfg.inference_data(), dataset=ev.dataset)
            tkey = (data, ev.dataset, ev.split, ev.pairs, ev.seed)  # shared across readings
            if tkey not in tests:
                tests[tkey] = evaluate.test_pairs(data, ev.split, ev.pairs, ev.seed, root,
                                                  cache_dir, wrap)
            rows, before, after = evaluate.pair_errors(tests[tkey],
                                                       model.pair_maps(tests[tkey].shapes, wrap),
                                                       wrap)
            out = _scores_path(runs, cell, ev).parent
            out.mkdir(parents=True, exist_ok=True)
            report = evaluate.write_report(
                out, f"{cell.name}, {ev.name}", {"cell": cell.name, "eval": ev.name,
                                                 "dataset": ev.dataset, "split": ev.split,
                                                 "step": cfg.train.steps}, rows, before, after)
            log(f"{cell.name} on {ev.name}: {report['mean']:.2f} "
                f"({report['mean_zoomout']:.2f} after ZoomOut), {len(rows)} pairs")
    return write_tables(grid, runs, extra)


def tables(grid: Grid, runs, extra: tuple = ()) -> dict:
    """{"tables": table name → {"title", "rows": [{"row", "cell", EVAL: mean, EVAL+"_zoomout":
    mean after ZoomOut (None where not scored yet)}]}, "curves": EVAL → cell → the
    cumulative curves of every correspondence's error ("thresholds", "fraction",
    "fraction_zoomout", as errors.json keeps them), "budget", "note", "evals"}."""
    out = {}
    curves = {ev.name: {} for ev in grid.evals}
    for cell in grid.cells:
        for name, report in scores(grid, cell, runs, extra).items():
            curves[name][cell.name] = report["curve"]
    for table, title in grid.tables.items():
        rows = []
        for cell in grid.cells:
            if table not in cell.rows:
                continue
            s = scores(grid, cell, runs, extra)
            row = {"row": cell.rows[table], "cell": cell.name}
            for ev in grid.evals:
                row[ev.name] = s[ev.name]["mean"] if ev.name in s else None
                row[ev.name + "_zoomout"] = s[ev.name]["mean_zoomout"] if ev.name in s else None
            rows.append(row)
        out[table] = {"title": title, "rows": rows}
    cfg = grid.config(grid.cells[0], extra)
    budget = (f"{cfg.train.steps} steps of {cfg.train.batch} pairs × {cfg.data.n_points} "
              f"points on {cfg.data.dataset} ({cfg.data.split}), k = {cfg.data.k}")
    return {"grid": grid.name, "budget": budget, "note": grid.note,
            "evals": [dataclasses.asdict(ev) for ev in grid.evals], "tables": out,
            "curves": curves}


def markdown(result: dict) -> str:
    """The tables of `tables(...)` as markdown: one column per test set, before / after
    ZoomOut; '–' where a cell is not scored yet."""
    def cell_text(before, after):
        if before is None:
            return "–"
        return f"{before:.2f} / {after:.2f}"

    lines = [f"Budget: {result['budget']}."]
    if result["note"]:
        lines.append(result["note"])
    names = [ev["name"] for ev in result["evals"]]
    columns = [ev["label"] or ev["name"] for ev in result["evals"]]
    for table in result["tables"].values():
        lines += ["", f"**{table['title']}** (mean geodesic error ×100, before / after ZoomOut)",
                  "", "| | " + " | ".join(columns) + " |", "|---" * (len(names) + 1) + "|"]
        for row in table["rows"]:
            lines.append(f"| {row['row']} | " + " | ".join(
                cell_text(row[n], row[n + "_zoomout"]) for n in names) + " |")
    return "\n".join(lines) + "\n"


def write_tables(grid: Grid, runs, extra: tuple = ()) -> dict:
    """Write RUNS/tables.json and RUNS/tables.md (`tables`, `markdown`); returns the dict."""
    runs = Path(runs)
    runs.mkdir(parents=True, exist_ok=True)
    result = tables(grid, runs, extra)
    atomic_write_text(runs / "tables.json", json.dumps(result, indent=1))
    atomic_write_text(runs / "tables.md", markdown(result))
    return result
