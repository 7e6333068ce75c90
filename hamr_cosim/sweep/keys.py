"""Scenario keys by dotted path (`gains.Kp_swing`, `fmus.mechanics.parameters.mu`,
`connections[2].delay`) and values as TOML literals, for `--set KEY=V1,V2,...`.

A path is the table names from the top of the document, joined by dots; `name[i]` picks element
i (from 0) of an array of tables or values.  Under `fmus.<role>.parameters` and
`fmus.<role>.inputs` the rest of the path is one FMU variable name, dots and all (FMI's
structured names: `fmus.m.parameters.body.mass` sets the variable `body.mass`).
"""

from __future__ import annotations

import copy
import difflib
import re
import tomllib
from typing import Any

from hamr_cosim.scenario.errors import ScenarioError

_SEGMENT = re.compile(r"^([A-Za-z0-9_-]+)((?:\[\d+\])*)$")
_INDEX = re.compile(r"\[(\d+)\]")
VARIABLE_TABLES = ("parameters", "inputs")  # under fmus.<role>: the rest of the path is one variable name

def _outside_quotes(text: str) -> tuple[list[int], bool]:
    """The indices of the characters outside TOML quotes ("..." with its backslash escapes, '...'),
    and whether every quote is closed."""
    outside, quote, i = [], None, 0
    while i < len(text):
        c = text[i]
        if quote:
            if c == "\\" and quote == '"':
                i += 1  # an escaped character, a quote included
            elif c == quote:
                quote = None
        elif c in "\"'":
            quote = c
        else:
            outside.append(i)
        i += 1
    return outside, quote is None


def _cut(text: str, cuts: list[int]) -> list[str]:
    """The pieces of text between the characters at `cuts`."""
    return [text[a + 1:b] for a, b in zip([-1, *cuts], [*cuts, len(text)])]


def _dotted(text: str, where) -> list[str]:
    """The path's segments: split at the dots outside quotes."""
    outside, closed = _outside_quotes(text)
    if not closed:
        raise ScenarioError(where, text, "an unclosed quote in the key.", "close the quote: parameters.\"start_q[1]\".")
    cuts = [i for i in outside if text[i] == "."]
    return _cut(text, cuts)


def _segment(part: str, text: str, where) -> tuple[str, str]:
    """(the key, its index suffix `[i][j]`) of one segment: a bare key, or a TOML quoted key (the
    dotted keys' own quoting: `fmus.mechanics.parameters."start_q[1]"`)."""
    if part[:1] in ("\"", "'"):
        end = part.rfind(part[0])
        try:
            key = tomllib.loads(f"k = {part[:end + 1]}")["k"] if end > 0 else None
        except tomllib.TOMLDecodeError:
            key = None
        suffix = part[end + 1:] if end > 0 else part
        if key is None or not key or re.fullmatch(r"(?:\[\d+\])*", suffix) is None:
            raise ScenarioError(where, text, f"{part} is not a quoted key.",
                                'quote a key as TOML does: "name" or \'name\', then [i] to index it.')
        return key, suffix
    m = _SEGMENT.match(part)
    if not m:
        raise ScenarioError(where, text, f"'{part}' is not a key of a scenario path.",
                            "write the path of tables and keys with dots, e.g. fmus.mechanics.parameters.mu or "
                            "connections[0].delay.")
    return m.group(1), m.group(2)


def parse_key(text: str, where: str = "--set") -> tuple:
    """'gains.Kp_swing' -> ('gains', 'Kp_swing'); 'connections[1].delay' -> ('connections', 1, 'delay');
    a segment may be quoted as in TOML: 'fmus.m.parameters."start_q[1]"' -> (..., 'start_q[1]')."""
    if not isinstance(text, str) or not text.strip():
        raise ScenarioError(where, "(key)", "an empty key.", "name a scenario key by its dotted path, e.g. gains.Kp_swing.")
    text = text.strip()
    parts = _dotted(text, where)
    out: list = []
    for i, part in enumerate(parts):
        if len(out) == 3 and out[0] == "fmus" and out[2] in VARIABLE_TABLES:
            # one FMU variable: a structured name's dots are its own, a quoted part is unquoted
            out.append(".".join(_segment(p, text, where)[0] if p[:1] in ("\"", "'") else p for p in parts[i:]))
            break
        key, suffix = _segment(part, text, where)
        out.append(key)
        out.extend(int(k) for k in _INDEX.findall(suffix))
    if len(out) == 3 and out[0] == "fmus" and out[2] in VARIABLE_TABLES:
        raise ScenarioError(where, text, "the path names the whole table, not one variable.",
                            f"name the variable: {text}.NAME.")
    return tuple(out)


def key_text(path: tuple) -> str:
    text = ""
    for part in path:
        text += f"[{part}]" if isinstance(part, int) else ("." if text else "") + part
    return text


class Missing(KeyError):
    """The document has no value at this path."""


def get_key(doc: dict, path: tuple) -> Any:
    node: Any = doc
    for part in path:
        if isinstance(part, int):
            if not isinstance(node, list) or part >= len(node):
                raise Missing(key_text(path))
        elif not isinstance(node, dict) or part not in node:
            raise Missing(key_text(path))
        node = node[part]
    return node


def set_key(doc: dict, path: tuple, value: Any, file) -> None:
    """Set `path` to `value` in `doc` (in place), making missing tables on the way, except a role
    under [fmus] (a misspelt role would otherwise become an empty FMU)."""
    text = key_text(path)
    node: Any = doc
    for depth, part in enumerate(path):
        last = depth == len(path) - 1
        where = key_text(path[:depth]) or "the document"
        if isinstance(part, int):
            if not isinstance(node, list):
                raise ScenarioError(file, text, f"{where} is not an array, so [{part}] picks nothing.",
                                    f"remove [{part}] or name an array.")
            if part >= len(node):
                raise ScenarioError(file, text, f"{where} has {len(node)} elements: there is no [{part}].",
                                    f"use an index from 0 to {len(node) - 1}.")
        else:
            if not isinstance(node, dict):
                raise ScenarioError(file, text, f"{where} is a {_kind(node)}, not a table, so it has no key '{part}'.",
                                    f"set {where} itself, or correct the path.")
            if depth == 1 and path[0] == "fmus" and part not in node:
                roles = list(node)
                close = difflib.get_close_matches(part, roles, n=1)
                hint = f"did you mean '{close[0]}'? " if close else ""
                raise ScenarioError(file, text, f"role '{part}' is not one of the scenario's FMUs {roles}.",
                                    f"{hint}name an existing role.")
        if last:
            node[part] = copy.deepcopy(value)
            return
        nxt = node[part] if isinstance(part, int) else node.get(part)
        if nxt is None:
            nxt = node[part] = {}
        node = nxt


def _kind(value: Any) -> str:
    return {bool: "boolean", int: "number", float: "number", str: "string", list: "array"}.get(type(value), type(value).__name__)


# -- values --------------------------------------------------------------------------------------

def check_value(value: Any, key: str, where) -> Any:
    """Values are what a scenario holds: booleans, numbers, strings and arrays of them (no dates,
    no inline tables)."""
    if isinstance(value, list):
        for v in value:
            check_value(v, key, where)
        return value
    if isinstance(value, (bool, int, float, str)):
        return value
    raise ScenarioError(where, key, f"the value {value!r} is a {type(value).__name__}; sweeps take booleans, numbers, "
                                    "strings and arrays.", "give a TOML number, string, boolean or array.")


def parse_values(text: str, key: str, where="--set") -> list:
    """'1, 2.5, 3' -> [1, 2.5, 3]; '"a.fmu", "b.fmu"' or a.fmu,b.fmu -> two strings; '[1, 2], [3, 4]' ->
    two arrays.  Each value is a TOML literal; one that is not (a bare word or path) is a string."""
    if not text.strip():
        raise ScenarioError(where, key, "no values after '='.", f"give the values: {key}=1,2,3.")
    try:
        parsed = tomllib.loads(f"v = [{text}]")
        if set(parsed) == {"v"}:
            return [check_value(v, key, where) for v in parsed["v"]]
    except tomllib.TOMLDecodeError:
        pass
    return [_literal(item, key, where) for item in _split(text, key, where)]


def _literal(item: str, key: str, where) -> Any:
    item = item.strip()
    if not item:
        raise ScenarioError(where, key, "an empty value between commas.", "remove the extra comma.")
    try:
        parsed = tomllib.loads(f"v = {item}")
        if set(parsed) == {"v"}:
            return check_value(parsed["v"], key, where)
    except tomllib.TOMLDecodeError:
        pass
    if any(c in item for c in "\"'[]{}\n="):
        raise ScenarioError(where, key, f"{item!r} is not a TOML value.",
                            'quote strings ("text"), write arrays as [1, 2], numbers and true/false as they are.')
    return item  # a bare word: a string (a path, a name)


def _split(text: str, key: str, where) -> list[str]:
    """Split at the commas outside quotes and brackets."""
    outside, closed = _outside_quotes(text)
    cuts, depth = [], 0
    for i in outside:
        c = text[i]
        if c in "[{":
            depth += 1
        elif c in "]}":
            depth -= 1
        elif c == "," and depth == 0:
            cuts.append(i)
    if not closed or depth:
        raise ScenarioError(where, key, f"unbalanced quotes or brackets in {text!r}.", "close every quote and bracket.")
    return _cut(text, cuts)


def _split_assignment(text: str) -> tuple[str, str]:
    """KEY and VALUES of KEY=VALUES, split at the first '=' outside the key's quotes (an unclosed
    quote: at the first '=', and parse_key names the quote)."""
    cut = next((i for i in _outside_quotes(text)[0] if text[i] == "="), text.find("="))
    return text[:cut], text[cut + 1:]


def parse_assignment(text: str, where="--set") -> tuple[str, list]:
    """'KEY=V1,V2' -> ('KEY', [V1, V2]) (the key checked as a path)."""
    if "=" not in text:
        raise ScenarioError(where, text.strip() or "(key)", f"'{text}' is not KEY=VALUES.",
                            "write e.g. --set gains.Kp_swing=0,2.5,5.")
    key, values = _split_assignment(text)
    key = key.strip()
    parse_key(key, where)
    return key, parse_values(values, key, where)
