"""The paper's closed-loop comparison (Sec. V-A, Fig. 7a) on our FMUs: each optimised gait
(`scenarios/gait-<f>hz-<surface>.toml`, its committed plan tracked with eq. 22) against the
heuristic trot at the same frequency and surface (`scenarios/heuristic-<f>hz-<surface>.toml`),
once at its full amplitude and once scaled to the optimised gait's average input power, as the
paper compares; and the jump.

    rows = run_paper_trials(out_dir)          # every condition; or conditions=[(10, "cardstock")]
    jump = run_jump(out_dir)
    markdown_table(rows), jump_line(jump)     # the README's table (`hamr-cosim report --paper`)

A trial that fails (an FMU error) is a row with its status, never the end of the comparison.
With `reuse=True` a trial whose run folder holds a finished run (metrics.json "ok") of the same
scenario document, plan and FMUs (`trial_key`, stored beside it in `trial_key.json`) is read back
instead of run again.
"""

from __future__ import annotations

import hashlib
import json
import math
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

from hamr_cosim.gaits.heuristic import LIFT_AMPLITUDE_MM, SWING_AMPLITUDE_MM, actuator_travel_mm
from hamr_cosim.paths import SCENARIO_DIR

FREQUENCIES = (2, 10, 30)
SURFACES = ("teflon", "cardstock", "sandpaper")
# the paper's hardware figures per frequency, mean of the three surfaces (Sec. V-A, VI-B)
PAPER = {2: {"closed_loop": 9.77, "manual": 7.71}, 10: {"closed_loop": 8.98, "card_stock": 10.87},
         30: {"closed_loop": 4.24}}
PAPER_SLIP = {"plan": (0.10, 0.06), "closed_loop": (0.24, 0.14)}
PAPER_JUMP = {"best_mm": 9.96, "best_fraction_of_com": 0.78, "mean_mm": 9.65, "sd_mm": 0.21}  # Sec. V-B, VI-A
METRIC_KEYS = ("mean_velocity_mm_per_cycle", "heading_velocity_mm_per_cycle", "yaw_drift_deg", "slip", "slip_marker",
               "average_input_power_W", "max_tilt_deg", "upright", "skip_cycles", "steady_cycles", "jump")
TRIAL_KEY_FILE = "trial_key.json"
POWER_TOLERANCE = 0.03  # the equal-power heuristic is within 3 % of the gait's average input power


@dataclass
class Trial:
    scenario: str
    status: str
    metrics: dict
    failure: str | None = None
    amplitude_scale: float = 1.0
    run_dir: str | None = None
    reused: bool = False  # read back from a finished run of the same scenario, plan and FMUs


@dataclass
class Condition:
    frequency_hz: float
    surface: str
    plan: dict  # the committed plan's advance, slip and clearance
    gait: Trial
    heuristic: Trial
    heuristic_equal_power: Trial | None = None
    notes: list = field(default_factory=list)

    def ratio(self, other: Trial | None, key: str = "mean_velocity_mm_per_cycle") -> float:
        a = self.gait.metrics.get(key)
        b = other.metrics.get(key) if other is not None else None
        return float(a / b) if isinstance(a, float) and isinstance(b, float) and b > 0 else float("nan")


def _write_variant(base: Path, out: Path, name: str, plan_options: dict) -> Path:
    """A scenario that extends `base` with its own name and heuristic-gait options."""
    options = ", ".join(f"{k} = {v!r}" for k, v in plan_options.items())
    base_doc = base.read_text()
    import tomllib

    frequency = tomllib.loads(base_doc)["plan"]["frequency_hz"]
    out.write_text(f'extends = "{base.resolve().as_posix()}"\nname = "{name}"\n[plan]\nsource = "heuristic"\n'
                   f"frequency_hz = {frequency!r}\noptions = {{ {options} }}\n")
    return out


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _plan_digest(sc) -> str | None:
    """The plan a run of the scenario would play, as a hash: the planner's plan (committed or
    cached; planned now only if there is neither, as the run would), the heuristic gait's CSV, or
    the plan file's bytes."""
    plan = sc.spec.plan
    if plan.source == "file":
        return _sha256(Path(sc.plan_file).read_bytes())
    if plan.source == "planned":
        from hamr_cosim.planner import plan_scenario

        made, _ = plan_scenario(sc.planning_problem())
        return _sha256(json.dumps(asdict(made), sort_keys=True).encode()) if made.solver.get("success") else None
    if plan.source == "heuristic":
        from hamr_cosim.gaits.heuristic import heuristic_trot

        with tempfile.TemporaryDirectory(prefix="hamr-cosim-key-") as tmp:
            target = Path(tmp) / "plan.plan.csv"
            heuristic_trot(plan.frequency_hz, **plan.options).write_csv(target)
            return _sha256(target.read_bytes())
    return "none"


def trial_key(path: Path | str) -> dict:
    """What a trial's outcome depends on: the scenario document (with `extends` resolved), the
    plan it plays and the FMUs' bytes.  `key` hashes them all; `scenario_document` is kept so a
    report can read the run as it was made."""
    from hamr_cosim.scenario.loader import load_scenario, read_scenario_document

    document = read_scenario_document(path)
    sc = load_scenario(path)
    parts = {"scenario_sha256": _sha256(json.dumps(document, sort_keys=True, default=str).encode()),
             "plan_sha256": _plan_digest(sc),
             "fmus_sha256": {role: _sha256(Path(p).read_bytes()) for role, p in sorted(sc.fmu_paths.items())}}
    key = _sha256(json.dumps(parts, sort_keys=True).encode()) if parts["plan_sha256"] is not None else None
    return {"key": key, **parts, "scenario_document": document}


def _reusable(run_dir: Path, key: dict) -> dict | None:
    """The metrics.json of a finished run in run_dir made from the same key, or None."""
    if key.get("key") is None:
        return None
    try:
        doc = json.loads((run_dir / "metrics.json").read_text())
        stored = json.loads((run_dir / TRIAL_KEY_FILE).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("status") != "ok" or not isinstance(stored, dict):
        return None
    return doc if stored.get("key") == key["key"] else None


def _trial(path: Path, run_dir: Path, scale: float = 1.0, reuse: bool = False) -> Trial:
    from hamr_cosim import stop
    from hamr_cosim.trial import run_scenario

    run_dir = Path(run_dir)
    try:
        key = trial_key(path)
    except Exception as err:  # noqa: BLE001 - a broken condition is a row, not the end of the table
        return Trial(path.stem, "error", {}, f"{type(err).__name__}: {err}", scale, str(run_dir))
    done = _reusable(run_dir, key) if reuse else None
    if done is not None:
        metrics = {k: done["metrics"][k] for k in METRIC_KEYS if k in done.get("metrics", {})}
        return Trial(path.stem, "ok", _floats(metrics), None, scale, str(run_dir), reused=True)
    (run_dir / TRIAL_KEY_FILE).unlink(missing_ok=True)
    try:
        result = run_scenario(path, run_dir)
    except Exception as err:  # noqa: BLE001 - a broken condition is a row, not the end of the table
        return Trial(path.stem, "error", {}, f"{type(err).__name__}: {err}", scale, str(run_dir))
    if result.status == "interrupted":
        stop.check()  # a stop request ends the comparison, not just this trial
    metrics = {k: result.metrics[k] for k in METRIC_KEYS if k in result.metrics}
    failure = None
    if result.failure:
        failure = f"{result.failure.get('fmu')} at t = {result.failure.get('time')}: {result.failure.get('message')}"
    elif result.status == "ok":
        (run_dir / TRIAL_KEY_FILE).write_text(json.dumps(key, indent=1, default=str))
    return Trial(path.stem, result.status, metrics, failure, scale, str(run_dir))


def _floats(metrics: dict) -> dict:
    """metrics.json writes NaN as null: back to NaN, as a fresh run's figures have it."""
    return {k: (float("nan") if v is None else v) for k, v in metrics.items()}


def _equal_power(gait: Trial, heuristic: Trial, base: Path, out_dir: Path, iterations: int = 3,
                 reuse: bool = False) -> Trial | None:
    """The heuristic with its amplitudes scaled until its average input power is the gait's
    (power grows about with the square of the amplitude: secant steps on log P against log scale)."""
    target = gait.metrics.get("average_input_power_W")
    p1 = heuristic.metrics.get("average_input_power_W")
    if not (isinstance(target, float) and isinstance(p1, float) and target > 0 and p1 > 0):
        return None
    points = [(1.0, p1)]
    # the amplitudes cannot pass the actuators' travel: a gait that draws more power than the
    # heuristic at full travel is compared with the heuristic at full travel
    largest = actuator_travel_mm() / max(SWING_AMPLITUDE_MM, LIFT_AMPLITUDE_MM)
    scale = min(math.sqrt(target / p1), largest)
    trial = heuristic
    for k in range(iterations):
        name = f"{base.stem}-equal-power-{k}"
        path = _write_variant(base, out_dir / f"{name}.toml", name,
                              {"swing_amplitude_mm": SWING_AMPLITUDE_MM * scale, "lift_amplitude_mm": LIFT_AMPLITUDE_MM * scale})
        trial = _trial(path, out_dir / name, scale, reuse=reuse)
        power = trial.metrics.get("average_input_power_W")
        if not isinstance(power, float) or power <= 0:
            return trial
        if abs(power / target - 1.0) <= POWER_TOLERANCE:
            return trial
        points.append((scale, power))
        (s0, q0), (s1, q1) = points[-2], points[-1]
        slope = (math.log(q1) - math.log(q0)) / (math.log(s1) - math.log(s0)) if s1 != s0 else 2.0
        scale = math.exp(math.log(s1) + (math.log(target) - math.log(q1)) / (slope if slope > 0.1 else 2.0))
        if s1 >= largest and scale >= largest:  # at full travel already
            return trial
        scale = min(scale, largest)
    return trial


def run_condition(frequency_hz: float, surface: str, out_dir: Path | str, equal_power: bool = True,
                  reuse: bool = False) -> Condition:
    """One frequency and surface: the gait, its heuristic, and the heuristic at equal power."""
    from hamr_cosim.planner.plan import Plan

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tag = f"{frequency_hz:g}hz-{surface}"
    gait_file, heuristic_file = SCENARIO_DIR / f"gait-{tag}.toml", SCENARIO_DIR / f"heuristic-{tag}.toml"
    plan_file = SCENARIO_DIR / "plans" / f"gait-{tag}.plan.json"
    plan = {}
    if plan_file.is_file():
        p = Plan.read(plan_file)
        plan = {"advance_mm_per_cycle": p.metrics.get("advance_mm_per_cycle"), "slip": p.metrics.get("slip"),
                "slip_marker": p.metrics.get("slip_marker"), "min_swing_height_mm": p.metrics.get("min_swing_height_mm")}
    gait = _trial(gait_file, out_dir / f"gait-{tag}", reuse=reuse)
    heuristic = _trial(heuristic_file, out_dir / f"heuristic-{tag}", reuse=reuse)
    condition = Condition(frequency_hz, surface, plan, gait, heuristic)
    if equal_power and gait.status == "ok" and heuristic.status == "ok":
        condition.heuristic_equal_power = _equal_power(gait, heuristic, heuristic_file, out_dir, reuse=reuse)
    return condition


def run_paper_trials(out_dir: Path | str, conditions=None, equal_power: bool = True, progress=None,
                     reuse: bool = False) -> list[Condition]:
    """Every condition (or `conditions`, [(frequency_hz, surface)]); `progress(condition)` after each."""
    out_dir = Path(out_dir)
    conditions = conditions or [(f, s) for f in FREQUENCIES for s in SURFACES]
    rows = []
    for f, s in conditions:
        rows.append(run_condition(f, s, out_dir, equal_power, reuse=reuse))
        if progress:
            progress(rows[-1])
    (out_dir / "paper_trials.json").write_text(json.dumps([asdict(r) for r in rows], indent=1, default=float))
    return rows


def run_jump(out_dir: Path | str, reuse: bool = False) -> Trial:
    """The vertical jump on card-stock (`scenarios/jump-cardstock.toml`), run folder out_dir/jump-cardstock."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return _trial(SCENARIO_DIR / "jump-cardstock.toml", out_dir / "jump-cardstock", reuse=reuse)


def standing_com_height_mm() -> float:
    """The model's standing COM height (mm), the reference of the jump's rise."""
    from hamr_cosim.model import load_model

    return float(load_model().statics.standing_equilibrium.com[2])


def jump_line(jump: Trial, standing_mm: float | None = None) -> str:
    """One sentence on the jump against the paper's (Sec. V-B)."""
    standing = standing_com_height_mm() if standing_mm is None else standing_mm
    j = jump.metrics.get("jump") or {}
    nan = float("nan")
    rise = j.get("height_mm", nan)
    if jump.status != "ok":
        return f"Jump on card-stock ({jump.status}): {jump.failure or 'no result'}."
    return (f"Jump on card-stock ({jump.status}): COM apex {j.get('apex_mm', nan):.2f} mm at "
            f"{j.get('apex_time_s', nan) * 1e3:.0f} ms, a rise of {rise:.2f} mm = {rise / standing:.0%} of the "
            f"standing COM height ({standing:.2f} mm); largest tilt {jump.metrics.get('max_tilt_deg', nan):.1f}°. "
            f"Paper: {PAPER_JUMP['best_mm']} mm, {PAPER_JUMP['best_fraction_of_com']:.0%}.")


def paper_line() -> str:
    """The paper's hardware figures the table is read against."""
    return (f"Paper (hardware, mean of the three surfaces): 2 Hz {PAPER[2]['closed_loop']} mm/cycle (manual "
            f"{PAPER[2]['manual']}), 10 Hz {PAPER[10]['closed_loop']} (card-stock {PAPER[10]['card_stock']}), 30 Hz "
            f"{PAPER[30]['closed_loop']}; optimised gaits 10-26 % faster than manual ones at the same power; slip "
            f"s̄ {PAPER_SLIP['plan'][0]} ± {PAPER_SLIP['plan'][1]} planned, {PAPER_SLIP['closed_loop'][0]} ± "
            f"{PAPER_SLIP['closed_loop'][1]} executed.")


def format_value(value, digits: int = 2) -> str:
    """A table cell: fixed digits, yes/no for a flag, a dash for a missing or non-finite value."""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float)) and math.isfinite(value):
        return f"{value:.{digits}f}"
    return "—"


def markdown_table(rows: list[Condition]) -> str:
    """The closed-loop table: per condition the plan, the tracked gait (world x and along its
    heading, yaw drift, slip at the foot tip and at the mocap marker, power), the heuristic at
    full amplitude and at equal power, and the ratios."""
    head = ("| condition | plan mm/cycle | gait mm/cycle (x / heading) | % of plan | yaw drift ° | slip tip / marker "
            "| power mW | heuristic mm/cycle (yaw °) | ratio | heuristic at equal power: mm/cycle (scale) | ratio |")
    lines = [head, "|" + "|".join(["---"] * (head.count("|") - 1)) + "|"]
    for r in rows:
        g, h, e = r.gait.metrics, r.heuristic.metrics, (r.heuristic_equal_power.metrics if r.heuristic_equal_power else {})
        plan_v = r.plan.get("advance_mm_per_cycle")
        v = g.get("mean_velocity_mm_per_cycle")
        pct = 100 * v / plan_v if isinstance(v, float) and isinstance(plan_v, float) and plan_v else float("nan")
        gait_cell = (f"{format_value(v)} / {format_value(g.get('heading_velocity_mm_per_cycle'))}" if r.gait.status == "ok"
                     else f"{r.gait.status}")
        if r.gait.status == "ok" and g.get("upright") is False:
            gait_cell += " (tumbled)"
        heur_cell = f"{format_value(h.get('mean_velocity_mm_per_cycle'))} ({format_value(h.get('yaw_drift_deg'), 0)})"
        if r.heuristic.status != "ok":
            heur_cell = r.heuristic.status
        elif h.get("upright") is False:
            heur_cell += " tumbled"
        eq_cell = "—"
        if r.heuristic_equal_power is not None:
            eq_cell = f"{format_value(e.get('mean_velocity_mm_per_cycle'))} ({format_value(r.heuristic_equal_power.amplitude_scale)})"
            if r.heuristic_equal_power.status != "ok":
                eq_cell = f"{r.heuristic_equal_power.status} ({format_value(r.heuristic_equal_power.amplitude_scale)})"
            elif e.get("upright") is False:
                eq_cell += " tumbled"
        power = g.get("average_input_power_W")
        lines.append(
            f"| {r.frequency_hz:g} Hz {r.surface} | {format_value(plan_v)} | {gait_cell} | {format_value(pct, 0)} | "
            f"{format_value(g.get('yaw_drift_deg'), 1)} | {format_value(g.get('slip'))} / {format_value(g.get('slip_marker'))} | "
            f"{format_value(power * 1e3 if isinstance(power, float) else None)} | {heur_cell} | {format_value(r.ratio(r.heuristic))} | "
            f"{eq_cell} | {format_value(r.ratio(r.heuristic_equal_power))} |")
    return "\n".join(lines)


__all__ = ["Condition", "Trial", "run_condition", "run_paper_trials", "run_jump", "trial_key", "markdown_table", "jump_line",
           "paper_line", "PAPER", "PAPER_SLIP", "PAPER_JUMP"]
