/* hamr_fmi2.c - the FMI 2.0 API over the core (hamr_fmu.c): the standard's calls, types and
 * logger; value references are the core's own (per type, from 0).  Co-Simulation and Model
 * Exchange: a binary is built for one of them (HamrModelInfo.model_exchange), which
 * fmi2Instantiate accepts; the other's calls are then refused by the state machine.  The FMI headers
 * come from the fmpy package at build time and ship in each FMU's sources/. */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "hamr_fmu.h"

/* ------------------------------------------------------------------ logging */
/* The logger gets the finished text as its format string, with '%' doubled: a logger that
 * formats it (as FMI 2.0 says it may) prints the text unchanged, and one that cannot (a ctypes
 * callback, variadic arguments out of its reach) still gets the text instead of "%s". */
static void emit(const fmi2CallbackFunctions *cb, const char *instance_name, fmi2Status status, const char *category,
                 const char *message) {
    if (!cb || !cb->logger) return;
    char escaped[2 * 1024];
    size_t w = 0;
    for (const char *r = message; *r && w + 2 < sizeof escaped; ++r) {
        if (*r == '%') escaped[w++] = '%';
        escaped[w++] = *r;
    }
    escaped[w] = 0;
    cb->logger(cb->componentEnvironment, instance_name, status, category, escaped);
}

static void logger(const HamrInstance *inst, HamrStatus status, const char *category, const char *message) {
    emit((const fmi2CallbackFunctions *)inst->log_callbacks, inst->instance_name, (fmi2Status)status, category, message);
}

/* An error before there is an instance to log through (fmi2Instantiate refusing). */
static void log_instantiation_error(const fmi2CallbackFunctions *cb, const char *instance_name, const char *fmt, ...) {
    char message[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(message, sizeof message, fmt, ap);
    va_end(ap);
    emit(cb, instance_name, fmi2Error, "logStatusError", message);
}

/* Resource location is a file URI (file:///path or file:/path): the path, %XX escapes decoded. */
static char *resource_path(const char *uri) {
    if (!uri) uri = "";
    const char *p = uri;
    if (strncmp(p, "file://", 7) == 0) p += 7;
    else if (strncmp(p, "file:", 5) == 0) p += 5;
    if (strncmp(p, "localhost/", 10) == 0) p += 9;
    char *path = (char *)malloc(strlen(p) + 1);
    if (!path) return NULL;
    char *w = path;
    for (const char *r = p; *r; ++r) {
        if (r[0] == '%' && r[1] && r[2]) {
            char hex[3] = {r[1], r[2], 0};
            *w++ = (char)strtol(hex, NULL, 16);
            r += 2;
        } else {
            *w++ = *r;
        }
    }
    *w = 0;
    return path;
}

#define INST ((HamrInstance *)c)
#define STATUS(call) ((fmi2Status)(call))

/* ------------------------------------------------------------------ common */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t n, const fmi2String categories[]) {
    (void)n; (void)categories;
    return STATUS(hamr_set_debug_logging(INST, __func__, loggingOn));
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)visible;
    const HamrModelInfo *m = &HAMR_MODEL;
    if (fmuType != (m->model_exchange ? fmi2ModelExchange : fmi2CoSimulation)) {
        log_instantiation_error(functions, instanceName, "%s is built for %s only", m->model_identifier,
                                m->model_exchange ? "Model Exchange" : "Co-Simulation");
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, m->guid) != 0) {
        log_instantiation_error(functions, instanceName, "GUID %s does not match this binary's %s: rebuild the FMU",
                                fmuGUID ? fmuGUID : "(null)", m->guid);
        return NULL;
    }
    char *resources = resource_path(fmuResourceLocation);
    HamrInstance *inst = resources ? hamr_instantiate(instanceName, resources, loggingOn, logger) : NULL;
    free(resources);
    if (!inst) {
        log_instantiation_error(functions, instanceName, "%s: out of memory", m->model_identifier);
        return NULL;
    }
    inst->log_callbacks = functions;
    return inst;
}

void fmi2FreeInstance(fmi2Component c) { hamr_free_instance(INST); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    return STATUS(hamr_setup_experiment(INST, __func__, startTime));
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return STATUS(hamr_enter_initialization(INST, __func__)); }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return STATUS(hamr_exit_initialization(INST, __func__)); }
fmi2Status fmi2Terminate(fmi2Component c) { return STATUS(hamr_terminate(INST, __func__)); }
fmi2Status fmi2Reset(fmi2Component c) { return STATUS(hamr_reset(INST, __func__)); }

/* ------------------------------------------------------------------ get / set */
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    return STATUS(hamr_get_real(INST, __func__, vr, nvr, value));
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    return STATUS(hamr_set_real(INST, __func__, vr, nvr, value));
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    return STATUS(hamr_get_integer(INST, __func__, vr, nvr, value));
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    return STATUS(hamr_set_integer(INST, __func__, vr, nvr, value));
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    (void)value;
    return STATUS(hamr_no_variables(INST, __func__, HAMR_STATES_GET, "Boolean", vr, nvr));
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    (void)value;
    return STATUS(hamr_no_variables(INST, __func__, HAMR_STATES_SET, "Boolean", vr, nvr));
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    return STATUS(hamr_get_string(INST, __func__, vr, nvr, value));
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    return STATUS(hamr_set_string(INST, __func__, vr, nvr, value));
}

/* ------------------------------------------------------------------ unsupported optional parts */
/* canGetAndSetFMUstate and canSerializeFMUstate are false; providesDirectionalDerivative is true
 * for Model Exchange (the CasADi Jacobian), false for Co-Simulation */
#define NO_FMU_STATE return STATUS(hamr_unsupported(INST, __func__, "FMU state is not supported"))
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)s; NO_FMU_STATE; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { (void)s; NO_FMU_STATE; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)s; NO_FMU_STATE; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) { (void)s; (void)n; NO_FMU_STATE; }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) { (void)s; (void)b; (void)n; NO_FMU_STATE; }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) { (void)b; (void)n; (void)s; NO_FMU_STATE; }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    return STATUS(hamr_get_directional_derivative(INST, __func__, vUnknown_ref, nUnknown, vKnown_ref, nKnown, dvKnown,
                                                  dvUnknown));
}

/* ------------------------------------------------------------------ Co-Simulation */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[], const fmi2Real value[]) {
    return STATUS(hamr_set_input_derivatives(INST, __func__, vr, nvr, order, value));
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)order; (void)value;
    HamrInstance *inst = INST;
    if (!inst || !hamr_begin(inst, __func__, HAMR_STATES_GET_OUTPUT_DERIVATIVES)) return fmi2Error;
    return nvr ? STATUS(hamr_fail(inst, "%s: output derivatives are not provided (maxOutputDerivativeOrder is 0)", __func__)) : fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real dt, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    return STATUS(hamr_do_step(INST, __func__, t, dt));
}

/* legal only while an asynchronous step is pending, and fmi2DoStep never returns fmi2Pending */
fmi2Status fmi2CancelStep(fmi2Component c) {
    if (!c) return fmi2Error;
    return STATUS(hamr_fail(INST, "%s is only allowed after fmi2DoStep returned fmi2Pending, which this FMU never does", __func__));
}

/* Status queries: fmi2DoStep never returns fmi2Pending or fmi2Discard, so only the time of the
 * last completed step has an answer. */
#define BEGIN_STATUS                        \
    HamrInstance *inst = INST;              \
    if (!inst || !hamr_begin(inst, __func__, HAMR_STATES_GET_STATUS)) return fmi2Error
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s; (void)value;
    BEGIN_STATUS;
    return fmi2Discard;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    BEGIN_STATUS;
    if (s == fmi2LastSuccessfulTime) { *value = inst->time; return fmi2OK; }
    return fmi2Discard;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s; (void)value;
    BEGIN_STATUS;
    return fmi2Discard;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    (void)s; (void)value;
    BEGIN_STATUS;
    return fmi2Discard;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s; (void)value;
    BEGIN_STATUS;
    return fmi2Discard;
}

/* ------------------------------------------------------------------ Model Exchange */
fmi2Status fmi2EnterEventMode(fmi2Component c) { return STATUS(hamr_enter_event_mode(INST, __func__)); }

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    fmi2Status status = STATUS(hamr_update_discrete_states(INST, __func__));
    if (status == fmi2OK && info) { /* no discrete states, no time events */
        info->newDiscreteStatesNeeded = fmi2False;
        info->terminateSimulation = fmi2False;
        info->nominalsOfContinuousStatesChanged = fmi2False;
        info->valuesOfContinuousStatesChanged = fmi2False;
        info->nextEventTimeDefined = fmi2False;
        info->nextEventTime = 0.0;
    }
    return status;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { return STATUS(hamr_enter_continuous_time_mode(INST, __func__)); }

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    fmi2Status status = STATUS(hamr_completed_integrator_step(INST, __func__));
    if (enterEventMode) *enterEventMode = fmi2False;
    if (terminateSimulation) *terminateSimulation = fmi2False;
    return status;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) { return STATUS(hamr_set_time(INST, __func__, time)); }
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    return STATUS(hamr_set_continuous_states(INST, __func__, x, nx));
}
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    return STATUS(hamr_get_derivatives(INST, __func__, derivatives, nx));
}
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    return STATUS(hamr_get_event_indicators(INST, __func__, eventIndicators, ni));
}
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    return STATUS(hamr_get_continuous_states(INST, __func__, x, nx));
}
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    return STATUS(hamr_get_nominals(INST, __func__, x_nominal, nx));
}
