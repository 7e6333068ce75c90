"""The leg loop the controller FMU closes, as a sampled linear system (python-control).

Per DOF (swing: leg x, lift: leg z) of a held leg, at the co-simulation's 2.5 kHz (T = 0.4 ms):

    plant      P(s): voltage -> leg position and leg velocity (`plant.LegPlant`), driven through the
               circuit's reconstruction: our circuits ramp each drive sample to the next over one
               step (`input_hold = 1`), a first-order hold (FOH);
    encoder    eq. 18 gives the tip velocity from the shunt current; with the circuit model the
               encoder assumes (the shipped circuits) it is exact.  The circuit's mechanical current
               source follows the mechanics' tip velocity through the exchange: extrapolated over
               the step from the last two samples (the connection's `extrapolate = true`), so the
               velocity the encoder sees at t_k is 2 v[k-1] - v[k-2]; held instead it would be
               v[k-1], a sample late, which alone halves the gains the margins allow.  H (eqs. 19,
               21) maps it to the leg velocity v;
    estimator  eq. 20: x̂[k] = x[k - n] + T/2 Σ_{m<n} (v[k-m] + v[k-m-1]), n = mocap latency / T
               (the mocap sample's age, taken at its 11 ms arrival age);
    controller eq. 22: u = Kp e + Kd (e[k] - e[k-1]) / T, e = r - x̂;
    delays     the encoder and the controller compute their outputs of t_k from their inputs at
               t_k (direct feedthrough, as one tick of the paper's xPC target does both), and the
               circuit ramps to the drive of t_k over [t_k, t_k+1]: a measurement at t_k acts,
               interpolated, one sample later, z⁻¹ before the FOH.  (Before the two FMUs had
               direct feedthrough each added a sample: three in all, which held the gains to
               Kp ≈ 3-4 V/mm at the same margins.)

The loop gain is L(z) = C(z) z⁻¹ [E_x P_x + E_v P_v](z); the closed loop from the desired to the
true leg position is T(z) = C z⁻¹ P_x / (1 + L).  Everything is built as discrete state space
(SISO conversions only, so python-control needs no Slycot).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SAMPLE_S = 4e-4  # controller, encoder and circuit sample (2.5 kHz)
LOOP_DELAY_SAMPLES = 1  # measurement -> drive: the circuit's ramp (encoder and controller feed through)
DOFS = ("swing", "lift")


def _labelled(sys, inputs: list[str], outputs: list[str], name: str):
    import control

    sys = control.ss(sys)
    return control.ss(sys.A, sys.B, sys.C, sys.D, sys.dt, inputs=inputs, outputs=outputs, name=name)


def _fir(coefficients: list[np.ndarray], dt: float, inputs: list[str], output: str, name: str):
    """y[k] = Σ_inputs Σ_i c_i u[k-i] as a shift-register state space."""
    import control

    n = max(len(c) for c in coefficients) - 1
    m = len(coefficients)
    a = np.zeros((n * m, n * m))
    b = np.zeros((n * m, m))
    c = np.zeros((1, n * m))
    d = np.zeros((1, m))
    for j, coeff in enumerate(coefficients):
        coeff = np.concatenate([coeff, np.zeros(n + 1 - len(coeff))])
        base = j * n
        if n:
            b[base, j] = 1.0  # state base + i holds u[k - 1 - i]
            for i in range(1, n):
                a[base + i, base + i - 1] = 1.0
            c[0, base: base + n] = coeff[1:]
        d[0, j] = coeff[0]
    if n == 0:
        return control.ss([], [], [], d, dt, inputs=inputs, outputs=[output], name=name)
    return control.ss(a, b, c, d, dt, inputs=inputs, outputs=[output], name=name)


# The velocity the encoder sees at t_k, as a filter on the true one: v̂[k] = Σ c_i v[k-i].  The
# mechanics reports the mean velocity of its last substep (0.2 ms: the velocity of 0.1 ms
# before the sample, 0.75 v[k] + 0.25 v[k-1]); the exchange extrapolates it over the step.
MECHANICS_VELOCITY = (0.75, 0.25)
VELOCITY_EXTRAPOLATED = tuple(np.convolve((0.0, 2.0, -1.0), MECHANICS_VELOCITY))  # 2 v_m[k-1] - v_m[k-2]
VELOCITY_HELD = tuple(np.convolve((0.0, 1.0), MECHANICS_VELOCITY))  # v_m[k-1]


def estimator_coefficients(sample_s: float, latency_s: float, velocity_path=VELOCITY_EXTRAPOLATED) -> tuple[np.ndarray, np.ndarray]:
    """FIR coefficients of eq. 20 on (x, v): x̂[k] = Σ a_i x[k-i] + Σ b_i v[k-i] (x mm, v mm/s),
    with the encoder's velocity v̂ = velocity_path * v."""
    n = max(int(round(latency_s / sample_s)), 0)
    a = np.zeros(n + 1)
    a[n] = 1.0
    window = np.zeros(n + 1)  # T/2 (v̂[k-m] + v̂[k-m-1]), m < n
    for m in range(n):
        window[m] += 0.5 * sample_s
        window[m + 1] += 0.5 * sample_s
    return a, np.convolve(window, np.asarray(velocity_path, float))


def pd_controller(kp: float, kd: float, sample_s: float):
    """C(z) = Kp + Kd (1 - z^-1) / T (V per mm of error), SISO transfer function."""
    import control

    return control.tf([kp + kd / sample_s, -kd / sample_s], [1.0, 0.0], sample_s)


def pd_response(kp: float, kd: float, sample_s: float, f_hz: np.ndarray) -> np.ndarray:
    """C(e^jωT) of `pd_controller` on a grid (Hz)."""
    z = np.exp(1j * 2 * np.pi * np.asarray(f_hz) * sample_s)
    return kp + kd * (1.0 - 1.0 / z) / sample_s


def _delay(n: int, dt: float):
    import control

    return control.tf([1.0], [1.0] + [0.0] * n, dt)


@dataclass
class LoopModel:
    """The sampled loop of one DOF of one leg (module docstring)."""

    plant: object  # discrete ss: drive deviation w (V) -> [x (mm), v (mm/s)], FOH, sign-corrected
    estimator: object  # discrete ss: [x, v] -> x̂
    sample_s: float
    delay_samples: int
    dof: str
    leg: str
    mode: str = "held"

    @classmethod
    def of(cls, plant, leg: str, dof: str, sample_s: float = SAMPLE_S, latency_s: float = 0.011,
           delay_samples: int = LOOP_DELAY_SAMPLES) -> "LoopModel":
        """`plant`: an `ActuatorPlant`; the loop of `leg`'s `dof` with the other loops open.  The
        sign of the channel's static gain is taken out (the controller FMU's `direction`
        parameter does the same), so positive gains stabilise."""
        import control

        if dof not in DOFS:
            raise ValueError(f"dof {dof!r} is not one of {DOFS}")
        j, i_x, i_v = plant.channel(leg, dof)
        sign = float(np.sign(plant.dc_gain_mm_per_v(leg, dof)))
        ss = plant.state_space()
        siso = control.ss(ss.A, sign * ss.B[:, [j]], ss.C[[i_x, i_v], :], np.zeros((2, 1)))
        sampled = _labelled(control.c2d(siso, sample_s, method="foh"), ["w"], ["x", "v"], "plant")
        a, b = estimator_coefficients(sample_s, latency_s)
        estimator = _fir([a, b], sample_s, ["x", "v"], "xhat", "estimator")
        return cls(sampled, estimator, sample_s, delay_samples, dof, leg, plant.mode)

    def _drive(self, kp: float, kd: float, inputs: list[str], output: str = "w"):
        return _labelled(pd_controller(kp, kd, self.sample_s) * _delay(self.delay_samples, self.sample_s),
                         inputs, [output], "drive")

    def open_loop(self, kp: float, kd: float):
        """L(z): the drive around the loop back to itself (negative feedback convention), the
        loop cut at the drive (its return is a signal of its own, not fed to the plant)."""
        import control

        return control.interconnect([self.plant, self.estimator, self._drive(kp, kd, ["xhat"], "w_return")],
                                    inputs=["w"], outputs=["w_return"], name="L")

    def closed_loop(self, kp: float, kd: float):
        """T(z): desired -> true leg position (mm/mm), the loop closed through the estimator."""
        import control

        error = control.summing_junction(inputs=["r", "-xhat"], output="e", dt=self.sample_s, name="error")
        return control.interconnect([self.plant, self.estimator, self._drive(kp, kd, ["e"]), error],
                                    inputs=["r"], outputs=["x"], name="T")

    def path_response(self, f_hz: np.ndarray) -> np.ndarray:
        """G(e^jωT) = z^-d [E_x P_x + E_v P_v]: the loop without the controller, on a grid (Hz);
        the loop gain is L = C G."""
        import control

        path = control.interconnect([self.plant, self.estimator], inputs=["w"], outputs=["xhat"])
        z = np.exp(1j * 2 * np.pi * np.asarray(f_hz) * self.sample_s)
        return np.asarray(path.frequency_response(2 * np.pi * np.asarray(f_hz)).complex).ravel() * z ** (-self.delay_samples)

    def plant_position(self):
        """P_x(z): drive deviation -> leg position (mm/V), FOH-sampled, sign-corrected."""
        import control

        return control.ss(self.plant.A, self.plant.B, self.plant.C[[0], :], self.plant.D[[0], :], self.sample_s)
