"""What makes a recording self-describing: the scenario (as text), the trial's metrics (text and
scalars) and per-cycle markers on the timeline.

Entities:
- `trial/scenario`  TextDocument (static): the scenario TOML as run.
- `trial/metrics`   TextDocument (static): the metrics table (as metrics.json holds them).
- `trial/metrics/<name>` Scalars at the end of the trial: every numeric metric.
- `trial/cycles`    TextLog at every cycle start ("cycle k"), and at its end the displacement.
- `trial/per_cycle_displacement` Scalars at each cycle's end (mm per cycle).
"""

from __future__ import annotations

import math

import numpy as np
import rerun as rr


def scenario_document(name: str, text: str, file: str | None) -> rr.TextDocument:
    head = f"# Scenario `{name}`\n\n" + (f"File: `{file}`\n\n" if file else "")
    return rr.TextDocument(head + "```toml\n" + text.rstrip() + "\n```\n", media_type=rr.MediaType.MARKDOWN)


def flat_metrics(metrics: dict, prefix: str = "") -> dict[str, float]:
    """Numeric metrics flattened to `a/b` names (lists left out: per-cycle values are markers)."""
    out: dict[str, float] = {}
    for k, v in metrics.items():
        key = f"{prefix}{k}"
        if isinstance(v, bool):
            continue
        if isinstance(v, (int, float)) and math.isfinite(float(v)):
            out[key] = float(v)
        elif isinstance(v, dict):
            out.update(flat_metrics(v, key + "/"))
    return out


def metrics_document(metrics: dict, status: str | None = None) -> rr.TextDocument:
    lines = ["# Trial metrics", ""]
    if status:
        lines += [f"Status: **{status}**", ""]
    flat = flat_metrics(metrics)
    if flat:
        lines += ["| metric | value |", "|---|---|"]
        lines += [f"| {k} | {v:.5g} |" for k, v in flat.items()]
    if metrics.get("per_cycle_mm"):
        lines += ["", "Per cycle (mm): " + ", ".join(f"{x:.3g}" for x in metrics["per_cycle_mm"])]
    if metrics.get("unavailable"):
        lines += ["", "Unavailable (signals not recorded): " + ", ".join(map(str, metrics["unavailable"]))]
    if metrics.get("error"):
        lines += ["", f"Error: {metrics['error']}"]
    return rr.TextDocument("\n".join(lines) + "\n", media_type=rr.MediaType.MARKDOWN)


def log_metrics(rec: rr.RecordingStream, metrics: dict, t_end: float, status: str | None = None) -> None:
    rec.log("trial/metrics", metrics_document(metrics, status), static=True)
    flat = flat_metrics(metrics)
    if flat:
        rec.set_time("sim_time", duration=t_end)
        for k, v in flat.items():
            rec.log(f"trial/metrics/{k}", rr.Scalars(v))


def log_cycle_markers(rec: rr.RecordingStream, t0: float, t_end: float, frequency_hz: float | None,
                      per_cycle_mm: list[float] | None) -> int:
    """Cycle starts as TextLog markers, the per-cycle displacement at each cycle end. Returns the
    number of cycle markers logged."""
    if not frequency_hz:
        return 0
    period = 1.0 / frequency_hz
    n = int(math.floor((t_end - t0) / period + 1e-9))
    if n <= 0:
        return 0
    starts = t0 + period * np.arange(n)
    texts = [f"cycle {k + 1} starts" for k in range(n)]
    rec.send_columns("trial/cycles", indexes=[rr.TimeColumn("sim_time", duration=starts)],
                     columns=rr.TextLog.columns(text=texts, level=["INFO"] * n))
    if per_cycle_mm:
        d = np.asarray(per_cycle_mm[:n], float)
        ends = t0 + period * (np.arange(len(d)) + 1)
        rec.log("trial/per_cycle_displacement", rr.SeriesPoints(names="mm per cycle", marker_sizes=4.0), static=True)
        rec.send_columns("trial/per_cycle_displacement", indexes=[rr.TimeColumn("sim_time", duration=ends)],
                         columns=rr.Scalars.columns(scalars=d))
    return n
