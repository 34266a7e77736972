"""The report of a parameter sweep: trade-off figures and a summary table.

For each swept parameter with two values or more, one figure ``tradeoff_KEY.png``: a row of
panels per figure group of the target (e.g. the frame-averaged and the within-frame residual
of the demo), a column per combination of the other swept parameters; in each panel one line
per member of the group (e.g. per controller: g = 0.2, g = 1.1, optimised map) against the
parameter, the mean over the seeds with the seeds' standard deviation as error bars, and the
group's reference (e.g. the open loop) dotted. ``README.md`` gives the command, the grid, the
mean of every figure at every grid point, the failed runs with their errors, and the figures.
"""

import itertools
import math
import re

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import NullLocator

from ..sweep.grid import cell_value
from ._files import save_figure, staged_dir

__all__ = ["write_sweep_report", "figure_tradeoff", "report_names", "MAX_PANELS"]

#: Columns of a trade-off figure at most (combinations of the other swept parameters).
MAX_PANELS = 6
#: Values above this many times a group's reference are drawn at the top edge, off scale.
_OFF_SCALE = 10.0
#: Grid points listed in the README's table at most (the Parquet table has them all).
MAX_TABLE_ROWS = 60


def _cells(grid):
    """The grid's values as the table holds them (a tuple as its ``a/b`` text)."""
    return {k: tuple(cell_value(v) for v in values) for k, values in grid.items()}


def _swept(grid):
    """Swept keys with two values or more."""
    return [k for k, v in grid.items() if len(v) > 1]


def _x_keys(grid, seeds):
    """Keys drawn on an x axis: the swept ones, or the seed when nothing else varies."""
    return _swept(grid) or (["seed"] if len(seeds) > 1 else [])


def _file_name(key):
    return "tradeoff_" + re.sub(r"[^A-Za-z0-9_.-]", "_", key) + ".png"


def report_names(grid, seeds):
    """Files the report writes for a grid.

    Parameters
    ----------
    grid : dict
        Swept key -> values.
    seeds : sequence of int

    Returns
    -------
    list of str
        ``README.md`` and one ``tradeoff_KEY.png`` per drawn key.
    """
    return ["README.md"] + [_file_name(k) for k in _x_keys(grid, seeds)]


def _members(table, group):
    """Columns of a figure group (``prefix.NAME``), in table order."""
    return [c for c in table.columns if c.startswith(group.prefix + ".")
            and c != group.reference and table[c].dtype.kind in "fiu"]


def _ok(table):
    return table[table["error"].isna()] if "error" in table else table


def _numeric(values):
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def figure_tradeoff(table, key, grid, plots):
    """Figure groups against one swept parameter (module docstring).

    Parameters
    ----------
    table : pandas.DataFrame
        The sweep's rows (failed runs are left out of the means).
    key : str
        The parameter on the x axis (a swept key, or ``seed``).
    grid : dict
        Swept key -> values (to order the x axis and the panels).
    plots : sequence of PlotGroup
        Figure groups of the target; groups without a column in ``table`` are skipped.

    Returns
    -------
    matplotlib.figure.Figure
    """
    ok, grid = _ok(table), _cells(grid)
    groups = [g for g in plots if _members(table, g)]
    if not groups:
        raise ValueError("figure_tradeoff: no figure group of the target is in the table")
    xs = list(grid[key]) if key in grid else sorted(table[key].unique())
    others = [k for k in _swept(grid) if k != key]
    combos = list(itertools.product(*(grid[k] for k in others)))[:MAX_PANELS]
    numeric = _numeric(xs)
    pos = np.asarray(xs, float) if numeric else np.arange(len(xs), dtype=float)
    fig = Figure(figsize=(max(4.6 * len(combos) + 1.0, 8.0), 4.0 * len(groups) + 0.8))
    any_off = any_lost = False
    axes = np.atleast_2d(fig.subplots(len(groups), len(combos), squeeze=False))
    for (r, group), (c, combo) in itertools.product(enumerate(groups), enumerate(combos)):
        ax = axes[r, c]
        sel_all = table
        for k, v in zip(others, combo):
            sel_all = sel_all[sel_all[k] == v]
        sel = _ok(sel_all)
        cols = _members(table, group) + ([group.reference] if group.reference in table else [])
        curves = {col: [np.array([_stat(sel, key, x, col, f) for x in xs])
                        for f in ("mean", "std", "count")] for col in cols}
        top = _top(curves, group.reference)
        ran = np.array([len(sel[sel[key] == x]) for x in xs])  # successful runs at each value
        for i, (col, (mean, std, n)) in enumerate(curves.items()):
            is_ref = col == group.reference
            name = group.reference_label if is_ref else _label(col[len(group.prefix) + 1:])
            color = "k" if is_ref else f"C{i}"
            ax.errorbar(pos, mean, yerr=np.where(n > 1, std, np.nan), capsize=3, ms=4,
                        color=color, ls=":" if is_ref else "-", marker="" if is_ref else "o",
                        label=name)
            off = mean > top
            if np.any(off):  # drawn at the top edge, not to scale
                any_off = True
                ax.plot(pos[off], np.full(off.sum(), top), ls="", marker="^", ms=9, color=color,
                        clip_on=False)
            lost = ~np.isfinite(mean) & (ran > 0)  # runs that returned no finite value (a diverged loop)
            if np.any(lost) and np.isfinite(top):
                any_lost = True
                ax.plot(pos[lost], np.full(lost.sum(), top), ls="", marker="X", ms=9, color=color,
                        clip_on=False)
        for x, px in zip(xs, pos):  # grid values where every run failed
            if len(sel_all[sel_all[key] == x]) and not len(sel[sel[key] == x]):
                ax.axvline(px, color="red", ls="--", lw=1.2, label="every run failed here")
        finite = np.concatenate([m[np.isfinite(m)] for m, _, _ in curves.values()])
        if finite.size and np.all(finite > 0):
            ax.set_yscale("log")
        if not finite.size:
            ax.set_yticks([])
            ax.text(0.5, 0.5, "no successful run", ha="center", va="center",
                    transform=ax.transAxes, color="red")
        if np.isfinite(top):
            ax.set_ylim(top=top)
        span = np.ptp(pos) or 1.0
        ax.set_xlabel(_axis_label(key))
        if not numeric:
            ax.set_xticks(pos, [str(x) for x in xs])
            ax.set_xlim(pos.min() - 0.1 * span, pos.max() + 0.1 * span)
        elif len(xs) > 2 and min(xs) > 0 and max(xs) / min(xs) > 20:
            ax.set_xscale("log")
        else:
            ax.set_xlim(pos.min() - 0.05 * span, pos.max() + 0.05 * span)
        if numeric and len(xs) <= 8:  # the grid's own values as ticks, short, never overlapping
            ax.set_xticks(pos, [f"{x:g}" for x in xs], rotation=35 if len(xs) > 4 else 0,
                          ha="right" if len(xs) > 4 else "center")
            ax.xaxis.set_minor_locator(NullLocator())
        if c == 0:
            ax.set_ylabel(group.label)
        ax.grid(True, which="both", alpha=0.3)
        title = _panel_title(others, combo)
        if title:
            ax.set_title(title, fontsize=10)
    n_seeds = ok["seed"].nunique() if len(ok) else 0
    fig.suptitle(f"Sweep over {key}: mean over {n_seeds} seed{'s' * (n_seeds != 1)}"
                 + (" (bars: standard deviation over the seeds)" if n_seeds > 1 else "")
                 + (f"\n▲: a mean above {_OFF_SCALE:g} x the reference, drawn at the top edge "
                    "(off scale)" if any_off else "")
                 + ("\n✕ at the top edge: the runs returned no finite value (e.g. a diverging, unstable loop)"
                    if any_lost else ""),
                 fontsize=11)
    legend = {}
    for ax in axes.flat:  # one entry per label, from whichever panel has it
        for h, lab in zip(*ax.get_legend_handles_labels()):
            legend.setdefault(lab, h)
    handles, labels = list(legend.values()), list(legend)
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0),
               ncol=min(len(labels), 5), fontsize=9, frameon=False)
    fig.tight_layout(rect=(0, 0.02, 1, 0.97))
    return fig


def _top(curves, reference):
    """Upper y limit: ``_OFF_SCALE`` times the reference's largest value when some value is
    above that (those are drawn at the edge), else a margin above the largest value; inf
    without a reference."""
    if reference not in curves:
        return math.inf
    ref = curves[reference][0]
    ref = ref[np.isfinite(ref)]
    if not ref.size:
        return math.inf
    limit = _OFF_SCALE * float(ref.max())
    tops = np.concatenate([m + np.nan_to_num(sd) for m, sd, _ in curves.values()])
    tops = tops[np.isfinite(tops)]
    return limit if np.any(tops > limit) else min(limit, 1.6 * float(tops.max()))


def _stat(sel, key, x, col, how):
    values = sel.loc[sel[key] == x, col].astype(float)
    values = values[np.isfinite(values)]
    if how == "count":
        return len(values)
    if not len(values):
        return math.nan
    if how == "mean":
        return float(values.mean())
    return float(values.std(ddof=1)) if len(values) > 1 else 0.0


def _label(name):
    """Legend text of a member (the demo's ``g0.2`` reads ``g = 0.2``)."""
    m = re.fullmatch(r"g(\d.*)", name)
    return f"g = {m.group(1)}" if m else name.replace("_", " ")


#: Units (or meaning) of configuration keys, for axis labels and panel titles.
_UNITS = {"ts": "s", "delay": "s", "frame_time": "s", "wind_speed": "m/s", "diameter": "m",
          "wfe_nm": "nm", "iwa_lod": "λ/D", "effective_iwa": "λ/D", "dark_hole_size": "λ/D",
          "snr_at_1": "per-frame SNR at 1 λ/D", "star_magnitude": "mag", "wavelength": "m",
          "atmosphere_rms": "m"}


#: Units written after a value in a panel title (the others are descriptions, not units).
_TITLE_UNITS = ("s", "m/s", "m", "nm", "λ/D", "mag")


def _unit(key):
    leaf = key.rsplit(".", 1)[-1]
    return _UNITS.get(leaf) or ("s" if leaf.endswith("_s") else "")


def _axis_label(key):
    return f"{key} ({_unit(key)})" if _unit(key) else key


def _panel_title(keys, values):
    units = [_unit(k) for k in keys]
    return ", ".join(f"{k} = {_fmt(v)}" + (f" {u}" if u in _TITLE_UNITS else "")
                     for k, v, u in zip(keys, values, units))


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _summary_table(table, grid, plots):
    """Markdown table: mean (and std over seeds) of every group member at each grid point."""
    keys = _swept(grid) or list(grid)
    cols = [c for g in plots for c in _members(table, g)]
    refs = sorted({g.reference for g in plots if g.reference in table})
    cols += refs
    head = "| " + " | ".join(keys + ["runs ok"] + cols) + " |"
    lines = [head, "|" + "---|" * (len(keys) + 1 + len(cols))]
    points = list(itertools.product(*(grid[k] for k in keys)))
    for combo in points[:MAX_TABLE_ROWS]:
        sel = table
        for k, v in zip(keys, combo):
            sel = sel[sel[k] == v]
        good = _ok(sel)
        cells = [_fmt(v) for v in combo] + [f"{len(good)}/{len(sel)}"]
        for c in cols:
            vals = good[c].astype(float) if len(good) else []
            if len(vals) == 0 or not np.isfinite(vals).any():
                cells.append("-")
            elif len(vals) > 1:
                cells.append(f"{vals.mean():.4g} ± {vals.std(ddof=1):.2g}")
            else:
                cells.append(f"{vals.iloc[0]:.4g}")
        lines.append("| " + " | ".join(cells) + " |")
    if len(points) > MAX_TABLE_ROWS:
        lines.append(f"\n({len(points) - MAX_TABLE_ROWS} more grid points in the Parquet table.)")
    return "\n".join(lines)


def write_sweep_report(table, out_dir, grid, seeds, plots, target, results_path,
                       command=None, n_skipped=0, wall_s=None):
    """Write ``README.md`` and the trade-off figures of a sweep into ``out_dir``.

    The report is a view of the sweep's table, so it is rebuilt (replaced) at every run of the
    sweep, a resumed one included.

    Parameters
    ----------
    table : pandas.DataFrame
        The sweep's rows.
    out_dir : Path
        The sweep folder.
    grid : dict
        Swept key -> values.
    seeds : sequence of int
    plots : sequence of PlotGroup
        The target's figure groups.
    target : str
        Target name and file (for the text).
    results_path : Path
        The Parquet table.
    command : str, optional
        Command line quoted as the report's provenance.
    n_skipped : int
        Runs found done and skipped.
    wall_s : float, optional
        Wall time of this invocation of the sweep (s).

    Returns
    -------
    list of Path
        The files written.
    """
    names = report_names(grid, seeds)
    ok, grid = _ok(table), _cells(grid)
    failed = table[table["error"].notna()] if "error" in table else table.iloc[:0]
    with staged_dir(out_dir, names, force=True) as tmp:
        figs = []
        for key in _x_keys(grid, seeds):
            if len(ok) and any(_members(table, g) for g in plots):
                save_figure(figure_tradeoff(table, key, grid, plots), tmp / _file_name(key))
                figs.append((key, _file_name(key)))
            else:  # nothing to draw: an empty figure that says so keeps the report complete
                fig = Figure(figsize=(5, 2))
                fig.text(0.5, 0.5, f"no successful run to draw against {key}", ha="center")
                save_figure(fig, tmp / _file_name(key))
        lines = [f"# Parameter sweep of `{target}`", ""]
        if command:
            lines += ["Made by:", "", f"    {command}", ""]
        lines += [
            f"- {len(table)} runs ({len(failed)} failed), {len(seeds)} seed"
            f"{'s' * (len(seeds) != 1)} per point ({', '.join(map(str, seeds))}); "
            f"{n_skipped} found done and skipped"
            + (f"; this invocation took {wall_s:.1f} s" if wall_s is not None else "")
            + f"; the runs' own wall times add up to {table['wall_s'].sum():.1f} s",
            f"- table: `{results_path.name}` (one row per run: parameters, seed, figures, wall "
            "time, worker, error); read it with `pandas.read_parquet`",
            "- grid: " + ("; ".join(f"`{k}` = {', '.join(map(_fmt, v))}" for k, v in grid.items())
                          or "the base configuration only"),
            "",
            "## Mean of each figure at each grid point",
            "",
            "Mean over the seeds ± their standard deviation (failed runs left out).",
            "",
            _summary_table(table, grid, plots),
            "",
        ]
        if len(failed):
            keys = _swept(grid)
            lines += ["## Failed runs", "", "| run | " + " | ".join(keys) + " | seed | error |",
                      "|" + "---|" * (len(keys) + 3)]
            for _, row in failed.head(MAX_TABLE_ROWS).iterrows():
                err = str(row["error"]).replace("|", "\\|")
                lines.append(f"| `{row['run_id']}` | " + " | ".join(_fmt(row[k]) for k in keys)
                             + f" | {row['seed']} | {err} |")
            lines.append("")
        if figs:
            lines += ["## Trade-offs", ""]
            for key, name in figs:
                lines += [f"![figures against {key}]({name})", ""]
        (tmp / "README.md").write_text("\n".join(lines))
    return [out_dir / n for n in names]
