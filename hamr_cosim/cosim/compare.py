"""Compare the metrics of two trials (run folders): a, b and b - a for every scalar metric."""

from __future__ import annotations

import json
from pathlib import Path


def load_metrics(run_dir: str | Path) -> dict:
    path = Path(run_dir)
    path = path / "metrics.json" if path.is_dir() else path
    return json.loads(path.read_text())


def compare_runs(a: str | Path, b: str | Path) -> dict:
    """{metric: {"a": …, "b": …, "difference": b - a}} for the scalar metrics both runs have, plus
    the two statuses; nested figures (jump, tracking) are flattened as `jump.height_mm`."""
    ma, mb = load_metrics(a), load_metrics(b)

    def flat(d: dict, prefix: str = "") -> dict:
        out = {}
        for k, v in d.items():
            if isinstance(v, dict):
                out.update(flat(v, f"{prefix}{k}."))
            elif isinstance(v, (int, float)) and not isinstance(v, bool):
                out[f"{prefix}{k}"] = float(v)
        return out

    fa, fb = flat(ma.get("metrics") or {}), flat(mb.get("metrics") or {})
    rows = {k: {"a": fa[k], "b": fb[k], "difference": fb[k] - fa[k]} for k in fa if k in fb}
    return {"a": {"scenario": ma.get("scenario"), "status": ma.get("status")},
            "b": {"scenario": mb.get("scenario"), "status": mb.get("status")}, "metrics": rows}
