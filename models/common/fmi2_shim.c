/* The FMI 2.0 Co-Simulation entry points: each checks its call against a mask of the states it
 * is allowed in, traces the call on request, and delegates to the shared core. */
#include <string.h>
#include "fmu_core.h"

#define MASK_ALL_ALIVE (STATE_INSTANTIATED | STATE_INITIALIZATION | STATE_STEP_COMPLETE | \
                        STATE_STEP_FAILED | STATE_TERMINATED | STATE_ERROR)
#define MASK_fmi2SetDebugLogging        MASK_ALL_ALIVE
#define MASK_fmi2SetupExperiment        STATE_INSTANTIATED
#define MASK_fmi2EnterInitializationMode STATE_INSTANTIATED
#define MASK_fmi2ExitInitializationMode STATE_INITIALIZATION
#define MASK_fmi2Terminate              (STATE_STEP_COMPLETE | STATE_STEP_FAILED)
#define MASK_fmi2Reset                  MASK_ALL_ALIVE
#define MASK_fmi2GetValues              (STATE_INITIALIZATION | STATE_STEP_COMPLETE | \
                                         STATE_STEP_FAILED | STATE_TERMINATED | STATE_ERROR)
#define MASK_fmi2SetValues              (STATE_INSTANTIATED | STATE_INITIALIZATION | \
                                         STATE_STEP_COMPLETE)
#define MASK_fmi2GetFMUstate            (STATE_INSTANTIATED | STATE_INITIALIZATION | \
                                         STATE_STEP_COMPLETE | STATE_STEP_FAILED | \
                                         STATE_TERMINATED | STATE_ERROR)
#define MASK_fmi2SetFMUstate            (STATE_INSTANTIATED | STATE_INITIALIZATION | \
                                         STATE_STEP_COMPLETE | STATE_STEP_FAILED | \
                                         STATE_TERMINATED | STATE_ERROR)
#define MASK_fmi2DoStep                 STATE_STEP_COMPLETE
#define MASK_fmi2GetStatus              (STATE_STEP_COMPLETE | STATE_STEP_FAILED | STATE_TERMINATED)

/* Checks the instance and the call sequence; evaluates to the early return on failure. */
static int allowed(ModelInstance *inst, const char *function, unsigned int mask) {
    if (!inst) return 0;
    fmu_log(inst, fmi2OK, LOG_CALLS, "%s", function);
    if (inst->d.state & mask) return 1;
    log_error(inst, "%s: illegal call sequence (not allowed in the current state)", function);
    inst->d.state = STATE_ERROR;
    return 0;
}

#define CHECK(function) \
    ModelInstance *inst = (ModelInstance *)c; \
    if (!allowed(inst, #function, MASK_##function)) return fmi2Error

/* The status getters write through `value`: refuse NULL. */
#define CHECK_VALUE(function) \
    if (!value) { \
        log_error(inst, "%s: value must not be NULL", #function); \
        return fmi2Error; \
    }

/* A call that failed leaves the instance in the error state, as FMI 2.0 prescribes. */
static fmi2Status settle(ModelInstance *inst, fmi2Status status) {
    if (status == fmi2Error) inst->d.state = STATE_ERROR;
    return status;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions || !functions->allocateMemory || !functions->freeMemory) return NULL;
    const char *name = instanceName ? instanceName : "";
    if (fmuType != fmi2CoSimulation || !fmuGUID || strcmp(fmuGUID, INSTANTIATION_TOKEN) != 0) {
        if (functions->logger)
            functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError",
                              fmuType != fmi2CoSimulation
                                  ? "fmi2Instantiate: this FMU supports Co-Simulation only"
                                  : "fmi2Instantiate: the GUID does not match this FMU's "
                                    INSTANTIATION_TOKEN);
        return NULL;
    }
    return core_instantiate(name, functions, loggingOn);
}

void fmi2FreeInstance(fmi2Component c) {
    if (c) core_free((ModelInstance *)c);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    CHECK(fmi2SetDebugLogging);
    static const char *names[] = {"logStatusError", "logStatusWarning", "logEvents", "logCalls"};
    if (nCategories == 0) {  /* no categories named: the defaults, without call tracing */
        inst->logging_on = loggingOn;
        inst->log_categories = LOG_DEFAULT;
        return fmi2OK;
    }
    if (!categories) {
        log_error(inst, "fmi2SetDebugLogging: categories must not be NULL when nCategories = %zu",
                  nCategories);
        return settle(inst, fmi2Error);
    }
    unsigned int chosen = 0;
    for (size_t k = 0; k < nCategories; k++) {
        int found = 0;
        for (unsigned int j = 0; j < 4; j++) {
            if (categories[k] && strcmp(categories[k], names[j]) == 0) {
                chosen |= 1u << j;
                found = 1;
            }
        }
        if (!found) {
            log_error(inst, "fmi2SetDebugLogging: unknown log category '%s'",
                      categories[k] ? categories[k] : "(null)");
            return settle(inst, fmi2Error);
        }
    }
    inst->logging_on = loggingOn;  /* a refused call changes nothing */
    inst->log_categories = chosen;
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined,
                               fmi2Real stopTime) {
    CHECK(fmi2SetupExperiment);
    (void)toleranceDefined;
    (void)tolerance;
    if (isnan(startTime) || isinf(startTime) || (stopTimeDefined && !(stopTime >= startTime))) {
        log_error(inst, "fmi2SetupExperiment: need a finite startTime <= stopTime, got "
                        "startTime = %.16g, stopTime = %.16g", startTime, stopTime);
        return settle(inst, fmi2Error);
    }
    inst->d.start_time = startTime;
    inst->d.time = startTime;
    inst->d.stop_time = stopTime;
    inst->d.stop_time_defined = stopTimeDefined;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    CHECK(fmi2EnterInitializationMode);
    inst->d.state = STATE_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    CHECK(fmi2ExitInitializationMode);
    fmi2Status status = core_exit_initialization(inst);
    if (status == fmi2OK) inst->d.state = STATE_STEP_COMPLETE;
    return settle(inst, status);
}

fmi2Status fmi2Terminate(fmi2Component c) {
    CHECK(fmi2Terminate);
    inst->d.state = STATE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    CHECK(fmi2Reset);
    fmi2Real start = inst->d.start_time;
    core_reset(inst);
    inst->d.start_time = start;
    inst->d.time = start;
    return fmi2OK;
}

/* ---- get and set ---- */

#define GETTER(function, ctype, type) \
    fmi2Status function(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, ctype value[]) { \
        ModelInstance *inst = (ModelInstance *)c; \
        if (!allowed(inst, #function, MASK_fmi2GetValues)) return fmi2Error; \
        return settle(inst, core_get(inst, type, vr, nvr, value)); \
    }

#define SETTER(function, ctype, type) \
    fmi2Status function(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, \
                        const ctype value[]) { \
        ModelInstance *inst = (ModelInstance *)c; \
        if (!allowed(inst, #function, MASK_fmi2SetValues)) return fmi2Error; \
        return settle(inst, core_set(inst, type, vr, nvr, value)); \
    }

GETTER(fmi2GetReal, fmi2Real, TYPE_REAL)
GETTER(fmi2GetInteger, fmi2Integer, TYPE_INTEGER)
GETTER(fmi2GetBoolean, fmi2Boolean, TYPE_BOOLEAN)
SETTER(fmi2SetReal, fmi2Real, TYPE_REAL)
SETTER(fmi2SetInteger, fmi2Integer, TYPE_INTEGER)
SETTER(fmi2SetBoolean, fmi2Boolean, TYPE_BOOLEAN)

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
    ModelInstance *inst = (ModelInstance *)c;
    if (!allowed(inst, "fmi2GetString", MASK_fmi2GetValues)) return fmi2Error;
    (void)value;
    if (nvr == 0) return fmi2OK;
    log_error(inst, "fmi2GetString: this model has no String variables (value reference %u)",
              vr ? vr[0] : 0u);
    return settle(inst, fmi2Error);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    ModelInstance *inst = (ModelInstance *)c;
    if (!allowed(inst, "fmi2SetString", MASK_fmi2SetValues)) return fmi2Error;
    (void)value;
    if (nvr == 0) return fmi2OK;
    log_error(inst, "fmi2SetString: this model has no String variables (value reference %u)",
              vr ? vr[0] : 0u);
    return settle(inst, fmi2Error);
}

/* ---- FMU state ----
 * An FMUstate is only ever a pointer that this instance's fmi2GetFMUstate or
 * fmi2DeSerializeFMUstate returned and fmi2FreeFMUstate has not freed: anything else (a state of
 * another FMU or instance, a freed state, garbage) is refused before it is read. A refused state
 * is a bad argument, not a failure of the instance: the instance keeps its values and phase. */

/* Logs and returns 0 unless `state` is a live state of this instance. */
static int own_state(ModelInstance *inst, const char *function, fmi2FMUstate state) {
    if (core_state_owned(inst, state)) return 1;
    log_error(inst, "%s: FMUstate %p is not a state of this instance (expected one that its "
                    "fmi2GetFMUstate or fmi2DeSerializeFMUstate returned and that was not freed)",
              function, (void *)state);
    return 0;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK(fmi2GetFMUstate);
    if (!FMUstate) {
        log_error(inst, "fmi2GetFMUstate: FMUstate must not be NULL");
        return fmi2Error;
    }
    if (*FMUstate && !own_state(inst, "fmi2GetFMUstate", *FMUstate)) return fmi2Error;
    if (!*FMUstate) {
        fmi2FMUstate state = core_state_new(inst);
        if (!state) {
            log_error(inst, "fmi2GetFMUstate: out of memory");
            return settle(inst, fmi2Error);
        }
        *FMUstate = state;
    }
    core_state_save(inst, *FMUstate);
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    CHECK(fmi2SetFMUstate);
    if (!own_state(inst, "fmi2SetFMUstate", FMUstate)) return fmi2Error;
    return core_state_restore(inst, FMUstate);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    ModelInstance *inst = (ModelInstance *)c;
    if (!inst) return fmi2Error;
    fmu_log(inst, fmi2OK, LOG_CALLS, "fmi2FreeFMUstate");
    if (!FMUstate || !*FMUstate) return fmi2OK;
    if (!own_state(inst, "fmi2FreeFMUstate", *FMUstate)) return fmi2Error;
    core_state_free(inst, *FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    ModelInstance *inst = (ModelInstance *)c;
    if (!allowed(inst, "fmi2SerializedFMUstateSize", MASK_fmi2GetFMUstate)) return fmi2Error;
    if (!own_state(inst, "fmi2SerializedFMUstateSize", FMUstate)) return fmi2Error;
    if (!size) {
        log_error(inst, "fmi2SerializedFMUstateSize: size must not be NULL");
        return fmi2Error;
    }
    *size = core_serialized_size();
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size) {
    ModelInstance *inst = (ModelInstance *)c;
    if (!allowed(inst, "fmi2SerializeFMUstate", MASK_fmi2GetFMUstate)) return fmi2Error;
    if (!own_state(inst, "fmi2SerializeFMUstate", FMUstate)) return fmi2Error;
    if (!serializedState || size < core_serialized_size()) {
        log_error(inst, "fmi2SerializeFMUstate: expected a buffer of %zu bytes but got %zu",
                  core_serialized_size(), serializedState ? size : (size_t)0);
        return fmi2Error;
    }
    memcpy(serializedState, core_state_bytes(FMUstate), core_serialized_size());
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    ModelInstance *inst = (ModelInstance *)c;
    if (!allowed(inst, "fmi2DeSerializeFMUstate", MASK_fmi2SetFMUstate)) return fmi2Error;
    if (!FMUstate) {
        log_error(inst, "fmi2DeSerializeFMUstate: FMUstate must not be NULL");
        return fmi2Error;
    }
    if (*FMUstate && !own_state(inst, "fmi2DeSerializeFMUstate", *FMUstate)) return fmi2Error;
    if (core_check_serialized(inst, serializedState, size) != fmi2OK) return fmi2Error;
    if (!*FMUstate) {
        fmi2FMUstate state = core_state_new(inst);
        if (!state) {
            log_error(inst, "fmi2DeSerializeFMUstate: out of memory");
            return settle(inst, fmi2Error);
        }
        *FMUstate = state;
    }
    core_state_load(*FMUstate, serializedState);
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    ModelInstance *inst = (ModelInstance *)c;
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown;
    (void)dvUnknown;
    if (!inst) return fmi2Error;
    log_error(inst, "fmi2GetDirectionalDerivative: not provided by this FMU");
    return settle(inst, fmi2Error);
}

/* ---- co-simulation ---- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    ModelInstance *inst = (ModelInstance *)c;
    (void)vr; (void)nvr; (void)order; (void)value;
    if (!inst) return fmi2Error;
    log_error(inst, "fmi2SetRealInputDerivatives: canInterpolateInputs is false for this FMU");
    return settle(inst, fmi2Error);
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    ModelInstance *inst = (ModelInstance *)c;
    (void)vr; (void)nvr; (void)order; (void)value;
    if (!inst) return fmi2Error;
    log_error(inst, "fmi2GetRealOutputDerivatives: maxOutputDerivativeOrder is 0 for this FMU");
    return settle(inst, fmi2Error);
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    CHECK(fmi2DoStep);
    (void)noSetFMUStatePriorToCurrentPoint;
    fmi2Status status = core_do_step(inst, currentCommunicationPoint, communicationStepSize);
    return settle(inst, status);
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    ModelInstance *inst = (ModelInstance *)c;
    if (!inst) return fmi2Error;
    log_error(inst, "fmi2CancelStep: this FMU steps synchronously; there is nothing to cancel");
    return settle(inst, fmi2Error);
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    CHECK(fmi2GetStatus);
    CHECK_VALUE(fmi2GetStatus);
    (void)s;
    *value = fmi2OK;
    return fmi2Discard;  /* no asynchronous step: fmi2DoStepStatus etc. are not defined */
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    CHECK(fmi2GetStatus);
    CHECK_VALUE(fmi2GetRealStatus);
    if (s == fmi2LastSuccessfulTime) {
        *value = inst->d.time;
        return fmi2OK;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    CHECK(fmi2GetStatus);
    CHECK_VALUE(fmi2GetIntegerStatus);
    (void)s; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    CHECK(fmi2GetStatus);
    CHECK_VALUE(fmi2GetBooleanStatus);
    if (s == fmi2Terminated) {
        *value = fmi2False;
        return fmi2OK;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    CHECK(fmi2GetStatus);
    CHECK_VALUE(fmi2GetStringStatus);
    (void)s; (void)value;
    return fmi2Discard;
}
