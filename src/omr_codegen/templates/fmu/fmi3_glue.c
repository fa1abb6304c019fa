/*
 * omr_codegen's invariant FMI 3.0 runtime: the state machine, argument checks, logging,
 * Float64 access by value reference and FMU state snapshots, for Co-Simulation (plant
 * and controllers) and, compiled with OMR_MODEL_EXCHANGE (config.h), for the Model
 * Exchange plant. Copied unchanged into every FMI 3.0 FMU's sources/; the model-specific
 * part is model_<kind>.c (and model_plant_me.c), the same files the FMI 2.0 FMUs compile.
 *
 * The model files speak FMI 2.0's status names (fmi2OK .. fmi2Error, the same values as
 * fmi3OK .. fmi3Error); the instance they see is the FMI 2.0 runtime's omr_instance, held
 * here inside omr_instance3 with what FMI 3.0 adds (its logger, the Model Exchange mode
 * and payload flag). The controllers sample inside fmi3DoStep as the FMI 2.0 ones do:
 * no clocks, no event mode in Co-Simulation (eventModeUsed is refused), no early return.
 *
 * Memory: as the FMI 2.0 runtime (fmi2_glue.c): instantiation allocates the instance,
 * fmi3GetFMUState a snapshot when given none; the instance accepts only the live
 * snapshots it took; a freed instance is gone (calling it is the caller's error).
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "omr_fmu.h"
#if defined(OMR_MODEL_EXCHANGE)
#include "omr_fmu_me.h"
#endif

/* Model Exchange modes beyond the Co-Simulation states of omr_state (omr_fmu.h). The
 * model files see OMR_STEP_COMPLETE in both (a running instance); omr_instance3.mode
 * tells event mode from continuous-time mode. */
enum { OMR_MODE_STEP = 0, OMR_MODE_EVENT = 1, OMR_MODE_CONTINUOUS = 2 };

typedef struct omr_instance3 {
    omr_instance base;              /* first: the model files' instance */
    unsigned long magic3;           /* OMR_MODEL_MAGIC as well: this is an FMI 3.0 instance */
    fmi3InstanceEnvironment environment;
    fmi3LogMessageCallback log_message;
    int mode;                       /* OMR_MODE_*, when base.state is OMR_STEP_COMPLETE */
    double payload_on;              /* Model Exchange: the payload flag, a discrete state */
    struct omr_snapshot3 *snapshots;
} omr_instance3;

typedef struct omr_snapshot3 {
    struct omr_snapshot3 *next;
    omr_instance3 copy;
} omr_snapshot3;

#define OMR_ANY_STATE (OMR_INSTANTIATED | OMR_INITIALIZATION | OMR_STEP_COMPLETE | OMR_TERMINATED | OMR_ERROR)

void omr_log(const omr_instance *m, fmi2Status status, const char *fmt, ...) {
    const omr_instance3 *m3 = (const omr_instance3 *)m;
    char message[512];
    va_list args;
    if (!m3 || !m3->log_message) {
        return;
    }
    if (status < fmi2Error && !m->logging_on) {
        return;
    }
    va_start(args, fmt);
    vsnprintf(message, sizeof message, fmt, args);
    va_end(args);
    m3->log_message(m3->environment, (fmi3Status)status, status >= fmi2Error ? "logStatusError" : "logEvents",
                    message);
}

static fmi3Status omr_begin(fmi3Instance c, unsigned allowed, const char *function) {
    omr_instance3 *m3 = (omr_instance3 *)c;
    if (!m3 || m3->base.magic != OMR_MODEL_MAGIC || m3->magic3 != OMR_MODEL_MAGIC) {
        return fmi3Error;
    }
    if (!((unsigned)m3->base.state & allowed)) {
        omr_log(&m3->base, fmi2Error, "%s: not allowed in the current state (%d)", function, (int)m3->base.state);
        return fmi3Error;
    }
    omr_log(&m3->base, fmi2OK, "%s", function);
    return fmi3OK;
}

#define OMR_BEGIN(allowed)                                                                                  \
    omr_instance3 *m3 = (omr_instance3 *)instance;                                                          \
    omr_instance *m;                                                                                        \
    if (omr_begin(instance, (allowed), __func__) != fmi3OK) {                                               \
        return fmi3Error;                                                                                   \
    }                                                                                                       \
    m = &m3->base;                                                                                          \
    (void)m;

#define OMR_NOT_NULL(arg)                                                                                   \
    if (!(arg)) {                                                                                           \
        omr_log(m, fmi2Error, "%s: argument %s is NULL", __func__, #arg);                                   \
        return fmi3Error;                                                                                   \
    }

#if defined(OMR_MODEL_EXCHANGE)
/* A call allowed in the given Model Exchange modes only (with OMR_STEP_COMPLETE). */
static fmi3Status omr_require_mode(omr_instance3 *m3, int modes, const char *function) {
    if (m3->base.state != OMR_STEP_COMPLETE || !((1 << m3->mode) & modes)) {
        omr_log(&m3->base, fmi2Error, "%s: not allowed in the current state (%d, mode %d)", function,
                (int)m3->base.state, m3->mode);
        return fmi3Error;
    }
    return fmi3OK;
}
#endif

static void omr_set_start_values(omr_instance *m) {
    int i;
    for (i = 0; i < OMR_NVR; ++i) {
        m->r[i] = omr_vars[i].start;
    }
    omr_model_reset(m);
}

/* ------------------------------------------------------------------------------------ */
/* Inquire version, logging, instantiation                                              */
/* ------------------------------------------------------------------------------------ */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    size_t i;
    OMR_BEGIN(OMR_ANY_STATE)
    if (nCategories > 0) {
        OMR_NOT_NULL(categories)
    }
    for (i = 0; i < nCategories; ++i) {
        if (!categories[i] || (strcmp(categories[i], "logStatusError") != 0 && strcmp(categories[i], "logEvents") != 0)) {
            omr_log(m, fmi2Error, "fmi3SetDebugLogging: unknown log category '%s'",
                    categories[i] ? categories[i] : "(null)");
            return fmi3Error;
        }
    }
    m->logging_on = loggingOn ? fmi2True : fmi2False;
    return fmi3OK;
}

static fmi3Instance omr_instantiate(fmi3String instanceName, fmi3String instantiationToken, fmi3Boolean loggingOn,
                                    fmi3InstanceEnvironment environment, fmi3LogMessageCallback logMessage,
                                    const char *function) {
    omr_instance3 *m3;
    if (!logMessage) {
        return NULL;
    }
    if (!instanceName || !instanceName[0]) {
        logMessage(environment, fmi3Error, "logStatusError", "fmi3Instantiate: missing instance name");
        return NULL;
    }
    if (!instantiationToken || strcmp(instantiationToken, OMR_MODEL_GUID) != 0) {
        logMessage(environment, fmi3Error, "logStatusError",
                   "fmi3Instantiate: instantiationToken does not match " OMR_MODEL_GUID);
        return NULL;
    }
    m3 = (omr_instance3 *)calloc(1, sizeof *m3 + strlen(instanceName) + 1);
    if (!m3) {
        logMessage(environment, fmi3Error, "logStatusError", "fmi3Instantiate: out of memory");
        return NULL;
    }
    m3->base.magic = OMR_MODEL_MAGIC;
    m3->magic3 = OMR_MODEL_MAGIC;
    m3->base.name = strcpy((char *)(m3 + 1), instanceName);
    m3->base.logging_on = loggingOn ? fmi2True : fmi2False;
    m3->base.state = OMR_INSTANTIATED;
    m3->environment = environment;
    m3->log_message = logMessage;
    omr_set_start_values(&m3->base);
    omr_log(&m3->base, fmi2OK, "%s", function);
    return m3;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)resourcePath;
    (void)visible;
#if defined(OMR_MODEL_EXCHANGE)
    return omr_instantiate(instanceName, instantiationToken, loggingOn, instanceEnvironment, logMessage, __func__);
#else
    (void)instantiationToken;
    (void)loggingOn;
    if (logMessage) {
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateModelExchange: " OMR_MODEL_IDENTIFIER " supports Co-Simulation only");
    }
    (void)instanceName;
    return NULL;
#endif
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)resourcePath;
    (void)visible;
    (void)earlyReturnAllowed;
    (void)requiredIntermediateVariables;
    (void)intermediateUpdate;
#if defined(OMR_MODEL_EXCHANGE)
    (void)instanceName;
    (void)instantiationToken;
    (void)loggingOn;
    (void)eventModeUsed;
    (void)nRequiredIntermediateVariables;
    if (logMessage) {
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateCoSimulation: " OMR_MODEL_IDENTIFIER " supports Model Exchange only");
    }
    return NULL;
#else
    if (eventModeUsed || nRequiredIntermediateVariables > 0) {
        if (logMessage) {
            logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                       "fmi3InstantiateCoSimulation: eventModeUsed and intermediate variables are not supported "
                       "(hasEventMode and providesIntermediateUpdate are false)");
        }
        return NULL;
    }
    return omr_instantiate(instanceName, instantiationToken, loggingOn, instanceEnvironment, logMessage, __func__);
#endif
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName;
    (void)instantiationToken;
    (void)resourcePath;
    (void)visible;
    (void)loggingOn;
    (void)clockUpdate;
    (void)lockPreemption;
    (void)unlockPreemption;
    if (logMessage) {
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateScheduledExecution: " OMR_MODEL_IDENTIFIER " does not support Scheduled Execution");
    }
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    omr_instance3 *m3 = (omr_instance3 *)instance;
    if (m3 && m3->base.magic == OMR_MODEL_MAGIC && m3->magic3 == OMR_MODEL_MAGIC) {
        while (m3->snapshots) {
            omr_snapshot3 *next = m3->snapshots->next;
            free(m3->snapshots);
            m3->snapshots = next;
        }
        free(m3);
    }
}

/* ------------------------------------------------------------------------------------ */
/* Initialization, termination, reset                                                   */
/* ------------------------------------------------------------------------------------ */

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    OMR_BEGIN(OMR_INSTANTIATED)
    (void)toleranceDefined;
    (void)tolerance;
    if (!isfinite(startTime) || (stopTimeDefined && !(isfinite(stopTime) && stopTime >= startTime))) {
        omr_log(m, fmi2Error, "fmi3EnterInitializationMode: startTime = %.17g, stopTime = %.17g: expected finite "
                "times, start <= stop", startTime, stopTime);
        return fmi3Error;
    }
#if defined(OMR_SAMPLED)
    {
        double limit = omr_time_limit(m);
        if (!(fabs(startTime) < limit) || (stopTimeDefined && !(fabs(stopTime) < limit))) {
            omr_log(m, fmi2Error, "fmi3EnterInitializationMode: %s = %.17g: expected a magnitude below %.17g s "
                    "(beyond, a double resolves time more coarsely than 1e-4 T_s = %g s, and samples would move)",
                    fabs(startTime) < limit ? "stopTime" : "startTime", fabs(startTime) < limit ? stopTime : startTime,
                    limit, OMR_TIME_MAX_RTOL * m->r[OMR_VR_T_s]);
            return fmi3Error;
        }
    }
#endif
    m->start_time = startTime;
    m->time = startTime;
    m->stop_defined = stopTimeDefined ? fmi2True : fmi2False;
    m->stop_time = stopTimeDefined ? stopTime : 0.0;
    m->state = OMR_INITIALIZATION;
    return fmi3OK;
}

/* Every parameter finite and within its declared bounds; the first violation is logged. */
static fmi3Status omr_validate_parameters(omr_instance *m) {
    int i;
    for (i = 0; i < OMR_NVR; ++i) {
        const omr_var *v = &omr_vars[i];
        double x = m->r[i];
        if (v->causality != OMR_PARAMETER) {
            continue;
        }
        if (!isfinite(x) || x < v->min || x > v->max) {
            omr_log(m, fmi2Error, "parameter %s = %g: expected a finite value from %g to %g", v->name, x, v->min,
                    v->max);
            return fmi3Error;
        }
    }
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    OMR_BEGIN(OMR_INITIALIZATION)
    if (omr_validate_parameters(m) != fmi3OK) {
        return fmi3Error;
    }
    m->state = OMR_STEP_COMPLETE;
    if (omr_model_start(m) != fmi2OK) {
        m->state = OMR_INITIALIZATION;
        return fmi3Error;
    }
#if defined(OMR_MODEL_EXCHANGE)
    m3->mode = OMR_MODE_EVENT; /* Model Exchange continues in event mode */
    m3->payload_on = omr_me_payload_on(m, m->time);
#else
    m3->mode = OMR_MODE_STEP;
#endif
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    OMR_BEGIN(OMR_STEP_COMPLETE)
#if defined(OMR_MODEL_EXCHANGE)
    if (omr_require_mode(m3, 1 << OMR_MODE_CONTINUOUS | 1 << OMR_MODE_EVENT, __func__) != fmi3OK) {
        return fmi3Error;
    }
    m3->mode = OMR_MODE_EVENT;
    return fmi3OK;
#else
    omr_log(m, fmi2Error, "fmi3EnterEventMode: hasEventMode is false (no clocks: the controllers sample inside "
            "fmi3DoStep)");
    return fmi3Error;
#endif
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    OMR_BEGIN(OMR_STEP_COMPLETE)
    omr_model_outputs(m);
    m->state = OMR_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    OMR_BEGIN(OMR_ANY_STATE)
    m->state = OMR_INSTANTIATED;
    m->start_time = 0.0;
    m->time = 0.0;
    m->stop_defined = fmi2False;
    m->stop_time = 0.0;
    m3->mode = OMR_MODE_STEP;
    m3->payload_on = 0.0;
    omr_set_start_values(m);
    return fmi3OK;
}

/* ------------------------------------------------------------------------------------ */
/* Variable access: Float64 only                                                        */
/* ------------------------------------------------------------------------------------ */

/* Every value reference known (time, OMR_VR_TIME, only where `with_time`) and one value each. */
static fmi3Status omr_check_vrs(omr_instance *m, const fmi3ValueReference vr[], size_t nvr, size_t nValues,
                                int with_time, const char *function) {
    size_t i;
    if (nvr > 0 && !vr) {
        omr_log(m, fmi2Error, "%s: argument valueReferences is NULL", function);
        return fmi3Error;
    }
    if (nValues != nvr) {
        omr_log(m, fmi2Error, "%s: nValues = %lu: expected %lu (every variable is a scalar)", function,
                (unsigned long)nValues, (unsigned long)nvr);
        return fmi3Error;
    }
    for (i = 0; i < nvr; ++i) {
        if (vr[i] == (fmi3ValueReference)OMR_VR_TIME && !with_time) {
            omr_log(m, fmi2Error, "%s: variable time (value reference %u) cannot be set", function, (unsigned)vr[i]);
            return fmi3Error;
        }
        if (vr[i] >= (fmi3ValueReference)OMR_NVR && vr[i] != (fmi3ValueReference)OMR_VR_TIME) {
            omr_log(m, fmi2Error, "%s: unknown value reference %u", function, (unsigned)vr[i]);
            return fmi3Error;
        }
    }
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Float64 values[], size_t nValues) {
    size_t i;
    OMR_BEGIN(OMR_INITIALIZATION | OMR_STEP_COMPLETE | OMR_TERMINATED | OMR_ERROR)
    if (omr_check_vrs(m, valueReferences, nValueReferences, nValues, 1, __func__) != fmi3OK) {
        return fmi3Error;
    }
    if (nValueReferences > 0) {
        OMR_NOT_NULL(values)
    }
    if (m->state & (OMR_INITIALIZATION | OMR_STEP_COMPLETE)) {
        omr_model_outputs(m);
#if defined(OMR_MODEL_EXCHANGE)
        if (omr_me_outputs(m, m->state == OMR_INITIALIZATION ? omr_me_payload_on(m, m->time) : m3->payload_on)
            != fmi2OK) {
            return fmi3Error;
        }
#endif
    }
    for (i = 0; i < nValueReferences; ++i) {
        values[i] = valueReferences[i] == (fmi3ValueReference)OMR_VR_TIME ? m->time : m->r[valueReferences[i]];
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Float64 values[], size_t nValues) {
    size_t i;
    OMR_BEGIN(OMR_INSTANTIATED | OMR_INITIALIZATION | OMR_STEP_COMPLETE)
    if (omr_check_vrs(m, valueReferences, nValueReferences, nValues, 0, __func__) != fmi3OK) {
        return fmi3Error;
    }
    if (nValueReferences > 0) {
        OMR_NOT_NULL(values)
    }
    for (i = 0; i < nValueReferences; ++i) {
        const omr_var *v = &omr_vars[valueReferences[i]];
        if (v->causality == OMR_INPUT) {
            if (!isfinite(values[i]) || values[i] < v->min || values[i] > v->max) {
                omr_log(m, fmi2Error, "fmi3SetFloat64: input %s = %g: expected a finite value from %g to %g", v->name,
                        values[i], v->min, v->max);
                return fmi3Error;
            }
        } else if (v->causality == OMR_PARAMETER) {
            if (!(m->state & (OMR_INSTANTIATED | OMR_INITIALIZATION))) {
                omr_log(m, fmi2Error, "fmi3SetFloat64: parameter %s is fixed after initialization", v->name);
                return fmi3Error;
            }
        } else {
            omr_log(m, fmi2Error, "fmi3SetFloat64: variable %s (value reference %u) cannot be set", v->name,
                    (unsigned)valueReferences[i]);
            return fmi3Error;
        }
    }
    for (i = 0; i < nValueReferences; ++i) {
        m->r[valueReferences[i]] = values[i];
    }
    return fmi3OK;
}

/* Every other type has no variables: any value reference is unknown. */
#define OMR_NO_VARIABLES(kind)                                                                              \
    OMR_BEGIN(OMR_ANY_STATE)                                                                                \
    (void)values;                                                                                           \
    if (nValueReferences > 0) {                                                                             \
        omr_log(m, fmi2Error, "%s: unknown value reference %u (this FMU has no " kind " variables)",        \
                __func__, valueReferences ? (unsigned)valueReferences[0] : 0u);                             \
        return fmi3Error;                                                                                   \
    }                                                                                                       \
    return fmi3OK;

#define OMR_GETTER(type, kind)                                                                              \
    fmi3Status fmi3Get##kind(fmi3Instance instance, const fmi3ValueReference valueReferences[],             \
                             size_t nValueReferences, type values[], size_t nValues) {                      \
        (void)nValues;                                                                                      \
        OMR_NO_VARIABLES(#kind)                                                                             \
    }                                                                                                       \
    fmi3Status fmi3Set##kind(fmi3Instance instance, const fmi3ValueReference valueReferences[],             \
                             size_t nValueReferences, const type values[], size_t nValues) {                \
        (void)nValues;                                                                                      \
        OMR_NO_VARIABLES(#kind)                                                                             \
    }

OMR_GETTER(fmi3Float32, Float32)
OMR_GETTER(fmi3Int8, Int8)
OMR_GETTER(fmi3UInt8, UInt8)
OMR_GETTER(fmi3Int16, Int16)
OMR_GETTER(fmi3UInt16, UInt16)
OMR_GETTER(fmi3Int32, Int32)
OMR_GETTER(fmi3UInt32, UInt32)
OMR_GETTER(fmi3Int64, Int64)
OMR_GETTER(fmi3UInt64, UInt64)
OMR_GETTER(fmi3Boolean, Boolean)
OMR_GETTER(fmi3String, String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    (void)valueSizes;
    (void)nValues;
    OMR_NO_VARIABLES("Binary")
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    (void)valueSizes;
    (void)nValues;
    OMR_NO_VARIABLES("Binary")
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Clock values[]) {
    OMR_NO_VARIABLES("Clock")
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Clock values[]) {
    OMR_NO_VARIABLES("Clock")
}

/* ------------------------------------------------------------------------------------ */
/* Refused: what modelDescription.xml declares absent                                   */
/* ------------------------------------------------------------------------------------ */

static fmi3Status omr_refuse(fmi3Instance instance, const char *function, const char *why) {
    OMR_BEGIN(OMR_ANY_STATE)
    omr_log(m, fmi2Error, "%s: %s", function, why);
    return fmi3Error;
}

#define OMR_REFUSED(why) return omr_refuse(instance, __func__, why);

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    (void)valueReference;
    (void)nDependencies;
    OMR_REFUSED("the dependencies are in modelDescription.xml's ModelStructure")
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
    (void)dependent;
    (void)elementIndicesOfDependent;
    (void)independents;
    (void)elementIndicesOfIndependents;
    (void)dependencyKinds;
    (void)nDependencies;
    OMR_REFUSED("the dependencies are in modelDescription.xml's ModelStructure")
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    (void)FMUState;
    (void)size;
    OMR_REFUSED("canSerializeFMUState is false")
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size) {
    (void)FMUState;
    (void)serializedState;
    (void)size;
    OMR_REFUSED("canSerializeFMUState is false")
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState) {
    (void)serializedState;
    (void)size;
    (void)FMUState;
    OMR_REFUSED("canSerializeFMUState is false")
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns;
    (void)nUnknowns;
    (void)knowns;
    (void)nKnowns;
    (void)seed;
    (void)nSeed;
    (void)sensitivity;
    (void)nSensitivity;
    OMR_REFUSED("providesDirectionalDerivatives is false")
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns;
    (void)nUnknowns;
    (void)knowns;
    (void)nKnowns;
    (void)seed;
    (void)nSeed;
    (void)sensitivity;
    (void)nSensitivity;
    OMR_REFUSED("providesAdjointDerivatives is false")
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) { OMR_REFUSED("there are no structural parameters") }

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) { OMR_REFUSED("there are no structural parameters") }

#define OMR_NO_CLOCKS "there are no clocks (the controllers sample inside fmi3DoStep)"

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)intervals;
    (void)qualifiers;
    OMR_REFUSED(OMR_NO_CLOCKS)
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)counters;
    (void)resolutions;
    (void)qualifiers;
    OMR_REFUSED(OMR_NO_CLOCKS)
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)shifts;
    OMR_REFUSED(OMR_NO_CLOCKS)
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)counters;
    (void)resolutions;
    OMR_REFUSED(OMR_NO_CLOCKS)
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)intervals;
    OMR_REFUSED(OMR_NO_CLOCKS)
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)counters;
    (void)resolutions;
    OMR_REFUSED(OMR_NO_CLOCKS)
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)shifts;
    OMR_REFUSED(OMR_NO_CLOCKS)
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[]) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)counters;
    (void)resolutions;
    OMR_REFUSED(OMR_NO_CLOCKS)
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference;
    (void)activationTime;
    OMR_REFUSED("Scheduled Execution is not supported")
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)orders;
    (void)values;
    (void)nValues;
    OMR_REFUSED("maxOutputDerivativeOrder is 0")
}

/* ------------------------------------------------------------------------------------ */
/* FMU state                                                                            */
/* ------------------------------------------------------------------------------------ */

static int omr_owns(const omr_instance3 *m3, const omr_snapshot3 *s) {
    const omr_snapshot3 *p;
    for (p = m3->snapshots; p; p = p->next) {
        if (p == s) {
            return 1;
        }
    }
    return 0;
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    omr_snapshot3 *s;
    OMR_BEGIN(OMR_ANY_STATE)
    OMR_NOT_NULL(FMUState)
    s = (omr_snapshot3 *)*FMUState;
    if (s && !omr_owns(m3, s)) {
        omr_log(m, fmi2Error, "fmi3GetFMUState: *FMUState is not a live state of this instance (freed, or "
                "taken by another)");
        return fmi3Error;
    }
    if (!s) {
        s = (omr_snapshot3 *)calloc(1, sizeof *s);
        if (!s) {
            omr_log(m, fmi2Error, "fmi3GetFMUState: out of memory");
            return fmi3Error;
        }
        s->next = m3->snapshots;
        m3->snapshots = s;
    }
    s->copy = *m3;
    *FMUState = s;
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    omr_snapshot3 *s = (omr_snapshot3 *)FMUState;
    omr_instance3 keep;
    OMR_BEGIN(OMR_ANY_STATE)
    OMR_NOT_NULL(FMUState)
    if (!omr_owns(m3, s)) {
        omr_log(m, fmi2Error, "fmi3SetFMUState: FMUState is not a live state of this instance (freed, or "
                "taken by another)");
        return fmi3Error;
    }
    keep = *m3;
    *m3 = s->copy;
    m3->base.name = keep.base.name;
    m3->base.logging_on = keep.base.logging_on;
    m3->environment = keep.environment;
    m3->log_message = keep.log_message;
    m3->snapshots = keep.snapshots;
    return fmi3OK;
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    omr_snapshot3 *s, **link;
    OMR_BEGIN(OMR_ANY_STATE)
    OMR_NOT_NULL(FMUState)
    s = (omr_snapshot3 *)*FMUState;
    if (!s) {
        return fmi3OK;
    }
    for (link = &m3->snapshots; *link && *link != s; link = &(*link)->next) {
    }
    if (!*link) {
        omr_log(m, fmi2Error, "fmi3FreeFMUState: *FMUState is not a live state of this instance (freed already, "
                "or taken by another)");
        return fmi3Error;
    }
    *link = s->next;
    free(s);
    *FMUState = NULL;
    return fmi3OK;
}

/* ------------------------------------------------------------------------------------ */
/* Co-Simulation                                                                        */
/* ------------------------------------------------------------------------------------ */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    OMR_BEGIN(OMR_STEP_COMPLETE)
    omr_log(m, fmi2Error, "fmi3EnterStepMode: hasEventMode is false (the instance is in step mode already)");
    return fmi3Error;
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime) {
    fmi2Status status;
    OMR_BEGIN(OMR_STEP_COMPLETE)
    (void)noSetFMUStatePriorToCurrentPoint;
#if defined(OMR_MODEL_EXCHANGE)
    (void)currentCommunicationPoint;
    (void)communicationStepSize;
    (void)eventHandlingNeeded;
    (void)terminateSimulation;
    (void)earlyReturn;
    (void)lastSuccessfulTime;
    (void)status;
    omr_log(m, fmi2Error, "fmi3DoStep: %s supports Model Exchange only", OMR_MODEL_IDENTIFIER);
    return fmi3Error;
#else
    OMR_NOT_NULL(eventHandlingNeeded)
    OMR_NOT_NULL(terminateSimulation)
    OMR_NOT_NULL(earlyReturn)
    OMR_NOT_NULL(lastSuccessfulTime)
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = m->time;
    if (!isfinite(communicationStepSize) || communicationStepSize <= 0.0) {
        omr_log(m, fmi2Error, "fmi3DoStep: communicationStepSize = %g: expected a finite value > 0",
                communicationStepSize);
        return fmi3Error;
    }
    if (!isfinite(currentCommunicationPoint) || omr_time_cmp(m, currentCommunicationPoint, m->time) != 0) {
        omr_log(m, fmi2Error, "fmi3DoStep: currentCommunicationPoint = %.17g: expected the FMU's time %.17g",
                currentCommunicationPoint, m->time);
        return fmi3Error;
    }
    if (!isfinite(currentCommunicationPoint + communicationStepSize)) {
        omr_log(m, fmi2Error, "fmi3DoStep: communicationStepSize = %g from %.17g: the end time is not finite",
                communicationStepSize, currentCommunicationPoint);
        return fmi3Error;
    }
    if (m->stop_defined && omr_time_cmp(m, currentCommunicationPoint + communicationStepSize, m->stop_time) > 0) {
        omr_log(m, fmi2Error, "fmi3DoStep: communicationStepSize = %g from %.17g ends after stopTime = %.17g",
                communicationStepSize, currentCommunicationPoint, m->stop_time);
        return fmi3Error;
    }
#if defined(OMR_SAMPLED)
    if (!(fabs(currentCommunicationPoint + communicationStepSize) < omr_time_limit(m))) {
        omr_log(m, fmi2Error, "fmi3DoStep: communicationStepSize = %g from %.17g ends beyond %.17g s, where a double "
                "resolves time more coarsely than 1e-4 T_s = %g s", communicationStepSize,
                currentCommunicationPoint, omr_time_limit(m), OMR_TIME_MAX_RTOL * m->r[OMR_VR_T_s]);
        return fmi3Error;
    }
#endif
    if (omr_model_check_step(m, currentCommunicationPoint, communicationStepSize) != fmi2OK) {
        return fmi3Error;
    }
    status = omr_model_do_step(m, currentCommunicationPoint, communicationStepSize);
    if (status != fmi2OK) {
        m->state = OMR_ERROR;
        return (fmi3Status)status;
    }
    m->time = currentCommunicationPoint + communicationStepSize;
    *lastSuccessfulTime = m->time;
    return fmi3OK;
#endif
}

/* ------------------------------------------------------------------------------------ */
/* Model Exchange (the plant; refused by the Co-Simulation FMUs)                        */
/* ------------------------------------------------------------------------------------ */

#if defined(OMR_MODEL_EXCHANGE)
#define OMR_ME_BEGIN(modes)                                                                                 \
    OMR_BEGIN(OMR_STEP_COMPLETE)                                                                            \
    if (omr_require_mode(m3, (modes), __func__) != fmi3OK) {                                                \
        return fmi3Error;                                                                                   \
    }
#define OMR_EVENT (1 << OMR_MODE_EVENT)
#define OMR_CONTINUOUS (1 << OMR_MODE_CONTINUOUS)
#define OMR_NX_CHECK(n)                                                                                     \
    if ((n) != (size_t)OMR_ME_NX) {                                                                         \
        omr_log(m, fmi2Error, "%s: %s = %lu: expected %d", __func__, #n, (unsigned long)(n), OMR_ME_NX);  \
        return fmi3Error;                                                                                   \
    }
#else
#define OMR_ME_BEGIN(modes) OMR_REFUSED(OMR_MODEL_IDENTIFIER " supports Co-Simulation only")
#endif

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    OMR_ME_BEGIN(OMR_EVENT | OMR_CONTINUOUS)
#if defined(OMR_MODEL_EXCHANGE)
    return fmi3OK; /* the payload flag depends on time only */
#endif
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
#if !defined(OMR_MODEL_EXCHANGE)
    (void)discreteStatesNeedUpdate;
    (void)terminateSimulation;
    (void)nominalsOfContinuousStatesChanged;
    (void)valuesOfContinuousStatesChanged;
    (void)nextEventTimeDefined;
    (void)nextEventTime;
#endif
    OMR_ME_BEGIN(OMR_EVENT)
#if defined(OMR_MODEL_EXCHANGE)
    {
        double when = 0.0;
        int defined;
        OMR_NOT_NULL(discreteStatesNeedUpdate)
        OMR_NOT_NULL(terminateSimulation)
        OMR_NOT_NULL(nominalsOfContinuousStatesChanged)
        OMR_NOT_NULL(valuesOfContinuousStatesChanged)
        OMR_NOT_NULL(nextEventTimeDefined)
        OMR_NOT_NULL(nextEventTime)
        m3->payload_on = omr_me_payload_on(m, m->time);
        defined = omr_me_next_event(m, m->time, &when);
        *discreteStatesNeedUpdate = fmi3False;
        *terminateSimulation = fmi3False;
        *nominalsOfContinuousStatesChanged = fmi3False;
        *valuesOfContinuousStatesChanged = fmi3False; /* the payload changes the dynamics, not the state */
        *nextEventTimeDefined = defined ? fmi3True : fmi3False;
        *nextEventTime = defined ? when : 0.0;
        return fmi3OK;
    }
#endif
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    OMR_ME_BEGIN(OMR_EVENT)
#if defined(OMR_MODEL_EXCHANGE)
    m3->mode = OMR_MODE_CONTINUOUS;
    return fmi3OK;
#endif
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
#if !defined(OMR_MODEL_EXCHANGE)
    (void)enterEventMode;
    (void)terminateSimulation;
#endif
    OMR_ME_BEGIN(OMR_CONTINUOUS)
#if defined(OMR_MODEL_EXCHANGE)
    OMR_NOT_NULL(enterEventMode)
    OMR_NOT_NULL(terminateSimulation)
    *enterEventMode = fmi3False;
    *terminateSimulation = fmi3False;
    return fmi3OK;
#endif
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
#if !defined(OMR_MODEL_EXCHANGE)
    (void)time;
#endif
    OMR_ME_BEGIN(OMR_EVENT | OMR_CONTINUOUS)
#if defined(OMR_MODEL_EXCHANGE)
    if (!isfinite(time)) {
        omr_log(m, fmi2Error, "fmi3SetTime: time = %g: expected a finite value", time);
        return fmi3Error;
    }
    m->time = time;
    return fmi3OK;
#endif
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
#if !defined(OMR_MODEL_EXCHANGE)
    (void)continuousStates;
    (void)nContinuousStates;
#endif
    OMR_ME_BEGIN(OMR_CONTINUOUS)
#if defined(OMR_MODEL_EXCHANGE)
    {
        size_t i;
        OMR_NX_CHECK(nContinuousStates)
        OMR_NOT_NULL(continuousStates)
        for (i = 0; i < nContinuousStates; ++i) {
            if (!isfinite(continuousStates[i])) {
                omr_log(m, fmi2Error, "fmi3SetContinuousStates: state %lu = %g: expected a finite value",
                        (unsigned long)i, continuousStates[i]);
                return fmi3Error;
            }
        }
        for (i = 0; i < nContinuousStates; ++i) {
            m->data.x[i] = continuousStates[i];
        }
        return fmi3OK;
    }
#endif
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
#if !defined(OMR_MODEL_EXCHANGE)
    (void)derivatives;
    (void)nContinuousStates;
#endif
    OMR_ME_BEGIN(OMR_EVENT | OMR_CONTINUOUS)
#if defined(OMR_MODEL_EXCHANGE)
    OMR_NX_CHECK(nContinuousStates)
    OMR_NOT_NULL(derivatives)
    return omr_me_derivatives(m, m3->payload_on, derivatives) == fmi2OK ? fmi3OK : fmi3Error;
#endif
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    (void)eventIndicators;
#if !defined(OMR_MODEL_EXCHANGE)
    (void)nEventIndicators;
#endif
    OMR_ME_BEGIN(OMR_EVENT | OMR_CONTINUOUS)
#if defined(OMR_MODEL_EXCHANGE)
    if (nEventIndicators != 0) {
        omr_log(m, fmi2Error, "fmi3GetEventIndicators: nEventIndicators = %lu: expected 0 (the payload is a time "
                "event)", (unsigned long)nEventIndicators);
        return fmi3Error;
    }
    return fmi3OK;
#endif
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates) {
#if !defined(OMR_MODEL_EXCHANGE)
    (void)continuousStates;
    (void)nContinuousStates;
#endif
    OMR_ME_BEGIN(OMR_EVENT | OMR_CONTINUOUS)
#if defined(OMR_MODEL_EXCHANGE)
    {
        size_t i;
        OMR_NX_CHECK(nContinuousStates)
        OMR_NOT_NULL(continuousStates)
        for (i = 0; i < nContinuousStates; ++i) {
            continuousStates[i] = m->data.x[i];
        }
        return fmi3OK;
    }
#endif
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates) {
#if !defined(OMR_MODEL_EXCHANGE)
    (void)nominals;
    (void)nContinuousStates;
#endif
    OMR_ME_BEGIN(OMR_EVENT | OMR_CONTINUOUS)
#if defined(OMR_MODEL_EXCHANGE)
    {
        size_t i;
        OMR_NX_CHECK(nContinuousStates)
        OMR_NOT_NULL(nominals)
        for (i = 0; i < nContinuousStates; ++i) {
            nominals[i] = 1.0;
        }
        return fmi3OK;
    }
#endif
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    OMR_BEGIN(OMR_ANY_STATE)
    OMR_NOT_NULL(nEventIndicators)
    *nEventIndicators = 0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    OMR_BEGIN(OMR_ANY_STATE)
    OMR_NOT_NULL(nContinuousStates)
#if defined(OMR_MODEL_EXCHANGE)
    *nContinuousStates = OMR_ME_NX;
#else
    *nContinuousStates = 0;
#endif
    return fmi3OK;
}
