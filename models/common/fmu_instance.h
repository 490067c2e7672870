/* The instance of a plant FMU and the interface between the shared core and each model.
 *
 * The shared core (fmu_core.c, fmi2_shim.c) owns the FMI state machine, logging, get/set by
 * value reference and the FMU state; each model (model.c with its config.h) supplies the five
 * hooks declared at the bottom. Everything that makes up the model's state lives in the flat
 * ModelData struct, so an FMU state is a plain copy of it.
 */
#ifndef FMU_INSTANCE_H
#define FMU_INSTANCE_H

#include <stdarg.h>
#include "config.h"

/* FMI 2.0 Co-Simulation states, as bit flags so that each call checks one mask. */
typedef enum {
    STATE_START_AND_END      = 1 << 0,
    STATE_INSTANTIATED       = 1 << 1,
    STATE_INITIALIZATION     = 1 << 2,
    STATE_STEP_COMPLETE      = 1 << 3,
    STATE_STEP_FAILED        = 1 << 4,
    STATE_TERMINATED         = 1 << 5,
    STATE_ERROR              = 1 << 6,
    STATE_FATAL              = 1 << 7
} ModelState;

typedef enum {
    LOG_STATUS_ERROR   = 1 << 0,
    LOG_STATUS_WARNING = 1 << 1,
    LOG_EVENTS         = 1 << 2,
    LOG_CALLS          = 1 << 3
} LogCategory;

#define LOG_ALL (LOG_STATUS_ERROR | LOG_STATUS_WARNING | LOG_EVENTS | LOG_CALLS)

/* The categories logged when the importer turns debug logging on without naming any (at
 * fmi2Instantiate or by fmi2SetDebugLogging with nCategories = 0): everything but the tracing of
 * each call, which is logged only when logCalls is asked for by name (as the Reference FMUs do). */
#define LOG_DEFAULT (LOG_STATUS_ERROR | LOG_STATUS_WARNING | LOG_EVENTS)

/* The phases after a successful fmi2ExitInitializationMode, in which the parameters have passed
 * model_validate and the internal states follow from the model's own steps. */
#define STATES_INITIALIZED (STATE_STEP_COMPLETE | STATE_STEP_FAILED | STATE_TERMINATED)

/* The bound on the work of one doStep: at most this many internal sub-steps (models with
 * frames add a bound of their own). A longer step is refused with fmi2Error, never run. */
#define MAX_INTERNAL_STEPS 1000000

/* The time resolution: every internal sub-step must be at least this fraction of
 * max(1 s, |t|, |t + h|) long (about 4.5 units in the last place of t), so that the time always
 * advances and no model divides by a zero or denormal step. A shorter step is refused. */
#define TIME_RESOLUTION 1e-15

/* Everything that an FMU state holds: time, phase, variables and internal states. */
typedef struct {
    fmi2Real time;
    fmi2Real start_time;
    fmi2Real stop_time;
    fmi2Boolean stop_time_defined;
    ModelState state;
    fmi2Boolean outputs_dirty;   /* inputs or parameters changed since outputs were computed */
    Variables v;
    ModelInternal s;
} ModelData;

/* One FMU state made by fmi2GetFMUstate or fmi2DeSerializeFMUstate (fmu_core.c). */
typedef struct StateNode StateNode;

/* A model whose config.h defines MODEL_CACHE keeps a ModelCache in its instance: data derived
 * from ModelData (e.g. spline coefficients), rebuilt by the model whenever it does not match the
 * state, never saved in an FMU state nor trusted from one. */
typedef struct {
    ModelData d;
#ifdef MODEL_CACHE
    ModelCache cache;
#endif
    Variables scratch_variables;  /* to roll back a refused tunable change (not state) */
    ModelData scratch_data;       /* to roll back a refused FMU state (not state) */
    StateNode *states;            /* the live FMU states of this instance, newest first */
    fmi2CallbackFunctions callbacks;
    char *instance_name;
    fmi2Boolean logging_on;
    unsigned int log_categories;
    const char *log_context;      /* prefixed to messages while set (e.g. "fmi2SetFMUstate: ") */
} ModelInstance;

/* Logging through the importer's callback. Errors and warnings always reach the importer;
 * events and calls only when debug logging is on for their category. */
void fmu_log(ModelInstance *inst, fmi2Status status, LogCategory category, const char *format, ...);
#define log_error(inst, ...) fmu_log((inst), fmi2Error, LOG_STATUS_ERROR, __VA_ARGS__)
#define log_warning(inst, ...) fmu_log((inst), fmi2Warning, LOG_STATUS_WARNING, __VA_ARGS__)
#define log_event(inst, ...) fmu_log((inst), fmi2OK, LOG_EVENTS, __VA_ARGS__)

/* ---- hooks each model implements (model.c) ---- */

/* Cross-checks of parameters beyond their [min, max] (called on leaving initialization and
 * after a tunable parameter changes); logs and returns fmi2Error on a bad combination. */
fmi2Status model_validate(ModelInstance *inst);

/* Sets the internal states from the parameters and inputs at the start time. */
void model_initialize(ModelInstance *inst);

/* Computes the outputs from states, inputs and time (called before a get when stale). */
void model_calculate_outputs(ModelInstance *inst);

/* The largest internal step the model accepts (s); <= 0 means one sub-step per doStep. */
fmi2Real model_max_internal_step(const ModelInstance *inst);

/* Advances the model over one internal sub-step from d.time to t_end (d.time is updated by the
 * caller afterwards). Returns fmi2Error (after logging) if it cannot. */
fmi2Status model_step(ModelInstance *inst, fmi2Real t_end);

/* Checks the internal states d.s of a state being restored or deserialized (the core has
 * checked the phase, the times and every variable, and run model_validate if the phase is one of
 * STATES_INITIALIZED), like a parameter: every index in range, every number finite and
 * consistent. Logs what is wrong, prefixed with `function`, and returns fmi2Error; on fmi2OK it
 * may drop derived data (caches) so that it is rebuilt rather than trusted. */
fmi2Status model_check_state(ModelInstance *inst, const char *function);

#endif /* FMU_INSTANCE_H */
