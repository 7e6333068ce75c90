"""Model Exchange FMUs hosted as FMI 2.0 and 3.0 say: CVODE keeps its history across communication
points where nothing jumps (accuracy), time events from the discrete-state update and state events
from the event indicators are taken. The FMUs are hand-written C (tests/cosim_testfmus.py), the
reference solutions independent of the master: scipy's DOP853 at 1e-12, closed forms and fmpy's own
simulate_fmu."""

import numpy as np
import pytest
from cosim_testfmus import Var, build_test_fmu, test_fmus, write  # noqa: F401 - fixture
from scipy.integrate import solve_ivp

from hamr_cosim.cosim import read_results
from hamr_cosim.trial import run_scenario

MU, X0, T_END = 1.0, (2.0, 0.0), 10.0


@pytest.fixture(scope="module", params=[2, 3], ids=["fmi2", "fmi3"])
def vdp_fmu(tmp_path_factory, request):
    d = tmp_path_factory.mktemp("me")
    return build_test_fmu(
        d, f"vdp{request.param}", fmi=request.param, variables=[Var("x1", "output", "1", deps=[]), Var("x2", "output", "1", deps=[]), Var("mu", "parameter", "1", MU)],
        n_states=2, interfaces=("me",), init=f"X[0] = {X0[0]}; X[1] = {X0[1]};",
        derivatives="DX[0] = X[1]; DX[1] = V(mu) * (1 - X[0] * X[0]) * X[1] - X[0];",
        outputs="V(x1) = X[0]; V(x2) = X[1];")


def _reference(t):
    sol = solve_ivp(lambda _, x: [x[1], MU * (1 - x[0] ** 2) * x[1] - x[0]], (0, T_END), X0, method="DOP853",
                    rtol=1e-12, atol=1e-12, t_eval=t, dense_output=False)
    return sol.y.T


def test_van_der_pol_is_as_accurate_as_fmpys_own_integration(vdp_fmu, tmp_path):
    """1000 communication points of 10 ms, rtol 1e-6: re-initialising CVODE at each of them (as
    the master did) cost 1e-3 at the end; kept across them, the error is fmpy's own."""
    from fmpy import simulate_fmu

    sc = write(tmp_path / "vdp.toml", f'''
name = "vdp"
duration_s = {T_END}
[master]
step = 0.01
[fmus.vdp]
fmu = "{vdp_fmu}"
interface = "me"
tolerance = 1e-6
[output]
record = ["vdp.x1", "vdp.x2"]
''')
    r = run_scenario(sc, tmp_path / "o")
    assert r.status == "ok", r.failure
    res = read_results(tmp_path / "o" / "results.parquet")
    ours = np.column_stack([res["vdp.x1"], res["vdp.x2"]])
    exact = _reference(res.time)
    fmpy_result = simulate_fmu(str(vdp_fmu), fmi_type="ModelExchange", relative_tolerance=1e-6, output_interval=0.01,
                               stop_time=T_END, output=["x1", "x2"])
    theirs = np.column_stack([fmpy_result["x1"], fmpy_result["x2"]])
    their_error = np.abs(theirs[-1] - _reference(np.array([fmpy_result["time"][-1]]))[0]).max()
    our_error = np.abs(ours[-1] - exact[-1]).max()
    print(f"end-point error: ours {our_error:.2e}, fmpy's {their_error:.2e}")
    assert our_error < 3 * their_error + 1e-6
    assert our_error < 1e-4  # re-initialised at every point it was 1e-3
    assert np.abs(ours - exact).max() < 1e-3


@pytest.mark.parametrize("fmi", [2, 3])
def test_time_events_of_a_staircase_are_taken(tmp_path, fmi):
    """A counter that a time event raises every 0.1 s (its next event time from newDiscreteStates),
    hosted with a 30 ms communication step that does not divide 0.1: at each recorded t the count
    is floor(t / 0.1), the events at the communication points included."""
    fmu = build_test_fmu(
        tmp_path, "stairs", [Var("count", "output", "1", 0.0, deps=[]), Var("next", "local", "s", 0.1),
                             Var("period", "parameter", "s", 0.1)],
        n_states=0, interfaces=("me",), fmi=fmi,
        event="if (TIME >= V(next) - 1e-9) { V(count) += 1; V(next) += V(period); }"
              " e->nextEventTimeDefined = 1; e->nextEventTime = V(next);")
    sc = write(tmp_path / "stairs.toml", f'''
name = "stairs"
duration_s = 1.2
[master]
step = 0.03
[fmus.stairs]
fmu = "{fmu}"
interface = "me"
[output]
record = ["stairs.count"]
''')
    r = run_scenario(sc, tmp_path / "o")
    assert r.status == "ok", r.failure
    res = read_results(tmp_path / "o" / "results.parquet")
    assert res["stairs.count"] == pytest.approx(np.floor(res.time / 0.1 + 1e-9))
    assert res["stairs.count"][-1] == 12


def test_a_float64_to_float32_connection_is_refused_before_the_run(test_fmus, tmp_path):
    """Only the source's type was checked: the run then failed at t = 0 setting Float64 into a
    Float32 input."""

    from hamr_cosim.cosim import validate_scenario
    from hamr_cosim.scenario import ScenarioError

    f32 = build_test_fmu(tmp_path, "f32", [Var("u", "input", "mm", 0.0, type="Float32"), Var("y", "output", "mm", deps=["u"])],
                         fmi=3, interfaces=("cs",), outputs="V(y) = V(u);")
    sc = write(tmp_path / "f32.toml", f'''
name = "f32"
duration_s = 0.01
[fmus.src]
fmu = "{test_fmus['ramp3']}"
[fmus.dst]
fmu = "{f32}"
[[connections]]
from = "src.y"
to = "dst.u"
''')
    with pytest.raises(ScenarioError) as err:
        validate_scenario(sc)
    assert "connections" in str(err.value) and "'dst.u' is Float32" in str(err.value)


def test_a_scheduled_execution_only_fmu_is_refused_saying_so(tmp_path):
    """Not "use cs" / "use me" in a circle: one message that names the interface."""
    from hamr_cosim.cosim import validate_scenario
    from hamr_cosim.scenario import ScenarioError

    se = build_test_fmu(tmp_path, "se_only", [Var("y", "output", "mm", deps=[])], fmi=3, interfaces=("se",),
                        outputs="V(y) = 1;")
    sc = write(tmp_path / "se.toml", f'name = "se"\nduration_s = 0.01\n[fmus.a]\nfmu = "{se}"\n[output]\nrecord = ["a.y"]\n')
    with pytest.raises(ScenarioError) as err:
        validate_scenario(sc)
    assert "fmus.a.fmu" in str(err.value) and "Scheduled Execution" in str(err.value)
    assert "interface = " not in str(err.value)  # no advice to switch the scenario's interface key


@pytest.mark.parametrize("interface", ["cs", "me"])
def test_the_start_value_of_a_state_is_set_before_initialisation(tmp_path, interface):
    """FMI 2.0: a variable with initial = "exact" takes a start value before initialisation, also
    when it is an output (a state); one whose start the FMU computes is refused."""
    from hamr_cosim.scenario import ScenarioError

    fmu = build_test_fmu(tmp_path, f"decay_{interface}", [Var("x", "output", "mm", 1.0, deps=[], initial="exact"),
                                                           Var("y", "output", "mm", deps=[])],
                         n_states=1, init="X[0] = V(x);", derivatives="DX[0] = -X[0];", outputs="V(x) = X[0]; V(y) = 2 * X[0];")
    text = f'''
name = "decay"
duration_s = 1.0
[master]
step = 0.01
[fmus.d]
fmu = "{fmu}"
interface = "{interface}"
tolerance = 1e-9
parameters = {{ x = 3.0 }}
[output]
record = ["d.x"]
'''
    r = run_scenario(write(tmp_path / "d.toml", text), tmp_path / "o")
    assert r.status == "ok", r.failure
    res = read_results(tmp_path / "o" / "results.parquet")
    assert res["d.x"][0] == pytest.approx(3.0)
    assert res["d.x"][-1] == pytest.approx(3.0 * np.exp(-1.0), rel=1e-5)
    with pytest.raises(ScenarioError) as err:
        run_scenario(write(tmp_path / "y.toml", text.replace("x = 3.0", "y = 3.0")), tmp_path / "o2")
    assert "fmus.d.parameters" in str(err.value) and "initial = calculated" in str(err.value)


def test_a_discrete_input_of_a_model_exchange_fmu_is_set_in_event_mode(test_fmus, tmp_path):
    """FMI 2.0 ME: discrete inputs may change only in event mode (the test FMU refuses them in
    continuous-time mode, as the standard's state machine does); the master enters event mode,
    sets them, iterates the event, and goes back."""
    fmu = build_test_fmu(tmp_path, "held", [Var("k", "input", "mm", 0.0, variability="discrete"),
                                            Var("y", "output", "mm", deps=["k"]), Var("z", "output", "mm", deps=[])],
                         n_states=1, interfaces=("me",), derivatives="DX[0] = V(k);", outputs="V(y) = V(k); V(z) = X[0];")
    sc = write(tmp_path / "held.toml", f'''
name = "held"
duration_s = 0.1
[master]
step = 0.01
[fmus.src]
fmu = "{test_fmus['ramp']}"
parameters = {{ slope = 10.0 }}
[fmus.me]
fmu = "{fmu}"
interface = "me"
[[connections]]
from = "src.y"
to = "me.k"
[output]
record = ["me.y", "me.z"]
''')
    r = run_scenario(sc, tmp_path / "o")
    assert r.status == "ok", r.failure
    res = read_results(tmp_path / "o" / "results.parquet")
    assert res["me.y"] == pytest.approx(10.0 * res.time)  # each new k taken at its communication point
    n = np.arange(len(res.time))  # z integrates the held k: sum of 10 t_j h
    assert res["me.z"] == pytest.approx(5 * 0.01**2 * n * (n - 1), abs=1e-9)


G, H0, RESTITUTION = 9.81, 1.0, 0.5


def _bouncing_ball_height(t):
    """Closed form: dropped from H0 at rest, each bounce returns RESTITUTION of the speed."""
    t = np.asarray(t, float)
    out = np.empty_like(t)
    start = np.sqrt(2 * H0 / G)  # the first impact, at speed G * start
    flights, v = [(0.0, H0, 0.0)], G * start  # each flight: (start time, height, upward speed)
    for _ in range(10):
        v *= RESTITUTION
        flights.append((start, 0.0, v))
        start += 2 * v / G
    for i, ti in enumerate(t):
        s, h, v = [f for f in flights if f[0] <= ti][-1]
        out[i] = h + v * (ti - s) - 0.5 * G * (ti - s) ** 2
    return out


@pytest.mark.parametrize("fmi", [2, 3])
def test_state_events_of_a_bouncing_ball_are_taken(tmp_path, fmi):
    """CVODE's root finding on the event indicator h, the bounce in event mode (the FMU reverses the
    velocity and says its states changed), CVODE re-initialised there: the height follows the closed
    form through three bounces, as close as fmpy's own simulate_fmu gets."""
    from fmpy import simulate_fmu

    fmu = build_test_fmu(
        tmp_path, f"ball{fmi}", [Var("h", "output", "m", deps=[]), Var("restitution", "parameter", "1", RESTITUTION)],
        n_states=2, n_indicators=1, interfaces=("me",), fmi=fmi,
        init=f"X[0] = {H0}; X[1] = 0;", derivatives=f"DX[0] = X[1]; DX[1] = -{G};", outputs="V(h) = X[0];",
        indicators="z[0] = X[0];",
        event="if (X[0] <= 1e-6 && X[1] < 0) { X[1] = -V(restitution) * X[1]; e->valuesOfContinuousStatesChanged = 1; }")
    sc = write(tmp_path / "ball.toml", f'''
name = "ball"
duration_s = 1.2
[master]
step = 0.01
[fmus.ball]
fmu = "{fmu}"
interface = "me"
tolerance = 1e-8
[output]
record = ["ball.h"]
''')
    r = run_scenario(sc, tmp_path / "o")
    assert r.status == "ok", r.failure
    res = read_results(tmp_path / "o" / "results.parquet")
    exact = _bouncing_ball_height(res.time)
    theirs = simulate_fmu(str(fmu), fmi_type="ModelExchange", relative_tolerance=1e-8, output_interval=0.01,
                          stop_time=1.2, output=["h"])
    their_error = np.abs(theirs["h"] - _bouncing_ball_height(theirs["time"])).max()
    our_error = np.abs(res["ball.h"] - exact).max()
    print(f"bouncing ball, max error: ours {our_error:.2e}, fmpy's {their_error:.2e}")
    assert (np.diff(np.sign(np.diff(res["ball.h"]))) > 0).sum() == 3  # three bounces before 1.2 s
    assert our_error < 3 * their_error + 1e-9
    assert res["ball.h"].min() > -1e-4  # the ball never went through the floor
