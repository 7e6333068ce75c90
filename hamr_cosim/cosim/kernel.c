/* kernel.c - one master step's exchange and stepping in C, for the loop of hamr_cosim.cosim.stepping.
 *
 * The Python loop costs ~15 us per FMU per step in calls and numpy operations on a few values, as
 * much as the FMUs themselves once they are fast.  This file does exactly what the Python loop
 * does (stepping.step_loop: the same order of calls, the same arithmetic, so the same results to
 * the bit), for FMI 2.0 and 3.0 Co-Simulation FMUs whose connected and recorded ports are all
 * Real / Float64 (FMI 3 arrays moved whole); the Python loop keeps everything else (other types,
 * Model Exchange) and the decisions around the step (stop requests, the rows' destination,
 * failures' messages).
 * Compiled at first use (hamr_cosim.cosim.kernel); without a C compiler the Python loop runs. */
#include <math.h>
#include <stdbool.h>
#include <stddef.h>
#include <string.h>
#include <time.h>

typedef int (*get_real_fn)(void *, const unsigned int *, size_t, double *);
typedef int (*set_real_fn)(void *, const unsigned int *, size_t, const double *);
typedef int (*set_der_fn)(void *, const unsigned int *, size_t, const int *, const double *);
typedef int (*do_step_fn)(void *, double, double, int);
/* FMI 3.0: the number of values beside the number of value references (arrays), and doStep's flags */
typedef int (*get_float64_fn)(void *, const unsigned int *, size_t, double *, size_t);
typedef int (*set_float64_fn)(void *, const unsigned int *, size_t, const double *, size_t);
typedef int (*do_step3_fn)(void *, double, double, bool, bool *, bool *, bool *, double *);

/* the watch's operation codes (stepping.OUTPUTS ...) and word positions (supervisor.SLOT ...) */
enum { OUTPUTS = 2, INPUTS = 3, STEP = 4 };
enum { W_COMMITTED = 0, W_CONSUMED = 1, W_STOP = 2, W_SLOT = 3, W_OPERATION = 4, W_CALLS = 5 };
/* which call failed (KernelResult.call) */
enum { CALL_GET = 1, CALL_SET = 2, CALL_SET_DERIVATIVES = 3, CALL_DO_STEP = 4, NOT_FINITE = 5,
       CALL_TERMINATE = 6, CALL_EARLY_RETURN = 7 /* FMI 3 doStep's flags */ };

typedef struct {
    void *component;
    get_real_fn get_real;
    set_real_fn set_real;
    set_der_fn set_derivatives;
    do_step_fn do_step;
    long ratio, number; /* rate divisor; the watch's slot number */
    double step;
    /* inputs: y[src_idx] (y_prev where delayed) times factor, into in_buf, sent to in_vr */
    long n_in;
    const unsigned int *in_vr;
    const long *src_idx;
    const unsigned char *delayed;
    const double *factor;
    double *in_buf;
    long any_delayed, unit_factor;
    /* outputs: out_vr read into y[out_offset ...] */
    long n_out, out_offset;
    const unsigned int *out_vr;
    long feedthrough;
    /* extrapolated inputs (positions in the inputs), their slopes sent after the values */
    long n_ext, ext_every_step;
    const long *ext_pos, *ext_ratio;
    const unsigned int *ext_vr;
    const int *ext_order;
    double *ext_value, *ext_time, *ext_slope;
    double step_wall; /* s inside doStep */
    /* FMI 3.0 (fmi = 3): its calls, and the value references the values belong to */
    long fmi, n_in_vr, n_out_vr;
    get_float64_fn get_float64;
    set_float64_fn set_float64;
    do_step3_fn do_step3;
} KSlot;

typedef struct {
    long n_slots;
    KSlot *slots;           /* in exchange order */
    const long *step_order; /* indices into slots, in stepping order */
    double *y, *y_prev;
    long n_y, any_delayed;
    long n_rec;
    const long *rec_idx;
    double *row;      /* the recorded row of the step */
    long long *words; /* the supervisor's watch words, or NULL */
    double *ring;     /* the supervisor's row ring (ring_rows x (1 + n_rec)), or NULL */
    long ring_rows;
} Kernel;

typedef struct {
    long slot, call, status;
    double time; /* FMI 3 doStep's lastSuccessfulTime (CALL_TERMINATE, CALL_EARLY_RETURN) */
} KernelResult;

static void watch(Kernel *K, long slot, long operation) {
    if (!K->words) return;
    K->words[W_SLOT] = slot;
    K->words[W_OPERATION] = operation;
    K->words[W_CALLS] += 1;
}

static int fail(KernelResult *res, long slot, long call, long status) {
    res->slot = slot, res->call = call, res->status = status;
    return 1;
}

static int get_outputs(KSlot *s, double *y) {
    if (s->fmi == 3) return s->get_float64(s->component, s->out_vr, (size_t)s->n_out_vr, y, (size_t)s->n_out);
    return s->get_real(s->component, s->out_vr, (size_t)s->n_out, y);
}

static int set_inputs(KSlot *s) {
    if (s->fmi == 3) return s->set_float64(s->component, s->in_vr, (size_t)s->n_in_vr, s->in_buf, (size_t)s->n_in);
    return s->set_real(s->component, s->in_vr, (size_t)s->n_in, s->in_buf);
}

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* _Slot.extrapolate */
static void extrapolate(KSlot *s, long k, double t) {
    if (s->ext_every_step) {
        for (long i = 0; i < s->n_ext; ++i) {
            double value = s->in_buf[s->ext_pos[i]];
            if (k) s->ext_slope[i] = (value - s->ext_value[i]) / (t - s->ext_time[0]);
        }
        for (long i = 0; i < s->n_ext; ++i) {
            s->ext_value[i] = s->in_buf[s->ext_pos[i]];
            s->ext_time[i] = t;
        }
        return;
    }
    for (long i = 0; i < s->n_ext; ++i) {
        double value = s->in_buf[s->ext_pos[i]];
        int fresh = (k % s->ext_ratio[i]) == 0;
        int known_time = isfinite(s->ext_time[i]);
        if (fresh && known_time && t > s->ext_time[i])
            s->ext_slope[i] = (value - s->ext_value[i]) / (t - s->ext_time[i]);
        if (fresh) {
            s->ext_value[i] = value;
            s->ext_time[i] = t;
        } else if (known_time) {
            s->in_buf[s->ext_pos[i]] = value + s->ext_slope[i] * (t - s->ext_time[i]);
        }
    }
}

/* Step k's exchange at time t (outputs, then inputs and fed-through outputs, in exchange order),
 * the finiteness check and the recorded row into K->row.  0, or 1 with res saying what failed. */
int kernel_exchange(Kernel *K, long k, double t, KernelResult *res) {
    double *y = K->y;
    if (K->any_delayed || k == 0) memcpy(K->y_prev, y, sizeof(double) * (size_t)K->n_y);
    for (long j = 0; j < K->n_slots; ++j) {
        KSlot *s = &K->slots[j];
        if (k % s->ratio || !s->n_out) continue;
        watch(K, s->number, OUTPUTS);
        int st = get_outputs(s, y + s->out_offset);
        if (st > 1) return fail(res, j, CALL_GET, st);
    }
    if (k == 0) memcpy(K->y_prev, y, sizeof(double) * (size_t)K->n_y);
    for (long j = 0; j < K->n_slots; ++j) {
        KSlot *s = &K->slots[j];
        if (k % s->ratio) continue;
        watch(K, s->number, INPUTS);
        if (!s->n_in) continue;
        for (long i = 0; i < s->n_in; ++i) {
            double v = (s->any_delayed && s->delayed[i]) ? K->y_prev[s->src_idx[i]] : y[s->src_idx[i]];
            s->in_buf[i] = s->unit_factor && !s->any_delayed ? v : v * s->factor[i];
        }
        if (s->n_ext) extrapolate(s, k, t);
        int st = set_inputs(s);
        if (st > 1) return fail(res, j, CALL_SET, st);
        if (s->n_ext) {
            st = s->set_derivatives(s->component, s->ext_vr, (size_t)s->n_ext, s->ext_order, s->ext_slope);
            if (st > 1) return fail(res, j, CALL_SET_DERIVATIVES, st);
        }
        if (s->feedthrough && s->n_out) {
            st = get_outputs(s, y + s->out_offset);
            if (st > 1) return fail(res, j, CALL_GET, st);
        }
    }
    double sum = 0;
    for (long i = 0; i < K->n_y; ++i) sum += y[i];
    if (!isfinite(sum)) /* which output: the first due slot with one (the Python loop words it) */
        for (long j = 0; j < K->n_slots; ++j) {
            KSlot *s = &K->slots[j];
            if (k % s->ratio) continue;
            for (long i = 0; i < s->n_out; ++i)
                if (!isfinite(y[s->out_offset + i])) return fail(res, j, NOT_FINITE, i);
        }
    for (long i = 0; i < K->n_rec; ++i) K->row[i] = y[K->rec_idx[i]];
    return 0;
}

/* Step k's doSteps from time t, in stepping order (Jacobi). */
int kernel_step(Kernel *K, long k, double t, KernelResult *res) {
    for (long m = 0; m < K->n_slots; ++m) {
        long j = K->step_order[m];
        KSlot *s = &K->slots[j];
        if (k % s->ratio) continue;
        watch(K, s->number, STEP);
        double c0 = now_s();
        if (s->fmi == 3) { /* CoSim3.step: a request to terminate or an early return fails the trial */
            bool event = false, terminate = false, early = false;
            double last = t;
            int st = s->do_step3(s->component, t, s->step, true, &event, &terminate, &early, &last);
            s->step_wall += now_s() - c0;
            if (st > 1) return fail(res, j, CALL_DO_STEP, st);
            if (terminate || early) {
                res->time = last;
                return fail(res, j, terminate ? CALL_TERMINATE : CALL_EARLY_RETURN, st);
            }
            continue;
        }
        int st = s->do_step(s->component, t, s->step, 1);
        s->step_wall += now_s() - c0;
        if (st > 1) return fail(res, j, CALL_DO_STEP, st);
    }
    watch(K, -1, 0);
    return 0;
}

/* supervisor._RingRows.append: the row into the ring (waiting while the supervisor is a ring
 * behind), then the commit counter, released after the row's stores. */
static void ring_append(Kernel *K, double t) {
    long long n = __atomic_load_n(&K->words[W_COMMITTED], __ATOMIC_RELAXED);
    const struct timespec wait = {0, 500000}; /* 0.5 ms */
    while (n - __atomic_load_n(&K->words[W_CONSUMED], __ATOMIC_ACQUIRE) >= K->ring_rows) nanosleep(&wait, NULL);
    double *slot = K->ring + (size_t)(n % K->ring_rows) * (size_t)(1 + K->n_rec);
    slot[0] = t;
    memcpy(slot + 1, K->row, sizeof(double) * (size_t)K->n_rec);
    __atomic_store_n(&K->words[W_COMMITTED], n + 1, __ATOMIC_RELEASE);
}

/* The whole loop of stepping.step_loop for the steps k = 0 .. n_steps in the supervised worker:
 * the stop word checked before each step, the exchange, the row into the ring, the doSteps.
 * 0 when done, 1 on a failure (res, and *k_reached), 2 when asked to stop (*k_reached). */
int kernel_run(Kernel *K, double t0, double h, long n_steps, long *k_reached, KernelResult *res) {
    for (long k = 0; k <= n_steps; ++k) {
        *k_reached = k;
        if (__atomic_load_n(&K->words[W_STOP], __ATOMIC_RELAXED)) return 2;
        double t = t0 + (double)k * h;
        if (kernel_exchange(K, k, t, res)) return 1;
        ring_append(K, t);
        if (k == n_steps) break;
        if (kernel_step(K, k, t, res)) return 1;
    }
    return 0;
}
