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
 * The age of the mocap sample is `latency` when it arrives (its value changes) and grows by Ts
 * each tick until the next one arrives, so the integration window always reaches back to the
 * instant the sample was taken. */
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
    double u_act_prev[N_ACT];
    double v_leg[HISTORY][2 * N_LEG]; /* ring buffer of leg velocity estimates (mm/ms) */
    int newest, filled;
    double mocap_prev[2 * N_LEG];
    double age;      /* s */
    double estimate[2 * N_LEG];
} Encoder;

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
        if (sscanf(line, "%lf,%lf,%lf,%lf,%lf,%lf,%lf", r, r + 1, r + 2, r + 3, r + 4, r + 5, r + 6) != 7) {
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

static void write_outputs(HamrInstance *inst, Encoder *e) {
    for (int l = 0; l < N_LEG; ++l) {
        inst->r[VR_LEG_EST_X + l] = e->estimate[2 * l];
        inst->r[VR_LEG_EST_Z + l] = e->estimate[2 * l + 1];
    }
}

static int encoder_initialize(HamrInstance *inst) {
    Encoder *e = (Encoder *)calloc(1, sizeof(Encoder));
    if (!e) return -1;
    inst->user = e;
    if (load_table(inst, e)) return -1;
    for (int k = 0; k < N_ACT; ++k) e->u_act_prev[k] = hamr_input(inst, VR_U_ACT + k, inst->time);
    read_mocap(inst, inst->time, e->mocap_prev);
    memcpy(e->estimate, e->mocap_prev, sizeof e->estimate);
    e->age = inst->r[VR_LATENCY];
    e->newest = 0;
    e->filled = 1; /* one zero-velocity entry: at rest before the trial */
    write_outputs(inst, e);
    return 0;
}

static int encoder_step(HamrInstance *inst, double t, double dt) {
    Encoder *e = (Encoder *)inst->user;
    double cap = inst->r[VR_ZETA] * inst->r[VR_C] * 1e-9, rs = inst->r[VR_RS], res = inst->r[VR_R] * 1e6;
    double v_tip[N_ACT];
    for (int k = 0; k < N_ACT; ++k) {
        double u_sig = hamr_input(inst, VR_U_SIG + k, t), u_act = hamr_input(inst, VR_U_ACT + k, t);
        double i_m = (u_sig - u_act) / rs - cap * (u_act - e->u_act_prev[k]) / dt - u_act / res; /* A */
        e->u_act_prev[k] = u_act;
        inst->r[VR_I_M + k] = i_m * 1e6;
        v_tip[k] = (k % 2 ? inst->r[VR_X_LIFT] : inst->r[VR_X_SWING]) * i_m; /* m/s = mm/ms */
        inst->r[VR_TIP_VELOCITY_EST + k] = v_tip[k];
    }
    /* leg velocities from the previous estimate's operating point (eq. 21) */
    int slot = (e->newest + 1) % HISTORY;
    for (int l = 0; l < N_LEG; ++l) {
        double h[4];
        table_lookup(e, l, e->estimate[2 * l], e->estimate[2 * l + 1], h);
        e->v_leg[slot][2 * l] = h[0] * v_tip[2 * l] + h[1] * v_tip[2 * l + 1];
        e->v_leg[slot][2 * l + 1] = h[2] * v_tip[2 * l] + h[3] * v_tip[2 * l + 1];
    }
    e->newest = slot;
    if (e->filled < HISTORY) e->filled++;
    /* mocap: a changed value is a new sample, taken `latency` ago */
    double mocap[2 * N_LEG];
    read_mocap(inst, t, mocap);
    if (memcmp(mocap, e->mocap_prev, sizeof mocap) != 0) {
        e->age = inst->r[VR_LATENCY];
        memcpy(e->mocap_prev, mocap, sizeof mocap);
    } else {
        e->age += dt;
    }
    /* eq. 20: trapezoidal integral of the velocity over the sample's age (dt in s -> ms) */
    int n = (int)floor(e->age / dt + 0.5);
    if (n >= e->filled) n = e->filled - 1;
    for (int j = 0; j < 2 * N_LEG; ++j) {
        double sum = 0;
        for (int m = 0; m < n; ++m) {
            int a = (e->newest - m + HISTORY) % HISTORY, b = (e->newest - m - 1 + HISTORY) % HISTORY;
            sum += 0.5 * (e->v_leg[a][j] + e->v_leg[b][j]);
        }
        e->estimate[j] = mocap[j] + sum * dt * 1e3;
    }
    write_outputs(inst, e);
    return 0;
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
    .step = encoder_step,
    .free_model = encoder_free,
};
