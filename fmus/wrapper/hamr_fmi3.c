/* hamr_fmi3.c - the FMI 3.0 API over the core (hamr_fmu.c): Co-Simulation without event mode,
 * or Model Exchange for a binary built for it (HamrModelInfo.model_exchange).
 *
 * What differs from FMI 2 is mapped here and nowhere else:
 *   - value references are unique across types: 0 is `time` (the independent variable), then
 *     the core's Reals, Integers (Int32) and Strings in order (hamr_cosim.fmu.build.fmi3_vr);
 *   - a vector port is one Float64 array whose value reference is its first element's; its
 *     elements are the core's consecutive Reals (HamrModelInfo.real_elements gives the sizes);
 *   - the log callback takes the finished message (no format string);
 *   - FMI 3 has no input derivatives: inputs are held over a step, or ramped from the previous
 *     sample by the FMU's own `input_hold` parameter.
 * The FMI headers come from the fmpy package at build time and ship in each FMU's sources/. */
#include <limits.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "hamr_fmu.h"

#define TIME_VR 0u
#define IS_TIME UINT_MAX /* marks `time` among the core's value references */

static void logger(const HamrInstance *inst, HamrStatus status, const char *category, const char *message) {
    fmi3LogMessageCallback log = (fmi3LogMessageCallback)inst->log_function;
    if (log) log(inst->log_env, (fmi3Status)status, category, message);
}

#define INST ((HamrInstance *)instance)
#define STATUS(call) ((fmi3Status)(call))

/* ------------------------------------------------------------------ value references */
/* The core's value references of vr[] (arrays expanded to their elements, `time` as IS_TIME)
 * into `core`, which holds nValues; 0, or -1 after logging why. */
static int expand(HamrInstance *inst, const char *function, const fmi3ValueReference vr[], size_t nvr,
                  size_t n_values, unsigned int *core, const char *type, unsigned int first, int n, int allow_time) {
    const HamrModelInfo *m = inst->info;
    size_t j = 0;
    for (size_t k = 0; k < nvr; ++k) {
        int count = 1;
        unsigned int index = vr[k] - first;
        if (allow_time && vr[k] == TIME_VR) {
            index = IS_TIME;
        } else if (vr[k] < first || (int)index >= n) {
            hamr_fail(inst, "%s: value reference %u is not a %s variable of this FMU", function, vr[k], type);
            return -1;
        } else if (first == 1 && m->real_elements) {
            count = m->real_elements[index];
            if (count == 0) {
                hamr_fail(inst, "%s: value reference %u is not a variable of this FMU (it lies inside an array)", function, vr[k]);
                return -1;
            }
        }
        if (j + (size_t)count > n_values) {
            hamr_fail(inst, "%s: %zu values given for value references whose variables have more elements", function, n_values);
            return -1;
        }
        for (int e = 0; e < count; ++e) core[j++] = index == IS_TIME ? IS_TIME : index + (unsigned int)e;
    }
    if (j != n_values) {
        hamr_fail(inst, "%s: %zu values given for %zu elements", function, n_values, j);
        return -1;
    }
    return 0;
}

/* A scratch list of the core's value references: on the stack for the usual few. */
typedef struct {
    unsigned int local[128];
    unsigned int *p;
} Refs;

static unsigned int *refs(Refs *r, size_t n) {
    r->p = n <= sizeof r->local / sizeof r->local[0] ? r->local : (unsigned int *)malloc(n * sizeof(unsigned int));
    return r->p;
}
static void refs_free(Refs *r) {
    if (r->p != r->local) free(r->p);
}

#define FIRST_REAL 1u
#define FIRST_INTEGER (1u + (unsigned int)HAMR_MODEL.n_real)
#define FIRST_STRING (FIRST_INTEGER + (unsigned int)HAMR_MODEL.n_integer)

/* ------------------------------------------------------------------ common */
const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories, const fmi3String categories[]) {
    (void)nCategories; (void)categories;
    return STATUS(hamr_set_debug_logging(INST, __func__, loggingOn));
}

static void log_refusal(fmi3InstanceEnvironment env, fmi3LogMessageCallback log, const char *message) {
    if (log) log(env, fmi3Error, "logStatusError", message);
}

/* A new instance if this binary is built for the interface asked for and the token is its own. */
static HamrInstance *instantiate(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                 fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                 fmi3LogMessageCallback logMessage, int model_exchange) {
    const HamrModelInfo *m = &HAMR_MODEL;
    if (model_exchange != m->model_exchange) {
        log_refusal(instanceEnvironment, logMessage, m->model_exchange ? "this FMU is built for Model Exchange only"
                                                                       : "this FMU is built for Co-Simulation only");
        return NULL;
    }
    if (!instantiationToken || strcmp(instantiationToken, m->guid) != 0) {
        log_refusal(instanceEnvironment, logMessage, "the instantiation token does not match this binary's: rebuild the FMU");
        return NULL;
    }
    HamrInstance *inst = hamr_instantiate(instanceName, resourcePath, loggingOn, logger);
    if (!inst) {
        log_refusal(instanceEnvironment, logMessage, "out of memory");
        return NULL;
    }
    inst->log_env = instanceEnvironment;
    inst->log_function = (void (*)(void))logMessage;
    inst->vr_offset[0] = FIRST_REAL;
    inst->vr_offset[1] = FIRST_INTEGER;
    inst->vr_offset[2] = FIRST_STRING;
    return inst;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                          fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)visible;
    return instantiate(instanceName, instantiationToken, resourcePath, loggingOn, instanceEnvironment, logMessage, 1);
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                               fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    log_refusal(instanceEnvironment, logMessage, "this FMU supports Co-Simulation only");
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                         fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)visible; (void)earlyReturnAllowed; (void)requiredIntermediateVariables; (void)intermediateUpdate;
    if (eventModeUsed) {
        log_refusal(instanceEnvironment, logMessage, "this FMU has no event mode (hasEventMode is false): instantiate it with eventModeUsed = false");
        return NULL;
    }
    if (nRequiredIntermediateVariables) {
        log_refusal(instanceEnvironment, logMessage, "this FMU provides no intermediate update (providesIntermediateUpdate is false)");
        return NULL;
    }
    return instantiate(instanceName, instantiationToken, resourcePath, loggingOn, instanceEnvironment, logMessage, 0);
}

void fmi3FreeInstance(fmi3Instance instance) { hamr_free_instance(INST); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    /* FMI 2's fmi2SetupExperiment and fmi2EnterInitializationMode in one call, legal where both are */
    fmi3Status status = STATUS(hamr_setup_experiment(INST, __func__, startTime));
    return status == fmi3OK ? STATUS(hamr_enter_initialization(INST, __func__)) : status;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) { return STATUS(hamr_exit_initialization(INST, __func__)); }
fmi3Status fmi3Terminate(fmi3Instance instance) { return STATUS(hamr_terminate(INST, __func__)); }
fmi3Status fmi3Reset(fmi3Instance instance) { return STATUS(hamr_reset(INST, __func__)); }

/* Co-Simulation has no event mode (hasEventMode is false); Model Exchange has one, with nothing to
 * do in it (no event indicators, no time events, no discrete states). */
#define IS_ME (instance && INST->info->model_exchange)
#define NO_EVENT_MODE return STATUS(hamr_unsupported(INST, __func__, "this FMU has no event mode (hasEventMode is false)"))
fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    if (!IS_ME) NO_EVENT_MODE;
    return STATUS(hamr_enter_event_mode(INST, __func__));
}
fmi3Status fmi3EnterStepMode(fmi3Instance instance) { NO_EVENT_MODE; }
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate, fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged, fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime) {
    if (!IS_ME) NO_EVENT_MODE;
    fmi3Status status = STATUS(hamr_update_discrete_states(INST, __func__));
    if (discreteStatesNeedUpdate) *discreteStatesNeedUpdate = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (nominalsOfContinuousStatesChanged) *nominalsOfContinuousStatesChanged = fmi3False;
    if (valuesOfContinuousStatesChanged) *valuesOfContinuousStatesChanged = fmi3False;
    if (nextEventTimeDefined) *nextEventTimeDefined = fmi3False;
    if (nextEventTime) *nextEventTime = 0.0;
    return status;
}
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    return STATUS(hamr_unsupported(INST, __func__, "there are no discrete states (providesEvaluateDiscreteStates is false)"));
}

/* ------------------------------------------------------------------ get / set */
fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[], size_t nValues) {
    HamrInstance *inst = INST;
    /* the state check, and the outputs brought up to date (initial unknowns, feedthrough) */
    if (!inst || hamr_get_real(inst, __func__, NULL, 0, NULL) != HAMR_STATUS_OK) return fmi3Error;
    Refs r;
    unsigned int *core = refs(&r, nValues);
    if (!core) return STATUS(hamr_fail(inst, "%s: out of memory", __func__));
    int ok = expand(inst, __func__, vr, nvr, nValues, core, "Float64", FIRST_REAL, inst->info->n_real, 1) == 0;
    for (size_t k = 0; ok && k < nValues; ++k) values[k] = core[k] == IS_TIME ? inst->time : inst->r[core[k]];
    refs_free(&r);
    return ok ? fmi3OK : fmi3Error;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 values[], size_t nValues) {
    HamrInstance *inst = INST;
    if (!inst || !hamr_begin(inst, __func__, HAMR_STATES_SET)) return fmi3Error;
    for (size_t k = 0; k < nvr; ++k)
        if (vr[k] == TIME_VR) return STATUS(hamr_fail(inst, "%s: time is the independent variable: it cannot be set", __func__));
    Refs r;
    unsigned int *core = refs(&r, nValues);
    if (!core) return STATUS(hamr_fail(inst, "%s: out of memory", __func__));
    fmi3Status status = fmi3Error;
    if (expand(inst, __func__, vr, nvr, nValues, core, "Float64", FIRST_REAL, inst->info->n_real, 0) == 0)
        status = STATUS(hamr_set_real(inst, __func__, core, nValues, values));
    refs_free(&r);
    return status;
}

/* Int32 and String: the state check, the FMI 3 references mapped onto the core's, the core's call */
#define CORE_ACCESS(FUNC, CT, LABEL, FIRST, COUNT, STATES, CORE_FN)                                                  \
    fmi3Status FUNC(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, CT values[], size_t nValues) { \
        HamrInstance *inst = INST;                                                                                   \
        if (!inst || !hamr_begin(inst, __func__, STATES)) return fmi3Error;                                          \
        Refs r;                                                                                                      \
        unsigned int *core = refs(&r, nValues);                                                                      \
        if (!core) return STATUS(hamr_fail(inst, "%s: out of memory", __func__));                                    \
        fmi3Status status = fmi3Error;                                                                               \
        if (expand(inst, __func__, vr, nvr, nValues, core, LABEL, FIRST, inst->info->COUNT, 0) == 0)                  \
            status = STATUS(CORE_FN(inst, __func__, core, nValues, values));                                         \
        refs_free(&r);                                                                                               \
        return status;                                                                                               \
    }
CORE_ACCESS(fmi3GetInt32, fmi3Int32, "Int32", FIRST_INTEGER, n_integer, HAMR_STATES_GET, hamr_get_integer)
CORE_ACCESS(fmi3SetInt32, const fmi3Int32, "Int32", FIRST_INTEGER, n_integer, HAMR_STATES_SET, hamr_set_integer)
CORE_ACCESS(fmi3GetString, fmi3String, "String", FIRST_STRING, n_string, HAMR_STATES_GET, hamr_get_string)
CORE_ACCESS(fmi3SetString, const fmi3String, "String", FIRST_STRING, n_string, HAMR_STATES_SET, hamr_set_string)

/* the types this FMU has no variables of */
#define NONE_GET(NAME, CT)                                                                                          \
    fmi3Status fmi3Get##NAME(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, CT values[], size_t nValues) { \
        (void)values; (void)nValues;                                                                                \
        return STATUS(hamr_no_variables(INST, __func__, HAMR_STATES_GET, #NAME, vr, nvr));                          \
    }
#define NONE_SET(NAME, CT)                                                                                          \
    fmi3Status fmi3Set##NAME(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const CT values[], size_t nValues) { \
        (void)values; (void)nValues;                                                                                \
        return STATUS(hamr_no_variables(INST, __func__, HAMR_STATES_SET, #NAME, vr, nvr));                          \
    }
#define NONE(NAME, CT) NONE_GET(NAME, CT) NONE_SET(NAME, CT)
NONE(Float32, fmi3Float32)
NONE(Int8, fmi3Int8)
NONE(UInt8, fmi3UInt8)
NONE(Int16, fmi3Int16)
NONE(UInt16, fmi3UInt16)
NONE(UInt32, fmi3UInt32)
NONE(Int64, fmi3Int64)
NONE(UInt64, fmi3UInt64)
NONE(Boolean, fmi3Boolean)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, size_t valueSizes[],
                         fmi3Binary values[], size_t nValues) {
    (void)valueSizes; (void)values; (void)nValues;
    return STATUS(hamr_no_variables(INST, __func__, HAMR_STATES_GET, "Binary", vr, nvr));
}
fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues) {
    (void)valueSizes; (void)values; (void)nValues;
    return STATUS(hamr_no_variables(INST, __func__, HAMR_STATES_SET, "Binary", vr, nvr));
}
fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[]) {
    (void)values;
    return STATUS(hamr_no_variables(INST, __func__, HAMR_STATES_GET, "Clock", vr, nvr));
}
fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[]) {
    (void)values;
    return STATUS(hamr_no_variables(INST, __func__, HAMR_STATES_SET, "Clock", vr, nvr));
}

/* ------------------------------------------------------------------ unsupported optional parts */
#define UNSUPPORTED(what) return STATUS(hamr_unsupported(INST, __func__, what))
#define NO_CLOCKS UNSUPPORTED("this FMU has no clocks")
#define NO_FMU_STATE UNSUPPORTED("FMU state is not supported (canGetAndSetFMUState is false)")
fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference, size_t *nDependencies) {
    (void)valueReference; (void)nDependencies;
    UNSUPPORTED("dependencies are given by the model description's ModelStructure only");
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent, size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[], size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[], size_t nDependencies) {
    (void)dependent; (void)elementIndicesOfDependent; (void)independents; (void)elementIndicesOfIndependents;
    (void)dependencyKinds; (void)nDependencies;
    UNSUPPORTED("dependencies are given by the model description's ModelStructure only");
}
fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *s) { (void)s; NO_FMU_STATE; }
fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState s) { (void)s; NO_FMU_STATE; }
fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *s) { (void)s; NO_FMU_STATE; }
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState s, size_t *size) { (void)s; (void)size; NO_FMU_STATE; }
fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState s, fmi3Byte b[], size_t size) { (void)s; (void)b; (void)size; NO_FMU_STATE; }
fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte b[], size_t size, fmi3FMUState *s) { (void)b; (void)size; (void)s; NO_FMU_STATE; }
/* Model Exchange (providesDirectionalDerivatives): unknowns and knowns are arrays or scalars, the
 * seed and the sensitivity their elements in order. */
fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                        fmi3Float64 sensitivity[], size_t nSensitivity) {
    HamrInstance *inst = INST;
    if (!inst || !hamr_begin(inst, __func__, HAMR_STATES_GET_DERIVATIVES)) return fmi3Error;
    if (!inst->info->model_exchange) UNSUPPORTED("directional derivatives are not provided");
    Refs ru, rk;
    unsigned int *u = refs(&ru, nSensitivity), *k = refs(&rk, nSeed);
    fmi3Status status = fmi3Error;
    if (!u || !k)
        hamr_fail(inst, "%s: out of memory", __func__);
    else if (expand(inst, __func__, unknowns, nUnknowns, nSensitivity, u, "Float64", FIRST_REAL, inst->info->n_real, 0) == 0 &&
             expand(inst, __func__, knowns, nKnowns, nSeed, k, "Float64", FIRST_REAL, inst->info->n_real, 0) == 0)
        status = STATUS(hamr_get_directional_derivative(inst, __func__, u, nSensitivity, k, nSeed, seed, sensitivity));
    refs_free(&ru);
    refs_free(&rk);
    return status;
}
fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                    fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed; (void)sensitivity; (void)nSensitivity;
    UNSUPPORTED("adjoint derivatives are not provided");
}
fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) { UNSUPPORTED("this FMU has no structural parameters to configure"); }
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) { UNSUPPORTED("this FMU has no structural parameters to configure"); }
fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[]) {
    (void)vr; (void)nvr; (void)intervals; (void)qualifiers; NO_CLOCKS;
}
fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 counters[],
                                   fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]) {
    (void)vr; (void)nvr; (void)counters; (void)resolutions; (void)qualifiers; NO_CLOCKS;
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 shifts[]) {
    (void)vr; (void)nvr; (void)shifts; NO_CLOCKS;
}
fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 counters[],
                                fmi3UInt64 resolutions[]) {
    (void)vr; (void)nvr; (void)counters; (void)resolutions; NO_CLOCKS;
}
fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 intervals[]) {
    (void)vr; (void)nvr; (void)intervals; NO_CLOCKS;
}
fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
    (void)vr; (void)nvr; (void)counters; (void)resolutions; NO_CLOCKS;
}
fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 shifts[]) {
    (void)vr; (void)nvr; (void)shifts; NO_CLOCKS;
}
fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[]) {
    (void)vr; (void)nvr; (void)counters; (void)resolutions; NO_CLOCKS;
}

/* ------------------------------------------------------------------ Co-Simulation */
fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 orders[],
                                    fmi3Float64 values[], size_t nValues) {
    (void)vr; (void)orders; (void)values; (void)nValues;
    HamrInstance *inst = INST;
    if (!inst || !hamr_begin(inst, __func__, HAMR_STATES_GET_OUTPUT_DERIVATIVES)) return fmi3Error;
    return nvr ? STATUS(hamr_fail(inst, "%s: output derivatives are not provided (maxOutputDerivativeOrder is 0)", __func__)) : fmi3OK;
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    (void)noSetFMUStatePriorToCurrentPoint;
    fmi3Status status = STATUS(hamr_do_step(INST, __func__, currentCommunicationPoint, communicationStepSize));
    /* no events, never early, never asking to stop: the step either completed or failed */
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (lastSuccessfulTime && instance) *lastSuccessfulTime = INST->time;
    return status;
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference, fmi3Float64 activationTime) {
    (void)clockReference; (void)activationTime;
    UNSUPPORTED("this FMU supports Co-Simulation only, not Scheduled Execution");
}

/* ------------------------------------------------------------------ Model Exchange */
/* Refused in a Co-Simulation instance (fmi3InstantiateCoSimulation made it). */
#define ME_ONLY \
    if (!IS_ME) return STATUS(hamr_unsupported(INST, __func__, "this FMU is instantiated for Co-Simulation: Model Exchange calls are not allowed"))
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    ME_ONLY;
    return STATUS(hamr_enter_continuous_time_mode(INST, __func__));
}
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    ME_ONLY;
    fmi3Status status = STATUS(hamr_completed_integrator_step(INST, __func__));
    if (enterEventMode) *enterEventMode = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    return status;
}
fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    ME_ONLY;
    return STATUS(hamr_set_time(INST, __func__, time));
}
fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 x[], size_t nx) {
    ME_ONLY;
    return STATUS(hamr_set_continuous_states(INST, __func__, x, nx));
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 dx[], size_t nx) {
    ME_ONLY;
    return STATUS(hamr_get_derivatives(INST, __func__, dx, nx));
}
fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 z[], size_t nz) {
    ME_ONLY;
    return STATUS(hamr_get_event_indicators(INST, __func__, z, nz));
}
fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 x[], size_t nx) {
    ME_ONLY;
    return STATUS(hamr_get_continuous_states(INST, __func__, x, nx));
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nx) {
    ME_ONLY;
    return STATUS(hamr_get_nominals(INST, __func__, nominals, nx));
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *n) {
    ME_ONLY;
    *n = 0;
    return fmi3OK;
}
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *n) {
    ME_ONLY;
    *n = (size_t)INST->info->n_states;
    return fmi3OK;
}
