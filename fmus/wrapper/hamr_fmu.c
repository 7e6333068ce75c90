/* hamr_fmu.c - the model- and version-independent core of every hamr-cosim FMU: instances, the
 * Co-Simulation state machine, get/set, input interpolation and the time integration of a step.
 * See hamr_fmu.h; the FMI 2.0 and 3.0 calls are thin layers over it (hamr_fmi2.c, hamr_fmi3.c),
 * so both versions of an FMU compute the same thing from the same code. */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "hamr_fmu.h"

#if HAMR_WITH_CVODE
#include <cvode/cvode.h>
#include <nvector/nvector_serial.h>
#include <sundials/sundials_context.h>
#include <sunlinsol/sunlinsol_dense.h>
#include <sunmatrix/sunmatrix_dense.h>
#endif

/* ------------------------------------------------------------------ logging */
static void hamr_log(HamrInstance *inst, HamrStatus status, const char *category, const char *fmt, va_list ap) {
    if (!inst->logger || !(inst->logging_on || status >= HAMR_STATUS_WARNING)) return;
    char message[1024];
    vsnprintf(message, sizeof message, fmt, ap);
    inst->logger(inst, status, category, message);
}

void hamr_log_error(HamrInstance *inst, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    hamr_log(inst, HAMR_STATUS_ERROR, "logStatusError", fmt, ap);
    va_end(ap);
}

void hamr_log_info(HamrInstance *inst, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    hamr_log(inst, HAMR_STATUS_OK, "logAll", fmt, ap);
    va_end(ap);
}

/* ------------------------------------------------------------------ helpers */
static char *dup_string(const char *s) {
    if (!s) s = "";
    size_t n = strlen(s) + 1;
    char *d = (char *)malloc(n);
    if (d) memcpy(d, s, n);
    return d;
}

static int input_slot(const HamrInstance *inst, int vr) {
    const HamrModelInfo *m = inst->info;
    for (int k = 0; k < m->n_real_inputs; ++k)
        if (m->real_input_vr[k] == vr) return k;
    return -1;
}

double hamr_input(const HamrInstance *inst, int vr, double t) {
    int k = input_slot(inst, vr);
    if (k < 0) return inst->r[vr];
    return inst->r_input_at_step[k] + inst->r_input_der[k] * (t - inst->time);
}

/* ------------------------------------------------------------------ CasADi calls */
int hamr_casadi_init(HamrCasadiCall *call, hamr_casadi_fn fn, hamr_casadi_work_fn work) {
    long long int n_arg, n_res, n_iw, n_w;
    work(&n_arg, &n_res, &n_iw, &n_w);
    call->fn = fn;
    call->iw = (long long int *)calloc((size_t)n_iw + 1, sizeof(long long int));
    call->w = (double *)calloc((size_t)n_w + 1, sizeof(double));
    call->arg = (const double **)calloc((size_t)n_arg + 1, sizeof(double *));
    call->res = (double **)calloc((size_t)n_res + 1, sizeof(double *));
    call->n_arg = (int)n_arg;
    call->n_res = (int)n_res;
    return (call->iw && call->w && call->arg && call->res) ? 0 : -1;
}

int hamr_casadi_eval(HamrCasadiCall *call, const double **arg, double **res) {
    for (int k = 0; k < call->n_arg; ++k) call->arg[k] = arg[k];
    for (int k = 0; k < call->n_res; ++k) call->res[k] = res[k];
    return call->fn(call->arg, call->res, call->iw, call->w, 0);
}

void hamr_casadi_free(HamrCasadiCall *call) {
    free(call->iw);
    free(call->w);
    free(call->arg);
    free(call->res);
    memset(call, 0, sizeof *call);
}

/* ------------------------------------------------------------------ CVODE */
#if HAMR_WITH_CVODE
typedef struct {
    SUNContext ctx;
    void *mem;
    N_Vector y;
    SUNMatrix A;
    SUNLinearSolver LS;
    /* where the last step ended: its time, states and inputs, to tell a continuation from a jump */
    int has_history;
    double t_end;
    double *x_end, *u_end;
} Integrator;

static int cv_rhs(sunrealtype t, N_Vector y, N_Vector yd, void *user) {
    HamrInstance *inst = (HamrInstance *)user;
    return inst->info->derivatives(inst, t, NV_DATA_S(y), NV_DATA_S(yd)) ? -1 : 0;
}

static int cv_jac(sunrealtype t, N_Vector y, N_Vector fy, SUNMatrix J, void *user, N_Vector t1, N_Vector t2, N_Vector t3) {
    (void)fy; (void)t1; (void)t2; (void)t3;
    HamrInstance *inst = (HamrInstance *)user;
    return inst->info->jacobian(inst, t, NV_DATA_S(y), SM_DATA_D(J)) ? -1 : 0; /* dense is column-major */
}

static void cv_error(int code, const char *module, const char *function, char *msg, void *user) {
    (void)module;
    hamr_log_error((HamrInstance *)user, "CVODE %s (%d): %s", function, code, msg);
}

static int integrator_create(HamrInstance *inst) {
    const HamrModelInfo *m = inst->info;
    Integrator *it = (Integrator *)calloc(1, sizeof(Integrator));
    if (!it) return -1;
    inst->integrator = it; /* owned from here, so a failure below is freed with the instance */
    if (SUNContext_Create(NULL, &it->ctx)) return -1;
    it->y = N_VNew_Serial(m->n_states, it->ctx);
    it->x_end = (double *)calloc((size_t)m->n_states, sizeof(double));
    it->u_end = (double *)calloc((size_t)m->n_real_inputs + 1, sizeof(double));
    if (!it->y || !it->x_end || !it->u_end) return -1;
    for (int k = 0; k < m->n_states; ++k) NV_Ith_S(it->y, k) = inst->x[k];
    it->mem = CVodeCreate(CV_BDF, it->ctx);
    if (!it->mem || CVodeInit(it->mem, cv_rhs, inst->time, it->y)) return -1;
    CVodeSetUserData(it->mem, inst);
    CVodeSetErrHandlerFn(it->mem, cv_error, inst);
    CVodeSStolerances(it->mem, m->rel_tol, m->abs_tol);
    CVodeSetMaxNumSteps(it->mem, 100000);
    if (m->max_internal_step > 0) CVodeSetMaxStep(it->mem, m->max_internal_step);
    it->A = SUNDenseMatrix(m->n_states, m->n_states, it->ctx);
    it->LS = SUNLinSol_Dense(it->y, it->A, it->ctx);
    if (!it->A || !it->LS || CVodeSetLinearSolver(it->mem, it->LS, it->A)) return -1;
    if (m->jacobian) CVodeSetJacFn(it->mem, cv_jac);
    return 0;
}

static void integrator_free(HamrInstance *inst) {
    Integrator *it = (Integrator *)inst->integrator;
    if (!it) return;
    if (it->mem) CVodeFree(&it->mem);
    SUNLinSolFree(it->LS);
    SUNMatDestroy(it->A);
    if (it->y) N_VDestroy(it->y);
    free(it->x_end);
    free(it->u_end);
    if (it->ctx) SUNContext_Free(&it->ctx);
    free(it);
    inst->integrator = NULL;
}

/* A step continues the last one when it starts where that one ended, from the same states, with
 * inputs that did not jump (a ramped or continuously sloped drive): CVODE then keeps its history
 * and step size.  Anything else (a held input that changed, states set, a first step) restarts it,
 * as its history would be wrong across the jump.  The tolerance absorbs the rounding of a ramp's
 * end, prev + (now - prev) / dt * dt. */
static int integrator_continues(const HamrInstance *inst, const Integrator *it) {
    const HamrModelInfo *m = inst->info;
    if (!it->has_history || inst->time != it->t_end) return 0;
    if (memcmp(it->x_end, inst->x, sizeof(double) * (size_t)m->n_states)) return 0;
    for (int k = 0; k < m->n_real_inputs; ++k) {
        double now = hamr_input(inst, m->real_input_vr[k], inst->time);
        if (fabs(now - it->u_end[k]) > 1e-12 * (1 + fabs(now))) return 0;
    }
    return 1;
}

/* Integrate to t_end. */
static int integrator_advance(HamrInstance *inst, double t_end) {
    Integrator *it = (Integrator *)inst->integrator;
    const HamrModelInfo *m = inst->info;
    if (!integrator_continues(inst, it)) {
        for (int k = 0; k < m->n_states; ++k) NV_Ith_S(it->y, k) = inst->x[k];
        if (CVodeReInit(it->mem, inst->time, it->y)) return -1;
    }
    it->has_history = 0;
    CVodeSetStopTime(it->mem, t_end);
    sunrealtype t_reached = inst->time;
    int flag = CVode(it->mem, t_end, it->y, &t_reached, CV_NORMAL);
    if (flag < 0) return -1;
    for (int k = 0; k < m->n_states; ++k) inst->x[k] = NV_Ith_S(it->y, k);
    memcpy(it->x_end, inst->x, sizeof(double) * (size_t)m->n_states);
    for (int k = 0; k < m->n_real_inputs; ++k) it->u_end[k] = hamr_input(inst, m->real_input_vr[k], t_end);
    it->t_end = t_end;
    it->has_history = 1;
    return 0;
}
#else
static int integrator_create(HamrInstance *inst) { (void)inst; return -1; }
static void integrator_free(HamrInstance *inst) { (void)inst; }
static int integrator_advance(HamrInstance *inst, double t_end) { (void)inst; (void)t_end; return -1; }
#endif

/* ------------------------------------------------------------------ state machine */
static const char *state_name(HamrState state) {
    switch (state) {
    case HAMR_INSTANTIATED: return "instantiated";
    case HAMR_INITIALIZATION_MODE: return "initialization mode";
    case HAMR_STEP_COMPLETE: return "step mode";
    case HAMR_TERMINATED: return "terminated";
    case HAMR_ERROR: return "error";
    case HAMR_FATAL: return "fatal";
    case HAMR_EVENT_MODE: return "event mode";
    case HAMR_CONTINUOUS_TIME_MODE: return "continuous-time mode";
    }
    return "unknown";
}

/* The instance failed (the reason is logged): after an error only getters, reset and
 * freeing the instance are legal; fatal stays fatal. */
static HamrStatus failed(HamrInstance *inst) {
    if (inst->state != HAMR_FATAL) inst->state = HAMR_ERROR;
    return HAMR_STATUS_ERROR;
}

HamrStatus hamr_fail(HamrInstance *inst, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    hamr_log(inst, HAMR_STATUS_ERROR, "logStatusError", fmt, ap);
    va_end(ap);
    return failed(inst);
}

int hamr_begin(HamrInstance *inst, const char *function, unsigned states) {
    if (inst->state & states) return 1;
    char legal[160] = "";
    for (unsigned bit = HAMR_INSTANTIATED; bit <= HAMR_CONTINUOUS_TIME_MODE; bit <<= 1) {
        if (!(states & bit)) continue;
        if (*legal) strncat(legal, ", ", sizeof legal - strlen(legal) - 1);
        strncat(legal, state_name((HamrState)bit), sizeof legal - strlen(legal) - 1);
    }
    hamr_fail(inst, "%s is not allowed in state %s (only in: %s)", function, state_name(inst->state), legal);
    return 0;
}

/* The start of every call on an instance: a NULL instance cannot even log. */
#define BEGIN_CALL(states)                                                   \
    if (!inst) return HAMR_STATUS_ERROR;                                    \
    if (!hamr_begin(inst, function, (states))) return HAMR_STATUS_ERROR

static const char *const KIND_NAME[] = {"an input", "a fixed parameter", "a tunable parameter", "calculated (an output or local)"};

/* The master's value reference of the core's `vr` of `type` ("Real", "Integer", "String"). */
static unsigned int shown(const HamrInstance *inst, const char *type, unsigned int vr) {
    return vr + inst->vr_offset[type[0] == 'R' ? 0 : type[0] == 'I' ? 1 : 2];
}

static int in_range(HamrInstance *inst, const char *function, const char *type, unsigned int vr, int n) {
    if ((int)vr >= 0 && (int)vr < n) return 1;
    hamr_fail(inst, "%s: value reference %u is out of range (this FMU has %d %s variables)", function,
              shown(inst, type, vr), n, type);
    return 0;
}

/* Before and in initialisation every input and parameter may be set; between steps only inputs
 * and tunable parameters; outputs and locals never. */
static int settable(HamrInstance *inst, const char *function, const char *type, unsigned int vr, int n, const unsigned char *kinds) {
    if (!in_range(inst, function, type, vr, n)) return 0;
    HamrVariableKind kind = (HamrVariableKind)kinds[vr];
    int ok = kind == HAMR_INPUT || kind == HAMR_TUNABLE_PARAMETER ||
             (kind == HAMR_FIXED_PARAMETER && (inst->state & (HAMR_INSTANTIATED | HAMR_INITIALIZATION_MODE)));
    if (!ok) {
        hamr_fail(inst, "%s: %s variable %u is %s, which cannot be set in state %s", function, type,
                  shown(inst, type, vr), KIND_NAME[kind], state_name(inst->state));
        return 0;
    }
    return 1;
}

HamrStatus hamr_no_variables(HamrInstance *inst, const char *function, unsigned states, const char *type,
                             const unsigned int vr[], size_t nvr) {
    BEGIN_CALL(states);
    if (!nvr) return HAMR_STATUS_OK;
    return hamr_fail(inst, "%s: value reference %u: this FMU has no %s variables", function, vr[0], type);
}

HamrStatus hamr_unsupported(HamrInstance *inst, const char *function, const char *what) {
    BEGIN_CALL(HAMR_STATES_UNSUPPORTED);
    return hamr_fail(inst, "%s: %s", function, what);
}

/* ------------------------------------------------------------------ instances */
HamrStatus hamr_set_debug_logging(HamrInstance *inst, const char *function, int logging_on) {
    BEGIN_CALL(HAMR_STATES_SET_DEBUG_LOGGING);
    inst->logging_on = logging_on;
    return HAMR_STATUS_OK;
}

/* The model's data and the integrator, made at the end of initialisation. */
static void release_model(HamrInstance *inst) {
    if (inst->user && inst->info->free_model) inst->info->free_model(inst);
    integrator_free(inst);
    inst->model_started = 0;
}

/* Every variable back to its start value and every trace of a run gone: the state right after
 * instantiation.  Returns -1 if a string could not be copied. */
static int restore_start(HamrInstance *inst) {
    const HamrModelInfo *m = inst->info;
    memcpy(inst->r, m->real_start, sizeof(double) * (size_t)m->n_real);
    if (m->n_integer) memcpy(inst->i, m->integer_start, sizeof(int) * (size_t)m->n_integer);
    int fail_copy = 0;
    for (int k = 0; k < m->n_string; ++k) {
        free(inst->s[k]);
        inst->s[k] = dup_string(m->string_start[k]);
        fail_copy |= !inst->s[k];
    }
    memset(inst->x, 0, sizeof(double) * (size_t)m->n_states);
    memset(inst->r_input_at_step, 0, sizeof(double) * (size_t)m->n_real_inputs);
    memset(inst->r_input_der, 0, sizeof(double) * (size_t)m->n_real_inputs);
    memset(inst->r_input_prev, 0, sizeof(double) * (size_t)m->n_real_inputs);
    memset(inst->r_input_der_set, 0, sizeof(int) * (size_t)m->n_real_inputs);
    inst->time = 0;
    inst->inputs_changed = 0;
    inst->state = HAMR_INSTANTIATED;
    return fail_copy ? -1 : 0;
}

static void free_instance(HamrInstance *inst) {
    release_model(inst);
    if (inst->s)
        for (int k = 0; k < inst->info->n_string; ++k) free(inst->s[k]);
    free(inst->s);
    free(inst->r);
    free(inst->i);
    free(inst->x);
    free(inst->r_input_at_step);
    free(inst->r_input_der);
    free(inst->r_input_prev);
    free(inst->r_input_der_set);
    free(inst->instance_name);
    free(inst->resource_dir);
    free(inst);
}


HamrInstance *hamr_instantiate(const char *instance_name, const char *resource_dir, int logging_on, HamrLogFn logger) {
    const HamrModelInfo *m = &HAMR_MODEL;
    HamrInstance *inst = (HamrInstance *)calloc(1, sizeof(HamrInstance));
    if (!inst) return NULL;
    inst->info = m;
    inst->logger = logger;
    inst->logging_on = logging_on;
    inst->instance_name = dup_string(instance_name);
    inst->resource_dir = dup_string(resource_dir);
    if (inst->resource_dir) { /* without trailing slashes */
        size_t n = strlen(inst->resource_dir);
        while (n > 1 && inst->resource_dir[n - 1] == '/') inst->resource_dir[--n] = 0;
    }
    inst->r = (double *)calloc((size_t)m->n_real + 1, sizeof(double));
    inst->i = (int *)calloc((size_t)m->n_integer + 1, sizeof(int));
    inst->s = (char **)calloc((size_t)m->n_string + 1, sizeof(char *));
    inst->r_input_at_step = (double *)calloc((size_t)m->n_real_inputs + 1, sizeof(double));
    inst->r_input_der = (double *)calloc((size_t)m->n_real_inputs + 1, sizeof(double));
    inst->r_input_prev = (double *)calloc((size_t)m->n_real_inputs + 1, sizeof(double));
    inst->r_input_der_set = (int *)calloc((size_t)m->n_real_inputs + 1, sizeof(int));
    inst->x = (double *)calloc((size_t)m->n_states + 1, sizeof(double));
    if (!inst->instance_name || !inst->resource_dir || !inst->r || !inst->i || !inst->s || !inst->x ||
        !inst->r_input_at_step || !inst->r_input_der || !inst->r_input_prev || !inst->r_input_der_set ||
        restore_start(inst)) {
        free_instance(inst);
        return NULL;
    }
    return inst;
}

/* Legal in every state: whatever happened, the master must be able to give the memory back. */
void hamr_free_instance(HamrInstance *inst) {
    if (inst) free_instance(inst);
}

HamrStatus hamr_setup_experiment(HamrInstance *inst, const char *function, double start_time) {
    BEGIN_CALL(HAMR_STATES_SETUP_EXPERIMENT);
    inst->time = start_time;
    return HAMR_STATUS_OK;
}

HamrStatus hamr_enter_initialization(HamrInstance *inst, const char *function) {
    BEGIN_CALL(HAMR_STATES_ENTER_INITIALIZATION);
    inst->state = HAMR_INITIALIZATION_MODE;
    return HAMR_STATUS_OK;
}

/* The model set up from the values set so far, and its outputs at the start time: at the end of
 * initialisation, and before, when a master reads the initial unknowns in initialisation mode. */
static HamrStatus start_model(HamrInstance *inst) {
    const HamrModelInfo *m = inst->info;
    release_model(inst);
    for (int k = 0; k < m->n_real_inputs; ++k)
        inst->r_input_prev[k] = inst->r_input_at_step[k] = inst->r[m->real_input_vr[k]];
    if (m->input_hold_vr >= 0 && (inst->i[m->input_hold_vr] < 0 || inst->i[m->input_hold_vr] > 1))
        return hamr_fail(inst, "input_hold must be 0 (zero-order) or 1 (first-order), got %d", inst->i[m->input_hold_vr]);
    if (m->initialize && m->initialize(inst)) return failed(inst);
    /* in Model Exchange the importer integrates the states */
    if (m->n_states > 0 && !m->model_exchange && integrator_create(inst)) return hamr_fail(inst, "cannot create the CVODE integrator");
    if (m->outputs && m->outputs(inst, inst->time, inst->x)) return failed(inst);
    inst->inputs_changed = 0;
    inst->model_started = 1;
    inst->me_stale = m->model_exchange; /* the derivatives are computed when first asked for */
    return HAMR_STATUS_OK;
}

/* Model Exchange: the derivatives (into the der() variables) and the outputs at the instance's
 * time, states and inputs, if any of them was set since they were last computed. */
static HamrStatus me_update(HamrInstance *inst) {
    const HamrModelInfo *m = inst->info;
    if (!inst->me_stale || !inst->model_started) return HAMR_STATUS_OK;
    if (m->derivatives(inst, inst->time, inst->x, inst->r + m->der_vr))
        return hamr_fail(inst, "the derivatives could not be computed at t = %g s", inst->time);
    if (m->outputs && m->outputs(inst, inst->time, inst->x)) return failed(inst);
    inst->me_stale = 0;
    inst->inputs_changed = 0;
    return HAMR_STATUS_OK;
}

HamrStatus hamr_exit_initialization(HamrInstance *inst, const char *function) {
    BEGIN_CALL(HAMR_STATES_EXIT_INITIALIZATION);
    HamrStatus status = start_model(inst);
    if (status == HAMR_STATUS_OK) inst->state = inst->info->model_exchange ? HAMR_EVENT_MODE : HAMR_STEP_COMPLETE;
    return status;
}

HamrStatus hamr_terminate(HamrInstance *inst, const char *function) {
    BEGIN_CALL(HAMR_STATES_TERMINATE);
    inst->state = HAMR_TERMINATED;
    return HAMR_STATUS_OK;
}

HamrStatus hamr_reset(HamrInstance *inst, const char *function) {
    BEGIN_CALL(HAMR_STATES_RESET);
    release_model(inst);
    if (restore_start(inst)) {
        inst->state = HAMR_FATAL;
        hamr_log_error(inst, "%s: out of memory restoring the start values", function);
        return HAMR_STATUS_FATAL;
    }
    return HAMR_STATUS_OK;
}

/* ------------------------------------------------------------------ get / set */
HamrStatus hamr_get_real(HamrInstance *inst, const char *function, const unsigned int vr[], size_t nvr, double value[]) {
    BEGIN_CALL(HAMR_STATES_GET);
    if (inst->state == HAMR_INITIALIZATION_MODE && (!inst->model_started || inst->inputs_changed)) {
        /* the initial unknowns (the outputs) from the values set so far */
        if (start_model(inst) != HAMR_STATUS_OK) return HAMR_STATUS_ERROR;
    }
    if (inst->inputs_changed && inst->state == HAMR_STEP_COMPLETE && inst->info->has_feedthrough && inst->info->outputs) {
        /* outputs with direct feedthrough follow inputs set since the last step */
        if (inst->info->outputs(inst, inst->time, inst->x)) return failed(inst);
        inst->inputs_changed = 0;
    }
    if (inst->info->model_exchange && me_update(inst) != HAMR_STATUS_OK) return HAMR_STATUS_ERROR;
    for (size_t k = 0; k < nvr; ++k) {
        if (!in_range(inst, function, "Real", vr[k], inst->info->n_real)) return HAMR_STATUS_ERROR;
        value[k] = inst->r[vr[k]];
    }
    return HAMR_STATUS_OK;
}

HamrStatus hamr_set_real(HamrInstance *inst, const char *function, const unsigned int vr[], size_t nvr, const double value[]) {
    BEGIN_CALL(HAMR_STATES_SET);
    /* all or nothing: check the whole batch before changing any value */
    for (size_t k = 0; k < nvr; ++k)
        if (!settable(inst, function, "Real", vr[k], inst->info->n_real, inst->info->real_kind)) return HAMR_STATUS_ERROR;
    for (size_t k = 0; k < nvr; ++k) {
        inst->r[vr[k]] = value[k];
        int slot = input_slot(inst, (int)vr[k]);
        if (slot >= 0) {
            inst->r_input_at_step[slot] = value[k];
            inst->r_input_der[slot] = 0.0; /* a new value without a slope is held */
            inst->r_input_der_set[slot] = 0;
        }
    }
    if (nvr) inst->inputs_changed = inst->me_stale = 1;
    return HAMR_STATUS_OK;
}

HamrStatus hamr_get_integer(HamrInstance *inst, const char *function, const unsigned int vr[], size_t nvr, int value[]) {
    BEGIN_CALL(HAMR_STATES_GET);
    for (size_t k = 0; k < nvr; ++k) {
        if (!in_range(inst, function, "Integer", vr[k], inst->info->n_integer)) return HAMR_STATUS_ERROR;
        value[k] = inst->i[vr[k]];
    }
    return HAMR_STATUS_OK;
}

HamrStatus hamr_set_integer(HamrInstance *inst, const char *function, const unsigned int vr[], size_t nvr, const int value[]) {
    BEGIN_CALL(HAMR_STATES_SET);
    for (size_t k = 0; k < nvr; ++k)
        if (!settable(inst, function, "Integer", vr[k], inst->info->n_integer, inst->info->integer_kind)) return HAMR_STATUS_ERROR;
    for (size_t k = 0; k < nvr; ++k) inst->i[vr[k]] = value[k];
    if (nvr) inst->inputs_changed = 1;
    return HAMR_STATUS_OK;
}

HamrStatus hamr_get_string(HamrInstance *inst, const char *function, const unsigned int vr[], size_t nvr, const char *value[]) {
    BEGIN_CALL(HAMR_STATES_GET);
    for (size_t k = 0; k < nvr; ++k) {
        if (!in_range(inst, function, "String", vr[k], inst->info->n_string)) return HAMR_STATUS_ERROR;
        value[k] = inst->s[vr[k]];
    }
    return HAMR_STATUS_OK;
}

HamrStatus hamr_set_string(HamrInstance *inst, const char *function, const unsigned int vr[], size_t nvr, const char *const value[]) {
    BEGIN_CALL(HAMR_STATES_SET);
    for (size_t k = 0; k < nvr; ++k)
        if (!settable(inst, function, "String", vr[k], inst->info->n_string, inst->info->string_kind)) return HAMR_STATUS_ERROR;
    for (size_t k = 0; k < nvr; ++k) {
        char *copy = dup_string(value[k]);
        if (!copy) return hamr_fail(inst, "%s: out of memory", function);
        free(inst->s[vr[k]]);
        inst->s[vr[k]] = copy;
    }
    if (nvr) inst->inputs_changed = 1;
    return HAMR_STATUS_OK;
}

/* ------------------------------------------------------------------ stepping */
HamrStatus hamr_set_input_derivatives(HamrInstance *inst, const char *function, const unsigned int vr[], size_t nvr,
                                      const int order[], const double value[]) {
    BEGIN_CALL(HAMR_STATES_SET_INPUT_DERIVATIVES);
    if (inst->info->model_exchange)
        return hamr_fail(inst, "%s: input derivatives are a Co-Simulation call; this FMU is built for Model Exchange", function);
    for (size_t k = 0; k < nvr; ++k) {
        int slot = input_slot(inst, (int)vr[k]);
        if (slot < 0 || order[k] != 1)
            return hamr_fail(inst, "%s: input derivative of order %d for value reference %u is not supported (only first "
                             "derivatives of Real inputs)", function, order[k], shown(inst, "Real", vr[k]));
    }
    for (size_t k = 0; k < nvr; ++k) {
        int slot = input_slot(inst, (int)vr[k]);
        inst->r_input_der[slot] = value[k];
        inst->r_input_der_set[slot] = 1;
    }
    return HAMR_STATUS_OK;
}

HamrStatus hamr_do_step(HamrInstance *inst, const char *function, double t, double dt) {
    BEGIN_CALL(HAMR_STATES_DO_STEP);
    const HamrModelInfo *m = inst->info;
    if (!(dt > 0)) return hamr_fail(inst, "communication step size must be positive, got %g s", dt);
    inst->time = t;
    int first_order = m->input_hold_vr >= 0 && inst->i[m->input_hold_vr] == 1;
    for (int k = 0; k < m->n_real_inputs; ++k) {
        double now = inst->r[m->real_input_vr[k]];
        if (first_order && !inst->r_input_der_set[k]) {
            /* ramp from the previous sample to this one over the step (continuous drive) */
            inst->r_input_at_step[k] = inst->r_input_prev[k];
            inst->r_input_der[k] = (now - inst->r_input_prev[k]) / dt;
        } else {
            inst->r_input_at_step[k] = now;
        }
        inst->r_input_prev[k] = now;
    }
    if (m->n_states > 0 && integrator_advance(inst, t + dt))
        return hamr_fail(inst, "integration failed in the step from t = %g s", t);
    if (m->step && m->step(inst, t, dt)) return failed(inst);
    /* outputs at the end of the step (inst->time still marks its start, for hamr_input) */
    if (m->outputs && m->outputs(inst, t + dt, inst->x)) return failed(inst);
    inst->time = t + dt;
    inst->inputs_changed = 0;
    /* a slope applies to the step it was set for only */
    memset(inst->r_input_der, 0, sizeof(double) * (size_t)m->n_real_inputs);
    memset(inst->r_input_der_set, 0, sizeof(int) * (size_t)m->n_real_inputs);
    for (int k = 0; k < m->n_real; ++k)
        if (isnan(inst->r[k]))
            return hamr_fail(inst, "value reference %u became NaN at t = %g s", shown(inst, "Real", (unsigned int)k), inst->time);
    return HAMR_STATUS_OK;
}

/* ------------------------------------------------------------------ Model Exchange */
/* No event indicators, no time events and no discrete states: event mode has nothing to do. */
HamrStatus hamr_enter_event_mode(HamrInstance *inst, const char *function) {
    BEGIN_CALL(HAMR_STATES_ENTER_EVENT_MODE);
    inst->state = HAMR_EVENT_MODE;
    return HAMR_STATUS_OK;
}

HamrStatus hamr_update_discrete_states(HamrInstance *inst, const char *function) {
    BEGIN_CALL(HAMR_STATES_UPDATE_DISCRETE_STATES);
    return HAMR_STATUS_OK;
}

HamrStatus hamr_enter_continuous_time_mode(HamrInstance *inst, const char *function) {
    BEGIN_CALL(HAMR_STATES_ENTER_CONTINUOUS_TIME_MODE);
    inst->state = HAMR_CONTINUOUS_TIME_MODE;
    return HAMR_STATUS_OK;
}

HamrStatus hamr_completed_integrator_step(HamrInstance *inst, const char *function) {
    BEGIN_CALL(HAMR_STATES_COMPLETED_INTEGRATOR_STEP);
    return HAMR_STATUS_OK;
}

HamrStatus hamr_set_time(HamrInstance *inst, const char *function, double time) {
    BEGIN_CALL(HAMR_STATES_SET_TIME);
    inst->time = time;
    inst->me_stale = 1;
    return HAMR_STATUS_OK;
}

static int state_count(HamrInstance *inst, const char *function, size_t nx) {
    if (nx == (size_t)inst->info->n_states) return 1;
    hamr_fail(inst, "%s: %zu continuous states given, this FMU has %d", function, nx, inst->info->n_states);
    return 0;
}

HamrStatus hamr_set_continuous_states(HamrInstance *inst, const char *function, const double x[], size_t nx) {
    BEGIN_CALL(HAMR_STATES_SET_CONTINUOUS_STATES);
    if (!state_count(inst, function, nx)) return HAMR_STATUS_ERROR;
    memcpy(inst->x, x, nx * sizeof(double));
    inst->me_stale = 1;
    return HAMR_STATUS_OK;
}

HamrStatus hamr_get_continuous_states(HamrInstance *inst, const char *function, double x[], size_t nx) {
    BEGIN_CALL(HAMR_STATES_GET_DERIVATIVES);
    if (!state_count(inst, function, nx)) return HAMR_STATUS_ERROR;
    if (inst->state == HAMR_INITIALIZATION_MODE && (!inst->model_started || inst->inputs_changed) &&
        start_model(inst) != HAMR_STATUS_OK)
        return HAMR_STATUS_ERROR; /* the initial states from the values set so far */
    memcpy(x, inst->x, nx * sizeof(double));
    return HAMR_STATUS_OK;
}

HamrStatus hamr_get_derivatives(HamrInstance *inst, const char *function, double dx[], size_t nx) {
    BEGIN_CALL(HAMR_STATES_GET_DERIVATIVES);
    if (!state_count(inst, function, nx)) return HAMR_STATUS_ERROR;
    /* the initial derivatives in initialisation mode, like the other initial unknowns */
    if (hamr_get_real(inst, function, NULL, 0, NULL) != HAMR_STATUS_OK) return HAMR_STATUS_ERROR;
    memcpy(dx, inst->r + inst->info->der_vr, nx * sizeof(double));
    return HAMR_STATUS_OK;
}

/* nominal 1, FMI's default: no scaling of the states asked of the importer */
HamrStatus hamr_get_nominals(HamrInstance *inst, const char *function, double nominals[], size_t nx) {
    BEGIN_CALL(HAMR_STATES_GET_NOMINALS);
    if (!state_count(inst, function, nx)) return HAMR_STATUS_ERROR;
    for (size_t k = 0; k < nx; ++k) nominals[k] = 1.0;
    return HAMR_STATUS_OK;
}

HamrStatus hamr_get_event_indicators(HamrInstance *inst, const char *function, double z[], size_t nz) {
    (void)z;
    BEGIN_CALL(HAMR_STATES_GET_DERIVATIVES);
    if (nz) return hamr_fail(inst, "%s: %zu event indicators asked for, this FMU has none", function, nz);
    return HAMR_STATUS_OK;
}

/* The row (an unknown: a derivative, then an output) or column (a known: a state, then an input)
 * of me_jacobian that value reference vr stands for; -1 if none. */
static int jacobian_row(const HamrModelInfo *m, unsigned int vr) {
    int n = m->n_states;
    if ((int)vr >= m->der_vr && (int)vr < m->der_vr + n) return (int)vr - m->der_vr;
    for (int k = 0; k < m->n_real_outputs; ++k)
        if (m->real_output_vr[k] == (int)vr) return n + k;
    return -1;
}

static int jacobian_column(const HamrModelInfo *m, unsigned int vr) {
    for (int k = 0; k < m->n_states; ++k)
        if (m->state_vr[k] == (int)vr) return k;
    for (int k = 0; k < m->n_real_inputs; ++k)
        if (m->real_input_vr[k] == (int)vr) return m->n_states + k;
    return -1;
}

HamrStatus hamr_get_directional_derivative(HamrInstance *inst, const char *function, const unsigned int unknowns[],
                                           size_t n_unknowns, const unsigned int knowns[], size_t n_knowns,
                                           const double seed[], double sensitivity[]) {
    BEGIN_CALL(HAMR_STATES_GET_DERIVATIVES);
    const HamrModelInfo *m = inst->info;
    if (!m->model_exchange || !m->me_jacobian)
        return hamr_fail(inst, "%s: directional derivatives are not provided", function);
    if (!inst->model_started && hamr_get_real(inst, function, NULL, 0, NULL) != HAMR_STATUS_OK) return HAMR_STATUS_ERROR;
    for (size_t k = 0; k < n_unknowns; ++k)
        if (jacobian_row(m, unknowns[k]) < 0)
            return hamr_fail(inst, "%s: value reference %u is neither a state derivative nor an output", function,
                             shown(inst, "Real", unknowns[k]));
    for (size_t k = 0; k < n_knowns; ++k)
        if (jacobian_column(m, knowns[k]) < 0)
            return hamr_fail(inst, "%s: value reference %u is neither a state nor an input", function,
                             shown(inst, "Real", knowns[k]));
    size_t rows = (size_t)(m->n_states + m->n_real_outputs), cols = (size_t)(m->n_states + m->n_real_inputs);
    double *jac = (double *)malloc(rows * cols * sizeof(double));
    if (!jac) return hamr_fail(inst, "%s: out of memory", function);
    if (m->me_jacobian(inst, inst->x, jac)) {
        free(jac);
        return hamr_fail(inst, "%s: the Jacobian could not be computed at t = %g s", function, inst->time);
    }
    for (size_t i = 0; i < n_unknowns; ++i) {
        size_t r = (size_t)jacobian_row(m, unknowns[i]);
        double sum = 0.0;
        for (size_t j = 0; j < n_knowns; ++j) sum += jac[(size_t)jacobian_column(m, knowns[j]) * rows + r] * seed[j];
        sensitivity[i] = sum;
    }
    free(jac);
    return HAMR_STATUS_OK;
}
