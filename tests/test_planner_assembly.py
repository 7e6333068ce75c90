"""The element-wise derivative assembly (planner/assembly.py) against CasADi's own AD of the same
NLP written out whole: a toy problem with overlapping instances, an affine (shifted) input map,
dropped rows and a parameter, uncompiled and compiled; and the compiled-library cache."""

import casadi as ca
import numpy as np
import pytest

from hamr_cosim.planner.assembly import (AssemblyError, ElementGroup, SeparableNLP, compiled_elements,
                                         element_functions)


def _toy_elements():
    z, p = ca.SX.sym("z", 3), ca.SX.sym("p")
    pair = ca.Function("pair", [z, p], [ca.vertcat(ca.sin(z[0]) * z[1] + p * z[2] ** 3, z[0] * z[2] ** 2, ca.exp(z[1] - z[2]))])
    u = ca.SX.sym("u", 2)
    single = ca.Function("single", [u], [ca.vertcat(u[0] ** 2 * u[1], ca.cos(u[1]))])
    return {"pair": pair, "single": single}


def _toy_problem(elements):
    x, p = ca.SX.sym("x", 6), ca.SX.sym("p", 2)
    shift = x[5]
    # instance k of "pair" sees (x_k, x_k+1, x_k+2 + shift), the last one wraps around with the shift
    z_pair = ca.horzcat(*[ca.vertcat(x[k], x[k + 1], x[(k + 2) % 5] + (shift if k + 2 >= 5 else 0)) for k in range(4)])
    p_pair = ca.repmat(2 * p[1], 1, 4)
    rows_pair = np.array([[0, 1, 2, 3], [4, 4, 5, -1], [6, 7, 8, 9]])  # instances 0, 1 share row 4; one row dropped
    z_single = ca.horzcat(ca.vertcat(x[0], x[4]), ca.vertcat(x[2], 3 * x[3] - 1))
    rows_single = np.array([[0, 10], [11, 11]])
    groups = [ElementGroup(elements["pair"], z_pair, rows_pair, p_pair), ElementGroup(elements["single"], z_single, rows_single)]
    # the same g written out whole, from the elements' own equations
    raw = _toy_elements()
    g = [ca.SX(0)] * 12
    for k in range(4):
        y = raw["pair"](z_pair[:, k], p_pair[:, k])
        for r in range(3):
            if rows_pair[r, k] >= 0:
                g[rows_pair[r, k]] += y[r]
    for k in range(2):
        y = raw["single"](z_single[:, k])
        for r in range(2):
            g[rows_single[r, k]] += y[r]
    f = ca.sumsqr(x - p[0]) + x[0] * x[5] ** 3
    return x, p, f, groups, ca.vertcat(*g)


def _check_against_casadi(elements):
    x, p, f, groups, g_whole = _toy_problem(elements)
    nlp = SeparableNLP(x, p, f, groups, n_g=12)
    rng = np.random.default_rng(3)
    xv, pv, lf, lg = rng.normal(size=6), rng.normal(size=2), 0.7, rng.normal(size=12)
    lam_g = ca.SX.sym("lg", 12)
    ref_g = ca.Function("g", [x, p], [g_whole])(xv, pv)
    ref_J = ca.Function("J", [x, p], [ca.jacobian(g_whole, x)])(xv, pv)
    ref_H = ca.Function("H", [x, p, lam_g], [ca.hessian(lf * f + ca.dot(lam_g, g_whole), x)[0]])(xv, pv, lg)
    g, J = nlp.jac_g(xv, pv)
    H = np.asarray(ca.densify(nlp.hess_lag(xv, pv, lf, lg)))
    np.testing.assert_allclose(np.asarray(g).ravel(), np.asarray(ref_g).ravel(), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(np.asarray(ca.densify(J)), np.asarray(ca.densify(ref_J)), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(H, np.triu(np.asarray(ca.densify(ref_H))), rtol=1e-12, atol=1e-12)
    assert np.count_nonzero(np.tril(H, -1)) == 0  # IPOPT's upper triangle
    fv, grad = nlp.grad_f(xv, pv)
    np.testing.assert_allclose(np.asarray(grad).ravel(), np.asarray(ca.Function("gf", [x, p], [ca.gradient(f, x)])(xv, pv)).ravel())


def test_assembled_derivatives_equal_casadi_ad():
    elements = {name: element_functions(name, f) for name, f in _toy_elements().items()}
    _check_against_casadi(elements)


def test_compiled_elements_equal_casadi_ad_and_are_cached(tmp_path, monkeypatch):
    elements = compiled_elements(_toy_elements(), directory=tmp_path)
    assert all(e.compiled for e in elements.values())
    _check_against_casadi(elements)
    libraries = sorted(tmp_path.glob("*.so"))
    assert len(libraries) == 2 and not list(tmp_path.glob("*.c")) and not list(tmp_path.glob("*.part"))
    stamps = [lib.stat().st_mtime_ns for lib in libraries]
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))  # a cache hit needs no compiler
    compiled_elements(_toy_elements(), directory=tmp_path)
    assert [lib.stat().st_mtime_ns for lib in libraries] == stamps
    # a changed element (other equations or numbers) is a different library
    changed = dict(_toy_elements())
    u = ca.SX.sym("u", 2)
    changed["single"] = ca.Function("single", [u], [ca.vertcat(u[0] ** 2 * u[1], ca.cos(2 * u[1]))])
    with pytest.raises(AssemblyError, match="could not start the C compiler.*set CC"):
        compiled_elements(changed, directory=tmp_path)
    monkeypatch.delenv("CC")
    compiled_elements(changed, directory=tmp_path)
    assert len(list(tmp_path.glob("*.so"))) == 3 and not list(tmp_path.glob("*.c"))


def test_a_broken_cached_library_is_rebuilt(tmp_path):
    compiled_elements(_toy_elements(), directory=tmp_path)
    broken = sorted(tmp_path.glob("pair_*.so"))[0]
    broken.write_bytes(b"")  # what a crash between writing and renaming could leave
    elements = compiled_elements(_toy_elements(), directory=tmp_path)
    assert broken.stat().st_size > 0
    _check_against_casadi(elements)


def test_a_failing_compile_names_the_file_and_leaves_nothing_behind(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "false")  # a "compiler" that always fails
    with pytest.raises(AssemblyError, match=r"pair_.*\.c: compiling the planner's pair derivatives failed"):
        compiled_elements(_toy_elements(), directory=tmp_path)
    assert not list(tmp_path.iterdir())


def test_solving_through_the_assembled_derivatives(tmp_path):
    """A small NLP solved by IPOPT with only the assembled derivatives: the compiled elements
    cannot be differentiated by CasADi, so any derivative it generated itself would fail."""
    elements = compiled_elements(_toy_elements(), directory=tmp_path)
    x, p, f, groups, g_whole = _toy_problem(elements)
    nlp = SeparableNLP(x, p, f, groups, n_g=12)
    options = {**nlp.solver_options(), "ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-10}
    solver = ca.nlpsol("toy", "ipopt", nlp.nlp(), options)
    reference = ca.nlpsol("toy_ref", "ipopt", {"x": x, "p": p, "f": f, "g": g_whole},
                          {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-10})
    bounds = dict(x0=np.full(6, 0.3), p=[0.5, 0.2], lbg=-2.0, ubg=2.0)
    a, b = solver(**bounds), reference(**bounds)
    assert solver.stats()["success"]
    np.testing.assert_allclose(np.asarray(a["x"]), np.asarray(b["x"]), atol=1e-7)


def test_non_affine_input_map_is_refused():
    elements = {name: element_functions(name, f) for name, f in _toy_elements().items()}
    x = ca.SX.sym("x", 2)
    group = ElementGroup(elements["single"], ca.vertcat(x[0] ** 2, x[1]), np.array([[0], [1]]))
    with pytest.raises(AssemblyError, match="affine"):
        SeparableNLP(x, ca.SX.sym("p", 0), ca.sumsqr(x), [group], n_g=2)


@pytest.mark.parametrize("layout", ["periodic", "trot", "aperiodic"])
def test_planner_derivatives_equal_casadi_ad_of_the_knot_equations(model, layout):
    """The planner's compiled, assembled g, Jacobian and Lagrangian Hessian against CasADi's AD of
    the knot function (the per-knot equations written out whole, as the contact stepper uses
    them) plus the swing clearance rows, on a 4-interval gait (periodic wrap, the whole cycle and
    the trot's half cycle with its mirrored wrap) and a 4-interval jump (rest start)."""
    from hamr_cosim.planner.assembly import SeparableNLP
    from hamr_cosim.planner.contact import knot_function
    from hamr_cosim.planner.jump import jump_setup
    from hamr_cosim.planner.nlp import clearance_parameters, transcribe
    from hamr_cosim.planner.periodic import gait_setup

    if layout == "aperiodic":
        setup = jump_setup(model, 0.51, n_intervals=4)
    else:
        setup = gait_setup(model, 10, 0.51, n_intervals=4, symmetry="trot" if layout == "trot" else "none")
        setup.clearance_mm, setup.clearance_load_mN, setup.lift_mm = 0.5, 1.0, 0.2
    nlp = transcribe(model, setup)
    m, Q = nlp.blocks.matrices, nlp.Q
    d, slope = clearance_parameters(setup)
    knot = knot_function(model)
    rows = [[], [], []]
    for i, k in enumerate(nlp.knots):
        eq, ineq, comp = knot(Q[:, k - 1], Q[:, k], Q[:, k + 1], nlp.u_intervals[k - 1], nlp.u_intervals[k],
                              m["lam"][:, i], m["gamma"][:, i], m["beta"][:, i], m["psi"][:, i], m["eta"][:, i],
                              m["s"][:, i], m["h"], nlp.p[0])
        clearance = model.kinematics.functions["phi"](Q[:, k + 1]) + nlp.p[3] * m["gamma"][:, i] - nlp.p[2]
        for part, value in zip(rows, (eq, ca.vertcat(ineq, clearance), comp)):
            part.append(value)
    g_ref = ca.vertcat(*[ca.vertcat(*part) for part in rows])
    if layout != "aperiodic":  # the lift rows: each foot's heights over one cycle (a pair's with the symmetry)
        phi = [model.kinematics.functions["phi"](Q[:, k + 1]) for k in nlp.knots]
        total = sum(phi[1:], phi[0])
        g_ref = ca.vertcat(g_ref, ca.vertcat(total[0] + total[2], total[1] + total[3]) if layout == "trot" else total)
        assert np.all(nlp.lbg[-(2 if layout == "trot" else 4):] == pytest.approx(4 * 0.2))
    assert g_ref.numel() == nlp.n_g
    assert list(nlp.p_value[2:4]) == [d, slope]

    rng = np.random.default_rng(5)
    x0 = np.clip(np.concatenate(nlp.blocks.x0), np.concatenate(nlp.blocks.lb), np.concatenate(nlp.blocks.ub))
    xv = x0 + 1e-3 * rng.normal(size=x0.size)
    lf, lg = 0.3, rng.normal(size=nlp.n_g)
    lam_g = ca.SX.sym("lam_g", nlp.n_g)
    assembled = SeparableNLP(nlp.x, nlp.p, nlp.objective, nlp.groups, nlp.n_g)
    g, J = assembled.jac_g(xv, nlp.p_value)
    H = np.asarray(ca.densify(assembled.hess_lag(xv, nlp.p_value, lf, lg)))
    reference = ca.Function("ref", [nlp.x, nlp.p, lam_g], [g_ref, ca.jacobian(g_ref, nlp.x),
                                                           ca.hessian(lf * nlp.objective + ca.dot(lam_g, g_ref), nlp.x)[0]])
    g_r, J_r, H_r = reference(xv, nlp.p_value, lg)
    scale = lambda a: max(1.0, np.abs(a).max())  # noqa: E731
    g_r, J_r, H_r = np.asarray(g_r).ravel(), np.asarray(ca.densify(J_r)), np.triu(np.asarray(ca.densify(H_r)))
    assert np.abs(np.asarray(g).ravel() - g_r).max() < 1e-11 * scale(g_r)
    assert np.abs(np.asarray(ca.densify(J)) - J_r).max() < 1e-11 * scale(J_r)
    assert np.abs(H - H_r).max() < 1e-10 * scale(H_r)
    assert np.count_nonzero(J_r) > 0.9 * assembled.jacobian_nonzeros  # no spurious structure
