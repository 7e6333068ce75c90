"""Plan cache: a plan is stored under a hash of everything it depends on (the robot description
files, the planner's source, the scenario's [surface] and [plan], CasADi's version)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import casadi as ca

from hamr_cosim.paths import BUILD_DIR, PACKAGE_DIR

CACHE_DIR = BUILD_DIR / "plans"
# the planner's code, and the scenario schema that holds the plan's defaults (PlanSpec); subpackages of hamr_cosim
_PLANNER_SOURCES = ("planner", "gaits", "model", "scenario")


def _hash_files(paths) -> str:
    digest = hashlib.sha256()
    for path in sorted(paths):
        digest.update(str(path.relative_to(PACKAGE_DIR.parent)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


# The sidecar sections a plan depends on: the mechanics (not the circuit, encoder or sensor
# figures, nor the simulation's compliant-contact parameters).
_MECHANICS_SECTIONS = ("model", "legs", "loop_joint", "flexure", "actuator")
_PLANNED_CONTACT_KEYS = ("friction_directions", "mu")


def model_hash(model) -> str:
    """Hash of the robot mechanics a plan was made for: the URDF's inertias and joints (not its
    visuals) and the sidecar's mechanics."""
    d = model.description
    raw = d.raw_sidecar
    mechanics = {key: raw[key] for key in _MECHANICS_SECTIONS}
    mechanics["contact"] = {key: raw["contact"][key] for key in _PLANNED_CONTACT_KEYS}
    mechanics["links"] = {n: [k.mass, k.com.tolist(), k.inertia.tolist()] for n, k in sorted(d.links.items())}
    mechanics["joints"] = {n: [j.parent, j.child, j.kind, j.origin.tolist(), j.axis.tolist(), j.lower, j.upper]
                           for n, j in sorted(d.joints.items())}
    return hashlib.sha256(json.dumps(mechanics, sort_keys=True).encode()).hexdigest()


def code_hash() -> str:
    files = [p for folder in _PLANNER_SOURCES for p in (PACKAGE_DIR / folder).rglob("*.py")]
    return _hash_files(files)


def plan_key(model, scenario) -> str:
    """Content hash of a plan's inputs; equal keys mean an identical plan."""
    payload = {
        "model": model_hash(model),
        "code": code_hash(),
        "surface": {"mu": scenario.surface.mu},  # not its label, nor which FMU parameter the master sets
        "plan": scenario.plan.model_dump(mode="json"),
        "casadi": ca.__version__,
    }
    if getattr(scenario, "warm_start", None) is not None:
        # a warm-started plan is the optimum its start leads to: it depends on the neighbour's plan
        payload["warm_start"] = plan_key(model, scenario.warm_start)
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:20]


def cached_plan_path(key: str, name: str, cache_dir: Path | None = None) -> Path:
    return Path(cache_dir or CACHE_DIR) / f"{name}-{key}.plan.json"
