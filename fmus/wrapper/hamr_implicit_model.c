/* hamr_implicit_model.c - model hooks for FMUs that advance by implicit steps solved in C.
 *
 * The FMU's CasADi-generated code provides, with x the discrete state, u the real inputs and p
 * the real parameters (declaration order):
 *   imp_x0(u, p) -> x0
 *   imp_setup(x, u, p, h, z_last, x_last) -> (z0, par)   predictor and the residual's parameters for
 *                                            a step h (z_last: the last step's solution, x_last the state
 *                                            before it; zero before the first)
 *   imp_residual(z, par) -> r                the step's equations r(z) = 0
 *   imp_jacobian(z, par) -> dr/dz (dense)
 *   imp_finish(x, z, par) -> x_next
 *   disc_out(x, u, p) -> y
 * Each communication step is split into `substeps` (integer parameter) steps; each is solved by
 * Newton's method with a backtracking line search on |r|_inf (robust where contact friction
 * changes direction: plain Newton cycles there).  A step that still fails is split in two,
 * recursively, before the FMU reports an error. */
/* The Newton iteration and its block LU are a small share of the code and most of the time
 * outside the generated functions: they are optimised fully whatever the level the (large)
 * generated code is compiled at. */
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("O3")
#endif
#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "hamr_vars.h"
#include "hamr_casadi_gen.h"

#ifndef HAMR_NEWTON_TOL
#define HAMR_NEWTON_TOL 1e-10
#endif
#define MAX_ITER 60
#ifndef HAMR_SLOW_NEWTON
#define HAMR_SLOW_NEWTON 0.25 /* a residual falling slower than this asks for a fresh Jacobian */
#endif
#define MAX_SPLIT 8
/* Far from the world's origin (a long walk: metres) the residual cannot reach HAMR_NEWTON_TOL: its
 * last bits come from the world positions' (a foot's velocity is the difference of two positions
 * ~1000 mm), and Newton then wanders at that floor until the step fails.  A residual below
 * HAMR_NEWTON_FLOOR per metre of the largest unknown (mm: the floor grows with the positions' last
 * bits; never below HAMR_NEWTON_FLOOR) whose Newton step (fresh Jacobian) is within rounding of the
 * unknowns is converged too: no iteration could improve it.  Near the origin Newton gets below the
 * tolerance first, so the results there are unchanged to the bit. */
#ifndef HAMR_NEWTON_FLOOR
#define HAMR_NEWTON_FLOOR (100 * HAMR_NEWTON_TOL)
#endif
#define ROUNDING_STEP (16 * DBL_EPSILON) /* a Newton step this small relative to max |z| changes nothing */

typedef struct {
    double u[HAMR_N_INPUTS + 1], p[HAMR_N_PARAMS + 1], y[HAMR_N_OUTPUTS + 1];
    double x[HAMR_DISCRETE_STATES], x_next[HAMR_DISCRETE_STATES], x_last[HAMR_DISCRETE_STATES];
    double z[HAMR_N_UNKNOWNS], z_try[HAMR_N_UNKNOWNS], dz[HAMR_N_UNKNOWNS], z_last[HAMR_N_UNKNOWNS];
    double r[HAMR_N_UNKNOWNS], r_try[HAMR_N_UNKNOWNS];
    double jac[HAMR_N_UNKNOWNS * HAMR_N_UNKNOWNS];
    double par[HAMR_N_PARAMETERS_IMPLICIT];
    int pivot[HAMR_N_UNKNOWNS];
    HamrCasadiCall x0_call, setup_call, res_call, jac_call, finish_call, out_call;
    long long newton_iterations, jacobians, steps, splits, floor_steps;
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

/* The step's Jacobian is bordered block-diagonal when the model orders its unknowns so:
 * HAMR_ARROW_BLOCKS diagonal blocks of HAMR_ARROW_BLOCK unknowns that couple only to themselves
 * and to the last HAMR_ARROW_BORDER unknowns (for the mechanics: each leg's coordinates and loop
 * multipliers, then the chassis, through which alone the legs interact):
 *
 *     [ D_1          C_1 ]
 *     [      ...     ... ]      factored as D_b = L_b U_b (pivoting within the block), X_b = D_b^-1 C_b,
 *     [          D_B C_B ]      and the Schur complement S - sum R_b X_b (pivoting within the border).
 *     [ R_1  ... R_B S   ]
 *
 * That is exact (the same solution as dense LU, up to rounding) and costs B (s^3/3 + 2 s^2 m) +
 * m^3/3 instead of n^3/3: 5x fewer operations for 4 legs of 14 around a chassis of 6.  Without
 * the macros the whole matrix is the border: dense LU. */
#ifndef HAMR_ARROW_BLOCKS
#define HAMR_ARROW_BLOCKS 0
#define HAMR_ARROW_BLOCK 0
#define HAMR_ARROW_BORDER HAMR_N_UNKNOWNS
#endif
#if HAMR_ARROW_BLOCKS * HAMR_ARROW_BLOCK + HAMR_ARROW_BORDER != HAMR_N_UNKNOWNS
#error "the Jacobian's blocks and border must add up to HAMR_N_UNKNOWNS"
#endif
#define N_ (HAMR_N_UNKNOWNS)
#define BORDER0 (HAMR_ARROW_BLOCKS * HAMR_ARROW_BLOCK) /* the border's first row and column */

/* In-place LU with partial pivoting of the n x n diagonal block at (off, off) of the column-major
 * N_ x N_ matrix a; each row swap is applied to the block's columns and to the border's (the
 * rest of those rows is zero).  piv[off + k] is the row swapped with row off + k. */
static int lu_factor_block(double *a, int off, int n, int *piv) {
    const int end = off + n;
    for (int k = off; k < end; ++k) {
        int p = k;
        double best = fabs(a[k + k * N_]);
        for (int i = k + 1; i < end; ++i)
            if (fabs(a[i + k * N_]) > best) best = fabs(a[i + k * N_]), p = i;
        if (!(best > 0)) return -1;
        piv[k] = p;
        if (p != k) {
            for (int j = off; j < end; ++j) {
                double t = a[k + j * N_];
                a[k + j * N_] = a[p + j * N_];
                a[p + j * N_] = t;
            }
            if (off < BORDER0)
                for (int j = BORDER0; j < N_; ++j) {
                    double t = a[k + j * N_];
                    a[k + j * N_] = a[p + j * N_];
                    a[p + j * N_] = t;
                }
        }
        const double inv = 1.0 / a[k + k * N_];
        for (int i = k + 1; i < end; ++i) a[i + k * N_] *= inv;
        for (int j = k + 1; j < end; ++j) { /* column by column: contiguous in memory */
            const double f = a[k + j * N_];
            if (f != 0)
                for (int i = k + 1; i < end; ++i) a[i + j * N_] -= a[i + k * N_] * f;
        }
    }
    return 0;
}

/* The row swaps of rows off .. end-1, in the order they were made, applied to b. */
static void swap_rows(const int *piv, int off, int end, double *b) {
    for (int k = off; k < end; ++k) {
        double t = b[k];
        b[k] = b[piv[k]];
        b[piv[k]] = t;
    }
}

/* Solve with the factors of the block at (off, off): b[off .. off+n) is overwritten by the
 * solution (b indexed like the matrix's rows). */
static void lu_solve_block(const double *a, int off, int n, const int *piv, double *b) {
    const int end = off + n;
    swap_rows(piv, off, end, b);
    for (int k = off; k < end; ++k)
        for (int i = k + 1; i < end; ++i) b[i] -= a[i + k * N_] * b[k];
    for (int k = end - 1; k >= off; --k) {
        b[k] /= a[k + k * N_];
        for (int i = off; i < k; ++i) b[i] -= a[i + k * N_] * b[k];
    }
}

/* The triangular solves below are short (blocks of 14) and each is one chain of dependent
 * operations (a division, then the updates that use its result, then the next division), so they
 * are run in lockstep over independent right-hand sides: the border's columns in lu_factor, the
 * legs' blocks in lu_solve.  Every element sees the same operations in the same order as one
 * solve at a time, so the result is the same to the bit; the processor overlaps the chains. */

/* X_b = D_b^-1 C_b in place of the border columns' rows of block b (its pivots already applied). */
static void solve_border_columns(double *a, int off) {
    const int end = off + HAMR_ARROW_BLOCK;
    for (int k = off; k < end; ++k)
        for (int j = BORDER0; j < N_; ++j) {
            double *x = a + j * N_;
            const double xk = x[k];
            for (int i = k + 1; i < end; ++i) x[i] -= a[i + k * N_] * xk;
        }
    for (int k = end - 1; k >= off; --k)
        for (int j = BORDER0; j < N_; ++j) {
            double *x = a + j * N_;
            x[k] /= a[k + k * N_];
            const double xk = x[k];
            for (int i = off; i < k; ++i) x[i] -= a[i + k * N_] * xk;
        }
}

/* y_b = D_b^-1 b_b for every leg's block at once (the row swaps first, in the order they were made). */
static void solve_blocks(const double *a, const int *piv, double *b) {
    swap_rows(piv, 0, BORDER0, b); /* each block's swaps stay within the block */
    for (int kk = 0; kk < HAMR_ARROW_BLOCK; ++kk)
        for (int b_ = 0; b_ < HAMR_ARROW_BLOCKS; ++b_) {
            const int off = b_ * HAMR_ARROW_BLOCK, k = off + kk;
            const double bk = b[k];
            for (int i = k + 1; i < off + HAMR_ARROW_BLOCK; ++i) b[i] -= a[i + k * N_] * bk;
        }
    for (int kk = HAMR_ARROW_BLOCK - 1; kk >= 0; --kk)
        for (int b_ = 0; b_ < HAMR_ARROW_BLOCKS; ++b_) {
            const int off = b_ * HAMR_ARROW_BLOCK, k = off + kk;
            b[k] /= a[k + k * N_];
            const double bk = b[k];
            for (int i = off; i < k; ++i) b[i] -= a[i + k * N_] * bk;
        }
}

/* Factor the bordered block-diagonal matrix a in place (see above). */
static int lu_factor(double *a, int *piv) {
    for (int b = 0; b < HAMR_ARROW_BLOCKS; ++b) {
        const int off = b * HAMR_ARROW_BLOCK;
        if (lu_factor_block(a, off, HAMR_ARROW_BLOCK, piv)) return -1;
        solve_border_columns(a, off); /* X_b = D_b^-1 C_b, in place of C_b */
        for (int j = BORDER0; j < N_; ++j) /* S -= R_b X_b */
            for (int k = off; k < off + HAMR_ARROW_BLOCK; ++k) {
                const double x = a[k + j * N_];
                if (x != 0)
                    for (int i = BORDER0; i < N_; ++i) a[i + j * N_] -= a[i + k * N_] * x;
            }
    }
    return lu_factor_block(a, BORDER0, HAMR_ARROW_BORDER, piv);
}

/* Solve a x = b with the factors of lu_factor; b is overwritten by x. */
static void lu_solve(const double *a, const int *piv, double *b) {
    solve_blocks(a, piv, b);
    for (int k = 0; k < BORDER0; ++k) /* b_border -= R_b y_b, block after block */
        for (int i = BORDER0; i < N_; ++i) b[i] -= a[i + k * N_] * b[k];
    lu_solve_block(a, BORDER0, HAMR_ARROW_BORDER, piv, b); /* the border's unknowns */
    for (int j = BORDER0; j < N_; ++j) /* x_b = y_b - X_b x_border */
        for (int k = 0; k < BORDER0; ++k) b[k] -= a[k + j * N_] * b[j];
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
    m->stale = 1; /* a new step: a new Jacobian (one kept across steps cost more iterations and
                     in a replayed walk led Newton to a root that the next step could not leave) */
    {
        const double *arg[] = {m->x, m->u, m->p, &h_arg, m->z_last, m->x_last};
        double *res[] = {m->z, m->par};
        if (hamr_casadi_eval(&m->setup_call, arg, res)) return -1;
    }
    if (residual(m, m->z, m->r)) return -1;
    double norm = norm_inf(m->r, n);
    /* Newton with a Jacobian kept while it works (the step's Jacobian changes little between
       iterations: one evaluation and factorisation usually serves the whole step), refreshed
       when the residual stops falling fast, and a backtracking line search on |r|_inf. */
    int fresh = 0, at_floor = 0;
    for (int it = 0; it < MAX_ITER && !(norm < HAMR_NEWTON_TOL); ++it) {
        m->newton_iterations++;
        if (!fresh_enough(m)) {
            const double *arg[] = {m->z, m->par};
            double *res[] = {m->jac};
            if (hamr_casadi_eval(&m->jac_call, arg, res)) return -1;
            if (lu_factor(m->jac, m->pivot)) return -1;
            fresh = 1;
            m->jacobians++;
        }
        for (int k = 0; k < n; ++k) m->dz[k] = -m->r[k];
        lu_solve(m->jac, m->pivot, m->dz);
        if (fresh) { /* converged to the rounding of the unknowns? (see HAMR_NEWTON_FLOOR) */
            const double size = norm_inf(m->z, n);
            if (norm < HAMR_NEWTON_FLOOR * fmax(1.0, 1e-3 * size) && norm_inf(m->dz, n) <= ROUNDING_STEP * size) {
                at_floor = 1;
                break;
            }
        }
        double alpha = 1.0, trial = INFINITY;
        for (int ls = 0; ls < 12; ++ls, alpha *= 0.5) {
            for (int k = 0; k < n; ++k) m->z_try[k] = m->z[k] + alpha * m->dz[k];
            if (residual(m, m->z_try, m->r_try)) return -1;
            trial = norm_inf(m->r_try, n);
            if (trial <= (1.0 - 1e-4 * alpha) * norm) break;
        }
        if (!(trial <= HAMR_SLOW_NEWTON * norm)) {
            if (!fresh && !(trial < norm)) { /* an old Jacobian that no longer descends: refresh, retry */
                m->stale = 1;
                continue;
            }
            if (!(trial < INFINITY)) return -1;
            m->stale = 1; /* slow: refresh for the next iteration */
        } else {
            m->stale = 0;
        }
        fresh = 0;
        memcpy(m->z, m->z_try, sizeof m->z);
        memcpy(m->r, m->r_try, sizeof m->r);
        norm = trial;
    }
    if (!(norm < HAMR_NEWTON_TOL) && !at_floor) return -1;
    if (at_floor) m->floor_steps++;
    const double *arg[] = {m->x, m->z, m->par};
    double *res[] = {m->x_next};
    if (hamr_casadi_eval(&m->finish_call, arg, res)) return -1;
    memcpy(m->z_last, m->z, sizeof m->z);
    m->steps++;
    return 0;
}

/* Advance m->x by h, splitting the step where Newton does not converge. */
static int advance(ImplicitModel *m, double h, int depth) {
    double saved[HAMR_DISCRETE_STATES];
    memcpy(saved, m->x, sizeof saved);
    if (solve_step(m, h) == 0) {
        memcpy(m->x_last, m->x, sizeof m->x);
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
    inst->r[VR_JACOBIAN_EVALUATIONS] = (double)m->jacobians;
#endif
#ifdef VR_FLOOR_STEPS
    inst->r[VR_FLOOR_STEPS] = (double)m->floor_steps;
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
