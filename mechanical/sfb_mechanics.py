"""sfb_mechanics: the full 38-coordinate HAMR-VI mechanics as a native Co-Simulation FMU.

Integration: the same variational midpoint integrator as the planner (the DEL equations of
paper eq. 9 with the loop constraints c(q_{k+1}) = 0 enforced at every step, so the loops cannot
drift): CasADi generates the residual and its Jacobian, fmus/wrapper/hamr_implicit_model.c solves
each step by Newton's method with a line search, `substeps` steps per communication step, and
splits a step that does not converge.

Contact: four point feet on the flat ground z = 0 with a compliant normal force of Hunt-Crossley
form and regularised Coulomb friction, both evaluated at the end of the step, i.e. implicitly:

    f_n = k sp(delta) sp1(1 + c d(delta)/dt),   delta = -phi(q) (penetration), sp = softplus of width w
    f_t = -mu f_n v_t / sqrt(|v_t|^2 + v_eps^2),  v_t the foot's world x/y velocity over the step

Stiff contact and near-sticking friction are what make explicit schemes fail at a 0.4 ms step;
here they enter an implicit solve (the dissipative terms are backward-Euler-like), which stays
stable, while the conservative dynamics keep the integrator's second order.  The contact
stiffness (1 N/mm) keeps the standing penetration at ~4 um (0.03 % of the COM height).

State: q and the mean velocity of the last step, v = (q_k - q_{k-1})/h (the paper's 76), and h.
Inputs are held over the communication step.  Model units mm, g, ms inside; the FMU speaks s.
"""

from __future__ import annotations

import casadi as ca

from hamr_cosim.fmu import FmuSpec, Variable, vector
from hamr_cosim.fmu.bordered import bordered_order
from hamr_cosim.fmu.build import IMPLICIT_MODEL_SOURCE
from hamr_cosim.fmu.ports import ACTUATORS, LEGS
from hamr_cosim.model import load_model

SUBSTEPS = 2  # default variational steps per communication step (h = 0.2 ms at 0.4 ms)
NEWTON_TOLERANCE = 1e-10  # on |r|_inf: DEL rows are impulses (N ms), loop rows mm

# FMU contact parameters: name -> (sidecar [contact] key, FMU unit, description)
CONTACT_PARAMETERS = {
    "mu": (None, "1", "Coulomb friction coefficient of the ground (default card-stock; Teflon 0.29, sandpaper 1.02)"),
    "contact_stiffness": ("stiffness", "N/mm", "normal contact stiffness (compliant contact)"),
    "contact_damping": ("damping", "s/m", "Hunt-Crossley damping: f_n = k delta (1 + c d(delta)/dt)"),
    "contact_smoothing": ("smoothing", "mm", "softplus width of the contact onset"),
    "friction_velocity": ("friction_velocity", "m/s", "slip speed below which Coulomb friction is regularised"),
}


def _softplus(x, width):
    """width log(1 + exp(x / width)), written so that it cannot overflow: exp(x / width) is inf
    from x = 710 width (0.7 mm of penetration, or a fast impact in the damping factor), and the
    naive form's derivative is then inf / inf = NaN, which stopped the Newton iteration."""
    return ca.fmax(x, 0) + width * ca.log1p(ca.exp(-ca.fabs(x) / width))


def contact_forces(kin, q2, v, p_contact):
    """Normal and tangential foot forces (N, world) at configuration q2 with velocity v (mm/ms)."""
    mu, k, c, w, v_eps = (p_contact[i] for i in range(5))
    c_model = c  # s/m = ms/mm: the model's velocity unit is mm/ms = m/s
    phi = ca.Function("phi", [kin.q], [kin.contact_distance])(q2)
    jac_phi = ca.Function("N", [kin.q], [ca.jacobian(kin.contact_distance, kin.q)])(q2)
    delta = -phi
    delta_rate = -(jac_phi @ v)
    f_n = k * _softplus(delta, w) * _softplus(1 + c_model * delta_rate, 1e-2)
    d_t = ca.Function("D", [kin.q], [kin.tangential_jacobian])(q2)
    v_t = ca.reshape(d_t @ v, 2, 4)  # columns per foot: x, y
    speed = ca.sqrt(ca.sum1(v_t**2) + (v_eps * 1.0) ** 2)  # v_eps in m/s = mm/ms
    f_t = -ca.repmat(mu * f_n.T / speed, 2, 1) * v_t
    return f_n, ca.vec(f_t), delta


_MODEL = load_model()  # built once: the step's equations and the FMU's variables both read it
# The robot as built may differ from the model the planner and the controller use (the paper's
# manufacturing imperfections): its actuators' force constants C0 (Fs = orientation C0 (Vb - 2 u)),
# flexure stiffnesses and the bias voltage Vb of its drive are FMU parameters, nominally the
# model's.  The model is affine in each, so the difference enters the step exactly as extra terms
# (`_as_built_rows`), zero at the nominal values.
FORCE_CONSTANT_NOMINAL = _MODEL.description.actuator_force_per_volt  # N/V, actuator order
FLEXURE_STIFFNESS_NOMINAL = _MODEL.dynamics.flexure_stiffness  # N mm/rad, description.flexure_coordinates
BIAS_VOLTAGE_NOMINAL = _MODEL.description.drive_range[1]  # V
N_FORCE, N_FLEXURE = len(FORCE_CONSTANT_NOMINAL), len(FLEXURE_STIFFNESS_NOMINAL)


def _split_built(built):
    """The as-built parameters (FMU parameter order): C0 per actuator, flexure stiffnesses, Vb."""
    return built[:N_FORCE], built[N_FORCE:N_FORCE + N_FLEXURE], built[N_FORCE + N_FLEXURE]


def _as_built_spring_gradient(model, q, stiffness):
    """d/dq of the extra flexure energy 1/2 sum (k - k_model) theta^2."""
    dyn = model.dynamics
    grad = ca.SX.zeros(model.kinematics.n_q)
    grad[dyn.flexure_index] = (stiffness - ca.DM(FLEXURE_STIFFNESS_NOMINAL)) * q[dyn.flexure_index]
    return grad


def _as_built_spring_energy(model, q, built):
    theta = q[model.dynamics.flexure_index]
    _, stiffness, _ = _split_built(built)
    return 0.5 * ca.dot(stiffness - ca.DM(FLEXURE_STIFFNESS_NOMINAL), theta**2)


def _as_built_rows(model, q0, q1, q2, u, h, built):
    """What C0 and k differing from the model's add to the DEL residual r_k: the actuators' extra
    force over the two half intervals (h dF, the drive held) and the extra spring force at the two
    midpoints (the discrete Lagrangian's -h/2 dV_q at each)."""
    dyn, d = model.dynamics, model.description
    force_constant, stiffness, bias = _split_built(built)
    vb = BIAS_VOLTAGE_NOMINAL
    extra_force = ca.DM(dyn.B.T) @ ((force_constant - ca.DM(FORCE_CONSTANT_NOMINAL)) * ca.DM(d.actuator_orientation)
                                    * (vb - 2 * u))
    # Fs of the as-built C0 at the as-built bias, less the above: orientation C0 (Vb - Vb_nominal)
    extra_force += ca.DM(dyn.B.T) @ (force_constant * ca.DM(d.actuator_orientation) * (bias - vb))
    springs = (_as_built_spring_gradient(model, 0.5 * (q0 + q1), stiffness)
               + _as_built_spring_gradient(model, 0.5 * (q1 + q2), stiffness))
    return h * extra_force - 0.5 * h * springs


def equations():
    """The CasADi functions of hamr_implicit_model.c (x = [q, v], one variational step in
    z = (q2, lambda), in the solver's bordered block order) and that order."""
    model = _MODEL
    kin, var = model.kinematics, model.variational
    n = kin.n_q
    n_c = kin.n_constraints
    c_fn = kin.functions["c"]

    # one variational step with compliant contact: r(z; par) = 0 in z = (q2, lambda)
    z = ca.SX.sym("z", n + n_c)
    # q0, q1, u, h (ms), contact parameters, hold_chassis, then the share of the interval q0 -> q1
    # as a + B lambda (fixed within the step: evaluated once in imp_setup, not per iteration)
    q0_, q1_, u_, h_ = ca.SX.sym("q0", n), ca.SX.sym("q1", n), ca.SX.sym("u", 8), ca.SX.sym("h")
    share_fixed, share_coupling = var.previous_interval_share(q0_, q1_, u_, h_)
    previous_share = ca.Function("previous_share", [q0_, q1_, u_, h_], [share_fixed, share_coupling.nz[:]])
    # ... and the robot's own actuator force constants and flexure stiffnesses (FMU parameters)
    n_built = N_FORCE + N_FLEXURE + 1
    n_base = 2 * n + 8 + 1 + 5 + 1 + n_built
    par = ca.SX.sym("par", n_base + n + share_coupling.nnz())
    q0, q1, u, h, p_contact = par[:n], par[n:2 * n], par[2 * n:2 * n + 8], par[2 * n + 8], par[2 * n + 9:2 * n + 14]
    hold = par[2 * n + 14]
    built = par[2 * n + 15:n_base]
    coupling = ca.SX(share_coupling.sparsity(), par[n_base + n:])
    q2, lam = z[:n], z[n:]
    f_n, f_t, _ = contact_forces(kin, q2, (q2 - q1) / h, p_contact)
    from_previous = par[n_base:n_base + n] + coupling @ lam
    as_built = _as_built_rows(model, q0, q1, q2, u, h, built)
    dynamics = var.del_residual_expr(q0, q1, q2, u, u, lam, f_n, f_t, h, from_previous=from_previous) + as_built
    # a held chassis (a test mount): its six coordinates stay where they are instead of obeying
    # their DEL rows (the reaction of the mount)
    base = ca.if_else(hold > 0.5, q2[:6] - q1[:6], dynamics[:6])
    r = ca.vertcat(base, dynamics[6:], c_fn(q2))
    # The C side solves in the bordered block order (each leg's coordinates and multipliers, then
    # the chassis): the step's functions take and give z in that order.
    order = bordered_order(ca.jacobian(r, z).sparsity(), border=list(range(6)))
    z_solver = ca.SX.sym("z", n + n_c)
    z_model = z_solver[[order.order.index(i) for i in range(n + n_c)]]  # back to the model's order
    r_solver = ca.Function("r", [z, par], [r])(z_model, par)[order.order]
    imp_residual = ca.Function("imp_residual", [z_solver, par], [r_solver])
    # Newton's Jacobian: exact but for the discrete Lagrangian's velocity-dependent second
    # derivatives (Variational.lagrangian_slot_jacobian): 2.4x cheaper, and as fast to converge
    rows_without_lagrangian = var.del_residual_expr(q0, q1, q2, u, u, lam, f_n, f_t, h, from_previous=from_previous,
                                                    lagrangian=False) + as_built
    j_dynamics = ca.jacobian(rows_without_lagrangian, z) + ca.horzcat(var.lagrangian_slot_jacobian(q1, q2, h), ca.SX(n, n_c))
    j_base = ca.if_else(hold > 0.5, ca.horzcat(ca.SX.eye(6), ca.SX(6, n + n_c - 6)), j_dynamics[:6, :])
    jac = ca.vertcat(j_base, j_dynamics[6:, :], ca.jacobian(c_fn(q2), z))
    jac_solver = ca.Function("j", [z, par], [jac])(z_model, par)[order.order, order.order]
    imp_jacobian = ca.Function("imp_jacobian", [z_solver, par], [ca.densify(jac_solver)])

    x = ca.SX.sym("x", 2 * n + 1)  # q, v, and the last step h (ms)
    u_in = ca.SX.sym("u_in", 8)
    # FMU real parameters, in declaration order: the contact parameters, initial_height_offset,
    # start_q (38), start_v (38), hold_chassis, actuator_force_constant (8), flexure_stiffness (24),
    # bias_voltage
    p = ca.SX.sym("p", 6 + 2 * n + 1 + n_built)
    h_s = ca.SX.sym("h_s")  # step in s
    h_ms = h_s * 1e3
    q_now = x[:n]
    q_prev = q_now - h_ms * x[n:2 * n]
    z_last = ca.SX.sym("z_last", n + n_c)  # the last step's solution (solver order), zero at first
    lam_last = z_last[[order.order.index(i) for i in range(n, n + n_c)]]
    # predictor: constant acceleration (from the last two steps' mean velocities; constant velocity
    # at the first step: 8 % fewer Newton iterations and 20 % fewer Jacobians than constant
    # velocity on the walking trot), and the loop forces of the last step (they change little
    # from step to step; from zero Newton needed 2 % more iterations)
    x_last = ca.SX.sym("x_last", 2 * n + 1)  # the state before the last step (zero before the first)
    v_now, h_now, v_older, h_older = x[n:2 * n], x[2 * n], x_last[n:2 * n], x_last[2 * n]
    accel = ca.if_else(h_older > 0, (v_now - v_older) / (0.5 * (h_now + h_older + 1e-30)), 0)
    q_pred = q_now + h_ms * (v_now + accel * 0.5 * (h_now + h_ms))
    imp_setup = ca.Function("imp_setup", [x, u_in, p, h_s, z_last, x_last], [
        ca.vertcat(q_pred, lam_last)[order.order],
        ca.vertcat(q_prev, q_now, u_in, h_ms, p[:5], p[6 + 2 * n], p[7 + 2 * n:],
                   *previous_share(q_prev, q_now, u_in, h_ms)),
    ])
    q_solved = z_model[:n]
    imp_finish = ca.Function("imp_finish", [x, z_solver, par], [
        ca.vertcat(q_solved, (q_solved - par[n:2 * n]) / par[2 * n + 8], par[2 * n + 8])])

    # initial state: start_q (default the standing equilibrium) raised by the drop height, moving
    # with start_v (default at rest)
    q_init = p[6:6 + n] + ca.vertcat(ca.DM.zeros(2), p[5], ca.DM.zeros(n - 3))
    imp_x0 = ca.Function("imp_x0", [u_in, p], [ca.vertcat(q_init, p[6 + n:6 + 2 * n], 0.0)])

    # outputs
    q, v = x[:n], x[n:2 * n]
    f_n, f_t, delta = contact_forces(kin, q, v, p[:5])
    subs = lambda expr: ca.substitute(expr, kin.q, q)  # noqa: E731
    feet = subs(kin.feet_world)
    markers = subs(kin.markers_world)
    legs = subs(kin.leg_position)
    act = model.dynamics.actuator_index
    # the discrete energy of the last step: T + V at its midpoint with its mean velocity (the
    # quantity a variational integrator keeps to O(h^2)), plus the contact spring's
    q_mid = q - 0.5 * x[2 * n] * v
    energy = (ca.substitute(model.dynamics.kinetic_energy, ca.vertcat(kin.q, kin.qd), ca.vertcat(q_mid, v))
              + ca.substitute(model.dynamics.potential_energy, kin.q, q_mid)
              + 0.5 * p[1] * ca.sumsqr(_softplus(delta, p[3]))
              + _as_built_spring_energy(model, q_mid, p[7 + 2 * n:]))
    f_t_xy = ca.reshape(f_t, 2, 4)
    y = ca.vertcat(
        q[0:3], q[3:6], v[0:3], v[3:6] * 1e3,  # pose; velocity (mm/ms = m/s; rad/ms -> rad/s)
        subs(kin.com),
        q[act], v[act],
        legs[0, :].T, legs[2, :].T,
        feet[0, :].T, feet[1, :].T, feet[2, :].T,
        markers[0, :].T, markers[1, :].T, markers[2, :].T,
        f_n, f_t_xy[0, :].T, f_t_xy[1, :].T,
        ca.mmax(ca.fabs(subs(kin.constraints))),
        energy,
    )
    disc_out = ca.Function("disc_out", [x, u_in, p], [y])
    return [imp_x0, imp_setup, imp_residual, imp_jacobian, imp_finish, disc_out], order


def variables() -> list[Variable]:
    neutral = _MODEL.description.neutral_voltage
    out = [*vector("u_act", 8, "input", "V", neutral, "actuator voltage (eq. 3 force source)", ACTUATORS)]
    scalar = lambda name, unit, text: Variable(name, "output", unit, description=text)  # noqa: E731
    out += [scalar(f"chassis_{a}", "mm", f"chassis frame origin {a}, world") for a in "xyz"]
    out += [scalar(f"chassis_{a}", "rad", f"chassis {a} (R = Rz(yaw) Ry(pitch) Rx(roll))") for a in ("roll", "pitch", "yaw")]
    out += [scalar(f"chassis_v{a}", "m/s", f"chassis velocity {a}, world") for a in "xyz"]
    out += [scalar(f"chassis_w{a}", "rad/s", f"{a} rate") for a in ("roll", "pitch", "yaw")]
    out += [scalar(f"com_{a}", "mm", f"whole-body centre of mass {a}, world") for a in "xyz"]
    out += vector("tip_deflection", 8, "output", "mm", description="actuator tip deflection", labels=ACTUATORS)
    out += vector("tip_velocity", 8, "output", "m/s", description="actuator tip velocity", labels=ACTUATORS)
    out += vector("leg_x", 4, "output", "mm", description="leg x, body frame, from its neutral place", labels=LEGS)
    out += vector("leg_z", 4, "output", "mm", description="leg z, body frame, from its neutral place", labels=LEGS)
    for a in "xyz":
        out += vector(f"foot_{a}", 4, "output", "mm", description=f"foot {a}, world", labels=LEGS)
    for a in "xyz":
        out += vector(f"marker_{a}", 4, "output", "mm", description=f"leg motion-capture marker {a}, world", labels=LEGS)
    out += vector("contact_fn", 4, "output", "N", description="normal ground force on the foot", labels=LEGS)
    out += vector("contact_fx", 4, "output", "N", description="friction force on the foot, world x", labels=LEGS)
    out += vector("contact_fy", 4, "output", "N", description="friction force on the foot, world y", labels=LEGS)
    out.append(scalar("constraint_residual", "mm", "max |c(q)| of the loop-closure constraints"))
    out.append(scalar("energy", "N.mm", "kinetic + gravity + spring + contact energy"))
    contact = _MODEL.description.sidecar.contact
    for name, (key, unit, text) in CONTACT_PARAMETERS.items():
        if key is None:
            value = contact.mu.cardstock
        else:
            value = getattr(contact, key).to(unit)
        out.append(Variable(name, "parameter", unit, value, text))
    out.append(Variable("initial_height_offset", "parameter", "mm", 0.0,
                        "start this far above start_q (a drop test)"))
    # The initial state as parameters (FMI 2 has no other way to start a discrete CS model in a
    # given state): a plan's first knot, to replay its inputs open loop (hamr_cosim.cosim.replay).
    # start_q must close the loops (c(q) = 0); the mixed units of q (mm, rad) are "1" here.
    model = _MODEL
    names = list(model.description.index)
    out += vector("start_q", len(names), "parameter", "1", [float(v) for v in model.statics.standing_equilibrium.q],
                  "initial configuration, model units (mm, rad; default: the standing equilibrium)", names)
    out += vector("start_v", len(names), "parameter", "1", 0.0,
                  "initial velocity, model units (mm/ms = m/s, rad/ms; default: at rest)", names)
    out.append(Variable("hold_chassis", "parameter", "1", 0.0,
                        "1: the chassis is held where it starts (a test mount: legs in the air with "
                        "initial_height_offset), 0: free"))
    out += vector("actuator_force_constant", 8, "parameter", "N/V", [float(v) for v in FORCE_CONSTANT_NOMINAL],
                  "C0 of the actuator force Fs = orientation C0 (Vb - 2 u) (default: the model's, from the bender "
                  "geometry)", ACTUATORS)
    out += vector("flexure_stiffness", len(FLEXURE_STIFFNESS_NOMINAL), "parameter", "N.mm/rad",
                  [float(v) for v in FLEXURE_STIFFNESS_NOMINAL], "flexure joint stiffness (default: the sidecar's)",
                  list(model.description.flexure_coordinates))
    out.append(Variable("bias_voltage", "parameter", "V", BIAS_VOLTAGE_NOMINAL,
                        "bias voltage Vb of the drive in Fs = orientation C0 (Vb - 2 u) (default: the sidecar's)"))
    out.append(Variable("substeps", "parameter", start=SUBSTEPS, type="Integer",
                        description="variational steps per communication step (split further where Newton fails)"))
    out.append(Variable("newton_iterations", "local", "1", description="Newton iterations so far"))
    out.append(Variable("step_splits", "local", "1", description="steps split because Newton did not converge"))
    out.append(Variable("jacobian_evaluations", "local", "1", description="Jacobians evaluated and factored so far"))
    out.append(Variable("floor_steps", "local", "1",
                        description="steps converged at the rounding floor of the unknowns, not the tolerance (far "
                                    "from the world's origin)"))
    return out


def fmu_spec() -> FmuSpec:
    functions, order = equations()
    return FmuSpec(
        name="sfb_mechanics",
        description="HAMR-VI whole-body mechanics: floating chassis, 4 SFB legs (38 coordinates, 24 loop "
                    "constraints), piezo force model, compliant frictional point-foot contact; variational integrator",
        variables=variables(),
        c_sources=[IMPLICIT_MODEL_SOURCE],
        casadi_functions=functions,
        discrete_states=2 * 38 + 1,
        discrete=True,
        opt_level="-O2",  # 25 s of gcc against 10 s at -O1, for 7 % less CPU per step (the same bits)
        defines={"HAMR_N_UNKNOWNS": 38 + 24, "HAMR_N_PARAMETERS_IMPLICIT": functions[2].size1_in(1),
                 "HAMR_NEWTON_TOL": NEWTON_TOLERANCE, **order.defines()},
    )

