"""A sweep's summary page: each metric against each swept field, mean ± 95 % CI over seeds.

One self-contained HTML file (figures embedded as PNG data URIs, no scripts). For a swept
field with at most :data:`MAX_LEVELS` distinct values, each value's points are grouped and
shown as mean ± the Student-t 95 % half-width, t₀.₉₇₅,ₙ₋₁·s/√n over the group's seeds (chip
instances), one line per combination of the other swept fields when there are at most
:data:`MAX_SERIES` of them, else pooled over them (said in the legend). A field with more
distinct values (random samples) is shown as a scatter of the points. Other fields that
move together with the plotted one (a ``[[list]]`` of paired values) do not split it. Only
points whose status is ``ok`` count; N is stated in every table row.
"""

from __future__ import annotations

import base64
import html
import io
import math
from pathlib import Path
from typing import Any

import pandas as pd

from accel.stats import mean_ci95
from memcosim.outputs import atomic_write

#: Metrics plotted, with their labels.
METRICS = {
    "success_rate": "success rate [-]",
    "total_energy_j": "total energy per run [J]",
    "inference_energy_j": "inference energy per run [J]",
    "collisions": "collisions per run [-]",
    "train_greedy_success": "greedy success after training [-]",
    "train_convergence_episode": "training convergence episode [-]",
}
#: Largest number of distinct values of a field shown as groups with intervals.
MAX_LEVELS = 12
#: Largest number of combinations of the other fields drawn as separate lines.
MAX_SERIES = 6


def grouped(table: pd.DataFrame, field: str, others: list[str], metric: str) -> pd.DataFrame:
    """Rows (series, value, mean, ci95, n) of ``metric`` grouped by ``field`` and, when there
    are few, by each combination of ``others`` (else pooled: series ``"pooled"``)."""
    ok = table[table["status"] == "ok"]
    if ok.empty:
        return pd.DataFrame(columns=["series", "value", "mean", "ci95", "n"])
    # other fields that vary within a value of ``field`` (not those that move with it)
    keys = [o for o in others if ok.groupby(field)[o].nunique(dropna=False).max() > 1]
    series = pd.Series("all", index=ok.index)
    if keys:
        labels = ok[keys].apply(lambda row: ", ".join(f"{k}={row[k]}" for k in keys), axis=1)
        series = labels if labels.nunique() <= MAX_SERIES else series.replace("all", "pooled")
    rows = []
    for (name, value), group in ok.groupby([series, ok[field]], sort=True):
        m = mean_ci95(pd.to_numeric(group[metric], errors="coerce"))
        rows.append({"series": name, "value": value, "mean": m.mean, "ci95": m.ci95, "n": m.n})
    return pd.DataFrame(rows, columns=["series", "value", "mean", "ci95", "n"])


def _figure(table: pd.DataFrame, field: str, others: list[str], metric: str) -> str:
    """A PNG data URI of ``metric`` against ``field``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.0, 3.2))
    ok = table[table["status"] == "ok"]
    levels = ok[field].nunique()
    numeric = pd.api.types.is_numeric_dtype(ok[field])
    if levels > MAX_LEVELS and numeric:
        ax.scatter(ok[field], pd.to_numeric(ok[metric], errors="coerce"), s=12)
        ax.set_title(f"{len(ok)} points", fontsize=9)
    else:
        data = grouped(table, field, others, metric)
        for name, rows in data.groupby("series", sort=True):
            x = rows["value"] if numeric else rows["value"].astype(str)
            ax.errorbar(
                x,
                rows["mean"],
                yerr=rows["ci95"].fillna(0.0),
                marker="o",
                capsize=3,
                label=f"{name} (n={_span(rows['n'])})",
            )
        ax.legend(fontsize=7)
        ax.set_title("mean ± 95 % t-interval over seeds", fontsize=9)
    ax.set_xlabel(field)
    ax.set_ylabel(METRICS[metric])
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode()


def _span(counts: pd.Series) -> str:
    lo, hi = int(counts.min()), int(counts.max())
    return str(lo) if lo == hi else f"{lo}–{hi}"


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return "–" if math.isnan(value) else f"{value:.4g}"
    return html.escape(str(value))


def summary_html(spec: Any, table: pd.DataFrame) -> str:
    """The summary page's HTML (see the module doc)."""
    counts = table["status"].value_counts().to_dict()
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'>",
        f"<title>sweep {html.escape(spec.name)}</title>",
        "<style>body{font-family:sans-serif;max-width:70em;margin:auto}"
        "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px}</style>",
        f"</head><body><h1>Sweep {html.escape(spec.name)}</h1>",
        f"<p>{html.escape(spec.description)}</p>",
        f"<p>Base scenario <code>{html.escape(spec.scenario)}</code>, action "
        f"<code>{html.escape(spec.action)}</code>; {len(table)} points over "
        f"{table['seed'].nunique()} seeds (each seed one world and one chip instance): "
        + ", ".join(f"{v} {html.escape(str(k))}" for k, v in sorted(counts.items()))
        + ". Intervals: Student-t 95 % over the seeds of each group (N in each row).</p>",
    ]
    fields = [f for f in spec.fields if table[f].nunique(dropna=False) > 1] or []
    metrics = [
        m
        for m in METRICS
        if m in table.columns and pd.to_numeric(table[m], errors="coerce").notna().any()
    ]
    if not fields:
        parts.append(
            "<h2>All points</h2><table><tr><th>metric</th><th>mean</th>"
            "<th>±95 %</th><th>N</th></tr>"
        )
        ok = table[table["status"] == "ok"]
        for metric in metrics:
            m = mean_ci95(pd.to_numeric(ok[metric], errors="coerce"))
            parts.append(
                f"<tr><td>{metric}</td><td>{_fmt(m.mean)}</td><td>{_fmt(m.ci95)}</td>"
                f"<td>{m.n}</td></tr>"
            )
        parts.append("</table>")
    for field in fields:
        others = [f for f in fields if f != field]
        parts.append(f"<h2>Against {html.escape(field)}</h2>")
        for metric in metrics:
            parts.append(
                f"<img alt='{metric} against {html.escape(field)}' "
                f"src='{_figure(table, field, others, metric)}'>"
            )
        if table[field].nunique() <= MAX_LEVELS:
            parts.append(
                "<table><tr><th>series</th><th>value</th><th>metric</th>"
                "<th>mean</th><th>±95 %</th><th>N</th></tr>"
            )
            for metric in metrics:
                for row in grouped(table, field, others, metric).itertuples():
                    parts.append(
                        f"<tr><td>{_fmt(row.series)}</td><td>{_fmt(row.value)}</td>"
                        f"<td>{metric}</td><td>{_fmt(row.mean)}</td><td>{_fmt(row.ci95)}</td>"
                        f"<td>{row.n}</td></tr>"
                    )
            parts.append("</table>")
    failed = table[table["status"] == "failed"]
    if len(failed):
        parts.append(
            "<h2>Failed points</h2><table><tr><th>point</th><th>id</th><th>error</th></tr>"
        )
        for row in failed.itertuples():
            parts.append(
                f"<tr><td>{row.point}</td><td>{row.id}</td><td>{_fmt(row.error)}</td></tr>"
            )
        parts.append("</table>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_summary(path: Path, spec: Any, table: pd.DataFrame) -> Path:
    """Write the summary page to ``path`` atomically."""
    text = summary_html(spec, table)
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
