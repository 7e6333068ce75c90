"""Units, in one place: what a unit name means (pint's definitions) and how values convert.

Three users, one meaning:

- the robot description (`hamr_cosim.model.description`) parses each sidecar unit, checks its
  dimension against the unit the model works in and converts the value to it;
- the FMU export (`hamr_cosim.fmu.build`) writes each declared unit's <UnitDefinitions> entry
  (SI base-unit exponents and factor) from `parse`;
- the master (`hamr_cosim.cosim.system`) reads those entries back from any FMU's model
  description (`unit_table`) and converts connected signals that differ by scale only
  (`conversion`); it needs no pint, as an FMU's own definitions are authoritative.

Angles are a base unit, as in FMI (rad = 1 is pint's convention, not ours): a torque (N.mm) and a
torsional stiffness (N.mm/rad) do not convert into each other. The names are pint's, plus "Ohm"
(FMI's spelling of the ohm, so "MOhm" is a megaohm); "N.mm" and "N*mm" are the same unit.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
# pint's root units -> FMI base units
_PINT_BASE = {"kilogram": "kg", "meter": "m", "second": "s", "ampere": "A", "kelvin": "K", "mole": "mol",
              "candela": "cd", "radian": "rad"}


class UnitError(ValueError):
    """A unit name that means nothing, or two units that do not convert."""


@dataclass(frozen=True)
class Unit:
    name: str | None  # None: the variable declares no unit
    exponents: tuple[int, ...] | None  # SI base-unit exponents in BASE order; None: no definition
    factor: float = 1.0  # a value v in this unit is factor * v in the SI unit of these exponents
    offset: float = 0.0

    def describe(self) -> str:
        if self.name is None:
            return "no unit"
        if self.exponents is None:
            return f"'{self.name}' (no definition)"
        return f"'{self.name}' (= {self.factor:g} {self.dimension()})"

    def dimension(self) -> str:
        """The SI base units, e.g. kg·m^2·s^-2·rad^-1 ('1' for a pure number)."""
        return "·".join(f"{b}^{e}" if e != 1 else b for b, e in zip(BASE, self.exponents or ()) if e) or "1"


@cache
def registry():
    """pint's unit registry (built once: importing pint and reading its definitions takes ~0.3 s,
    so only the modules that parse unit names pay for it)."""
    import pint

    ureg = pint.UnitRegistry()
    ureg.define("Ohm = ohm")
    return ureg


@cache
def parse(name: str) -> Unit:
    """The unit `name` as SI base-unit exponents and a factor; UnitError if pint does not know it
    or it has an offset (degC: values would not scale)."""
    import pint

    if not name.strip():
        raise UnitError("the unit is empty; write '1' for a pure number")
    ureg = registry()
    try:
        quantity = ureg.Quantity(1.0, name)
        base = quantity.to_base_units()
    except (pint.errors.PintError, AttributeError, TypeError, ValueError, SyntaxError) as err:
        raise UnitError(f"unit '{name}' is not a unit pint can read ({err})") from None
    if not quantity._is_multiplicative:
        raise UnitError(f"unit '{name}' has an offset; give the value in a unit that only scales (K, not degC)")
    exponents = dict.fromkeys(BASE, 0)
    for root, power in base.unit_items():
        if root not in _PINT_BASE or power != int(power):
            raise UnitError(f"unit '{name}' is not a product of integer powers of SI base units")
        exponents[_PINT_BASE[root]] += int(power)
    return Unit(name, tuple(exponents[b] for b in BASE), float(base.magnitude))


def factor(src: str, dst: str) -> float:
    """k with v_dst = k v_src; UnitError naming both units when their dimensions differ."""
    if src == dst:
        return 1.0
    a, b = parse(src), parse(dst)
    if a.exponents != b.exponents:
        raise UnitError(f"unit '{src}' ({a.dimension()}) does not convert to '{dst}' ({b.dimension()})")
    return a.factor / b.factor


# ----- the master's side: units as an FMU declares them -----

def unit_table(model_description) -> dict[str, Unit]:
    """name -> Unit from a model description's <UnitDefinitions> (an fmpy ModelDescription)."""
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
