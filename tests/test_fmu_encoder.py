"""encoder: eq. 18 recovers the mechanical current; eqs. 20-21 remove the mocap latency.

The chain is the product's: a prescribed actuator tip motion drives piezo_lumped's mechanical
current source; the encoder sees only u_sig and u_act; the true leg motion comes from the model's
kinematics and reaches the encoder through the mocap FMU."""

import numpy as np
import pytest

from fmu_harness import FmuHarness

DT = 4e-4
SWING, LIFT = 0.12, 0.08  # mm tip amplitudes


def _tip(t, f):
    w = 2 * np.pi * f
    d = np.zeros(8)
    v = np.zeros(8)  # m/s (= mm/ms)
    d[0::2], d[1::2] = SWING * np.sin(w * t), LIFT * np.sin(w * t + 1.0)
    v[0::2], v[1::2] = SWING * w * np.cos(w * t) * 1e-3, LIFT * w * np.cos(w * t + 1.0) * 1e-3
    return d, v


def _drive(t, f):
    w = 2 * np.pi * f
    return np.full(8, 112.5 + 60 * np.sin(w * t + 0.3)), np.full(8, 60 * w * np.cos(w * t + 0.3))


def _run(built_fmus, f, cycles, legs_of=None):
    """Step circuit -> (mocap) -> encoder; returns times, true and estimated i_m, leg data."""
    circuit = FmuHarness(built_fmus["piezo_lumped"])
    encoder = FmuHarness(built_fmus["encoder"])
    mocap = FmuHarness(built_fmus["mocap"]) if legs_of else None
    X = np.array([140.0, 120.0] * 4)  # the paper's Xs, Xl ((m/s)/A, Sec. IV-C), not the FMU's own
    rows = []
    try:
        for k in range(int(round(cycles / f / DT))):
            t = k * DT
            # the drive is continuous and piecewise linear between the communication points (the
            # slope is the secant to the next point), as a DAC with interpolation would make it
            u, _ = _drive(t, f)
            u_next, _ = _drive(t + DT, f)
            _, v = _tip(t, f)
            _, v_next = _tip(t + DT, f)
            # the voltmeters before and after the shunt read what the circuit applied and made
            encoder.set_vector("u_sig", circuit.get_vector("u_drive", 8))
            encoder.set_vector("u_act", circuit.get_vector("u_act", 8))
            if mocap:
                true_legs = legs_of(t)
                mocap.set_vector("leg_x", true_legs[0])
                mocap.set_vector("leg_z", true_legs[1])
                encoder.set_vector("leg_mocap_x", mocap.get_vector("mocap_leg_x", 4))
                encoder.set_vector("leg_mocap_z", mocap.get_vector("mocap_leg_z", 4))
                encoder.set("mocap_sample_time", mocap.get("sample_time"))
            # the encoder's outputs of t follow from its inputs at t (direct feedthrough)
            row = [t, *(v / X * 1e6), *encoder.get_vector("i_m", 8)]
            if mocap:
                row += [*legs_of(t)[0], *encoder.get_vector("leg_est_x", 4), *mocap.get_vector("mocap_leg_x", 4)]
            rows.append(row)
            circuit.set_vector("u_sig", u, (u_next - u) / DT)
            circuit.set_vector("tip_velocity", v, (v_next - v) / DT)
            encoder.step(DT)
            circuit.step(DT)
            if mocap:
                mocap.step(DT)
    finally:
        for h in (circuit, encoder, mocap):
            if h:
                h.close()
    return np.array(rows)


# Achieved: 0.023 %, 0.11 %, 0.34 % of the i_m amplitude (the error grows with the frequency:
# the sampled charging term). The u/R loss term is 1-3.5 uA (52-172 V over 50 MOhm), up to 2.4 %
# of the 30 Hz amplitude (161 uA) where it is missing: a tolerance above that would not see it.
@pytest.mark.parametrize("frequency, tolerance", [(2.0, 1e-3), (10.0, 4e-3), (30.0, 1e-2)])
def test_mechanical_current_is_recovered(built_fmus, frequency, tolerance):
    rows = _run(built_fmus, frequency, cycles=2)
    steady = rows[len(rows) // 4:]
    true, estimate = steady[:, 1:9], steady[:, 9:17]
    amplitude = np.abs(true).max(axis=0)
    error = np.abs(estimate - true).max(axis=0) / amplitude
    assert error.max() < tolerance, f"relative i_m error {error.max():.3%} at {frequency} Hz"


def test_estimator_removes_the_mocap_latency(model, built_fmus):
    f = 10.0
    statics, kin = model.statics, model.kinematics
    cache = {}

    def legs_of(t):
        key = round(t / DT)
        if key not in cache:
            d, _ = _tip(t, f)
            q = statics.consistent_configuration(d)
            legs = np.asarray(kin.functions["leg_position"](q))
            cache[key] = (legs[0], legs[2])
        return cache[key]

    rows = _run(built_fmus, f, cycles=3, legs_of=legs_of)
    steady = rows[len(rows) // 3:]
    true, estimate, delayed = steady[:, 17:21], steady[:, 21:25], steady[:, 25:29]
    estimate_error = np.sqrt(np.mean((estimate - true) ** 2))
    delayed_error = np.sqrt(np.mean((delayed - true) ** 2))
    print(f"estimate {estimate_error:.4f} mm RMS, delayed mocap {delayed_error:.3f} mm RMS")
    assert delayed_error > 0.5  # mm: 11 ms is a tenth of the 10 Hz cycle
    # the window reaches back to the frame's time stamp (11.2 ms here, the mocap stepped at 0.4 ms):
    # what is left is the trapezoid rule's and H's interpolation error
    assert estimate_error < 0.005 * delayed_error, (estimate_error, delayed_error)  # measured 0.0015


def _encoder_with_table(built_fmus, tmp_path, edit):
    """A copy of the encoder FMU whose resources/legtable.csv is `edit(lines)`."""
    import zipfile

    out = tmp_path / "encoder_edited.fmu"
    with zipfile.ZipFile(built_fmus["encoder"]) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename.endswith("resources/legtable.csv"):
                data = "".join(edit(data.decode().splitlines(keepends=True))).encode()
            dst.writestr(item, data)
    return out


def _initialise(path, tmp_path):
    """exitInitializationMode of the FMU at `path`: None, or the FMU's logged error."""
    from fmpy import read_model_description

    from hamr_cosim.cosim.running_fmu import CoSim2

    fmu = CoSim2(path, read_model_description(str(path)), "encoder", tmp_path / "work")
    try:
        fmu.instantiate(0.0, [], [])
    except Exception:  # noqa: BLE001 - fmpy's status error; the FMU said why in its log
        return " ".join(fmu.log.messages)
    finally:
        fmu.close()
    return None


def _first_data_row(lines):
    return next(i for i, line in enumerate(lines) if line[0] not in "#l\n")


@pytest.mark.parametrize("broken, row", [(lambda r: r.replace(",", ";", 1), 1),  # a wrong separator
                                          (lambda r: r.rsplit(",", 1)[0] + "\n", 1),  # six numbers
                                          (lambda r: r.replace(",", ",x", 3), 1)])  # a word for a number
def test_the_encoder_refuses_a_malformed_leg_table_row_and_names_it(built_fmus, tmp_path, broken, row):
    def edit(lines):
        i = _first_data_row(lines) + row - 1
        lines[i] = broken(lines[i])
        return lines

    message = _initialise(_encoder_with_table(built_fmus, tmp_path, edit), tmp_path)
    assert message is not None and f"malformed row {row}" in message, message


def test_the_encoder_reads_its_leg_table_with_windows_line_ends_and_spaces(built_fmus, tmp_path):
    """What sscanf's %lf accepted, the parser does: blanks before a number, CR LF line ends."""
    edited = _encoder_with_table(built_fmus, tmp_path, lambda lines: [
        line if line[0] in "#l" else line.replace(",", ", ").replace("\n", "\r\n") for line in lines])
    assert _initialise(edited, tmp_path) is None
    # and to the same numbers: the leg estimate, which interpolates the table, to the bit
    legs = lambda t: (np.array([0.3, -0.2, 0.1, 0.4]) + t, np.array([-0.5, 0.2, 0.0, -0.1]))  # noqa: E731
    own = _run(built_fmus, 10.0, cycles=0.2, legs_of=legs)
    assert np.array_equal(_run({**built_fmus, "encoder": edited}, 10.0, cycles=0.2, legs_of=legs), own)
    assert np.ptp(own[:, 21:25]) > 0.01  # the estimate moves: the table is in use


def test_one_tick_of_eq_20_21_uses_the_leg_table_s_own_numbers(built_fmus):
    """At a grid node of each leg's table, with a constant drive and the mocap frame one tick old,
    the estimate moves by H v_tip Ts (eqs. 20-21, the trapezoid of two equal velocities), H read
    from the FMU's legtable.csv by Python's own float parsing: the C parser's numbers, columns
    and legs, to rounding."""
    import io
    import zipfile

    with zipfile.ZipFile(built_fmus["encoder"]) as z:
        name = next(n for n in z.namelist() if n.endswith("resources/legtable.csv"))
        table = np.loadtxt(io.StringIO(z.read(name).decode()), delimiter=",", comments=("#", "leg"))
    i_drive = np.array([0.2, -0.3, 0.25, 0.1, -0.15, 0.3, 0.05, -0.2]) * 1e-3  # A through each shunt
    u_act = np.full(8, 100.0)
    nodes, H = [], []
    for leg, offset in enumerate((3, -40, 100, -7)):  # interior nodes, a different one per leg
        rows = table[table[:, 0] == leg + 1]
        row = rows[len(rows) // 2 + offset]
        nodes.append(row[1:3])
        H.append(row[3:7].reshape(2, 2))  # [[H_x_swing, H_x_lift], [H_z_swing, H_z_lift]]
    nodes = np.array(nodes)
    # the mocap frame from the start: the first sample's H is looked up at the initial estimate
    frame = {**{f"leg_mocap_x[{i + 1}]": x for i, x in enumerate(nodes[:, 0])},
             **{f"leg_mocap_z[{i + 1}]": z for i, z in enumerate(nodes[:, 1])}}
    with FmuHarness(built_fmus["encoder"], parameters=frame) as enc:
        Rs, R = enc.get("Rs"), enc.get("R") * 1e6
        X = np.array([enc.get("X_swing"), enc.get("X_lift")] * 4)
        enc.set_vector("u_sig", u_act + Rs * i_drive)
        enc.set_vector("u_act", u_act)
        enc.step(DT)  # commits the sample at 0; the frame (taken at 0) is one tick old at Ts
        got = np.stack([enc.get_vector("leg_est_x", 4), enc.get_vector("leg_est_z", 4)], axis=1)
    v_tip = X * (i_drive - u_act / R)  # eq. 18 with no charging (u_act constant): mm/ms
    moved = np.array([H[leg] @ v_tip[2 * leg: 2 * leg + 2] for leg in range(4)]) * DT * 1e3  # mm
    assert np.abs(moved).min() > 1e-3
    assert np.allclose(got - nodes, moved, rtol=1e-9, atol=1e-12), (got - nodes, moved)
