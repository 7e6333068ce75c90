"""Units from FMI unit definitions: SI base-unit exponents plus a factor (and an offset).

Two units are compatible when their base-unit exponents agree and their offsets are equal; a value
then converts by the ratio of the factors (v_si = factor * v). Nothing else converts: incompatible
units refuse the connection rather than pass numbers through silently.
"""

from __future__ import annotations

from dataclasses import dataclass

BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


@dataclass(frozen=True)
class Unit:
    name: str | None  # None: the variable declares no unit
    exponents: tuple[int, ...] | None  # None: the name has no <Unit> definition
    factor: float = 1.0
    offset: float = 0.0

    def describe(self) -> str:
        if self.name is None:
            return "no unit"
        if self.exponents is None:
            return f"'{self.name}' (no definition)"
        base = "·".join(f"{b}^{e}" if e != 1 else b for b, e in zip(BASE, self.exponents) if e) or "1"
        return f"'{self.name}' (= {self.factor:g} {base})"


def unit_table(model_description) -> dict[str, Unit]:
    """name -> Unit from the model description's <UnitDefinitions>."""
    table = {}
    for u in model_description.unitDefinitions or []:
        b = u.baseUnit
        if b is None:
            table[u.name] = Unit(u.name, tuple(0 for _ in BASE))
        else:
            table[u.name] = Unit(u.name, tuple(int(getattr(b, k)) for k in BASE), float(b.factor), float(b.offset))
    return table


def variable_unit(variable, table: dict[str, Unit]) -> Unit:
    name = variable.unit
    if name is None and variable.declaredType is not None:
        name = getattr(variable.declaredType, "unit", None)
    if name is None:
        return Unit(None, None)
    return table.get(name, Unit(name, None))


def conversion(src: Unit, dst: Unit) -> float | None:
    """Factor k with v_dst = k v_src, or None when the units are incompatible."""
    if src.name == dst.name and src.exponents == dst.exponents and src.factor == dst.factor:
        return 1.0  # same unit (also: both undeclared, or the same undefined name)
    if src.exponents is None or dst.exponents is None:
        return None
    if src.exponents != dst.exponents or src.offset != dst.offset:
        return None
    return src.factor / dst.factor
