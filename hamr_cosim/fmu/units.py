"""Units declared in our FMUs' <UnitDefinitions>: SI base-unit exponents and a factor.

A value v in unit u is v * factor in the SI unit of the same exponents (offsets are never used).
The master converts between units with equal exponents and refuses the rest.
"""

from __future__ import annotations

from dataclasses import dataclass

BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


@dataclass(frozen=True)
class UnitDef:
    exponents: dict[str, int]
    factor: float = 1.0


_VOLT = {"kg": 1, "m": 2, "s": -3, "A": -1}
_OHM = {"kg": 1, "m": 2, "s": -3, "A": -2}
_FARAD = {"kg": -1, "m": -2, "s": 4, "A": 2}

UNITS: dict[str, UnitDef] = {
    "1": UnitDef({}),
    "s": UnitDef({"s": 1}),
    "ms": UnitDef({"s": 1}, 1e-3),
    "Hz": UnitDef({"s": -1}),
    "m": UnitDef({"m": 1}),
    "mm": UnitDef({"m": 1}, 1e-3),
    "m/s": UnitDef({"m": 1, "s": -1}),
    "rad": UnitDef({"rad": 1}),
    "rad/s": UnitDef({"rad": 1, "s": -1}),
    "N": UnitDef({"kg": 1, "m": 1, "s": -2}),
    "N/mm": UnitDef({"kg": 1, "s": -2}, 1e3),
    "s/m": UnitDef({"s": 1, "m": -1}),
    "N.mm": UnitDef({"kg": 1, "m": 2, "s": -2}, 1e-3),
    "N.mm/rad": UnitDef({"kg": 1, "m": 2, "s": -2, "rad": -1}, 1e-3),
    "N/V": UnitDef({"m": -1, "s": 1, "A": 1}),
    "V": UnitDef(_VOLT),
    "V/s": UnitDef({**_VOLT, "s": -4}),
    "V/mm": UnitDef({"kg": 1, "m": 1, "s": -3, "A": -1}, 1e3),
    "V.s/mm": UnitDef({"kg": 1, "m": 1, "s": -2, "A": -1}, 1e3),
    "A": UnitDef({"A": 1}),
    "uA": UnitDef({"A": 1}, 1e-6),
    "Ohm": UnitDef(_OHM),
    "MOhm": UnitDef(_OHM, 1e6),
    "nF": UnitDef(_FARAD, 1e-9),
    "m/s/A": UnitDef({"m": 1, "s": -1, "A": -1}),
}


class UnitError(ValueError):
    pass


def conversion_factor(src: str, dst: str) -> float:
    """Factor f with value_in_dst = f * value_in_src; refuses units of different dimension."""
    try:
        a, b = UNITS[src], UNITS[dst]
    except KeyError as err:
        raise UnitError(f"unit {err.args[0]!r} is not defined; known units: {', '.join(UNITS)}") from None
    if a.exponents != b.exponents:
        raise UnitError(f"cannot convert {src} to {dst}: different dimensions")
    return a.factor / b.factor
