"""Human-readable views of results rows: a markdown table and a grouped bar plot.

Both take ``rows``: a ``ResultsFile``, a mapping ``run name -> row`` or a list of rows (see
``results.py``). A row's
``target_labels`` (or its ``target`` when that is a label) are the success labels, drawn bold in
the table and with a black edge in the plot.
"""

from __future__ import annotations

import argparse
import os
import textwrap
from pathlib import Path
from typing import Any, Mapping, Sequence

from .results import ResultsFile, validate_row
from .stats import NO_BEHAVIOUR, binomial_stderr


Rows = ResultsFile | Mapping[str, Mapping[str, Any]] | Sequence[Mapping[str, Any]]


def _as_rows(rows: Rows) -> dict[str, Mapping[str, Any]]:
    """``run -> row``; a plain list of rows is named by each row's "run" or "method → target"."""
    if isinstance(rows, ResultsFile):
        rows = rows.rows
    elif isinstance(rows, Sequence) and not isinstance(rows, str):
        rows = {str(r.get("run") or f"{r.get('method')} → {r.get('target')}"): r for r in rows}
    if not isinstance(rows, Mapping) or not rows:
        raise ValueError("no results rows to show: pass a ResultsFile or a non-empty {run: row} mapping.")
    for run, row in rows.items():
        validate_row(row, run)
    return dict(rows)


def all_labels(rows: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """Every label of any row, in first-seen order, with ``"none"`` last."""
    labels: list[str] = []
    for row in rows.values():
        labels += [k for k in row["distribution"] if k not in labels and k != NO_BEHAVIOUR]
    return labels + [NO_BEHAVIOUR]


def target_labels(row: Mapping[str, Any]) -> list[str]:
    """The labels that count as success for ``row``."""
    if row.get("target_labels") is not None:
        return list(row["target_labels"])
    return [row["target"]] if row["target"] in row["distribution"] else []


def markdown_table(rows: Rows, labels: Sequence[str] | None = None, digits: int = 2) -> str:
    """One line per run, one column per label, cells ``"0.82 ± 0.03"``; success cells in bold."""
    rows = _as_rows(rows)
    labels = list(labels) if labels is not None else all_labels(rows)
    header = ["run", "method", "target", "n", *labels]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * 3 + ["--:"] * (len(labels) + 1)) + "|"]
    for run, row in rows.items():
        success = target_labels(row)
        cells = [run, str(row["method"]), str(row["target"]), str(row["n_rollouts"])]
        for label in labels:
            p, se = row["distribution"].get(label), row["stderr"].get(label)
            cell = "–" if p is None else f"{p:.{digits}f} ± {se:.{digits}f}"
            cells.append(f"**{cell}**" if label in success and p is not None else cell)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def bar_plot(
    rows: Rows,
    path: str | os.PathLike,
    labels: Sequence[str] | None = None,
    title: str | None = None,
) -> Path:
    """Grouped bars: one group per run, one bar per label (fraction ± standard error).

    Each label keeps one colour across runs; a run's success labels are drawn opaque with a black
    edge, the others faded, so the target stands out. Written as PNG (parent directories created).
    """
    import matplotlib

    matplotlib.use("Agg")  # headless: never needs a display
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    rows = _as_rows(rows)
    labels = list(labels) if labels is not None else all_labels(rows)
    n_runs, n_labels = len(rows), len(labels)
    colours = _label_colours(labels)

    group_width = 0.8
    bar_width = group_width / n_labels
    fig_width = min(max(4.5, 1.0 + n_runs * (0.26 * n_labels + 0.45)), 40.0)
    fig, ax = plt.subplots(figsize=(fig_width, 4.2), dpi=110)
    for g, (_run, row) in enumerate(rows.items()):
        success = set(target_labels(row))
        for j, label in enumerate(labels):
            p = row["distribution"].get(label)
            if p is None:
                continue
            x = g - group_width / 2 + (j + 0.5) * bar_width
            is_target = label in success
            ax.bar(
                x,
                p,
                width=bar_width * 0.92,
                color=colours[label],
                alpha=1.0 if is_target or not success else 0.45,
                edgecolor="black" if is_target else "none",
                linewidth=1.6 if is_target else 0.0,
                yerr=row["stderr"][label],
                capsize=2,
                error_kw={"elinewidth": 0.9, "ecolor": "0.2"},
            )
            if is_target:
                ax.text(x, min(p + row["stderr"][label], 1.0) + 0.02, f"{p:.2f}", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(range(n_runs))
    ax.set_xticklabels([_tick(run, row) for run, row in rows.items()], fontsize=8)
    ax.set_xlim(-0.6, n_runs - 0.4)
    ax.set_ylim(0.0, 1.08)
    ax.set_ylabel("fraction of rollouts")
    ax.grid(axis="y", alpha=0.3)
    ax.set_axisbelow(True)
    for side in ("top", "right"):
        ax.spines[side].set_visible(False)
    handles = [Patch(color=colours[label], label=label) for label in labels]
    handles.append(Patch(facecolor="white", edgecolor="black", linewidth=1.6, label="target"))
    ax.legend(
        handles=handles,
        fontsize=7,
        ncol=min(len(handles), 6),
        loc="upper center",
        bbox_to_anchor=(0.5, -0.2),
        frameon=False,
    )
    ax.set_title(title or "first-behaviour distribution (± standard error)", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    plt.close(fig)
    return path


def stacked_distribution(panels: Mapping[str, Rows], path: str | os.PathLike, title: str | None = None) -> Path:
    """One panel per entry of ``panels`` (e.g. a target), one stacked bar per row in it (e.g. a method).

    Each bar is a row's whole first-behaviour distribution, stacked in label order: it shows where the
    rollouts went, not only how many reached the target. The segments that count as the row's success are
    edged in black. Each label keeps one colour across panels. Written as PNG (parent directories created).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    panels = {name: _as_rows(rows) for name, rows in panels.items() if rows}
    if not panels:
        raise ValueError("stacked_distribution: every panel is empty; pass at least one panel with rows.")
    labels = all_labels({f"{name}/{run}": row for name, rows in panels.items() for run, row in rows.items()})
    colours = _label_colours(labels)
    bars = max(len(rows) for rows in panels.values())
    fig_width = min(max(5.0, 1.0 + len(panels) * (0.45 * bars + 0.6)), 40.0)
    fig, axes = plt.subplots(1, len(panels), figsize=(fig_width, 4.8), dpi=110, sharey=True, squeeze=False)
    for ax, (name, rows) in zip(axes[0], panels.items()):
        for i, row in enumerate(rows.values()):
            success, bottom = set(target_labels(row)), 0.0
            for label in labels:
                p = row["distribution"].get(label, 0.0)
                if p > 0:
                    edge = ("black", 1.2) if label in success else ("white", 0.4)
                    ax.bar(i, p, bottom=bottom, width=0.8, color=colours[label], edgecolor=edge[0], linewidth=edge[1])
                    bottom += p
        ax.set_xticks(range(len(rows)), list(rows), rotation=60, ha="right", fontsize=7)
        ax.set_title(name, fontsize=9)
        ax.set_ylim(0.0, 1.0)
    axes[0][0].set_ylabel("fraction of rollouts (first behaviour)")
    handles = [Patch(color=colours[label], label=label) for label in labels]
    handles.append(Patch(facecolor="white", edgecolor="black", linewidth=1.2, label="counts as success"))
    fig.legend(handles=handles, fontsize=7, ncol=min(len(handles), 7), loc="lower center", frameon=False)
    if title:
        fig.suptitle(_wrapped(title, fig_width), fontsize=10)
    fig.tight_layout(rect=(0.0, 0.1, 1.0, 1.0))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    plt.close(fig)
    return path


def success_stderr(row: Mapping[str, Any]) -> float:
    """Standard error of a row's success rate (binomial over its rollouts)."""
    return binomial_stderr(float(row["success"]), int(row["n_rollouts"]))


def pivot(rows: Rows, column_of) -> tuple[list[str], list[str], dict[tuple[str, str], Mapping[str, Any]]]:
    """(targets, columns, {(target, column): row}): one cell per target and method column, in first-seen order.

    ``column_of(row) -> str`` names a row's column (e.g. its method); two rows in one cell is an error.
    """
    rows = _as_rows(rows)
    targets: list[str] = []
    columns: list[str] = []
    cells: dict[tuple[str, str], Mapping[str, Any]] = {}
    for run, row in rows.items():
        t, c = str(row["target"]), column_of(row)
        if (t, c) in cells:
            raise ValueError(
                f"runs {cells[(t, c)].get('_run')!r} and {run!r} both fall in cell ({t!r}, {c!r}); "
                "give column_of a way to tell them apart."
            )
        cells[(t, c)] = {**row, "_run": run}
        targets += [t] if t not in targets else []
        columns += [c] if c not in columns else []
    return targets, columns, cells


def pivot_table(rows: Rows, column_of, digits: int = 2) -> str:
    """Markdown: one line per target, one column per method, cells ``success ± s.e.``, the best in bold."""
    targets, columns, cells = pivot(rows, column_of)
    lines = ["| target | " + " | ".join(columns) + " |", "|---|" + "|".join(["--:"] * len(columns)) + "|"]
    for t in targets:
        here = {c: cells[(t, c)] for c in columns if (t, c) in cells and target_labels(cells[(t, c)])}
        best = max((float(r["success"]) for r in here.values()), default=None)
        out = []
        for c in columns:
            if c not in here:
                out.append("–")
                continue
            r = here[c]
            cell = f"{float(r['success']):.{digits}f} ± {success_stderr(r):.{digits}f}"
            out.append(f"**{cell}**" if float(r["success"]) == best else cell)
        lines.append(f"| {t} | " + " | ".join(out) + " |")
    n = sorted({int(r["n_rollouts"]) for r in cells.values()})
    return (
        "\n".join(lines) + f"\n\nn = {', '.join(map(str, n))} rollouts per cell; success = the first behaviour is a "
        "target (rows without a target label show –). Bold: the best in the row.\n"
    )


def pivot_plot(rows: Rows, column_of, path: str | os.PathLike, title: str | None = None) -> Path:
    """Grouped bars: one group per target, one bar per method column (success ± s.e.)."""
    targets, columns, cells = pivot(rows, column_of)
    values = {(t, c): (float(r["success"]), success_stderr(r)) for (t, c), r in cells.items() if target_labels(r)}
    return grouped_bars(targets, columns, values, path, title)


def grouped_bars(
    groups: Sequence[str],
    bars: Sequence[str],
    values: Mapping[tuple[str, str], tuple[float, float]],
    path: str | os.PathLike,
    title: str | None = None,
    ylabel: str = "success",
) -> Path:
    """One group per ``groups`` entry, one bar per ``bars`` entry: ``values[(group, bar)] = (value, error)``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cmap = matplotlib.colormaps["tab10" if len(bars) <= 10 else "tab20"]
    width = 0.8 / len(bars)
    fig, ax = plt.subplots(figsize=(min(max(5.0, 1.2 + len(groups) * (0.22 * len(bars) + 0.5)), 40.0), 4.4), dpi=110)
    for j, b in enumerate(bars):
        cells = [(i, values[(g, b)]) for i, g in enumerate(groups) if (g, b) in values]
        if not cells:
            continue
        ax.bar(
            [i - 0.4 + (j + 0.5) * width for i, _ in cells],
            [v for _, (v, _) in cells],
            width=width * 0.92,
            color=cmap(j % cmap.N),
            label=b,
            yerr=[e for _, (_, e) in cells],
            capsize=2,
            error_kw={"elinewidth": 0.9, "ecolor": "0.2"},
        )
    ax.set_xticks(range(len(groups)), groups, fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7, ncol=min(len(bars), 4), loc="upper center", bbox_to_anchor=(0.5, -0.1), frameon=False)
    if title:
        ax.set_title(_wrapped(title, fig.get_figwidth()), fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def _tick(run: str, row: Mapping[str, Any]) -> str:
    return f"{run}\ntarget: {row['target']}\nn={row['n_rollouts']}"


def _wrapped(title: str, fig_width: float) -> str:
    """``title`` in lines that fit a figure ``fig_width`` inches wide (about 12 characters an inch at font
    size 10), so a long one is not cut at the figure's edges."""
    return textwrap.fill(title, max(40, int(fig_width * 12)))


def _label_colours(labels: Sequence[str]) -> dict[str, Any]:
    import matplotlib

    from matplotlib.colors import is_color_like, to_rgba

    cmap = matplotlib.colormaps["tab10" if len(labels) <= 10 else "tab20"]
    colours = {}
    for i, label in enumerate(labels):
        if label == NO_BEHAVIOUR:
            colours[label] = (0.6, 0.6, 0.6, 1.0)
        elif is_color_like(label):  # a label that names a colour (touch-cubes squares) is drawn in it
            colours[label] = to_rgba("gold" if label == "yellow" else label)
        else:
            colours[label] = cmap(i % cmap.N)
    return colours


# ----------------------------------------------------------------------------------------------
# CLI


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    """Register ``dynaguide eval-report``."""
    p = subparsers.add_parser(
        "eval-report",
        help="render a results.json as a markdown table and a bar plot",
        description="Print the markdown table of a results.json; optionally write it and a bar plot.",
    )
    p.add_argument("results", type=Path, help="path to a results.json written by the evaluation")
    p.add_argument("--plot", type=Path, default=None, help="write the grouped bar plot to this PNG")
    p.add_argument("--markdown", type=Path, default=None, help="also write the table to this .md file")
    p.add_argument("--runs", nargs="*", default=None, help="only these runs (default: all, in file order)")
    p.add_argument("--title", default=None, help="plot title")
    p.set_defaults(func=cmd_eval_report)


def cmd_eval_report(args: argparse.Namespace) -> int:
    if not args.results.is_file():
        print(f"error: no results file at '{args.results}'; run an evaluation first.")
        return 2
    rows = ResultsFile(args.results).rows
    if args.runs:
        missing = [r for r in args.runs if r not in rows]
        if missing:
            print(f"error: runs {missing} are not in '{args.results}'; runs there: {list(rows)}")
            return 2
        rows = {r: rows[r] for r in args.runs}
    if not rows:
        print(f"error: '{args.results}' holds no runs yet.")
        return 2
    table = markdown_table(rows)
    print(table, end="")
    if args.markdown is not None:
        from dynaguide.atomic import atomic_write_bytes

        atomic_write_bytes(args.markdown, table.encode())
    if args.plot is not None:
        print(f"plot: {bar_plot(rows, args.plot, title=args.title)}")
    return 0
