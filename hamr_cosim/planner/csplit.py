"""CasADi's generated C of one large SX function, cut into parts that gcc compiles faster.

An element's Lagrangian Hessian is one straight-line C function of 424 k statements (9.9 MB).
gcc's register allocation grows faster than a function's length: the whole function takes 43 s of
-Og, the build's critical path.  Cut into consecutive runs of statements, each its own function
in its own file, the same statements compile in parallel and in less CPU time overall: 4 parts of
106 k statements took 5-7 s each (23 s of CPU, 9 % more time per evaluation: the values that
cross a part go through memory).  Smaller parts are not cheaper: parts of 53 k statements took
10-27 s each (gcc's register allocator then builds its full conflict table; the whole function
and the 106 k parts get the simpler allocation), and where a cut falls matters (a part of 96 k
statements cut at the fewest live values took 32 s).  Hence equal parts of about PART_STATEMENTS,
measured with gcc 12 on this robot's elements.

The parts run the function's statements in their order, so the values are the same to the bit (no
operation is added, reordered or merged: gcc keeps IEEE semantics without -ffast-math).  A value
computed in one part and read in a later one goes through a work array on the caller's stack:
stored right after its last assignment in its part, loaded right before its first read in each
later part that reads it, so no value is held across a part longer than the original function held it.

CasADi (3.8) writes each statement of an SX function as `  aN=expression;` or
`  if (res[i]!=0) res[i][j]=aN;`; a file with any other line in the function, or a helper it
cannot copy, is left whole (`split_generated` returns None).
"""

from __future__ import annotations

import re

PART_STATEMENTS = 100_000

_HEAD = re.compile(r"^static int (casadi_f\d+)\(const casadi_real\*\* arg, casadi_real\*\* res, casadi_int\* iw, "
                   r"casadi_real\* w, int mem\) \{\n", re.M)
_END = "\n  return 0;\n}\n"
_ASSIGN = re.compile(r"  (a\d+)=(.*);")
_OUTPUT = re.compile(r"  if \(res\[\d+\]!=0\) res\[\d+\]\[\d+\]=(a\d+);")
_VARIABLE = re.compile(r"\ba\d+\b")
_HELPER_CALL = re.compile(r"\b(casadi_\w+)\(")
_HELPER_DEFINITION = re.compile(r"^casadi_real (casadi_\w+)\(casadi_real x\) \{.*\}$", re.M)  # one line


def split_generated(text: str, prefix: str, statements_per_part: int = PART_STATEMENTS) -> tuple[str, list[str]] | None:
    """(the file with its function's body replaced by calls of the parts, [each part's file]), the
    parts' functions named `{prefix}_part{k}`; None when the function is too short to split or
    the file is not in the form above."""
    heads = list(_HEAD.finditer(text))
    if len(heads) != 1:
        return None
    head = heads[0]
    end = text.find(_END, head.end())
    if end < 0:
        return None
    lines = text[head.end():end].split("\n")
    statements = [ln for ln in lines if not ln.startswith("  casadi_real ")]
    n_parts = round(len(statements) / statements_per_part)
    if n_parts < 2:
        return None
    reads, writes = [], []  # per statement: the variables it reads, the one it assigns (or None)
    for line in statements:
        assign = _ASSIGN.fullmatch(line)
        if assign:
            reads.append(_VARIABLE.findall(assign.group(2)))
            writes.append(assign.group(1))
        elif _OUTPUT.fullmatch(line):
            reads.append(_VARIABLE.findall(line))
            writes.append(None)
        else:
            return None
    helpers = {m.group(1): m.group(0) for m in _HELPER_DEFINITION.finditer(text[:head.start()])}
    used = set(_HELPER_CALL.findall("\n".join(statements)))
    if not used <= set(helpers):
        return None

    size = -(-len(statements) // n_parts)
    bounds = [(k, min(k + size, len(statements))) for k in range(0, len(statements), size)]
    first_read: list[dict[str, int]] = []  # per part: variable -> its first statement reading a value from before the part
    last_write: list[dict[str, int]] = []
    for lo, hi in bounds:
        fr, lw = {}, {}
        for n in range(lo, hi):
            for v in reads[n]:
                if v not in lw and v not in fr:
                    fr[v] = n
            if writes[n] is not None:
                lw[writes[n]] = n
        first_read.append(fr)
        last_write.append(lw)
    live_out: list[set[str]] = [set() for _ in bounds]
    writer: dict[str, int] = {}  # variable -> the last part that assigned it
    for k in range(len(bounds)):
        for v in first_read[k]:
            if v not in writer:
                return None  # read before any assignment: not CasADi's form
            live_out[writer[v]].add(v)
        for v in last_write[k]:
            writer[v] = k

    index = lambda v: int(v[1:])  # noqa: E731 - the work array's slot of variable aN
    n_slots = 1 + max((index(v) for ln in lines if ln.startswith("  casadi_real ") for v in _VARIABLE.findall(ln)), default=0)
    signature = f"void {{name}}(const casadi_real** arg, casadi_real** res, casadi_real* restrict s)"
    prelude = ["#include <math.h>", "", "#ifndef casadi_real", "#define casadi_real double", "#endif", ""]
    prelude += [f"static {helpers[h]}" for h in sorted(used)]
    parts = []
    for k, (lo, hi) in enumerate(bounds):
        names = sorted({v for n in range(lo, hi) for v in reads[n]} | {w for w in writes[lo:hi] if w}, key=index)
        loads: dict[int, list[str]] = {}
        for v, n in first_read[k].items():
            loads.setdefault(n, []).append(v)
        stores: dict[int, list[str]] = {}
        for v in live_out[k]:
            stores.setdefault(last_write[k][v], []).append(v)
        body = [f"  casadi_real {', '.join(names[j:j + 12])};" for j in range(0, len(names), 12)]
        for n in range(lo, hi):
            if n in loads:
                body += [f"  {v}=s[{index(v)}];" for v in loads[n]]
            body.append(statements[n])
            if n in stores:
                body += [f"  s[{index(v)}]={v};" for v in stores[n]]
        parts.append("\n".join([*prelude, "", signature.format(name=f"{prefix}_part{k}") + " {", *body, "}", ""]))
    declarations = [signature.format(name=f"{prefix}_part{k}") + ";" for k in range(len(bounds))]
    calls = [f"  casadi_real s[{n_slots}];", *(f"  {prefix}_part{k}(arg, res, s);" for k in range(len(bounds)))]
    main = (text[:head.start()] + "\n".join(declarations) + "\n\n" + text[head.start():head.end()]
            + "\n".join(calls) + text[end:])
    return main, parts
