/* hamr_implicit_model.c - model hooks for FMUs that advance by implicit steps solved in C.
 *
 * The FMU's CasADi-generated code provides, with x the discrete state, u the real inputs and p
 * the real parameters (declaration order):
 *   imp_x0(u, p) -> x0
 *   imp_setup(x, u, p, h) -> (z0, par)       predictor and the residual's parameters for a step h
 *   imp_residual(z, par) -> r                the step's equations r(z) = 0
 *   imp_jacobian(z, par) -> dr/dz (dense)
 *   imp_finish(x, z, par) -> x_next
 *   disc_out(x, u, p) -> y
 * Each communication step is split into `substeps` (integer parameter) steps; each is solved by
 * Newton's method with a backtracking line search on |r|_inf (robust where contact friction
 * changes direction: plain Newton cycles there).  A step that still fails is split in two,
 * recursively, before the FMU reports an error. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "hamr_vars.h"
#include "hamr_casadi_gen.h"

#ifndef HAMR_NEWTON_TOL
#define HAMR_NEWTON_TOL 1e-10
#endif
#define MAX_ITER 60
#define MAX_SPLIT 8

typedef struct {
    double u[HAMR_N_INPUTS + 1], p[HAMR_N_PARAMS + 1], y[HAMR_N_OUTPUTS + 1];
    double x[HAMR_DISCRETE_STATES], x_next[HAMR_DISCRETE_STATES];
    double z[HAMR_N_UNKNOWNS], z_try[HAMR_N_UNKNOWNS], dz[HAMR_N_UNKNOWNS];
    double r[HAMR_N_UNKNOWNS], r_try[HAMR_N_UNKNOWNS];
    double jac[HAMR_N_UNKNOWNS * HAMR_N_UNKNOWNS];
    double par[HAMR_N_PARAMETERS_IMPLICIT];
    int pivot[HAMR_N_UNKNOWNS];
    HamrCasadiCall x0_call, setup_call, res_call, jac_call, finish_call, out_call;
    long long newton_iterations, jacobians, steps, splits;
    int stale; /* the factored Jacobian should be refreshed */
} ImplicitModel;

static double norm_inf(const double *v, int n) {
    double m = 0;
    for (int k = 0; k < n; ++k) {
        double a = fabs(v[k]);
        if (!(a <= m)) m = a; /* NaN propagates */
    }
    return m;
}

/* In-place LU with partial pivoting of the column-major n x n matrix a (P a = L U). */
static int lu_factor(double *a, int *piv, int n) {
    for (int k = 0; k < n; ++k) {
        int p = k;
        double best = fabs(a[k + k * n]);
        for (int i = k + 1; i < n; ++i)
            if (fabs(a[i + k * n]) > best) best = fabs(a[i + k * n]), p = i;
        if (!(best > 0)) return -1;
        piv[k] = p;
        if (p != k)
            for (int j = 0; j < n; ++j) {
                double t = a[k + j * n];
                a[k + j * n] = a[p + j * n];
                a[p + j * n] = t;
            }
        for (int i = k + 1; i < n; ++i) {
            double f = a[i + k * n] /= a[k + k * n];
            if (f != 0)
                for (int j = k + 1; j < n; ++j) a[i + j * n] -= f * a[k + j * n];
        }
    }
    return 0;
}

/* Solve a x = b with the factors of lu_factor; b is overwritten by x. */
static void lu_solve(const double *a, const int *piv, double *b, int n) {
    for (int k = 0; k < n; ++k) { /* P b: the row swaps in the order they were made */
        double t = b[k];
        b[k] = b[piv[k]];
        b[piv[k]] = t;
    }
    for (int k = 0; k < n; ++k)
        for (int i = k + 1; i < n; ++i) b[i] -= a[i + k * n] * b[k];
    for (int k = n - 1; k >= 0; --k) {
        for (int j = k + 1; j < n; ++j) b[k] -= a[k + j * n] * b[j];
        b[k] /= a[k + k * n];
    }
}

static int fresh_enough(const ImplicitModel *m) { return !m->stale; }

static int residual(ImplicitModel *m, const double *z, double *r) {
    const double *arg[] = {z, m->par};
    double *res[] = {r};
    return hamr_casadi_eval(&m->res_call, arg, res);
}

/* One implicit step of size h from m->x into m->x_next; 0 on convergence. */
static int solve_step(ImplicitModel *m, double h) {
    const int n = HAMR_N_UNKNOWNS;
    double h_arg = h;
    m->stale = 1; /* a new step: a new Jacobian */
    {
        const double *arg[] = {m->x, m->u, m->p, &h_arg};
        double *res[] = {m->z, m->par};
        if (hamr_casadi_eval(&m->setup_call, arg, res)) return -1;
    }
    if (residual(m, m->z, m->r)) return -1;
    double norm = norm_inf(m->r, n);
    /* Newton with a Jacobian kept while it works (the step's Jacobian changes little between
       iterations: one evaluation and factorisation usually serves the whole step), refreshed
       when the residual stops falling fast, and a backtracking line search on |r|_inf. */
    int fresh = 0;
    for (int it = 0; it < MAX_ITER && !(norm < HAMR_NEWTON_TOL); ++it) {
        m->newton_iterations++;
        if (it == 0 || !fresh_enough(m)) {
            const double *arg[] = {m->z, m->par};
            double *res[] = {m->jac};
            if (hamr_casadi_eval(&m->jac_call, arg, res)) return -1;
            if (lu_factor(m->jac, m->pivot, n)) return -1;
            fresh = 1;
            m->jacobians++;
        }
        for (int k = 0; k < n; ++k) m->dz[k] = -m->r[k];
        lu_solve(m->jac, m->pivot, m->dz, n);
        double alpha = 1.0, trial = INFINITY;
        for (int ls = 0; ls < 12; ++ls, alpha *= 0.5) {
            for (int k = 0; k < n; ++k) m->z_try[k] = m->z[k] + alpha * m->dz[k];
            if (residual(m, m->z_try, m->r_try)) return -1;
            trial = norm_inf(m->r_try, n);
            if (trial <= (1.0 - 1e-4 * alpha) * norm) break;
        }
        if (!(trial < INFINITY)) return -1;
        if (!(trial <= 0.25 * norm)) {
            if (!fresh && !(trial < norm)) { /* an old Jacobian that no longer descends: refresh, retry */
                m->stale = 1;
                continue;
            }
            m->stale = 1; /* slow: refresh for the next iteration */
        } else {
            m->stale = 0;
        }
        fresh = 0;
        memcpy(m->z, m->z_try, sizeof m->z);
        memcpy(m->r, m->r_try, sizeof m->r);
        norm = trial;
    }
    if (!(norm < HAMR_NEWTON_TOL)) return -1;
    const double *arg[] = {m->x, m->z, m->par};
    double *res[] = {m->x_next};
    if (hamr_casadi_eval(&m->finish_call, arg, res)) return -1;
    m->steps++;
    return 0;
}

/* Advance m->x by h, splitting the step where Newton does not converge. */
static int advance(ImplicitModel *m, double h, int depth) {
    double saved[HAMR_DISCRETE_STATES];
    memcpy(saved, m->x, sizeof saved);
    if (solve_step(m, h) == 0) {
        memcpy(m->x, m->x_next, sizeof m->x);
        return 0;
    }
    memcpy(m->x, saved, sizeof saved);
    if (depth >= MAX_SPLIT) return -1;
    m->splits++;
    return advance(m, 0.5 * h, depth + 1) || advance(m, 0.5 * h, depth + 1);
}

static void gather(HamrInstance *inst, ImplicitModel *m, double t) {
    for (int k = 0; k < HAMR_N_INPUTS; ++k) m->u[k] = hamr_input(inst, HAMR_INPUT_VR[k], t);
    for (int k = 0; k < HAMR_N_PARAMS; ++k) m->p[k] = inst->r[HAMR_PARAM_VR[k]];
}

static int model_initialize(HamrInstance *inst) {
    ImplicitModel *m = (ImplicitModel *)calloc(1, sizeof(ImplicitModel));
    if (!m) return -1;
    inst->user = m;
    if (inst->i[VR_SUBSTEPS] < 1) {
        hamr_log_error(inst, "substeps must be >= 1, got %d", inst->i[VR_SUBSTEPS]);
        return -1;
    }
    int fail = hamr_casadi_init(&m->x0_call, imp_x0, imp_x0_work);
    fail |= hamr_casadi_init(&m->setup_call, imp_setup, imp_setup_work);
    fail |= hamr_casadi_init(&m->res_call, imp_residual, imp_residual_work);
    fail |= hamr_casadi_init(&m->jac_call, imp_jacobian, imp_jacobian_work);
    fail |= hamr_casadi_init(&m->finish_call, imp_finish, imp_finish_work);
    fail |= hamr_casadi_init(&m->out_call, disc_out, disc_out_work);
    if (fail) {
        hamr_log_error(inst, "out of memory");
        return -1;
    }
    gather(inst, m, inst->time);
    const double *arg[] = {m->u, m->p};
    double *res[] = {m->x};
    return hamr_casadi_eval(&m->x0_call, arg, res);
}

static int model_step(HamrInstance *inst, double t, double dt) {
    ImplicitModel *m = (ImplicitModel *)inst->user;
    gather(inst, m, t); /* inputs held over the communication step */
    int n = inst->i[VR_SUBSTEPS];
    for (int k = 0; k < n; ++k) {
        if (advance(m, dt / n, 0)) {
            hamr_log_error(inst, "the implicit step did not converge between t = %.6g s and %.6g s, even split %d times",
                           t, t + dt, MAX_SPLIT);
            return -1;
        }
    }
    return 0;
}

static int model_outputs(HamrInstance *inst, double t, const double *x_unused) {
    (void)x_unused;
    ImplicitModel *m = (ImplicitModel *)inst->user;
    gather(inst, m, t);
    const double *arg[] = {m->x, m->u, m->p};
    double *res[] = {m->y};
    if (hamr_casadi_eval(&m->out_call, arg, res)) return -1;
    for (int k = 0; k < HAMR_N_OUTPUTS; ++k) inst->r[HAMR_OUTPUT_VR[k]] = m->y[k];
#ifdef VR_NEWTON_ITERATIONS
    inst->r[VR_NEWTON_ITERATIONS] = (double)m->newton_iterations;
    inst->r[VR_STEP_SPLITS] = (double)m->splits;
#endif
    return 0;
}

static void model_free(HamrInstance *inst) {
    ImplicitModel *m = (ImplicitModel *)inst->user;
    if (!m) return;
    hamr_casadi_free(&m->x0_call);
    hamr_casadi_free(&m->setup_call);
    hamr_casadi_free(&m->res_call);
    hamr_casadi_free(&m->jac_call);
    hamr_casadi_free(&m->finish_call);
    hamr_casadi_free(&m->out_call);
    free(m);
    inst->user = NULL;
}

const HamrModelInfo HAMR_MODEL = {
    HAMR_MODEL_COMMON,
    .initialize = model_initialize,
    .step = model_step,
    .outputs = model_outputs,
    .free_model = model_free,
};
