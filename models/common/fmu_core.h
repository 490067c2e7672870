/* The shared co-simulation core behind the FMI 2.0 shim: variables, stepping and FMU state. */
#ifndef FMU_CORE_H
#define FMU_CORE_H

#include "fmu_instance.h"

ModelInstance *core_instantiate(fmi2String instance_name, const fmi2CallbackFunctions *callbacks,
                                fmi2Boolean logging_on);
void core_free(ModelInstance *inst);
void core_reset(ModelInstance *inst);

fmi2Status core_get(ModelInstance *inst, VariableType type, const fmi2ValueReference vr[],
                    size_t n, void *values);
fmi2Status core_set(ModelInstance *inst, VariableType type, const fmi2ValueReference vr[],
                    size_t n, const void *values);

fmi2Status core_exit_initialization(ModelInstance *inst);
fmi2Status core_do_step(ModelInstance *inst, fmi2Real t, fmi2Real h);

/* FMU states: each lives in its instance's list from core_state_new to core_state_free; the
 * shim checks core_state_owned before passing one to any other function. */
size_t core_serialized_size(void);
fmi2FMUstate core_state_new(ModelInstance *inst);  /* NULL when out of memory */
int core_state_owned(const ModelInstance *inst, fmi2FMUstate state);
void core_state_free(ModelInstance *inst, fmi2FMUstate state);
const fmi2Byte *core_state_bytes(fmi2FMUstate state);  /* core_serialized_size() bytes */
void core_state_save(const ModelInstance *inst, fmi2FMUstate state);
void core_state_load(fmi2FMUstate state, const fmi2Byte *bytes);  /* checked bytes only */
/* Header and body of serialized bytes, checked like parameters; the instance is left as it was. */
fmi2Status core_check_serialized(ModelInstance *inst, const fmi2Byte *bytes, size_t size);
/* Checks a state like parameters and restores it, or refuses it leaving the instance as it was. */
fmi2Status core_state_restore(ModelInstance *inst, fmi2FMUstate state);

#endif /* FMU_CORE_H */
