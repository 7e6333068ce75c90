"""`write_report(inputs, out_dir)`: a self-contained Markdown report (report.md) with its PNG
figures beside it, and report.json with the numbers each figure draws.

    from hamr_cosim.report import write_report
    report = write_report(["runs/gait-10hz-cardstock", "runs/sweep-gains"], "reports/today")
    report.path, [f.file for f in report.figures]
"""

from __future__ import annotations

import json
import math
import re
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from hamr_cosim.paper_trials import format_value
from hamr_cosim.paths import work_root
from hamr_cosim.report import figures as F
from hamr_cosim.report.inputs import METRIC_PREFIX, ReportError, Run, Sweep, read_input

REPORT_FILE = "report.md"
DATA_FILE = "report.json"
PARAMETERS = "shared/reference/hamr_parameters.md"  # where the paper's figures are collected (§10)
PAPER_FIGURE_SOURCE = (f"the paper's hardware figures as `{PARAMETERS}` §10 collects them (Doshi et al., RSS 2018, "
                       "Sec. V-A and Fig. 7a; the paper's text gives per-frequency means over the three surfaces and "
                       "the 10 Hz card-stock gait, the other per-surface bars only in its chart)")


@dataclass
class FigureEntry:
    file: str
    title: str
    caption: str
    data: dict


@dataclass
class Report:
    path: Path
    figures: list[FigureEntry] = field(default_factory=list)
    runs: list[Run] = field(default_factory=list)
    sweeps: list[Sweep] = field(default_factory=list)


def _shown(path: Path) -> str:
    """A path as the report prints it: relative to the repository or the working directory."""
    path = Path(path).resolve()
    for base in (work_root(), Path.cwd()):
        try:
            return str(path.relative_to(base.resolve()))
        except ValueError:
            continue
    return str(path)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "input"


def _g(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}" if math.isfinite(v) else "—"
    return "—" if v is None else str(v)


def _jsonable(v):
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.ndarray, np.generic)):  # numpy's arrays and scalars
        return _jsonable(v.tolist())
    return v


def read_inputs(inputs, perturbed: list[str] | None = None) -> tuple[list[Run], list[Sweep]]:
    """Every input read (and checked) before anything is written."""
    runs, sweeps = [], []
    for item in inputs:
        got = item if isinstance(item, (Run, Sweep)) else read_input(item, perturbed)
        (runs if isinstance(got, Run) else sweeps).append(got)
    seen: dict[str, int] = {}
    for r in runs:  # two runs of one name (runs/a/x, runs/b/x) are told apart by their folders
        seen[r.name] = seen.get(r.name, 0) + 1
    if perturbed:
        unknown = [k for k in perturbed if sweeps and not any(k in s.swept for s in sweeps)]
        if unknown:
            raise ReportError(sweeps[0].path, f"--perturbed {', '.join(unknown)}: no sweep table has this key "
                                              f"(keys: {', '.join(sorted({k for s in sweeps for k in s.swept}))})")
    return runs, sweeps


def _velocity_caption(data: dict) -> str:
    n = data["n_runs"]
    return ("Mean forward velocity per cycle over the steady cycles (the ramp cycles left out), per gait frequency and "
            "surface. Bars: *our plan* — the planner's advance per cycle (`advance_mm_per_cycle` of the run's "
            "plan.plan.json); *our closed loop* — the optimised gait tracked with eq. 22 "
            "(`mean_velocity_mm_per_cycle` of metrics.json); *our heuristic* — the heuristic trot, feed-forward only, "
            "at full amplitude and (hatched) with its amplitudes scaled to the gait's average input power, as the "
            f"paper's gray bars. Ours are co-simulations on our FMUs ({n} run{'s' * (n != 1)}, a condition's runs "
            "averaged). "
            f"Paper hardware (dark blue): {PAPER_FIGURE_SOURCE}; the bar is the per-surface figure where one is "
            "published, the dashed line the frequency's mean over the three surfaces, the dotted line the manually "
            "tuned gaits' mean.")


def _velocity_table(data: dict) -> str:
    paper = data["paper"]
    keys = [k for k, _ in F.SERIES if k in data["series"]]
    names = {"plan": "plan", "closed_loop": "closed loop", "heuristic": "heuristic", "heuristic_scaled": "heuristic, equal power"}
    head = "| condition | paper hardware | " + " | ".join(names[k] for k in keys) + " |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for c in data["conditions"]:
        f = float(c.split(" Hz")[0])
        key = int(f) if f.is_integer() else f
        if c in paper["per_surface"]:
            hw = f"{paper['per_surface'][c]:.2f}"
        elif key in paper["frequency_mean"]:
            hw = f"({paper['frequency_mean'][key]:.2f}, mean of 3 surfaces)"
        else:
            hw = "—"
        lines.append(f"| {c} | {hw} | " + " | ".join(format_value(data["series"][k][c]) for k in keys) + " |")
    return "\n".join(lines)


RUN_HEAD = ("| run | kind | condition | status | mm/cycle (x / heading) | steady cycles | yaw drift ° | slip tip / marker "
            "| power mW | max tilt ° | tracking RMS mm (planned–true / true–est.) | COM apex / rise mm |")


def _runs_table(runs: list[Run]) -> str:
    lines = [RUN_HEAD, "|" + "---|" * (RUN_HEAD.count("|") - 1)]
    for r in runs:
        m = r.metrics
        tr = m.get("tracking") or {}
        jump = m.get("jump") or {}
        cond = F.condition_label(r.condition) if r.condition else (
            " ".join(p for p in (f"{r.frequency_hz:g} Hz" if r.frequency_hz else "", r.surface or "") if p) or "—")
        status = r.status if r.status == "ok" else f"**{r.status}**"
        if m.get("upright") is False:
            status += " (tumbled)"
        power = r.metric("average_input_power_W")
        lines.append(
            f"| {r.name} | {r.kind} | {cond} | {status} | {format_value(r.metric('mean_velocity_mm_per_cycle'))} / "
            f"{format_value(r.metric('heading_velocity_mm_per_cycle'))} | {m.get('steady_cycles', '—')} | "
            f"{format_value(r.metric('yaw_drift_deg'), 1)} | {format_value(r.metric('slip'))} / {format_value(r.metric('slip_marker'))} | "
            f"{format_value(power * 1e3)} | {format_value(r.metric('max_tilt_deg'), 1)} | "
            f"{format_value((tr.get('planned_vs_true') or {}).get('rms_mm'), 3)} / {format_value((tr.get('true_vs_estimated') or {}).get('rms_mm'), 3)} | "
            f"{format_value(jump.get('apex_mm'))} / {format_value(jump.get('height_mm'))} |")
    return "\n".join(lines)


def _sweep_table(s: Sweep, limit: int = 60) -> str:
    metric_cols = s.metrics[:8]
    head = "| trial | status | " + " | ".join(s.swept) + " | " + " | ".join(metric_cols) + " |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for i in range(min(s.n_rows, limit)):
        status = s.columns["status"][i]
        if status != "ok":
            msg = str(s.columns["message"][i] or "").replace("|", "/").replace("\n", " ")[:80]
            status = f"**{status}**" + (f": {msg}" if msg else "")
        lines.append(f"| {s.columns['trial'][i]} | {status} | " + " | ".join(_g(s.columns[k][i]) for k in s.swept) + " | "
                     + " | ".join(_g(s.columns[METRIC_PREFIX + m][i]) for m in metric_cols) + " |")
    text = "\n".join(lines)
    notes = []
    if s.n_rows > limit:
        notes.append(f"the first {limit} of {s.n_rows} rows")
    if len(s.metrics) > len(metric_cols):
        notes.append(f"{len(metric_cols)} of {len(s.metrics)} metrics (all in the figures and `{_shown(s.path)}`)")
    return text + (f"\n\n*Shown: {'; '.join(notes)}.*" if notes else "")


def _default_leg_runs(runs: list[Run], limit: int = 4) -> list[Run]:
    order = {"gait": 0, "file": 1, "heuristic": 2, "heuristic_scaled": 3, "none": 4}
    periodic = [r for r in runs if r.frequency_hz and r.kind != "jump" and r.results_file.is_file()]
    return sorted(periodic, key=lambda r: order.get(r.kind, 5))[:limit]


def _remove_previous(out_dir: Path) -> None:
    """The figures the last report in out_dir wrote (a report rewritten in place keeps no stale PNGs)."""
    try:
        old = json.loads((out_dir / DATA_FILE).read_text())
    except (OSError, ValueError):
        return
    for entry in old.get("figures", []) if isinstance(old, dict) else []:
        name = entry.get("file") if isinstance(entry, dict) else None
        if isinstance(name, str) and "/" not in name and name.endswith(".png"):
            (out_dir / name).unlink(missing_ok=True)


def write_report(inputs, out_dir: Path | str, *, title: str | None = None, leg_runs: list[str] | None = None,
                 perturbed: list[str] | None = None, sections: list[tuple[str, str]] | None = None,
                 command: str | None = None) -> Report:
    """Read run folders and sweep tables (paths, or `Run`/`Sweep` objects) and write
    out_dir/report.md, its PNG figures and report.json.

    leg_runs: names of the runs whose leg trajectories are drawn (default: up to four periodic
    runs, optimised gaits first); perturbed: swept keys to treat as robustness samples (see
    `hamr_cosim.report.inputs`); sections: (title, Markdown) placed before the figures."""
    t0 = time.perf_counter()
    runs, sweeps = read_inputs(inputs, perturbed)
    if not runs and not sweeps:
        raise ReportError(Path(out_dir), "nothing to report: give run folders or sweep tables")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    _remove_previous(out_dir)
    report = Report(out_dir / REPORT_FILE, runs=runs, sweeps=sweeps)
    used: set[str] = set()

    def save(made, stem: str, title: str, caption) -> None:
        if made is None:
            return
        fig, data = made
        name = _slug(stem)
        while f"{name}.png" in used:
            name += "_"
        used.add(f"{name}.png")
        F.save_png(fig, out_dir / f"{name}.png")
        report.figures.append(FigureEntry(f"{name}.png", title, caption(data) if callable(caption) else caption, data))

    save(F.velocity_chart(runs), "fig7a_velocity", "Velocity per frequency × surface (paper Fig. 7a)", _velocity_caption)
    chosen = ([r for name in leg_runs for r in runs if r.name == name] if leg_runs is not None else _default_leg_runs(runs))
    for r in chosen:
        save(F.leg_figure(r), f"legs_{r.name}", f"Leg trajectories over one cycle: {r.name} (paper Fig. 8 kind)",
             lambda d, r=r: (f"Leg x and z (body frame) of each leg over cycle {d['cycle_index'] + 1} of `{r.name}` "
                             f"({d['window_s'][0]:.3g}–{d['window_s'][1]:.3g} s, the first after the "
                             f"{r.spec.metrics.skip_cycles} skipped ramp cycles): planned, true, estimated and motion "
                             f"capture, from the run's results.parquet (columns {', '.join(f'`{v}`' for v in d['signals'].values())}). "
                             "RMS tracking over the whole run (metrics.json): "
                             + ", ".join(f"{k.replace('_', ' ')} {format_value(v, 3)} mm" for k, v in d["tracking_rms_mm"].items())
                             + ". The motion capture is the sensor FMU's output (ours: 500 Hz, 11 ms late); the "
                               "estimate bridges its latency with the encoders (eqs. 18–21)."))
    for r in [r for r in runs if r.kind == "jump"]:
        save(F.jump_figure(r), f"jump_{r.name}", f"Jump: COM height of {r.name} (paper Fig. 9 kind)",
             lambda d, r=r: (f"COM height over time: planned (the knots of the run's plan.plan.json, apex "
                             f"{format_value(d.get('planned_apex_mm'))} mm) and closed loop (`{d['closed_loop_signal']}` in "
                             f"results.parquet, apex {format_value(d['closed_loop_apex_mm'])} mm at {d['closed_loop_apex_time_s'] * 1e3:.0f} ms, "
                             f"a rise of {format_value(d['closed_loop_rise_mm'])} mm). Standing COM height {d['standing_mm']:.2f} mm "
                             f"({d['standing_from']}); the paper's best hardware jump rose {d['paper_best_rise_mm']} mm "
                             f"({F.PAPER_JUMP['best_fraction_of_com']:.0%} of the COM height; Sec. V-B and VI-A, Fig. 9; `{PARAMETERS}` §10), "
                             "drawn at standing + "
                             f"{d['paper_best_rise_mm']} mm."))
    save(F.trials_figure(runs), "trials_slip_yaw_power", "Slip, yaw drift and input power per trial",
         "Per run, from metrics.json: normalised slip s̄ of eq. 23 over the steady cycles at the foot tip and at the "
         "leg's motion-capture marker (where the paper measured it), with the paper's figures as bands (hardware "
         f"closed loop {F.PAPER_SLIP['closed_loop'][0]} ± {F.PAPER_SLIP['closed_loop'][1]}, optimised plans "
         f"{F.PAPER_SLIP['plan'][0]} ± {F.PAPER_SLIP['plan'][1]}; Sec. VI-B, `{PARAMETERS}` §10); the yaw drift (mean "
         "yaw of the last cycle minus that of the first steady one); the average input power ∫u·i over the steady "
         "cycles (the drive's voltage times the shunt current). A missing bar: not recorded or not defined (a jump "
         "has no steady cycles; slip needs forward progress), or a run that did not finish. The axes are scaled to "
         "the finished runs that stayed upright; a tumbled run's bar beyond them is cut, hatched and labelled with "
         "its value.")
    for s in sweeps:
        keys = ", ".join(f"`{k}`" for k in s.design) or "none"
        save(F.sweep_metrics_figure(s), f"sweep_{s.name}_metrics", f"Sweep {s.name}: metrics against the swept keys",
             lambda d, s=s, keys=keys: (f"Each scalar metric (`metric.*` columns of `{_shown(s.path)}`) against the swept "
                                        f"key{'s' if len(s.design) > 1 else ''} {keys} ({d['kind']}; the mean over a design "
                                        f"point's {'perturbed samples, shown as dots' if s.has_samples else 'rows'}); "
                                        f"{d['rows_ok']} rows ok, {d['rows_failed']} failed rows left out."
                                        + (f" Keys not drawn: {', '.join(d['keys_not_drawn'])}." if d.get("keys_not_drawn") else "")))
        save(F.sweep_robustness_figure(s), f"sweep_{s.name}_robustness", f"Sweep {s.name}: robustness spreads",
             lambda d, s=s: (f"Spread of each metric over the perturbed samples ({', '.join(f'`{k}`' for k in s.perturbed) or 'repeated rows'}) "
                             f"of each design point ({', '.join(f'`{k}`' for k in s.design) or 'one point'}), from "
                             f"`{_shown(s.path)}`: box = quartiles, line = median, whiskers 1.5 IQR; failed rows left out."))
    _write_markdown(report, title, sections or [], command, time.perf_counter() - t0)
    return report


def _write_markdown(report: Report, title: str | None, sections: list[tuple[str, str]], command: str | None,
                    seconds: float) -> None:
    runs, sweeps = report.runs, report.sweeps
    lines = [f"# {title or 'hamr-cosim report'}", ""]
    made = f"Written by `{command}`" if command else "Written by `hamr_cosim.report.write_report`"
    lines += [f"*{made} on {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC ({seconds:.0f} s). Inputs: "
              f"{len(runs)} run folder{'s' * (len(runs) != 1)}, {len(sweeps)} sweep table{'s' * (len(sweeps) != 1)}. "
              f"The numbers each figure draws are in `{DATA_FILE}`.*", ""]
    for heading, text in sections:
        lines += [f"## {heading}", "", text.strip(), ""]
    if report.figures:
        lines += ["## Figures", ""]
    for n, fig in enumerate(report.figures, 1):
        lines += [f"### Figure {n}. {fig.title}", "", f"![Figure {n}: {fig.title}]({fig.file})", "",
                  f"**Figure {n}.** {fig.caption}", ""]
        if fig.file.startswith("fig7a"):
            lines += [_velocity_table(fig.data), "", f"*The values of Figure {n} (mm/cycle).*", ""]
    if runs:
        lines += ["## Metrics per run", "",
                  "One row per run folder, from its metrics.json (the steady cycles: ramp cycles left out).", "",
                  _runs_table(runs), ""]
        lines += ["Run folders: " + ", ".join(f"`{r.name}` ({_shown(r.path)}, scenario `{_shown(r.scenario_file)}`)"
                                              for r in runs) + ".", ""]
        notes = [f"`{r.name}` {r.status}: {(r.doc.get('failure') or {}).get('message', '')}" for r in runs if r.status != "ok"]
        if notes:
            lines += ["Runs that did not finish: " + "; ".join(notes) + ".", ""]
    for s in sweeps:
        lines += [f"## Sweep {s.name}", "",
                  f"`{_shown(s.path)}`: {s.n_rows} trials, swept {', '.join(f'`{k}`' for k in s.design) or 'nothing'}"
                  + (f", perturbed {', '.join(f'`{k}`' for k in s.perturbed)}" if s.perturbed else "")
                  + f"; {int(s.ok().sum())} ok.", "", _sweep_table(s), ""]
    report.path.write_text("\n".join(lines).rstrip() + "\n")
    doc = {"title": title, "command": command, "runs": [_shown(r.path) for r in runs],
           "sweeps": [_shown(s.path) for s in sweeps],
           "figures": [{"file": f.file, "title": f.title, "caption": f.caption, "data": f.data} for f in report.figures]}
    (report.path.parent / DATA_FILE).write_text(json.dumps(_jsonable(doc), indent=1, default=str) + "\n")
