/* controller.c - the joint-space leg controller of paper eq. 22, at the FMU's communication rate
 * (2.5 kHz in the scenarios), playing back a plan file.
 *
 *   u = Vn + Kf (u0 - Vn) + dir (Kp e + Kd de/dt),   e = leg_des - leg_est,   clamped to the drive range
 *
 * per DOF (swing: leg x, lift: leg z).  Eq. 22 is applied to the AC part of the drive (about the
 * neutral Vn, mid-range, 112.5 V of 0..225 V, where the piezo force is zero; the range is the
 * parameters drive_min, drive_max, from the robot's description), so Kf scales the planned drive amplitude as
 * the paper's 0.9-1.1 feed-forward gains do, and Kf = 1, Kp = Kd = 0 plays the plan exactly.
 * dir = +-1 is the sign of d(leg position)/d(voltage) of each actuator (it differs between legs
 * because the benders are mounted in opposite orientations); it makes positive gains stabilising.
 * During the initial ramp the plan's voltages and desired leg positions are scaled from neutral.
 * The plan file format is in fmus/PORTS.md.
 *
 * Timing, as in one tick of the paper's xPC target: the estimate sampled at t_k sets the drive
 * output at t_k (direct feedthrough from leg_est to u_sig, declared in the ModelStructure), which
 * the circuits ramp to over [t_k, t_k+1] (their input_hold, a DAC with a reconstruction filter).
 * So the feedback acts one sample after its measurement, and the feed-forward part of u_sig(t_k)
 * is the plan at t_k+1, the instant the ramp reaches it.  doStep commits the sample of t_k (the
 * error that the next derivative differences against). */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "hamr_vars.h"

#define N_ACT 8
#define N_COLS 17 /* time, 8 voltages, 4 x (leg x, leg z) */

typedef struct {
    int n_rows, periodic;
    double period;
    double *rows; /* n_rows x N_COLS */
    double e_prev[N_ACT]; /* the error of the last committed sample */
    double t_prev;        /* its time */
    int have_prev;
} Controller;

static int parse_plan(HamrInstance *inst, Controller *c, const char *path) {
    FILE *f = fopen(path, "r");
    if (!f) {
        hamr_log_error(inst, "plan file %s cannot be opened (%s); set plan_file to a *.plan.csv", path, strerror(errno));
        return -1;
    }
    char line[4096];
    int capacity = 1024, line_no = 0, header_seen = 0;
    c->rows = (double *)malloc(sizeof(double) * N_COLS * (size_t)capacity);
    c->period = -1;
    while (fgets(line, sizeof line, f)) {
        line_no++;
        char *p = line;
        while (*p == ' ' || *p == '\t') p++;
        if (*p == '\n' || *p == '\r' || *p == 0) continue;
        if (*p == '#') {
            char key[64];
            double value;
            if (sscanf(p + 1, " %63[a-z_] = %lf", key, &value) == 2) {
                if (!strcmp(key, "periodic")) c->periodic = value != 0;
                if (!strcmp(key, "period_s")) c->period = value;
            }
            continue;
        }
        if (!header_seen) {
            if (strncmp(p, "time_s,", 7) != 0) {
                hamr_log_error(inst, "plan file %s line %d: expected the header 'time_s,u_FL_swing,...' (see fmus/PORTS.md)", path, line_no);
                fclose(f);
                return -1;
            }
            header_seen = 1;
            continue;
        }
        if (c->n_rows == capacity) {
            capacity *= 2;
            c->rows = (double *)realloc(c->rows, sizeof(double) * N_COLS * (size_t)capacity);
        }
        double *row = c->rows + (size_t)c->n_rows * N_COLS;
        int col = 0;
        char *end = p;
        for (; col < N_COLS; ++col) {
            row[col] = strtod(p, &end);
            if (end == p) break;
            p = end;
            while (*p == ',' || *p == ' ') p++;
        }
        if (col != N_COLS) {
            hamr_log_error(inst, "plan file %s line %d: %d numbers, expected %d", path, line_no, col, N_COLS);
            fclose(f);
            return -1;
        }
        if (c->n_rows > 0 && !(row[0] > row[-N_COLS])) {
            hamr_log_error(inst, "plan file %s line %d: time_s must increase", path, line_no);
            fclose(f);
            return -1;
        }
        c->n_rows++;
    }
    fclose(f);
    if (c->n_rows == 0) {
        hamr_log_error(inst, "plan file %s has no rows", path);
        return -1;
    }
    if (c->periodic && !(c->period > c->rows[(size_t)(c->n_rows - 1) * N_COLS])) {
        hamr_log_error(inst, "plan file %s: periodic plans need '# period_s = T' with T after the last row", path);
        return -1;
    }
    return 0;
}

/* The plan at time t: linear interpolation; periodic plans wrap, aperiodic ones hold the ends. */
static void plan_at(const Controller *c, double t, double *out) {
    const double *rows = c->rows;
    int n = c->n_rows;
    if (c->periodic) {
        t = fmod(t, c->period);
        if (t < 0) t += c->period;
    }
    if (t <= rows[0] && !c->periodic) {
        memcpy(out, rows + 1, sizeof(double) * (N_COLS - 1));
        return;
    }
    int k = 0;
    while (k + 1 < n && rows[(size_t)(k + 1) * N_COLS] <= t) k++;
    const double *a = rows + (size_t)k * N_COLS;
    const double *b;
    double tb;
    if (k + 1 < n) {
        b = a + N_COLS;
        tb = b[0];
    } else if (c->periodic) {
        b = rows; /* wrap to the first row one period later */
        tb = c->period + rows[0];
    } else {
        memcpy(out, a + 1, sizeof(double) * (N_COLS - 1));
        return;
    }
    double s = (t - a[0]) / (tb - a[0]);
    for (int j = 1; j < N_COLS; ++j) out[j - 1] = a[j] + s * (b[j] - a[j]);
}

/* The drive of the sample at time t from the estimate at t; `commit` keeps its error for the
 * next sample's derivative. */
static int compute(HamrInstance *inst, double t, int commit) {
    Controller *c = (Controller *)inst->user;
    double dt = c->have_prev ? t - c->t_prev : 0.0; /* the sample period */
    double plan_now[N_COLS - 1], plan_next[N_COLS - 1];
    plan_at(c, t, plan_now);
    plan_at(c, t + dt, plan_next); /* the feed-forward the ramp reaches at t + dt */
    double ramp_time = inst->r[VR_RAMP_TIME];
    double v_neutral = 0.5 * (inst->r[VR_DRIVE_MIN] + inst->r[VR_DRIVE_MAX]);
    double ramp = ramp_time > 0 ? fmin(1.0, fmax(0.0, t / ramp_time)) : 1.0;
    double ramp_next = ramp_time > 0 ? fmin(1.0, fmax(0.0, (t + dt) / ramp_time)) : 1.0;
    double e_now[N_ACT];
    for (int k = 0; k < N_ACT; ++k) {
        int leg = k / 2, lift = k % 2;
        double u0 = v_neutral + ramp_next * (plan_next[k] - v_neutral);
        double desired = ramp * plan_now[N_ACT + 2 * leg + lift];
        double estimate = hamr_input(inst, lift ? VR_LEG_EST_Z + leg : VR_LEG_EST_X + leg, t);
        double e = desired - estimate;
        double de = (c->have_prev && dt > 0) ? (e - c->e_prev[k]) / dt : 0.0;
        double kf = lift ? inst->r[VR_KF_LIFT] : inst->r[VR_KF_SWING];
        double kp = lift ? inst->r[VR_KP_LIFT] : inst->r[VR_KP_SWING];
        double kd = lift ? inst->r[VR_KD_LIFT] : inst->r[VR_KD_SWING];
        double u = v_neutral + kf * (u0 - v_neutral) + inst->r[VR_DIRECTION + k] * (kp * e + kd * de);
        inst->r[VR_U_SIG + k] = fmin(inst->r[VR_DRIVE_MAX], fmax(inst->r[VR_DRIVE_MIN], u));
        inst->r[VR_U_FF + k] = u0;
        if (lift) inst->r[VR_LEG_DES_Z + leg] = desired;
        else inst->r[VR_LEG_DES_X + leg] = desired;
        e_now[k] = e;
    }
    if (commit) {
        memcpy(c->e_prev, e_now, sizeof e_now);
        c->t_prev = t;
        c->have_prev = 1;
    }
    return 0;
}

static int controller_initialize(HamrInstance *inst) {
    Controller *c = (Controller *)calloc(1, sizeof(Controller));
    if (!c) return -1;
    inst->user = c;
    const char *param = inst->s[VR_PLAN_FILE];
    char path[4096];
    if (param && *param) snprintf(path, sizeof path, "%s", param);
    else snprintf(path, sizeof path, "%s/default.plan.csv", inst->resource_dir);
    if (parse_plan(inst, c, path)) return -1;
    return compute(inst, inst->time, 0);
}

/* Outputs of the sample at t from the inputs at t (direct feedthrough). */
static int controller_outputs(HamrInstance *inst, double t, const double *x) {
    (void)x;
    return compute(inst, t, 0);
}

/* The step from t commits the sample of t: the drive of t is what was output at t. */
static int controller_step(HamrInstance *inst, double t, double dt) {
    (void)dt;
    return compute(inst, t, 1);
}

static void controller_free(HamrInstance *inst) {
    Controller *c = (Controller *)inst->user;
    if (c) free(c->rows);
    free(c);
    inst->user = NULL;
}

const HamrModelInfo HAMR_MODEL = {
    HAMR_MODEL_COMMON,
    .initialize = controller_initialize,
    .outputs = controller_outputs,
    .step = controller_step,
    .free_model = controller_free,
};
