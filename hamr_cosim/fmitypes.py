"""The FMI variable types the master hosts, FMI 2.0 and 3.0: what C type carries each, which
fmi2Get/Set* or fmi3Get/Set* call moves it, its range, and which connections between types are
allowed (one table, read by the checks in `system` and by the adapters in `fmu`).

The master's exchange vector is float64, so a value travels exactly when its type fits in a
double: every type of 32 bits or less; 64-bit integers up to 2**53 (beyond that a run fails
rather than round, see `fmu`).
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

FLOAT, INTEGER, BOOLEAN, STRING, ENUMERATION = "float", "integer", "boolean", "string", "enumeration"
EXACT_IN_DOUBLE = 2**53  # the largest magnitude below which every integer is a double


@dataclass(frozen=True)
class FmiType:
    name: str  # as the model description spells it (fmpy's ModelVariable.type)
    kind: str
    ctype: type  # the C type of one value in the FMI call
    call: str  # the suffix of the FMI call: fmi2SetInteger, fmi3SetInt8, ...
    lo: float = 0.0  # range of the values (integers: the C type's; floats: -max ... max)
    hi: float = 0.0
    mantissa_bits: int = 0  # floats: integers up to 2**mantissa_bits are exact

    def holds_every_value_of(self, src: "FmiType") -> bool:
        """Every value of `src` is exactly a value of this type (a widening conversion)."""
        if src.name == self.name:
            return True
        if src.kind == INTEGER and self.kind == INTEGER:
            return self.lo <= src.lo and src.hi <= self.hi
        if src.kind == INTEGER and self.kind == FLOAT:
            return max(-src.lo, src.hi) <= 2**self.mantissa_bits
        if src.kind == FLOAT and self.kind == FLOAT:
            return src.mantissa_bits <= self.mantissa_bits and src.hi <= self.hi
        return False


def _int(name: str, ctype, bits: int, signed: bool, call: str | None = None) -> FmiType:
    lo, hi = (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if signed else (0, 2**bits - 1)
    return FmiType(name, INTEGER, ctype, call or name, lo, hi)


_FLOAT32_MAX = float.fromhex("0x1.fffffep+127")
_FLOAT64_MAX = float.fromhex("0x1.fffffffffffffp+1023")

FMI2_TYPES = {t.name: t for t in (
    FmiType("Real", FLOAT, ctypes.c_double, "Real", -_FLOAT64_MAX, _FLOAT64_MAX, 53),
    _int("Integer", ctypes.c_int32, 32, True),
    FmiType("Boolean", BOOLEAN, ctypes.c_int32, "Boolean", 0, 1),  # fmi2Boolean is an int
    FmiType("String", STRING, ctypes.c_char_p, "String"),
    FmiType("Enumeration", ENUMERATION, ctypes.c_int32, "Integer", -(2**31), 2**31 - 1),  # set as Integer
)}
FMI3_TYPES = {t.name: t for t in (
    FmiType("Float64", FLOAT, ctypes.c_double, "Float64", -_FLOAT64_MAX, _FLOAT64_MAX, 53),
    FmiType("Float32", FLOAT, ctypes.c_float, "Float32", -_FLOAT32_MAX, _FLOAT32_MAX, 24),
    _int("Int8", ctypes.c_int8, 8, True), _int("UInt8", ctypes.c_uint8, 8, False),
    _int("Int16", ctypes.c_int16, 16, True), _int("UInt16", ctypes.c_uint16, 16, False),
    _int("Int32", ctypes.c_int32, 32, True), _int("UInt32", ctypes.c_uint32, 32, False),
    _int("Int64", ctypes.c_int64, 64, True), _int("UInt64", ctypes.c_uint64, 64, False),
    FmiType("Boolean", BOOLEAN, ctypes.c_bool, "Boolean", 0, 1),
    FmiType("String", STRING, ctypes.c_char_p, "String"),
    FmiType("Enumeration", ENUMERATION, ctypes.c_int64, "Int64", -(2**63), 2**63 - 1),  # set as Int64
)}


def fmi_major(model_description) -> int:
    """2 or 3: the major FMI version of an fmpy model description."""
    return int(str(model_description.fmiVersion).split(".")[0])


def fmi_type(fmi_major: int, name: str) -> FmiType | None:
    """The type of a variable of an FMI 2 or 3 model description; None for what the master does
    not host (FMI 3 Binary and Clock)."""
    return (FMI2_TYPES if fmi_major == 2 else FMI3_TYPES).get(name)


def is_float(fmi_major: int, name: str) -> bool:
    t = fmi_type(fmi_major, name)
    return t is not None and t.kind == FLOAT
