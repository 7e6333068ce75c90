/* mocap.c - the motion-capture system: samples the chassis pose and the leg positions at `rate`
 * and delivers each sample `latency` later (paper Sec. IV-A: 500 Hz, 11 ms), optionally with
 * Gaussian noise.  Samples are taken at t0 + n/rate; a sample taken at ts appears at the outputs
 * from the first communication point >= ts + latency.  Before the first delivery the outputs
 * hold the sample taken at t0 (the robot was at rest before the trial).  Each delivered sample
 * carries the time it was taken (`sample_time`, as a Vicon frame carries its time stamp): with a
 * 2 ms communication step an 11 ms latency delivers at 12 ms, and an estimator that assumed
 * 11 ms would integrate over a window 1 ms short. */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "hamr_vars.h"

#define QUEUE 256
#define EPS_T 1e-9
#define HAMR_PI 3.14159265358979323846

typedef struct {
    double release[QUEUE];
    double taken[QUEUE];
    double value[QUEUE][HAMR_N_INPUTS];
    int head, count;
    double t0, next_sample;
    uint64_t rng;
} Mocap;

static double uniform(Mocap *m) { /* xorshift64* */
    m->rng ^= m->rng >> 12;
    m->rng ^= m->rng << 25;
    m->rng ^= m->rng >> 27;
    return ((m->rng * 2685821657736338717ULL) >> 11) * (1.0 / 9007199254740992.0);
}

static double gaussian(Mocap *m) { /* Box-Muller */
    double u1 = uniform(m), u2 = uniform(m);
    if (u1 < 1e-300) u1 = 1e-300;
    return sqrt(-2.0 * log(u1)) * cos(2.0 * HAMR_PI * u2);
}

static int sample(HamrInstance *inst, Mocap *m, double ts) {
    if (m->count == QUEUE) {
        hamr_log_error(inst, "sample queue full: latency * rate must stay below %d", QUEUE);
        return -1;
    }
    int slot = (m->head + m->count) % QUEUE;
    for (int k = 0; k < HAMR_N_INPUTS; ++k) {
        /* inputs: 3 positions (mm), 3 angles (rad), 8 leg positions (mm) */
        double sigma = (k >= 3 && k < 6) ? inst->r[VR_NOISE_ANGLE] : inst->r[VR_NOISE_POSITION];
        m->value[slot][k] = hamr_input(inst, HAMR_INPUT_VR[k], ts) + (sigma > 0 ? sigma * gaussian(m) : 0.0);
    }
    m->release[slot] = ts + inst->r[VR_LATENCY];
    m->taken[slot] = ts;
    m->count++;
    return 0;
}

/* the queued sample in `slot` to the outputs: the measured values (declared in the inputs'
 * order), then its time stamp */
static void deliver(HamrInstance *inst, Mocap *m, int slot) {
    for (int k = 0; k < HAMR_N_INPUTS; ++k) inst->r[HAMR_OUTPUT_VR[k]] = m->value[slot][k];
    inst->r[VR_SAMPLE_TIME] = m->taken[slot];
}

static int mocap_initialize(HamrInstance *inst) {
    if (!(inst->r[VR_RATE] > 0) || inst->r[VR_LATENCY] < 0) {
        hamr_log_error(inst, "rate must be > 0 and latency >= 0 (got %g Hz, %g s)", inst->r[VR_RATE], inst->r[VR_LATENCY]);
        return -1;
    }
    Mocap *m = (Mocap *)calloc(1, sizeof(Mocap));
    if (!m) return -1;
    inst->user = m;
    m->rng = 0x9E3779B97F4A7C15ULL ^ (uint64_t)(unsigned)inst->i[VR_SEED];
    if (!m->rng) m->rng = 1;
    m->t0 = inst->time;
    if (sample(inst, m, m->t0)) return -1;
    deliver(inst, m, m->head); /* pre-history */
    m->next_sample = m->t0 + 1.0 / inst->r[VR_RATE];
    return 0;
}

static int mocap_step(HamrInstance *inst, double t, double dt) {
    Mocap *m = (Mocap *)inst->user;
    double period = 1.0 / inst->r[VR_RATE];
    while (m->next_sample < t + dt - EPS_T) {
        if (sample(inst, m, m->next_sample)) return -1;
        m->next_sample = m->t0 + period * (round((m->next_sample - m->t0) / period) + 1.0);
    }
    while (m->count && m->release[m->head] <= t + dt + EPS_T) {
        deliver(inst, m, m->head);
        m->head = (m->head + 1) % QUEUE;
        m->count--;
    }
    return 0;
}

static void mocap_free(HamrInstance *inst) {
    free(inst->user);
    inst->user = NULL;
}

const HamrModelInfo HAMR_MODEL = {
    HAMR_MODEL_COMMON,
    .initialize = mocap_initialize,
    .step = mocap_step,
    .free_model = mocap_free,
};
