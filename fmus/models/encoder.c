/* encoder.c - the shunt-resistor piezoelectric encoders and the low-latency leg estimator
 * (paper eqs. 18-21), one tick per communication step (2.5 kHz in the scenarios).
 *
 *   i_m[k]   = (u_sig - u_act)/Rs - zeta C (u_act[k] - u_act[k-1])/Ts - u_act/R         (18)
 *              (the backward difference is exact for a drive that is linear between ticks, as a
 *              DAC with interpolation makes it: u_act then follows each ramp 14 us behind)
 *   v_tip[k] = X i_m[k]                          (X_swing, X_lift)
 *   v_leg[k] = H(x_hat[k-1], z_hat[k-1]) v_tip  (21; H bilinear in the 21 x 21 table of eq. 19)
 *   q_hat[k] = q_mocap + trapezoidal integral of v_leg over the age of the mocap sample      (20)
 *
 * The age of the mocap sample is t minus its time stamp (`mocap_sample_time`, the instant the
 * motion-capture frame was taken), so the integration window always reaches back to that instant,
 * whatever the latency and however the frames fall between the ticks.
 *
 * Timing, as in one tick of the paper's xPC target: the outputs of the sample at t_k follow from
 * the inputs at t_k (direct feedthrough, declared in the ModelStructure), so the controller acts
 * on them in the same tick; doStep commits that sample (its velocity joins the history, its
 * voltage is the next backward difference's previous one). */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "hamr_vars.h"

#define N_ACT 8
#define N_LEG 4
#define HISTORY 1024

typedef struct {
    int nx, nz;
    double *x, *z;   /* grid */
    double *h;       /* [leg][iz][ix][4]: H_x_swing, H_x_lift, H_z_swing, H_z_lift */
    /* the last committed sample */
    double u_act_prev[N_ACT];
    double t_prev;
    int have_prev;
    double v_leg[HISTORY][2 * N_LEG]; /* ring buffer of leg velocity estimates (mm/ms) */
    int newest, filled;
    double estimate[2 * N_LEG];
} Encoder;

/* The numbers of one comma-separated row into r[0..6]: how many were read before the first that is
 * missing or malformed.  strtod converts as sscanf's %lf does (the same values to the bit), at a
 * third of its cost (the FMU's exitInitializationMode, which loads the 1764 rows, took 1.1 ms
 * instead of 1.7 ms in a trial's worker). */
static int parse_row(const char *line, double r[7]) {
    const char *p = line;
    for (int i = 0; i < 7; ++i) {
        char *end;
        r[i] = strtod(p, &end);
        if (end == p) return i;
        p = end;
        if (i < 6) {
            if (*p != ',') return i + 1;
            ++p;
        }
    }
    return 7;
}

static int load_table(HamrInstance *inst, Encoder *e) {
    char path[4096];
    snprintf(path, sizeof path, "%s/legtable.csv", inst->resource_dir);
    FILE *f = fopen(path, "r");
    if (!f) {
        hamr_log_error(inst, "leg table %s missing: rebuild the FMU (hamr-cosim build-fmus)", path);
        return -1;
    }
    char line[1024];
    int n = 0, cap = 4096;
    double *rows = (double *)malloc(sizeof(double) * 7 * (size_t)cap);
    while (fgets(line, sizeof line, f)) {
        if (line[0] == '#' || line[0] == 'l' || line[0] == '\n') continue;
        double *r = rows + 7 * (size_t)n;
        if (parse_row(line, r) != 7) {
            hamr_log_error(inst, "leg table %s: malformed row %d", path, n + 1);
            fclose(f);
            free(rows);
            return -1;
        }
        if (++n == cap) {
            cap *= 2;
            rows = (double *)realloc(rows, sizeof(double) * 7 * (size_t)cap);
        }
    }
    fclose(f);
    /* x varies fastest within a leg */
    int nx = 1;
    while (nx < n && rows[7 * nx + 1] > rows[7 * (nx - 1) + 1]) nx++;
    int per_leg = n / N_LEG, nz = per_leg / nx;
    if (n % N_LEG || per_leg % nx || nx < 2 || nz < 2) {
        hamr_log_error(inst, "leg table %s: %d rows do not form 4 grids", path, n);
        free(rows);
        return -1;
    }
    e->nx = nx;
    e->nz = nz;
    e->x = (double *)malloc(sizeof(double) * (size_t)nx);
    e->z = (double *)malloc(sizeof(double) * (size_t)nz);
    e->h = (double *)malloc(sizeof(double) * 4 * (size_t)n);
    for (int ix = 0; ix < nx; ++ix) e->x[ix] = rows[7 * ix + 1];
    for (int iz = 0; iz < nz; ++iz) e->z[iz] = rows[7 * (iz * nx) + 2];
    for (int k = 0; k < n; ++k) memcpy(e->h + 4 * k, rows + 7 * k + 3, sizeof(double) * 4);
    free(rows);
    return 0;
}

static int bracket(const double *grid, int n, double v, double *s) {
    if (v <= grid[0]) { *s = 0; return 0; }
    if (v >= grid[n - 1]) { *s = 1; return n - 2; }
    int k = 0;
    while (grid[k + 1] < v) k++;
    *s = (v - grid[k]) / (grid[k + 1] - grid[k]);
    return k;
}

/* H at (x, z) for one leg, bilinear and clamped to the grid. */
static void table_lookup(const Encoder *e, int leg, double x, double z, double out[4]) {
    double sx, sz;
    int ix = bracket(e->x, e->nx, x, &sx), iz = bracket(e->z, e->nz, z, &sz);
    const double *base = e->h + 4 * (size_t)leg * e->nx * e->nz;
    for (int j = 0; j < 4; ++j) {
        double h00 = base[4 * (iz * e->nx + ix) + j], h01 = base[4 * (iz * e->nx + ix + 1) + j];
        double h10 = base[4 * ((iz + 1) * e->nx + ix) + j], h11 = base[4 * ((iz + 1) * e->nx + ix + 1) + j];
        out[j] = (1 - sz) * ((1 - sx) * h00 + sx * h01) + sz * ((1 - sx) * h10 + sx * h11);
    }
}

static void read_mocap(HamrInstance *inst, double t, double *mocap) {
    for (int l = 0; l < N_LEG; ++l) {
        mocap[2 * l] = hamr_input(inst, VR_LEG_MOCAP_X + l, t);
        mocap[2 * l + 1] = hamr_input(inst, VR_LEG_MOCAP_Z + l, t);
    }
}

static void write_estimate(HamrInstance *inst, const double *estimate) {
    for (int l = 0; l < N_LEG; ++l) {
        inst->r[VR_LEG_EST_X + l] = estimate[2 * l];
        inst->r[VR_LEG_EST_Z + l] = estimate[2 * l + 1];
    }
}

static int encoder_initialize(HamrInstance *inst) {
    Encoder *e = (Encoder *)calloc(1, sizeof(Encoder));
    if (!e) return -1;
    inst->user = e;
    if (load_table(inst, e)) return -1;
    for (int k = 0; k < N_ACT; ++k) e->u_act_prev[k] = hamr_input(inst, VR_U_ACT + k, inst->time);
    read_mocap(inst, inst->time, e->estimate);
    e->newest = HISTORY - 1;
    e->filled = 0;
    write_estimate(inst, e->estimate);
    return 0;
}

/* The sample at time t from the inputs at t: writes the outputs; `commit` makes it the last
 * sample (the next one differences against it and integrates over it). */
static int sample(HamrInstance *inst, double t, int commit) {
    Encoder *e = (Encoder *)inst->user;
    double cap = inst->r[VR_ZETA] * inst->r[VR_C] * 1e-9, rs = inst->r[VR_RS], res = inst->r[VR_R] * 1e6;
    double dt = e->have_prev ? t - e->t_prev : 0.0; /* the sample period (0: the first sample) */
    double v_tip[N_ACT], u_act_now[N_ACT];
    for (int k = 0; k < N_ACT; ++k) {
        double u_sig = hamr_input(inst, VR_U_SIG + k, t), u_act = hamr_input(inst, VR_U_ACT + k, t);
        double charging = dt > 0 ? cap * (u_act - e->u_act_prev[k]) / dt : 0.0;
        double i_m = (u_sig - u_act) / rs - charging - u_act / res; /* A */
        u_act_now[k] = u_act;
        inst->r[VR_I_M + k] = i_m * 1e6;
        v_tip[k] = (k % 2 ? inst->r[VR_X_LIFT] : inst->r[VR_X_SWING]) * i_m; /* m/s = mm/ms */
        inst->r[VR_TIP_VELOCITY_EST + k] = v_tip[k];
    }
    /* leg velocities from the previous estimate's operating point (eq. 21) */
    double v_new[2 * N_LEG];
    for (int l = 0; l < N_LEG; ++l) {
        double h[4];
        table_lookup(e, l, e->estimate[2 * l], e->estimate[2 * l + 1], h);
        v_new[2 * l] = h[0] * v_tip[2 * l] + h[1] * v_tip[2 * l + 1];
        v_new[2 * l + 1] = h[2] * v_tip[2 * l] + h[3] * v_tip[2 * l + 1];
    }
    /* the mocap sample and its age */
    double mocap[2 * N_LEG];
    read_mocap(inst, t, mocap);
    double age = t - hamr_input(inst, VR_MOCAP_SAMPLE_TIME, t);
    if (age < 0) age = 0;
    /* eq. 20: trapezoidal integral of the velocity over the sample's age, newest entry first */
    int n = dt > 0 ? (int)floor(age / dt + 0.5) : 0;
    if (n > e->filled) n = e->filled; /* the history holds `filled` entries before this one */
    double estimate[2 * N_LEG];
    for (int j = 0; j < 2 * N_LEG; ++j) {
        double sum = 0, newer = v_new[j];
        for (int m = 0; m < n; ++m) {
            double older = e->v_leg[(e->newest - m + HISTORY) % HISTORY][j];
            sum += 0.5 * (newer + older);
            newer = older;
        }
        estimate[j] = mocap[j] + sum * dt * 1e3;
    }
    write_estimate(inst, estimate);
    if (commit) {
        e->newest = (e->newest + 1) % HISTORY;
        memcpy(e->v_leg[e->newest], v_new, sizeof v_new);
        if (e->filled < HISTORY - 1) e->filled++;
        memcpy(e->u_act_prev, u_act_now, sizeof u_act_now);
        memcpy(e->estimate, estimate, sizeof estimate);
        e->t_prev = t;
        e->have_prev = 1;
    }
    return 0;
}

/* Outputs of the sample at t from the inputs at t (direct feedthrough). */
static int encoder_outputs(HamrInstance *inst, double t, const double *x) {
    (void)x;
    return sample(inst, t, 0);
}

/* The step from t commits the sample of t. */
static int encoder_step(HamrInstance *inst, double t, double dt) {
    (void)dt;
    return sample(inst, t, 1);
}

static void encoder_free(HamrInstance *inst) {
    Encoder *e = (Encoder *)inst->user;
    if (e) {
        free(e->x);
        free(e->z);
        free(e->h);
    }
    free(e);
    inst->user = NULL;
}

const HamrModelInfo HAMR_MODEL = {
    HAMR_MODEL_COMMON,
    .initialize = encoder_initialize,
    .outputs = encoder_outputs,
    .step = encoder_step,
    .free_model = encoder_free,
};
