"""Robustness sweeps: parameters drawn around their nominal value, relatively.

    KEY=±10%        uniform: nominal * (1 + U(-0.10, 0.10))   (also +-10%, +/-10%)
    KEY=U(-0.1,0.2) uniform: nominal * (1 + U(-0.1, 0.2))
    KEY=N(0,0.05)   normal:  nominal * (1 + N(0, 0.05))        (mean and sigma relative)

Numbers only; an array (a vector parameter, e.g. `start_q` or a per-actuator value) is perturbed
element by element, each independently.  A zero nominal stays zero (the spread is relative).

Reproducible: sample i's draw for KEY comes from its own generator, seeded by (seed, i, KEY), so
the same seed gives the same values, the i-th sample of every `--set` combination sees the same
perturbations (common random numbers: designs compared under the same imperfections), and adding
a perturbed key does not change the others' draws.
"""

from __future__ import annotations

import re
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from hamr_cosim.scenario.errors import ScenarioError

_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_PLUS_MINUS = re.compile(rf"^(?:±|\+-|\+/-)\s*({_NUMBER})\s*%$")
_UNIFORM = re.compile(rf"^U\(\s*({_NUMBER})\s*,\s*({_NUMBER})\s*\)$", re.I)
_NORMAL = re.compile(rf"^N\(\s*({_NUMBER})\s*,\s*({_NUMBER})\s*\)$", re.I)


@dataclass(frozen=True)
class Perturbation:
    key: str
    kind: str  # "uniform" | "normal"
    a: float  # uniform: low; normal: mean (relative)
    b: float  # uniform: high; normal: sigma (relative)
    text: str  # as given

    def draw(self, nominal: Any, seed: int, sample: int, where) -> Any:
        """The perturbed value (float, or list of floats) of sample `sample`."""
        values = nominal if isinstance(nominal, list) else [nominal]
        if not values or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in values):
            raise ScenarioError(where, self.key, f"only numbers (and arrays of numbers) can be perturbed; the scenario's value "
                                                 f"is {nominal!r}.", "perturb a numeric key, or sweep this one with --set.")
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(sample, zlib.crc32(self.key.encode()))))
        if self.kind == "uniform":
            rel = rng.uniform(self.a, self.b, size=len(values))
        else:
            rel = self.a + self.b * rng.standard_normal(size=len(values))
        drawn = [float(v) * (1.0 + float(r)) for v, r in zip(values, rel)]
        return drawn if isinstance(nominal, list) else drawn[0]


def parse_perturbation(key: str, text: str, where="--perturb") -> Perturbation:
    spec = str(text).strip()
    fix = "write ±10% (uniform, relative), U(-0.1,0.1) (uniform, relative bounds) or N(0,0.05) (normal, relative mean and sigma)."
    if m := _PLUS_MINUS.match(spec):
        half = float(m.group(1)) / 100.0
        if not 0 < half < 1:
            raise ScenarioError(where, key, f"{spec}: the half-width must lie between 0 and 100 %.", fix)
        return Perturbation(key, "uniform", -half, half, spec)
    if m := _UNIFORM.match(spec):
        low, high = float(m.group(1)), float(m.group(2))
        if not -1 < low < high:
            raise ScenarioError(where, key, f"{spec}: the bounds must satisfy -1 < low < high.", fix)
        return Perturbation(key, "uniform", low, high, spec)
    if m := _NORMAL.match(spec):
        mean, sigma = float(m.group(1)), float(m.group(2))
        if not (sigma > 0 and abs(mean) < 1 and sigma < 1):
            raise ScenarioError(where, key, f"{spec}: the relative mean must lie in (-1, 1) and sigma in (0, 1).", fix)
        return Perturbation(key, "normal", mean, sigma, spec)
    raise ScenarioError(where, key, f"'{spec}' is not a perturbation.", fix)


def parse_perturb_assignment(text: str, where="--perturb") -> Perturbation:
    """'KEY=±10%' -> Perturbation."""
    from hamr_cosim.sweep.keys import parse_key

    if "=" not in text:
        raise ScenarioError(where, text.strip() or "(key)", f"'{text}' is not KEY=SPREAD.", "write e.g. --perturb surface.mu=±10%.")
    key, spec = (s.strip() for s in text.split("=", 1))
    parse_key(key, where)
    return parse_perturbation(key, spec, where)
