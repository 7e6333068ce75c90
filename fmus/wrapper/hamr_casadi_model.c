/* hamr_casadi_model.c - model hooks for FMUs whose equations are all CasADi-generated.
 *
 * The FMU's generated code provides, with u = the real inputs and p = the real parameters in
 * declaration order and y = the real outputs in declaration order:
 *   continuous models (HAMR_N_STATES > 0), integrated by the wrapper with CVODE:
 *     ode_x0(u, p) -> x0      ode_rhs(x, u, p) -> dx/dt (1/s)
 *     ode_jac(x, u, p) -> d(dx/dt)/dx (dense)      ode_out(x, u, p) -> y
 *   discrete models (HAMR_DISCRETE_STATES > 0), advanced once per communication step:
 *     disc_x0(u, p) -> x0     disc_step(x, u, p, dt) -> x_next (dt in s)     disc_out(x, u, p) -> y
 *   with HAMR_DISC_STEP_SEES_STEP_END defined, disc_step(x, u, u_end, p, dt) also gets the inputs
 *   at the step's end: within a step they are linear in time (held, ramped or given slopes), so a
 *   linear model can be stepped exactly from the two ends.
 * So a model made of equations needs no C of its own. */
#include <stdlib.h>
#include <string.h>

#include "hamr_vars.h"
#include "hamr_casadi_gen.h"

typedef struct {
    double u[HAMR_N_INPUTS + 1], p[HAMR_N_PARAMS + 1], y[HAMR_N_OUTPUTS + 1];
#if HAMR_DISCRETE_STATES > 0
    double u_end[HAMR_N_INPUTS + 1];
    double xd[HAMR_DISCRETE_STATES], xd_next[HAMR_DISCRETE_STATES];
    HamrCasadiCall step_call;
#endif
    HamrCasadiCall x0_call, out_call;
#if HAMR_N_STATES > 0
    HamrCasadiCall rhs_call, jac_call;
#endif
#ifdef HAMR_ME_JACOBIAN
    HamrCasadiCall me_jac_call; /* Model Exchange: d(dx/dt, y)/d(x, u), for directional derivatives */
#endif
} CasadiModel;

static void gather(HamrInstance *inst, CasadiModel *m, double t) {
    for (int k = 0; k < HAMR_N_INPUTS; ++k) m->u[k] = hamr_input(inst, HAMR_INPUT_VR[k], t);
    for (int k = 0; k < HAMR_N_PARAMS; ++k) m->p[k] = inst->r[HAMR_PARAM_VR[k]];
}

static int scatter_outputs(HamrInstance *inst, CasadiModel *m, double t) {
    for (int k = 0; k < HAMR_N_OUTPUTS; ++k) inst->r[HAMR_OUTPUT_VR[k]] = m->y[k];
    (void)t;
    return 0;
}

static int model_initialize(HamrInstance *inst) {
    CasadiModel *m = (CasadiModel *)calloc(1, sizeof(CasadiModel));
    if (!m) return -1;
    inst->user = m;
    int fail = 0;
#if HAMR_N_STATES > 0
    fail |= hamr_casadi_init(&m->x0_call, ode_x0, ode_x0_work);
    fail |= hamr_casadi_init(&m->rhs_call, ode_rhs, ode_rhs_work);
    fail |= hamr_casadi_init(&m->jac_call, ode_jac, ode_jac_work);
    fail |= hamr_casadi_init(&m->out_call, ode_out, ode_out_work);
#ifdef HAMR_ME_JACOBIAN
    fail |= hamr_casadi_init(&m->me_jac_call, me_jac, me_jac_work);
#endif
#else
    fail |= hamr_casadi_init(&m->x0_call, disc_x0, disc_x0_work);
    fail |= hamr_casadi_init(&m->step_call, disc_step, disc_step_work);
    fail |= hamr_casadi_init(&m->out_call, disc_out, disc_out_work);
#endif
    if (fail) {
        hamr_log_error(inst, "out of memory");
        return -1;
    }
    gather(inst, m, inst->time);
    const double *arg[] = {m->u, m->p};
#if HAMR_N_STATES > 0
    double *res[] = {inst->x};
#else
    double *res[] = {m->xd};
#endif
    if (hamr_casadi_eval(&m->x0_call, arg, res)) {
        hamr_log_error(inst, "initial state could not be computed (check the parameters)");
        return -1;
    }
    return 0;
}

#if HAMR_N_STATES > 0
static int model_derivatives(HamrInstance *inst, double t, const double *x, double *dx) {
    CasadiModel *m = (CasadiModel *)inst->user;
    gather(inst, m, t);
    const double *arg[] = {x, m->u, m->p};
    double *res[] = {dx};
    return hamr_casadi_eval(&m->rhs_call, arg, res);
}

static int model_jacobian(HamrInstance *inst, double t, const double *x, double *jac) {
    CasadiModel *m = (CasadiModel *)inst->user;
    gather(inst, m, t);
    const double *arg[] = {x, m->u, m->p};
    double *res[] = {jac};
    return hamr_casadi_eval(&m->jac_call, arg, res);
}

static int model_outputs(HamrInstance *inst, double t, const double *x) {
    CasadiModel *m = (CasadiModel *)inst->user;
    gather(inst, m, t);
    const double *arg[] = {x, m->u, m->p};
    double *res[] = {m->y};
    if (hamr_casadi_eval(&m->out_call, arg, res)) return -1;
    return scatter_outputs(inst, m, t);
}

#ifdef HAMR_ME_JACOBIAN
static int model_me_jacobian(HamrInstance *inst, const double *x, double *jac) {
    CasadiModel *m = (CasadiModel *)inst->user;
    gather(inst, m, inst->time);
    const double *arg[] = {x, m->u, m->p};
    double *res[] = {jac};
    return hamr_casadi_eval(&m->me_jac_call, arg, res);
}
#endif
#else
static int model_step(HamrInstance *inst, double t, double dt) {
    CasadiModel *m = (CasadiModel *)inst->user;
    gather(inst, m, t);
    double dt_arg = dt;
#ifdef HAMR_DISC_STEP_SEES_STEP_END
    for (int k = 0; k < HAMR_N_INPUTS; ++k) m->u_end[k] = hamr_input(inst, HAMR_INPUT_VR[k], t + dt);
    const double *arg[] = {m->xd, m->u, m->u_end, m->p, &dt_arg};
#else
    const double *arg[] = {m->xd, m->u, m->p, &dt_arg};
#endif
    double *res[] = {m->xd_next};
    if (hamr_casadi_eval(&m->step_call, arg, res)) {
        hamr_log_error(inst, "the step from t = %g s failed", t);
        return -1;
    }
    memcpy(m->xd, m->xd_next, sizeof m->xd);
    return 0;
}

static int model_outputs(HamrInstance *inst, double t, const double *x) {
    (void)x;
    CasadiModel *m = (CasadiModel *)inst->user;
    gather(inst, m, t);
    const double *arg[] = {m->xd, m->u, m->p};
    double *res[] = {m->y};
    if (hamr_casadi_eval(&m->out_call, arg, res)) return -1;
    return scatter_outputs(inst, m, t);
}
#endif

static void model_free(HamrInstance *inst) {
    CasadiModel *m = (CasadiModel *)inst->user;
    if (!m) return;
    hamr_casadi_free(&m->x0_call);
    hamr_casadi_free(&m->out_call);
#if HAMR_N_STATES > 0
    hamr_casadi_free(&m->rhs_call);
    hamr_casadi_free(&m->jac_call);
#ifdef HAMR_ME_JACOBIAN
    hamr_casadi_free(&m->me_jac_call);
#endif
#else
    hamr_casadi_free(&m->step_call);
#endif
    free(m);
    inst->user = NULL;
}

const HamrModelInfo HAMR_MODEL = {
    HAMR_MODEL_COMMON,
    .initialize = model_initialize,
#if HAMR_N_STATES > 0
    .derivatives = model_derivatives,
    .jacobian = model_jacobian,
#ifdef HAMR_ME_JACOBIAN
    .me_jacobian = model_me_jacobian,
#endif
#else
    .step = model_step,
#endif
    .outputs = model_outputs,
    .free_model = model_free,
};
