/* The shared co-simulation core: logging, get/set by value reference with range checks,
 * doStep with equal internal sub-steps, and the FMU state as a copy of ModelData. */
#include <float.h>
#include <stdio.h>
#include <string.h>
#include "fmu_core.h"

#define LOG_BUFFER_SIZE 1024
#define STATE_MAGIC 0x4c534653u   /* "LSFS" */

typedef struct {
    unsigned int magic;
    unsigned int size;
    char token[40];
} StateHeader;

/* An FMU state in memory: a link in its instance's list, then the serialized bytes (a
 * StateHeader and the ModelData). The shim hands out pointers to nodes only, and every call
 * that takes an FMUstate looks it up in the list before touching it, so that a state of another
 * FMU, of another instance, a freed one or garbage is refused without being read. */
struct StateNode {
    StateNode *next;
    fmi2Byte bytes[];
};

static const char *category_name(LogCategory category) {
    switch (category) {
        case LOG_STATUS_ERROR: return "logStatusError";
        case LOG_STATUS_WARNING: return "logStatusWarning";
        case LOG_EVENTS: return "logEvents";
        default: return "logCalls";
    }
}

void fmu_log(ModelInstance *inst, fmi2Status status, LogCategory category, const char *format, ...) {
    if (!inst || !inst->callbacks.logger) return;
    int always = status == fmi2Error || status == fmi2Fatal || status == fmi2Warning;
    int enabled = inst->logging_on && (inst->log_categories & category);
    if (!always && !enabled) return;
    char text[LOG_BUFFER_SIZE], escaped[2 * LOG_BUFFER_SIZE];
    size_t prefix = inst->log_context ? (size_t)snprintf(text, sizeof(text), "%s",
                                                         inst->log_context) : 0;
    if (prefix >= sizeof(text)) prefix = sizeof(text) - 1;
    va_list args;
    va_start(args, format);
    vsnprintf(text + prefix, sizeof(text) - prefix, format, args);
    va_end(args);
    /* the importer may treat the message as a format string: escape every '%' */
    size_t k = 0;
    for (const char *c = text; *c; c++) {
        if (*c == '%') escaped[k++] = '%';
        escaped[k++] = *c;
    }
    escaped[k] = '\0';
    inst->callbacks.logger(inst->callbacks.componentEnvironment, inst->instance_name, status,
                           category_name(category), escaped);
}

ModelInstance *core_instantiate(fmi2String instance_name, const fmi2CallbackFunctions *callbacks,
                                fmi2Boolean logging_on) {
    ModelInstance *inst = callbacks->allocateMemory(1, sizeof(ModelInstance));
    if (!inst) return NULL;
    memset(inst, 0, sizeof(ModelInstance));
    inst->callbacks = *callbacks;
    size_t length = strlen(instance_name) + 1;
    inst->instance_name = callbacks->allocateMemory(length, 1);
    if (!inst->instance_name) {
        callbacks->freeMemory(inst);
        return NULL;
    }
    memcpy(inst->instance_name, instance_name, length);
    inst->logging_on = logging_on;
    inst->log_categories = LOG_DEFAULT;
    core_reset(inst);
    return inst;
}

void core_free(ModelInstance *inst) {
    fmi2CallbackFreeMemory free_memory = inst->callbacks.freeMemory;
    while (inst->states) {  /* states the importer did not free die with their instance */
        StateNode *next = inst->states->next;
        free_memory(inst->states);
        inst->states = next;
    }
    free_memory(inst->instance_name);
    free_memory(inst);
}

void core_reset(ModelInstance *inst) {
    memset(&inst->d, 0, sizeof(ModelData));
    setStartValues(&inst->d.v);
    inst->d.state = STATE_INSTANTIATED;
    inst->d.outputs_dirty = fmi2True;
}

/* ---- variables ---- */

static const VariableInfo *find_variable(fmi2ValueReference vr, size_t *element) {
    for (size_t k = 0; k < VARIABLE_COUNT; k++) {
        const VariableInfo *info = &VARIABLE_TABLE[k];
        if (vr >= info->vr && vr < info->vr + info->count) {
            *element = vr - info->vr;
            return info;
        }
    }
    return NULL;
}

static const char *type_name(VariableType type) {
    return type == TYPE_REAL ? "Real" : type == TYPE_INTEGER ? "Integer" : "Boolean";
}

static size_t element_size(VariableType type) {
    return type == TYPE_REAL ? sizeof(fmi2Real) : type == TYPE_INTEGER ? sizeof(fmi2Integer)
                                                                       : sizeof(fmi2Boolean);
}

static void *element_address(ModelInstance *inst, const VariableInfo *info, size_t element) {
    return (char *)&inst->d.v + info->offset + element * element_size(info->type);
}

/* Looks up vr and checks its type; logs and returns NULL if either is wrong. */
static const VariableInfo *lookup(ModelInstance *inst, const char *function, VariableType type,
                                  fmi2ValueReference vr, size_t *element) {
    const VariableInfo *info = find_variable(vr, element);
    if (!info) {
        log_error(inst, "%s: unknown value reference %u", function, vr);
        return NULL;
    }
    if (info->type != type) {
        log_error(inst, "%s: variable %s (value reference %u) is a %s, not a %s", function,
                  info->name, vr, type_name(info->type), type_name(type));
        return NULL;
    }
    return info;
}

fmi2Status core_get(ModelInstance *inst, VariableType type, const fmi2ValueReference vr[],
                    size_t n, void *values) {
    const char *function = type == TYPE_REAL ? "fmi2GetReal" : type == TYPE_INTEGER
                               ? "fmi2GetInteger" : "fmi2GetBoolean";
    if (n > 0 && (!vr || !values)) {
        log_error(inst, "%s: vr and value arrays must not be NULL", function);
        return fmi2Error;
    }
    if (inst->d.outputs_dirty) {
        /* outputs come from validated parameters only: before initialization ends, or in the
         * error state after it was refused, check them here (once initialized they are) */
        if (!(inst->d.state & STATES_INITIALIZED)) {
            inst->log_context = type == TYPE_REAL ? "fmi2GetReal: no outputs while "
                                : type == TYPE_INTEGER ? "fmi2GetInteger: no outputs while "
                                                       : "fmi2GetBoolean: no outputs while ";
            fmi2Status valid = model_validate(inst);
            inst->log_context = NULL;
            if (valid != fmi2OK) return fmi2Error;
        }
        /* in initialization mode the outputs follow the initial values as they are set */
        if (inst->d.state == STATE_INITIALIZATION) {
            inst->d.time = inst->d.start_time;
            model_initialize(inst);
        }
        model_calculate_outputs(inst);
        inst->d.outputs_dirty = fmi2False;
    }
    size_t size = element_size(type);
    for (size_t k = 0; k < n; k++) {
        size_t element;
        const VariableInfo *info = lookup(inst, function, type, vr[k], &element);
        if (!info) return fmi2Error;
        memcpy((char *)values + k * size, element_address(inst, info, element), size);
    }
    return fmi2OK;
}

/* May this variable be set in the current state? (FMI 2.0 CS, table of causality/variability) */
static int settable(const ModelInstance *inst, const VariableInfo *info) {
    ModelState s = inst->d.state;
    if (info->causality == CAUSALITY_INPUT)
        return s & (STATE_INSTANTIATED | STATE_INITIALIZATION | STATE_STEP_COMPLETE);
    if (info->causality == CAUSALITY_PARAMETER) {
        ModelState allowed = STATE_INSTANTIATED | STATE_INITIALIZATION;
        if (info->tunable) allowed |= STATE_STEP_COMPLETE;
        return s & allowed;
    }
    return 0;
}

static double as_double(VariableType type, const void *value) {
    if (type == TYPE_REAL) return *(const fmi2Real *)value;
    if (type == TYPE_INTEGER) return *(const fmi2Integer *)value;
    return *(const fmi2Boolean *)value;
}

/* The name of one element, e.g. "marker_{i}_x" element 2 -> "marker_3_x". */
static const char *element_name(const VariableInfo *info, size_t element, char *buffer,
                                size_t size) {
    const char *brace = info->count > 1 ? strstr(info->name, "{i}") : NULL;
    if (!brace) return info->name;
    snprintf(buffer, size, "%.*s%zu%s", (int)(brace - info->name), info->name, element + 1,
             brace + 3);
    return buffer;
}

static const char *role(const VariableInfo *info) {
    if (info->causality == CAUSALITY_OUTPUT) return "an output";
    if (info->causality == CAUSALITY_INPUT) return "an input";
    return info->tunable ? "a tunable parameter"
                         : "a fixed parameter, settable only before initialization ends";
}

/* Checks value x of one element against its type, finiteness and [min, max] (NaN-safe); logs
 * why it is refused, as "<function>: <context>variable <name> must be ..., got ...". */
static int valid_value(ModelInstance *inst, const char *function, const char *context,
                       const VariableInfo *info, size_t element, double x) {
    char name[96];
    if (info->type == TYPE_BOOLEAN) {
        if (x == fmi2True || x == fmi2False) return 1;
        log_error(inst, "%s: %svariable %s must be fmi2True or fmi2False, got %.16g", function,
                  context, element_name(info, element, name, sizeof(name)), x);
        return 0;
    }
    if (!isfinite(x)) {
        log_error(inst, "%s: %svariable %s must be a finite number, got %.16g", function, context,
                  element_name(info, element, name, sizeof(name)), x);
        return 0;
    }
    if (!(x >= info->min && x <= info->max)) {
        log_error(inst, "%s: %svariable %s must be in [%.16g, %.16g], got %.16g", function,
                  context, element_name(info, element, name, sizeof(name)), info->min, info->max,
                  x);
        return 0;
    }
    return 1;
}

/* Checks one value against the variable's rules; logs why it is refused. */
static int acceptable(ModelInstance *inst, const char *function, const VariableInfo *info,
                      size_t element, const void *value) {
    char name[96];
    if (!settable(inst, info)) {
        log_error(inst, "%s: variable %s cannot be set in this state (it is %s)", function,
                  element_name(info, element, name, sizeof(name)), role(info));
        return 0;
    }
    return valid_value(inst, function, "", info, element, as_double(info->type, value));
}

fmi2Status core_set(ModelInstance *inst, VariableType type, const fmi2ValueReference vr[],
                    size_t n, const void *values) {
    const char *function = type == TYPE_REAL ? "fmi2SetReal" : type == TYPE_INTEGER
                               ? "fmi2SetInteger" : "fmi2SetBoolean";
    if (n > 0 && (!vr || !values)) {
        log_error(inst, "%s: vr and value arrays must not be NULL", function);
        return fmi2Error;
    }
    size_t size = element_size(type);
    int tunable_changed = 0;
    /* check every value first so that a refused call changes nothing */
    for (size_t k = 0; k < n; k++) {
        size_t element;
        const VariableInfo *info = lookup(inst, function, type, vr[k], &element);
        if (!info || !acceptable(inst, function, info, element, (const char *)values + k * size))
            return fmi2Error;
        tunable_changed |= info->causality == CAUSALITY_PARAMETER &&
                           inst->d.state == STATE_STEP_COMPLETE;
    }
    if (tunable_changed) inst->scratch_variables = inst->d.v;
    for (size_t k = 0; k < n; k++) {
        size_t element;
        const VariableInfo *info = find_variable(vr[k], &element);
        memcpy(element_address(inst, info, element), (const char *)values + k * size, size);
    }
    inst->d.outputs_dirty = fmi2True;
    if (tunable_changed && model_validate(inst) != fmi2OK) {
        inst->d.v = inst->scratch_variables;  /* a refused tunable change leaves the old values */
        return fmi2Error;
    }
    return fmi2OK;
}

/* ---- initialization and stepping ---- */

fmi2Status core_exit_initialization(ModelInstance *inst) {
    if (model_validate(inst) != fmi2OK) return fmi2Error;
    inst->d.time = inst->d.start_time;
    model_initialize(inst);
    inst->d.outputs_dirty = fmi2True;
    log_event(inst, "initialized at t = %.16g", inst->d.time);
    return fmi2OK;
}

static int same_time(double a, double b) {
    return fabs(a - b) <= 1e-12 * fmax(1.0, fmax(fabs(a), fabs(b)));
}

fmi2Status core_do_step(ModelInstance *inst, fmi2Real t, fmi2Real h) {
    if (!(h > 0.0) || isinf(h)) {
        log_error(inst, "fmi2DoStep: communicationStepSize must be > 0, got %.16g", h);
        return fmi2Error;
    }
    if (!same_time(t, inst->d.time)) {
        log_error(inst, "fmi2DoStep: expected currentCommunicationPoint = %.16g but was %.16g",
                  inst->d.time, t);
        return fmi2Error;
    }
    fmi2Real t_end = t + h;
    if (!isfinite(t_end)) {
        log_error(inst, "fmi2DoStep: the step from %.16g s by %.16g s ends past the largest "
                        "time %.16g s", t, h, DBL_MAX);
        return fmi2Error;
    }
    if (inst->d.stop_time_defined && t_end > inst->d.stop_time &&
        !same_time(t_end, inst->d.stop_time)) {
        log_error(inst, "fmi2DoStep: step to %.16g goes past the stop time %.16g", t_end,
                  inst->d.stop_time);
        return fmi2Error;
    }
    /* count the sub-steps as a double first: h / max_step may exceed any integer */
    fmi2Real max_step = model_max_internal_step(inst);
    double steps = max_step > 0.0 ? ceil(h / max_step * (1.0 - 1e-12)) : 1.0;
    if (!(steps >= 1.0)) steps = 1.0;
    if (!(steps <= MAX_INTERNAL_STEPS)) {
        log_error(inst, "fmi2DoStep: communicationStepSize %.16g s needs %.16g internal steps of "
                        "at most %.16g s; at most %d allowed per doStep (MAX_INTERNAL_STEPS)",
                  h, steps, max_step, MAX_INTERNAL_STEPS);
        return fmi2Error;
    }
    long n = (long)steps;
    double resolution = TIME_RESOLUTION * fmax(1.0, fmax(fabs(t), fabs(t_end)));
    fmi2Real t_first = n == 1 ? t_end : t + h / (double)n;
    if (!(h / (double)n >= resolution) || !(t_first > inst->d.time)) {
        log_error(inst, "fmi2DoStep: communicationStepSize %.16g s at t = %.16g s gives internal "
                        "steps of %.16g s; they must be at least the time resolution %.16g s "
                        "(TIME_RESOLUTION * max(1 s, |t|, |t + h|))",
                  h, t, h / (double)n, resolution);
        return fmi2Error;
    }
    for (long k = 1; k <= n; k++) {
        /* equal sub-steps; the last lands exactly on t + h */
        fmi2Real t_k = k == n ? t_end : t + h * (double)k / (double)n;
        if (model_step(inst, t_k) != fmi2OK) return fmi2Error;
        inst->d.time = t_k;
    }
    inst->d.outputs_dirty = fmi2True;
    return fmi2OK;
}

/* ---- FMU state ---- */

size_t core_serialized_size(void) { return sizeof(StateHeader) + sizeof(ModelData); }

fmi2FMUstate core_state_new(ModelInstance *inst) {
    StateNode *node = inst->callbacks.allocateMemory(1, sizeof(StateNode) +
                                                     core_serialized_size());
    if (!node) return NULL;
    node->next = inst->states;
    inst->states = node;
    return node;
}

int core_state_owned(const ModelInstance *inst, fmi2FMUstate state) {
    for (const StateNode *node = inst->states; node; node = node->next)
        if ((const void *)node == (const void *)state) return 1;
    return 0;
}

void core_state_free(ModelInstance *inst, fmi2FMUstate state) {
    for (StateNode **link = &inst->states; *link; link = &(*link)->next) {
        if ((void *)*link == (void *)state) {
            StateNode *node = *link;
            *link = node->next;
            memset(node->bytes, 0, sizeof(StateHeader));
            inst->callbacks.freeMemory(node);
            return;
        }
    }
}

const fmi2Byte *core_state_bytes(fmi2FMUstate state) {
    return ((const StateNode *)state)->bytes;
}

void core_state_save(const ModelInstance *inst, fmi2FMUstate state) {
    fmi2Byte *bytes = ((StateNode *)state)->bytes;
    StateHeader header;
    memset(&header, 0, sizeof(header));
    header.magic = STATE_MAGIC;
    header.size = (unsigned int)sizeof(ModelData);
    snprintf(header.token, sizeof(header.token), "%s", INSTANTIATION_TOKEN);
    memcpy(bytes, &header, sizeof(header));
    memcpy(bytes + sizeof(header), &inst->d, sizeof(ModelData));
}

void core_state_load(fmi2FMUstate state, const fmi2Byte *bytes) {
    memcpy(((StateNode *)state)->bytes, bytes, core_serialized_size());
}

/* Is the phase one an FMU state can be taken in (exactly one of those flags)? */
static int storable_phase(unsigned int phase) {
    unsigned int storable = STATE_INSTANTIATED | STATE_INITIALIZATION | STATE_STEP_COMPLETE |
                            STATE_STEP_FAILED | STATE_TERMINATED | STATE_ERROR;
    return phase != 0 && (phase & (phase - 1)) == 0 && (phase & storable);
}

/* Checks inst->d, just copied from a state, like parameters: phase, flags, times, every input
 * and parameter against its range, the model's cross-checks once initialized, and the model's
 * internal states. */
static fmi2Status check_state(ModelInstance *inst, const char *function) {
    const ModelData *d = &inst->d;
    if (!storable_phase((unsigned int)d->state)) {
        log_error(inst, "%s: damaged state: phase %u is not one of the FMI states a state can be "
                        "taken in", function, (unsigned int)d->state);
        return fmi2Error;
    }
    if (!(d->stop_time_defined == fmi2True || d->stop_time_defined == fmi2False) ||
        !(d->outputs_dirty == fmi2True || d->outputs_dirty == fmi2False)) {
        log_error(inst, "%s: damaged state: flags must be fmi2True or fmi2False, got "
                        "stop_time_defined = %d, outputs_dirty = %d", function,
                  (int)d->stop_time_defined, (int)d->outputs_dirty);
        return fmi2Error;
    }
    if (!isfinite(d->start_time) || !isfinite(d->time) || !(d->time >= d->start_time) ||
        (d->stop_time_defined && !(d->stop_time >= d->start_time))) {
        log_error(inst, "%s: damaged state: need finite times with start time <= time (and <= "
                        "stop time if defined), got start time %.16g s, time %.16g s, stop time "
                        "%.16g s", function, d->start_time, d->time, d->stop_time);
        return fmi2Error;
    }
    for (size_t k = 0; k < VARIABLE_COUNT; k++) {
        const VariableInfo *info = &VARIABLE_TABLE[k];
        if (info->causality != CAUSALITY_PARAMETER && info->causality != CAUSALITY_INPUT)
            continue;  /* outputs are recomputed from the checked state before any get */
        for (size_t e = 0; e < info->count; e++) {
            double x = as_double(info->type, element_address(inst, info, e));
            if (!valid_value(inst, function, "damaged state: ", info, e, x)) return fmi2Error;
        }
    }
    if (d->state & STATES_INITIALIZED) {
        inst->log_context = strcmp(function, "fmi2SetFMUstate") == 0
                                ? "fmi2SetFMUstate: damaged state: "
                                : "fmi2DeSerializeFMUstate: damaged state: ";
        fmi2Status valid = model_validate(inst);
        inst->log_context = NULL;
        if (valid != fmi2OK) return fmi2Error;
    }
    return model_check_state(inst, function);
}

/* Checks the ModelData in `body`; keeps it in inst->d if `adopt` and it is valid, else leaves
 * the instance exactly as it was. */
static fmi2Status check_body(ModelInstance *inst, const char *function, const fmi2Byte *body,
                             int adopt) {
    inst->scratch_data = inst->d;
    memcpy(&inst->d, body, sizeof(ModelData));
    fmi2Status status = check_state(inst, function);
    if (status == fmi2OK && adopt) {
        inst->d.outputs_dirty = fmi2True;  /* outputs follow from the checked state, never trusted */
        return fmi2OK;
    }
    inst->d = inst->scratch_data;
    return status;
}

fmi2Status core_check_serialized(ModelInstance *inst, const fmi2Byte *bytes, size_t size) {
    const char *function = "fmi2DeSerializeFMUstate";
    StateHeader header;
    if (!bytes || size != core_serialized_size()) {
        log_error(inst, "%s: expected %zu bytes but got %zu", function, core_serialized_size(),
                  bytes ? size : (size_t)0);
        return fmi2Error;
    }
    memcpy(&header, bytes, sizeof(header));
    char token[40];
    snprintf(token, sizeof(token), "%s", INSTANTIATION_TOKEN);
    if (header.magic != STATE_MAGIC || header.size != sizeof(ModelData) ||
        strncmp(header.token, token, sizeof(token)) != 0) {
        log_error(inst, "%s: the bytes are not a state of this model (token %.38s)", function,
                  INSTANTIATION_TOKEN);
        return fmi2Error;
    }
    return check_body(inst, function, bytes + sizeof(StateHeader), 0);
}

fmi2Status core_state_restore(ModelInstance *inst, fmi2FMUstate state) {
    return check_body(inst, "fmi2SetFMUstate", core_state_bytes(state) + sizeof(StateHeader), 1);
}
