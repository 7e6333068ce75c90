"""A long generated function cut into parts (planner/csplit.py): the same values to the bit as the
whole function, compiled; and files it cannot cut are left whole."""

import casadi as ca
import numpy as np
import pytest

from hamr_cosim.planner import csplit
from hamr_cosim.planner.assembly import compiled_elements


def _chain_element():
    """An element whose derivatives are long straight-line code with values reused far apart: a
    recurrence that mixes every input into every step, so early values are read late."""
    z = ca.SX.sym("z", 8)
    state = [z[i] for i in range(8)]
    out = []
    for k in range(12):
        a = ca.sin(state[k % 8] * state[(k + 3) % 8]) + state[(k + 5) % 8] ** 2
        state[k % 8] = a / (1 + state[(k + 1) % 8] ** 2) + ca.cos(state[(k + 2) % 8])
        out.append(state[k % 8] * z[k % 8])
    return {"chain": ca.Function("chain", [z], [ca.vertcat(*out)])}


def _values(elements, points):
    e = elements["chain"]
    w = np.linspace(-1, 1, e.n_y)
    return [np.concatenate([np.asarray(f(*args).nonzeros()) for f, args in
                            ((e.y, (z, [])), (e.jac, (z, [])), (e.hess, (z, [], w)))]) for z in points]


def test_parts_compute_the_whole_functions_values_to_the_bit(tmp_path, monkeypatch):
    points = np.random.default_rng(5).normal(size=(20, 8))
    whole = _values(compiled_elements(_chain_element(), directory=tmp_path / "whole"), points)
    cut = []
    real = csplit.split_generated

    def spy(text, prefix, statements_per_part):
        result = real(text, prefix, statements_per_part)
        cut.append((prefix, 0 if result is None else len(result[1])))
        return result

    monkeypatch.setattr(csplit, "PART_STATEMENTS", 40)
    monkeypatch.setattr(csplit, "split_generated", spy)
    parts = _values(compiled_elements(_chain_element(), directory=tmp_path / "parts"), points)
    assert dict(cut)["chain_hess"] >= 5 and dict(cut)["chain_jac"] >= 3, cut
    for a, b in zip(whole, parts):
        assert np.isfinite(a).all() and np.array_equal(a.view(np.uint64), b.view(np.uint64))
    # and they are the element's own derivatives (CasADi's AD of the symbolic element)
    z = ca.SX.sym("z", 8)
    y = _chain_element()["chain"](z)
    reference = ca.Function("ref", [z], [ca.jacobian(y, z)])
    np.testing.assert_allclose(parts[0][12:12 + reference.sparsity_out(0).nnz()],
                               np.asarray(reference(points[0]).nonzeros()), rtol=1e-12)


def _generated(tmp_path) -> str:
    f = _chain_element()["chain"]
    g = ca.CodeGenerator("chain.c", {"with_header": False})
    g.add(f)
    g.generate(str(tmp_path) + "/")
    return (tmp_path / "chain.c").read_text()


def test_a_value_crossing_parts_is_stored_after_its_last_assignment_and_loaded_before_its_first_read(tmp_path):
    main, parts = csplit.split_generated(_generated(tmp_path), "chain", 10)
    assert len(parts) >= 3 and "chain_part0(arg, res, s);" in main and "casadi_real s[" in main
    stored = {ln.split("=")[0].strip() for p in parts for ln in p.splitlines() if ln.startswith("  s[")}
    loaded = {ln.split("=")[1].strip(" ;") for p in parts for ln in p.splitlines() if "=s[" in ln}
    assert loaded and loaded <= stored  # every value read from the array was put there
    assert "s[" not in parts[0].split("{", 1)[1].replace("  s[", "")  # the first part only stores


@pytest.mark.parametrize("edit, why", [
    (lambda t: t.replace("  return 0;\n}\n", "  foo();\n  return 0;\n}\n", 1), "a line of another form"),
    (lambda t: t.replace("static int casadi_f0(", "static int casadi_f0(", 1) + t[t.index("static int casadi_f0("):],
     "two functions"),
])
def test_a_file_not_in_casadi_s_form_is_left_whole(tmp_path, edit, why):
    assert csplit.split_generated(edit(_generated(tmp_path)), "chain", 10) is None, why


def test_a_short_function_is_left_whole(tmp_path):
    assert csplit.split_generated(_generated(tmp_path), "chain", 10_000) is None
