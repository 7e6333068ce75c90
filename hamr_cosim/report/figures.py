"""The report's figures (matplotlib, drawn on `Figure` objects with the Agg canvas: no pyplot, so a
notebook's own backend is left alone).  Each function returns `(figure, data)` — data being the
numbers drawn, which the report also writes to report.json — or None when its inputs hold nothing
to draw."""

from __future__ import annotations

import math

import numpy as np
from matplotlib.figure import Figure

from hamr_cosim.paper_trials import PAPER, PAPER_JUMP, PAPER_SLIP
from hamr_cosim.report.inputs import SURFACE_ORDER, Run, Sweep

COLOURS = {"paper": "#1f4e9c", "plan": "#e8822a", "closed_loop": "#3a9ad9", "heuristic": "#8c8c8c",
           "heuristic_scaled": "#c7c7c7", "true": "#222222", "estimated": "#2ca02c", "mocap": "#9467bd"}
DPI = 100


def new_figure(width: float, height: float) -> Figure:
    return Figure(figsize=(width, height), dpi=DPI, layout="constrained")


def save_png(fig: Figure, path) -> None:
    """The figure as a PNG with a 256-colour palette (a third of the RGBA file's size; plots have
    few colours), written whole or not at all."""
    import io

    from PIL import Image

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI)
    buffer.seek(0)
    with Image.open(buffer) as image:
        small = image.convert("RGB").quantize(colors=256)
    out = io.BytesIO()
    small.save(out, format="PNG", optimize=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(out.getvalue())
    tmp.replace(path)


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _mean(values: list[float]) -> float:
    vals = [v for v in values if _finite(v)]
    return float(np.mean(vals)) if vals else float("nan")


def condition_label(condition: tuple[float, str]) -> str:
    f, s = condition
    return f"{f:g} Hz {s}"


def _condition_order(condition: tuple[float, str]):
    f, s = condition
    return (f, SURFACE_ORDER.index(s) if s in SURFACE_ORDER else len(SURFACE_ORDER), s)


# ----- Fig. 7a: mm/cycle per frequency x surface -----------------------------------------------

SERIES = (("plan", "our plan (planner, one cycle)"), ("closed_loop", "our closed loop (plan tracked, eq. 22)"),
          ("heuristic", "our heuristic trot (full amplitude)"),
          ("heuristic_scaled", "our heuristic trot (amplitudes scaled: equal power)"))


def paper_velocities() -> dict:
    """The paper's hardware figures drawn in Fig. 7a (mm/cycle): per frequency the mean of the three
    surfaces, the manual gaits' mean where published, and the one per-surface figure published in
    the text (10 Hz card-stock)."""
    return {"frequency_mean": {f: v["closed_loop"] for f, v in PAPER.items()},
            "manual_mean": {f: v["manual"] for f, v in PAPER.items() if "manual" in v},
            "per_surface": {condition_label((f, "cardstock")): v["card_stock"] for f, v in PAPER.items()
                            if "card_stock" in v}}


def velocity_data(runs: list[Run]) -> dict | None:
    """Per condition (frequency, surface) the mean mm/cycle of each series over its runs."""
    slots: dict[tuple, dict[str, list[float]]] = {}
    n_runs = 0
    for run in runs:
        cond = run.condition
        if cond is None or run.kind not in ("gait", "heuristic", "heuristic_scaled"):
            continue
        n_runs += 1
        slot = slots.setdefault(cond, {})
        if run.status == "ok":
            slot.setdefault(run.kind if run.kind != "gait" else "closed_loop", []).append(
                run.metric("mean_velocity_mm_per_cycle"))
        if run.kind == "gait" and run.plan is not None:
            slot.setdefault("plan", []).append(float(run.plan.metrics.get("advance_mm_per_cycle", float("nan"))))
    if not slots:
        return None
    conditions = sorted(slots, key=_condition_order)
    series = {}
    for key, _ in SERIES:
        values = {condition_label(c): _mean(slots[c].get(key, [])) for c in conditions}
        if any(_finite(v) for v in values.values()):
            series[key] = values
    counts = {condition_label(c): {k: len(v) for k, v in slots[c].items()} for c in conditions}
    return {"conditions": [condition_label(c) for c in conditions], "frequencies": sorted({c[0] for c in conditions}),
            "series": series, "runs": counts, "n_runs": n_runs, "paper": paper_velocities()}


def velocity_chart(runs: list[Run]):
    data = velocity_data(runs)
    if data is None:
        return None
    conds = data["conditions"]
    freqs = [float(c.split(" Hz")[0]) for c in conds]
    # x positions: conditions in a row, a gap between frequencies
    x, pos = [], 0.0
    for i, f in enumerate(freqs):
        if i and f != freqs[i - 1]:
            pos += 0.6
        x.append(pos)
        pos += 1.0
    x = np.asarray(x)
    paper = data["paper"]
    bars = [("paper", "paper hardware (closed loop, this surface)")] if any(c in paper["per_surface"] for c in conds) else []
    bars += [(k, label) for k, label in SERIES if k in data["series"]]
    width = 0.84 / max(len(bars), 1)
    fig = new_figure(max(6.5, 0.9 * len(conds) + 2.5), 4.2)
    ax = fig.add_subplot()
    plotted = {"per_surface": {}, "frequency_mean": {}, "manual_mean": {}}
    for j, (key, label) in enumerate(bars):
        offset = (j - (len(bars) - 1) / 2) * width
        if key == "paper":
            values = [paper["per_surface"].get(c, float("nan")) for c in conds]
            plotted["per_surface"] = {c: v for c, v in zip(conds, values) if _finite(v)}
        else:
            values = [data["series"][key][c] for c in conds]
        ax.bar(x + offset, values, width, label=label, color=COLOURS[key], edgecolor="black", linewidth=0.4,
               hatch="//" if key == "heuristic_scaled" else None)
    labelled = set()
    for f in sorted(set(freqs)):
        xs = x[[i for i, g in enumerate(freqs) if g == f]]
        lo, hi = xs.min() - 0.45, xs.max() + 0.45
        key = int(f) if float(f).is_integer() else f
        mean = paper["frequency_mean"].get(key)
        if mean is not None:
            ax.hlines(mean, lo, hi, colors=COLOURS["paper"], linestyles="--", linewidth=1.6,
                      label=None if "mean" in labelled else "paper hardware: mean of the 3 surfaces")
            labelled.add("mean")
            plotted["frequency_mean"][f"{f:g} Hz"] = mean
        manual = paper["manual_mean"].get(key)
        if manual is not None:
            ax.hlines(manual, lo, hi, colors="#555555", linestyles=":", linewidth=1.6,
                      label=None if "manual" in labelled else "paper hardware: manual gaits' mean")
            labelled.add("manual")
            plotted["manual_mean"][f"{f:g} Hz"] = manual
    ax.set_xticks(x, [c.replace(" Hz ", " Hz\n") for c in conds])
    ax.set_ylabel("mean forward velocity (mm/cycle)")
    ax.set_title("Velocity per frequency × surface (cf. paper Fig. 7a)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, loc="upper right", ncols=2)
    top = max([v for s in data["series"].values() for v in s.values() if _finite(v)] + [12.0])
    ax.set_ylim(min(0.0, *[v for s in data["series"].values() for v in s.values() if _finite(v)], 0.0), top * 1.3)
    data["plotted_paper"] = plotted
    return fig, data


# ----- Fig. 8 kind: leg x/z over one cycle -----------------------------------------------------

def cycle_window(run: Run) -> tuple[int, float, float] | None:
    """(cycle index, start, end) of the first cycle after the skipped ramp cycles (or the last
    whole cycle recorded, if the run is shorter)."""
    res, f = run.results, run.frequency_hz
    if res is None or not f or len(res.time) < 2:
        return None
    period, t0, t1 = 1.0 / f, float(res.time[0]), float(res.time[-1])
    whole = int(math.floor((t1 - t0) / period + 1e-9))
    if whole < 1:
        return None
    k = min(run.spec.metrics.skip_cycles, whole - 1)
    return k, t0 + k * period, t0 + (k + 1) * period


def leg_data(run: Run) -> dict | None:
    window = cycle_window(run)
    if window is None:
        return None
    cfg = run.spec.metrics
    k, a, b = window
    t = run.results.time
    keep = (t >= a - 1e-9) & (t <= b + 1e-9)
    signals = {}
    for axis in ("x", "z"):
        named = {"planned": getattr(cfg, f"leg_planned_{axis}"), "true": getattr(cfg, f"leg_true_{axis}"),
                 "estimated": getattr(cfg, f"leg_est_{axis}")}
        for kind, name in named.items():
            v = run.signal_mm(name)
            if v is not None:
                signals[(kind, axis)] = (name, v[keep])
        name, v = run.mocap_signal_mm(axis)
        if v is not None:
            signals[("mocap", axis)] = (name, v[keep])
    if not signals:
        return None
    phase = (t[keep] - a) / (b - a) * 100.0
    return {"cycle": k, "window_s": [a, b], "phase": phase, "signals": signals}


def leg_figure(run: Run):
    data = leg_data(run)
    if data is None:
        return None
    from hamr_cosim.model.description import load_description

    legs = load_description().leg_names
    signals, phase = data["signals"], data["phase"]
    n_legs = max(v.shape[1] for _, v in signals.values())
    axes_present = [axis for axis in ("x", "z") if any(a == axis for _, a in signals)]
    fig = new_figure(2.3 * n_legs + 0.8, 2.2 * len(axes_present) + 0.6)
    grid = fig.subplots(len(axes_present), n_legs, squeeze=False, sharex=True)
    styles = {"planned": dict(color=COLOURS["plan"], lw=2.0, label="planned (controller.leg_des)"),
              "true": dict(color=COLOURS["true"], lw=1.2, label="true (mechanics)"),
              "estimated": dict(color=COLOURS["estimated"], lw=1.0, ls="--", label="estimated (encoder)"),
              "mocap": dict(color=COLOURS["mocap"], lw=1.0, ls=":", label="motion capture (its output, late)")}
    for r, axis in enumerate(axes_present):
        for leg in range(n_legs):
            ax = grid[r][leg]
            for kind in ("planned", "true", "estimated", "mocap"):
                if (kind, axis) in signals and leg < signals[(kind, axis)][1].shape[1]:
                    ax.plot(phase, signals[(kind, axis)][1][:, leg], **styles[kind])
            ax.grid(alpha=0.3)
            if r == 0:
                ax.set_title(legs[leg] if leg < len(legs) else f"leg {leg + 1}", fontsize=9)
            if leg == 0:
                ax.set_ylabel(f"leg {axis} (mm)")
            if r == len(axes_present) - 1:
                ax.set_xlabel("% of cycle")
    handles, labels = grid[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=4, fontsize=8)
    fig.suptitle(f"{run.name}: leg positions in the body frame, cycle {data['cycle'] + 1} "
                 f"({data['window_s'][0]:.3g}–{data['window_s'][1]:.3g} s)", fontsize=10)
    summary = {"cycle_index": data["cycle"], "window_s": data["window_s"],
               "signals": {f"{kind}_{axis}": name for (kind, axis), (name, _) in signals.items()},
               "tracking_rms_mm": {k: v.get("rms_mm") for k, v in (run.metrics.get("tracking") or {}).items()}}
    return fig, summary


# ----- Fig. 9 kind: the jump's COM height --------------------------------------------------------

def jump_figure(run: Run):
    z = run.signal_mm(run.spec.metrics.body_z)
    if z is None or len(z) < 2:
        return None
    t = run.results.time - run.results.time[0]
    z = z[:, 0]
    plan = run.plan
    fig = new_figure(6.5, 3.8)
    ax = fig.add_subplot()
    data = {"closed_loop_apex_mm": float(z.max()), "closed_loop_apex_time_s": float(t[np.argmax(z)]),
            "closed_loop_signal": run.spec.metrics.body_z}
    standing = None
    if plan is not None and plan.com:
        com = plan.array("com")
        tp = plan.array("times_s")
        ax.plot(tp * 1e3, com[:, 2], color=COLOURS["plan"], lw=2.2, marker="o", ms=3, label="planned (plan knots)")
        data.update(planned_apex_mm=float(com[:, 2].max()), planned_apex_time_s=float(tp[np.argmax(com[:, 2])]))
        standing = plan.metrics.get("standing_com_mm")
    if not _finite(standing):
        standing = float(z[0])
        data["standing_from"] = "the closed loop's first sample"
    else:
        data["standing_from"] = "the model's standing equilibrium, standing_com_mm of the plan"
    ax.plot(t * 1e3, z, color=COLOURS["closed_loop"], lw=1.5, label=f"closed loop ({run.spec.metrics.body_z})")
    paper_apex = standing + PAPER_JUMP["best_mm"]
    ax.axhline(standing, color="#555555", ls=":", lw=1.2, label=f"standing COM height {standing:.2f} mm")
    ax.axhline(paper_apex, color=COLOURS["paper"], ls="--", lw=1.4,
               label=f"paper hardware best: standing + {PAPER_JUMP['best_mm']} mm")
    ax.set_xlabel("time (ms)")
    ax.set_ylabel("COM height (mm)")
    ax.set_title(f"{run.name}: COM height (cf. paper Fig. 9)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    data.update(standing_mm=float(standing), paper_best_rise_mm=PAPER_JUMP["best_mm"], paper_apex_mm=float(paper_apex),
                closed_loop_rise_mm=float(z.max() - standing))
    return fig, data


# ----- per trial: slip, yaw drift, average input power ----------------------------------------

def _clipped_bars(ax, x, values, width, keep, floor: float, **style) -> None:
    """Bars whose axis range is set by the runs in `keep` (finished, upright): a tumbled run's
    figure (slip 100, yaw 400°) would flatten everyone else's, so a bar beyond the range is cut at
    its edge, hatched, and labelled with its value."""
    vals = np.asarray(values, float)
    ref = [v for v, k in zip(vals, keep) if k and math.isfinite(v)]
    lo = min(ref + [0.0]) * 1.25
    hi = max(ref + [0.0]) * 1.25
    if hi - lo < floor:
        hi = lo + floor if lo < 0 else floor
    shown = np.clip(vals, lo, hi)
    cut = np.isfinite(vals) & (vals != shown)
    ax.bar(x[~cut], shown[~cut], width, **style)
    if cut.any():
        ax.bar(x[cut], shown[cut], width, hatch="xx", **{**style, "label": None})
        for xi, v, c in zip(x[cut], vals[cut], shown[cut]):
            ax.annotate(f"{v:.3g}", (xi, c), xytext=(0, -10 if c > 0 else 4), textcoords="offset points",
                        ha="center", fontsize=6, rotation=90, va="top" if c > 0 else "bottom",
                        bbox={"fc": "white", "ec": "none", "pad": 0.6})
    ax.set_ylim(lo - 0.04 * (hi - lo) if lo < 0 else 0.0, hi)


def trials_figure(runs: list[Run]):
    rows = [r for r in runs if r.metrics]
    if not rows:
        return None
    names = [r.name + ("" if r.status == "ok" else f" ({r.status})") + (" (tumbled)" if r.metrics.get("upright") is False else "")
             for r in rows]
    ok = [r.status == "ok" for r in rows]
    keep = [k and r.metrics.get("upright") is not False for k, r in zip(ok, rows)]

    def metric(key: str, scale: float = 1.0) -> list[float]:  # a run that did not finish has no figures to draw
        return [r.metric(key) * scale if k else float("nan") for r, k in zip(rows, ok)]

    slip, marker, yaw = metric("slip"), metric("slip_marker"), metric("yaw_drift_deg")
    power = metric("average_input_power_W", 1e3)
    x = np.arange(len(rows))
    fig = new_figure(max(6.5, 0.34 * len(rows) + 2.0), 7.5)
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
    for key, colour, label in (("closed_loop", COLOURS["paper"], "paper hardware, executed"),
                               ("plan", COLOURS["plan"], "paper, optimised plans")):
        m, sd = PAPER_SLIP[key]
        ax1.axhspan(m - sd, m + sd, color=colour, alpha=0.12, zorder=0, label=f"{label}: {m} ± {sd}")
    _clipped_bars(ax1, x - 0.2, slip, 0.4, keep, 0.5, label="foot tip", color=COLOURS["closed_loop"])
    _clipped_bars(ax1, x + 0.2, marker, 0.4, keep, 0.5, label="leg marker (where the paper measured)",
                  color=COLOURS["mocap"])
    ax1.set_ylabel("slip s̄ (eq. 23)")
    ax1.legend(fontsize=7, ncols=2, loc="upper left")
    _clipped_bars(ax2, x, yaw, 0.6, keep, 10.0, color=COLOURS["heuristic"])
    ax2.axhline(0, color="black", lw=0.6)
    ax2.set_ylabel("yaw drift (°)")
    _clipped_bars(ax3, x, power, 0.6, keep, 1.0, color=COLOURS["plan"])
    ax3.set_ylabel("average input power (mW)")
    ax3.set_xticks(x, names, rotation=60, ha="right", fontsize=7)
    for ax in (ax1, ax2, ax3):
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle("Per trial: slip, yaw drift over the steady cycles, average input power", fontsize=10)
    data = {r.name: {"status": r.status, "upright": r.metrics.get("upright"), "slip": s, "slip_marker": mk,
                     "yaw_drift_deg": y, "average_input_power_mW": p}
            for r, s, mk, y, p in zip(rows, slip, marker, yaw, power)}
    return fig, {"trials": data, "paper_slip": {k: list(v) for k, v in PAPER_SLIP.items()}}


# ----- sweeps -----------------------------------------------------------------------------------

def _levels(values: list) -> list:
    distinct = {v for v in values if not (isinstance(v, float) and math.isnan(v)) and v is not None}
    try:
        return sorted(distinct)
    except TypeError:
        return sorted(distinct, key=str)


def _level_text(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def _text_colour(value: float, grid: np.ndarray) -> str:
    """Black on the light end of viridis, white on the dark end."""
    lo, hi = np.nanmin(grid), np.nanmax(grid)
    return "black" if hi > lo and (value - lo) / (hi - lo) > 0.6 else "white"


def _grid_shape(n: int, cols: int = 3) -> tuple[int, int]:
    cols = min(cols, n)
    return math.ceil(n / cols), cols


def sweep_metrics_figure(sweep: Sweep):
    """Each metric against the swept parameter: a line (mean of a design point's samples, the
    samples as dots) for one swept key, a heat map (mean) for two, the main effect of each key (the
    mean over the others) for more."""
    design, ok = sweep.design, sweep.ok()
    if not design or not sweep.metrics or not ok.any():
        return None
    metrics = sweep.metrics
    data = {"design_keys": design, "perturbed_keys": sweep.perturbed, "rows_ok": int(ok.sum()),
            "rows_failed": int((~ok).sum()), "metrics": {}}
    if len(design) == 2:
        a, b = design
        la, lb = _levels(sweep.columns[a]), _levels(sweep.columns[b])
        rows, cols = _grid_shape(len(metrics))
        fig = new_figure(max(6.0, 3.6 * cols, 0.5 * len(lb) * cols), 3.0 * rows + 0.6)
        axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
        for ax, name in zip(axes, metrics):
            v = sweep.metric(name)
            grid = np.full((len(la), len(lb)), np.nan)
            for i, va in enumerate(la):
                for j, vb in enumerate(lb):
                    sel = [k for k in range(sweep.n_rows) if ok[k] and sweep.columns[a][k] == va
                           and sweep.columns[b][k] == vb and math.isfinite(v[k])]
                    if sel:
                        grid[i, j] = float(np.mean(v[sel]))
            im = ax.imshow(np.ma.masked_invalid(grid), origin="lower", aspect="auto", cmap="viridis")
            fig.colorbar(im, ax=ax, shrink=0.85)
            ax.set_xticks(range(len(lb)), [_level_text(x) for x in lb], fontsize=7, rotation=45)
            ax.set_yticks(range(len(la)), [_level_text(x) for x in la], fontsize=7)
            ax.set_xlabel(b, fontsize=8)
            ax.set_ylabel(a, fontsize=8)
            ax.set_title(name, fontsize=9)
            if grid.size <= 64:
                for i in range(len(la)):
                    for j in range(len(lb)):
                        if math.isfinite(grid[i, j]):
                            ax.text(j, i, f"{grid[i, j]:.3g}", ha="center", va="center", fontsize=7,
                                    color=_text_colour(grid[i, j], grid))
            data["metrics"][name] = {"rows": [_level_text(x) for x in la], "columns": [_level_text(x) for x in lb],
                                     "mean": [[None if not math.isfinite(c) else float(c) for c in r] for r in grid]}
        for ax in axes[len(metrics):]:
            ax.set_visible(False)
        fig.suptitle(f"Sweep {sweep.name}: metrics over {a} × {b} (means)", fontsize=9)
        data["kind"] = "heat map"
        return fig, data
    keys = design[:4]
    rows, cols = (len(metrics), len(keys)) if len(keys) > 1 else _grid_shape(len(metrics))
    fig = new_figure(3.2 * cols + 0.4, 2.5 * rows + 0.6)
    axes = fig.subplots(rows, cols, squeeze=False)
    for m_i, name in enumerate(metrics):
        v = sweep.metric(name)
        data["metrics"][name] = {}
        for k_i, key in enumerate(keys):
            ax = axes[m_i][k_i] if len(keys) > 1 else axes.ravel()[m_i]
            levels = _levels(sweep.columns[key])
            numeric = all(_finite(x) for x in levels)
            pos = levels if numeric else list(range(len(levels)))
            means = []
            for p, level in zip(pos, levels):
                sel = [k for k in range(sweep.n_rows) if ok[k] and sweep.columns[key][k] == level and math.isfinite(v[k])]
                means.append(float(np.mean(v[sel])) if sel else float("nan"))
                if sweep.has_samples and len(sel) > 1:
                    ax.plot([p] * len(sel), v[sel], ".", color=COLOURS["heuristic"], ms=3)
            ax.plot(pos, means, "-o", color=COLOURS["closed_loop"], ms=4)
            if not numeric:
                ax.set_xticks(pos, [_level_text(x) for x in levels], fontsize=7, rotation=30)
            ax.set_xlabel(key, fontsize=8)
            ax.set_ylabel(name, fontsize=8)
            ax.grid(alpha=0.3)
            data["metrics"][name][key] = {"levels": [_level_text(x) for x in levels],
                                          "mean": [m if math.isfinite(m) else None for m in means]}
    if len(keys) == 1:
        for ax in axes.ravel()[len(metrics):]:
            ax.set_visible(False)
    what = (f"against {keys[0]}" if len(keys) == 1 else
            f"main effects of {', '.join(keys)} (mean over the other keys)")
    fig.suptitle(f"Sweep {sweep.name}: each metric {what}", fontsize=10)
    data["kind"] = "line" if len(keys) == 1 else "main effects"
    if len(design) > len(keys):
        data["keys_not_drawn"] = design[len(keys):]
    return fig, data


def sweep_robustness_figure(sweep: Sweep):
    """Box plots of each metric over the perturbed samples of each design point."""
    if not sweep.has_samples or not sweep.metrics:
        return None
    ok = sweep.ok()
    groups = sorted(sweep.groups().items(), key=lambda kv: tuple(str(x) for x in kv[0]))
    labels = [", ".join(f"{k.split('.')[-1]}={_level_text(v)}" for k, v in zip(sweep.design, key)) or "all"
              for key, _ in groups]
    rows, cols = _grid_shape(len(sweep.metrics))
    fig = new_figure(max(3.4 * cols, 0.45 * len(groups) * cols + 1), 3.0 * rows + 0.8)
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    data = {"design_keys": sweep.design, "perturbed_keys": sweep.perturbed, "groups": labels, "metrics": {}}
    for ax, name in zip(axes, sweep.metrics):
        v = sweep.metric(name)
        samples = [[float(v[k]) for k in idx if ok[k] and math.isfinite(v[k])] for _, idx in groups]
        ax.boxplot([s if s else [float("nan")] for s in samples], tick_labels=labels)
        ax.tick_params(axis="x", labelrotation=45, labelsize=7)
        ax.set_title(name, fontsize=9)
        ax.grid(axis="y", alpha=0.3)
        data["metrics"][name] = [{"group": g, "n": len(s), **({"median": float(np.median(s)), "q1": float(np.percentile(s, 25)),
                                                               "q3": float(np.percentile(s, 75)), "min": min(s),
                                                               "max": max(s)} if s else {})}
                                 for g, s in zip(labels, samples)]
    for ax in axes[len(sweep.metrics):]:
        ax.set_visible(False)
    pert = ", ".join(sweep.perturbed) or "repeated rows"
    fig.suptitle(f"Sweep {sweep.name}: spread over the perturbed samples ({pert}) per design point", fontsize=10)
    return fig, data
