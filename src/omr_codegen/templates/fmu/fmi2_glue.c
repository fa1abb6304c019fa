/*
 * omr_codegen's invariant FMI 2.0 runtime: the state machine, argument checks, logging,
 * variable access by value reference, FMU state snapshots, and the Model Exchange entry
 * points: refused by the Co-Simulation FMUs; compiled with OMR_MODEL_EXCHANGE (config.h)
 * those of the Model Exchange plant, whose event and continuous-time modes are the
 * running state OMR_STEP_COMPLETE with data.me_continuous telling them apart.
 * Copied unchanged into every FMU's sources/; the model-specific part is model_<kind>.c.
 *
 * Memory: fmi2Instantiate allocates the instance (with its name); fmi2GetFMUstate
 * allocates a snapshot when given none (the standard's design), fmi2FreeFMUstate
 * releases it. The instance keeps a list of the snapshots it took and accepts only
 * those, checked before a snapshot is touched: a snapshot freed already, or taken by
 * another instance, is refused with fmi2Error and a log line, and fmi2FreeInstance
 * frees the ones still live. A freed instance is gone: calling any function with it
 * (fmi2FreeInstance too) is the caller's error, as FMI 2.0 has it. No guard inside
 * freed memory can catch that (the check would read freed memory; gcc even drops a
 * store there before free), and a process-wide registry of instances would need a lock
 * on every call of every instance, which FMI lets masters call from several threads.
 * The magic number only tells this model's instances from another model's.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "omr_fmu.h"
#if defined(OMR_MODEL_EXCHANGE)
#include "omr_fmu_me.h"
#define OMR_INTERFACE fmi2ModelExchange
#define OMR_INTERFACE_NAME "Model Exchange"
#else
#define OMR_INTERFACE fmi2CoSimulation
#define OMR_INTERFACE_NAME "Co-Simulation"
#endif

#define OMR_ANY_STATE (OMR_INSTANTIATED | OMR_INITIALIZATION | OMR_STEP_COMPLETE | OMR_TERMINATED | OMR_ERROR)


typedef struct omr_snapshot {
    struct omr_snapshot *next; /* the instance's next live snapshot */
    omr_instance copy;
} omr_snapshot;

void omr_log(const omr_instance *m, fmi2Status status, const char *fmt, ...) {
    char message[512];
    va_list args;
    if (!m || !m->callbacks.logger) {
        return;
    }
    if (status < fmi2Error && !m->logging_on) {
        return;
    }
    va_start(args, fmt);
    vsnprintf(message, sizeof message, fmt, args);
    va_end(args);
    m->callbacks.logger(m->callbacks.componentEnvironment, m->name, status,
                        status >= fmi2Error ? "logStatusError" : "logAll", "%s", message);
}

/* Check the instance pointer and that the call is allowed in the current state. */
static fmi2Status omr_begin(fmi2Component c, unsigned allowed, const char *function) {
    omr_instance *m = (omr_instance *)c;
    if (!m || m->magic != OMR_MODEL_MAGIC) {
        return fmi2Error;
    }
    if (!((unsigned)m->state & allowed)) {
        omr_log(m, fmi2Error, "%s: not allowed in the current state (%d)", function, (int)m->state);
        return fmi2Error;
    }
    omr_log(m, fmi2OK, "%s", function);
    return fmi2OK;
}

#define OMR_BEGIN(allowed)                                                                                  \
    omr_instance *m = (omr_instance *)c;                                                                    \
    if (omr_begin(c, (allowed), __func__) != fmi2OK) {                                                      \
        return fmi2Error;                                                                                   \
    }

#define OMR_NOT_NULL(arg)                                                                                   \
    if (!(arg)) {                                                                                           \
        omr_log(m, fmi2Error, "%s: argument %s is NULL", __func__, #arg);                                   \
        return fmi2Error;                                                                                   \
    }

static void omr_set_start_values(omr_instance *m) {
    int i;
    for (i = 0; i < OMR_NVR; ++i) {
        m->r[i] = omr_vars[i].start;
    }
    omr_model_reset(m);
}

/* ------------------------------------------------------------------------------------ */
/* Common functions                                                                     */
/* ------------------------------------------------------------------------------------ */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    size_t i;
    OMR_BEGIN(OMR_ANY_STATE)
    if (nCategories > 0) {
        OMR_NOT_NULL(categories)
    }
    for (i = 0; i < nCategories; ++i) {
        if (!categories[i] || (strcmp(categories[i], "logStatusError") != 0 && strcmp(categories[i], "logAll") != 0)) {
            omr_log(m, fmi2Error, "fmi2SetDebugLogging: unknown log category '%s'",
                    categories[i] ? categories[i] : "(null)");
            return fmi2Error;
        }
    }
    m->logging_on = loggingOn;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    omr_instance *m;
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions || !functions->logger) {
        return NULL;
    }
    if (!instanceName || !instanceName[0]) {
        functions->logger(functions->componentEnvironment, "?", fmi2Error, "logStatusError",
                          "fmi2Instantiate: missing instance name");
        return NULL;
    }
    if (fmuType != OMR_INTERFACE) {
        functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                          "fmi2Instantiate: %s supports " OMR_INTERFACE_NAME " only", OMR_MODEL_IDENTIFIER);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, OMR_MODEL_GUID) != 0) {
        functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                          "fmi2Instantiate: GUID %s does not match %s", fmuGUID ? fmuGUID : "(null)", OMR_MODEL_GUID);
        return NULL;
    }
    m = (omr_instance *)calloc(1, sizeof *m + strlen(instanceName) + 1);
    if (!m) {
        functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                          "fmi2Instantiate: out of memory");
        return NULL;
    }
    m->magic = OMR_MODEL_MAGIC;
    m->name = strcpy((char *)(m + 1), instanceName);
    m->callbacks = *functions;
    m->logging_on = loggingOn;
    m->state = OMR_INSTANTIATED;
    omr_set_start_values(m);
    return m;
}

void fmi2FreeInstance(fmi2Component c) {
    omr_instance *m = (omr_instance *)c;
    if (m && m->magic == OMR_MODEL_MAGIC) {
        while (m->snapshots) {
            omr_snapshot *next = m->snapshots->next;
            free(m->snapshots);
            m->snapshots = next;
        }
        free(m);
    }
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    OMR_BEGIN(OMR_INSTANTIATED)
    (void)toleranceDefined;
    (void)tolerance;
    if (!isfinite(startTime) || (stopTimeDefined && !(isfinite(stopTime) && stopTime >= startTime))) {
        omr_log(m, fmi2Error, "fmi2SetupExperiment: startTime = %.17g, stopTime = %.17g: expected finite times, "
                "start <= stop", startTime, stopTime);
        return fmi2Error;
    }
#if defined(OMR_SAMPLED)
    {
        double limit = omr_time_limit(m);
        if (!(fabs(startTime) < limit) || (stopTimeDefined && !(fabs(stopTime) < limit))) {
            omr_log(m, fmi2Error, "fmi2SetupExperiment: %s = %.17g: expected a magnitude below %.17g s (beyond, a "
                    "double resolves time more coarsely than 1e-4 T_s = %g s, and samples would move)",
                    fabs(startTime) < limit ? "stopTime" : "startTime", fabs(startTime) < limit ? stopTime : startTime,
                    limit, OMR_TIME_MAX_RTOL * m->r[OMR_VR_T_s]);
            return fmi2Error;
        }
    }
#endif
    m->start_time = startTime;
    m->time = startTime;
    m->stop_defined = stopTimeDefined ? fmi2True : fmi2False;
    m->stop_time = stopTimeDefined ? stopTime : 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    OMR_BEGIN(OMR_INSTANTIATED)
    m->state = OMR_INITIALIZATION;
    return fmi2OK;
}

/* Every parameter finite and within its declared bounds; the first violation is logged. */
static fmi2Status omr_validate_parameters(omr_instance *m) {
    int i;
    for (i = 0; i < OMR_NVR; ++i) {
        const omr_var *v = &omr_vars[i];
        double x = m->r[i];
        if (v->causality != OMR_PARAMETER) {
            continue;
        }
        if (!isfinite(x) || x < v->min || x > v->max) {
            if (isfinite(v->min) && isfinite(v->max)) {
                omr_log(m, fmi2Error, "parameter %s = %g: expected a finite value from %g to %g", v->name, x, v->min,
                        v->max);
            } else if (isfinite(v->min)) {
                omr_log(m, fmi2Error, "parameter %s = %g: expected a finite value >= %g", v->name, x, v->min);
            } else {
                omr_log(m, fmi2Error, "parameter %s = %g: expected a finite value", v->name, x);
            }
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    OMR_BEGIN(OMR_INITIALIZATION)
    if (omr_validate_parameters(m) != fmi2OK) {
        return fmi2Error;
    }
    m->state = OMR_STEP_COMPLETE;
    if (omr_model_start(m) != fmi2OK) {
        m->state = OMR_INITIALIZATION;
        return fmi2Error;
    }
#if defined(OMR_MODEL_EXCHANGE)
    m->data.me_continuous = 0; /* Model Exchange continues in event mode */
    m->data.me_payload_on = omr_me_payload_on(m, m->time);
#endif
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    OMR_BEGIN(OMR_STEP_COMPLETE)
    omr_model_outputs(m);
    m->state = OMR_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    OMR_BEGIN(OMR_ANY_STATE)
    m->state = OMR_INSTANTIATED;
    m->start_time = 0.0;
    m->time = 0.0;
    m->stop_defined = fmi2False;
    m->stop_time = 0.0;
    omr_set_start_values(m);
    return fmi2OK;
}

/* ------------------------------------------------------------------------------------ */
/* Variable access                                                                      */
/* ------------------------------------------------------------------------------------ */

static fmi2Status omr_check_vrs(omr_instance *m, const fmi2ValueReference vr[], size_t nvr, const char *function) {
    size_t i;
    if (nvr > 0 && !vr) {
        omr_log(m, fmi2Error, "%s: argument vr is NULL", function);
        return fmi2Error;
    }
    for (i = 0; i < nvr; ++i) {
        if (vr[i] >= (fmi2ValueReference)OMR_NVR) {
            omr_log(m, fmi2Error, "%s: unknown value reference %u", function, (unsigned)vr[i]);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    size_t i;
    OMR_BEGIN(OMR_INITIALIZATION | OMR_STEP_COMPLETE | OMR_TERMINATED | OMR_ERROR)
    if (omr_check_vrs(m, vr, nvr, __func__) != fmi2OK) {
        return fmi2Error;
    }
    if (nvr > 0) {
        OMR_NOT_NULL(value)
    }
    /* Outputs are a function of the state and the inputs, computed on every read;
     * after fmi2Terminate they keep the values they had then, in the error state (for
     * debugging, as FMI 2.0 allows) those of the last read before the error. */
    if (m->state & (OMR_INITIALIZATION | OMR_STEP_COMPLETE)) {
        omr_model_outputs(m);
#if defined(OMR_MODEL_EXCHANGE)
        if (omr_me_outputs(m, m->state == OMR_INITIALIZATION ? omr_me_payload_on(m, m->time)
                                                               : m->data.me_payload_on) != fmi2OK) {
            return fmi2Error;
        }
#endif
    }
    for (i = 0; i < nvr; ++i) {
        value[i] = m->r[vr[i]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    size_t i;
    OMR_BEGIN(OMR_INSTANTIATED | OMR_INITIALIZATION | OMR_STEP_COMPLETE)
    if (omr_check_vrs(m, vr, nvr, __func__) != fmi2OK) {
        return fmi2Error;
    }
    if (nvr > 0) {
        OMR_NOT_NULL(value)
    }
    for (i = 0; i < nvr; ++i) {
        const omr_var *v = &omr_vars[vr[i]];
        if (v->causality == OMR_INPUT) {
            if (!isfinite(value[i]) || value[i] < v->min || value[i] > v->max) {
                if (isfinite(v->min) || isfinite(v->max)) {
                    omr_log(m, fmi2Error, "fmi2SetReal: input %s = %g: expected a finite value from %g to %g", v->name,
                            value[i], v->min, v->max);
                } else {
                    omr_log(m, fmi2Error, "fmi2SetReal: input %s = %g: expected a finite value", v->name, value[i]);
                }
                return fmi2Error;
            }
        } else if (v->causality == OMR_PARAMETER) {
            if (!(m->state & (OMR_INSTANTIATED | OMR_INITIALIZATION))) {
                omr_log(m, fmi2Error, "fmi2SetReal: parameter %s is fixed after initialization", v->name);
                return fmi2Error;
            }
        } else {
            omr_log(m, fmi2Error, "fmi2SetReal: variable %s (value reference %u) cannot be set", v->name,
                    (unsigned)vr[i]);
            return fmi2Error;
        }
    }
    for (i = 0; i < nvr; ++i) {
        m->r[vr[i]] = value[i];
    }
    return fmi2OK;
}

/* There are no Integer, Boolean or String variables: any value reference is unknown. */
#define OMR_NO_VARIABLES(kind)                                                                              \
    OMR_BEGIN(OMR_ANY_STATE)                                                                                \
    (void)value;                                                                                            \
    if (nvr > 0) {                                                                                          \
        omr_log(m, fmi2Error, "%s: unknown value reference %u (this FMU has no " kind " variables)",        \
                __func__, vr ? (unsigned)vr[0] : 0u);                                                       \
        return fmi2Error;                                                                                   \
    }                                                                                                       \
    return fmi2OK;

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    OMR_NO_VARIABLES("Integer")
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    OMR_NO_VARIABLES("Boolean")
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    OMR_NO_VARIABLES("String")
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    OMR_NO_VARIABLES("Integer")
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    OMR_NO_VARIABLES("Boolean")
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    OMR_NO_VARIABLES("String")
}

/* ------------------------------------------------------------------------------------ */
/* FMU state                                                                            */
/* ------------------------------------------------------------------------------------ */

/* Is s one of the live snapshots m took? Checked before s is touched. */
static int omr_owns(const omr_instance *m, const omr_snapshot *s) {
    const omr_snapshot *p;
    for (p = m->snapshots; p; p = p->next) {
        if (p == s) {
            return 1;
        }
    }
    return 0;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    omr_snapshot *s;
    OMR_BEGIN(OMR_ANY_STATE)
    OMR_NOT_NULL(FMUstate)
    s = (omr_snapshot *)*FMUstate;
    if (s && !omr_owns(m, s)) {
        omr_log(m, fmi2Error, "fmi2GetFMUstate: *FMUstate is not a live state of this instance (freed, or "
                "taken by another)");
        return fmi2Error;
    }
    if (!s) {
        s = (omr_snapshot *)calloc(1, sizeof *s);
        if (!s) {
            omr_log(m, fmi2Error, "fmi2GetFMUstate: out of memory");
            return fmi2Error;
        }
        s->next = m->snapshots;
        m->snapshots = s;
    }
    s->copy = *m;
    *FMUstate = s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    omr_snapshot *s = (omr_snapshot *)FMUstate;
    omr_instance keep;
    OMR_BEGIN(OMR_ANY_STATE)
    OMR_NOT_NULL(FMUstate)
    if (!omr_owns(m, s)) {
        omr_log(m, fmi2Error, "fmi2SetFMUstate: FMUstate is not a live state of this instance (freed, or "
                "taken by another)");
        return fmi2Error;
    }
    /* The instance keeps its own identity and snapshots; the rest comes from the snapshot. */
    keep = *m;
    *m = s->copy;
    m->name = keep.name;
    m->callbacks = keep.callbacks;
    m->logging_on = keep.logging_on;
    m->snapshots = keep.snapshots;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    omr_snapshot *s, **link;
    OMR_BEGIN(OMR_ANY_STATE)
    OMR_NOT_NULL(FMUstate)
    s = (omr_snapshot *)*FMUstate;
    if (!s) {
        return fmi2OK;
    }
    for (link = &m->snapshots; *link && *link != s; link = &(*link)->next) {
    }
    if (!*link) {
        omr_log(m, fmi2Error, "fmi2FreeFMUstate: *FMUstate is not a live state of this instance (freed already, "
                "or taken by another)");
        return fmi2Error;
    }
    *link = s->next;
    free(s);
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    OMR_BEGIN(OMR_ANY_STATE)
    (void)FMUstate;
    (void)size;
    omr_log(m, fmi2Error, "%s: canSerializeFMUstate is false", __func__);
    return fmi2Error;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    OMR_BEGIN(OMR_ANY_STATE)
    (void)FMUstate;
    (void)serializedState;
    (void)size;
    omr_log(m, fmi2Error, "%s: canSerializeFMUstate is false", __func__);
    return fmi2Error;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    OMR_BEGIN(OMR_ANY_STATE)
    (void)serializedState;
    (void)size;
    (void)FMUstate;
    omr_log(m, fmi2Error, "%s: canSerializeFMUstate is false", __func__);
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    OMR_BEGIN(OMR_ANY_STATE)
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    omr_log(m, fmi2Error, "%s: providesDirectionalDerivative is false", __func__);
    return fmi2Error;
}

/* ------------------------------------------------------------------------------------ */
/* Co-Simulation                                                                        */
/* ------------------------------------------------------------------------------------ */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    OMR_BEGIN(OMR_ANY_STATE)
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    omr_log(m, fmi2Error, "%s: canInterpolateInputs is false", __func__);
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    OMR_BEGIN(OMR_ANY_STATE)
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    omr_log(m, fmi2Error, "%s: maxOutputDerivativeOrder is 0", __func__);
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    fmi2Status status;
    OMR_BEGIN(OMR_STEP_COMPLETE)
    (void)noSetFMUStatePriorToCurrentPoint;
#if defined(OMR_MODEL_EXCHANGE)
    (void)status;
    omr_log(m, fmi2Error, "fmi2DoStep: %s supports Model Exchange only", OMR_MODEL_IDENTIFIER);
    return fmi2Error;
#endif
    if (!isfinite(communicationStepSize) || communicationStepSize <= 0.0) {
        omr_log(m, fmi2Error, "fmi2DoStep: communicationStepSize = %g: expected a finite value > 0",
                communicationStepSize);
        return fmi2Error;
    }
    if (!isfinite(currentCommunicationPoint) || omr_time_cmp(m, currentCommunicationPoint, m->time) != 0) {
        omr_log(m, fmi2Error, "fmi2DoStep: currentCommunicationPoint = %.17g: expected the FMU's time %.17g",
                currentCommunicationPoint, m->time);
        return fmi2Error;
    }
    if (!isfinite(currentCommunicationPoint + communicationStepSize)) {
        omr_log(m, fmi2Error, "fmi2DoStep: communicationStepSize = %g from %.17g: the end time is not finite",
                communicationStepSize, currentCommunicationPoint);
        return fmi2Error;
    }
    if (m->stop_defined && omr_time_cmp(m, currentCommunicationPoint + communicationStepSize, m->stop_time) > 0) {
        omr_log(m, fmi2Error, "fmi2DoStep: communicationStepSize = %g from %.17g ends after stopTime = %.17g",
                communicationStepSize, currentCommunicationPoint, m->stop_time);
        return fmi2Error;
    }
#if defined(OMR_SAMPLED)
    if (!(fabs(currentCommunicationPoint + communicationStepSize) < omr_time_limit(m))) {
        omr_log(m, fmi2Error, "fmi2DoStep: communicationStepSize = %g from %.17g ends beyond %.17g s, where a double "
                "resolves time more coarsely than 1e-4 T_s = %g s", communicationStepSize,
                currentCommunicationPoint, omr_time_limit(m), OMR_TIME_MAX_RTOL * m->r[OMR_VR_T_s]);
        return fmi2Error;
    }
#endif
    /* A refused step has no effect; a failed one leaves the instance in error state. */
    if (omr_model_check_step(m, currentCommunicationPoint, communicationStepSize) != fmi2OK) {
        return fmi2Error;
    }
    status = omr_model_do_step(m, currentCommunicationPoint, communicationStepSize);
    if (status != fmi2OK) {
        m->state = OMR_ERROR;
        return status;
    }
    m->time = currentCommunicationPoint + communicationStepSize;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    OMR_BEGIN(OMR_ANY_STATE)
    omr_log(m, fmi2Error, "fmi2CancelStep: canRunAsynchronuously is false");
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    OMR_BEGIN(OMR_ANY_STATE)
    (void)s;
    (void)value;
    omr_log(m, fmi2Error, "fmi2GetStatus: no asynchronous step is pending");
    return fmi2Error;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    OMR_BEGIN(OMR_ANY_STATE)
    OMR_NOT_NULL(value)
    if (s != fmi2LastSuccessfulTime) {
        omr_log(m, fmi2Error, "fmi2GetRealStatus: status kind %d is not a Real status", (int)s);
        return fmi2Error;
    }
    *value = m->time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    OMR_BEGIN(OMR_ANY_STATE)
    (void)s;
    (void)value;
    omr_log(m, fmi2Error, "fmi2GetIntegerStatus: no Integer status is defined");
    return fmi2Error;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    OMR_BEGIN(OMR_ANY_STATE)
    OMR_NOT_NULL(value)
    if (s != fmi2Terminated) {
        omr_log(m, fmi2Error, "fmi2GetBooleanStatus: status kind %d is not a Boolean status", (int)s);
        return fmi2Error;
    }
    *value = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    OMR_BEGIN(OMR_ANY_STATE)
    (void)s;
    (void)value;
    omr_log(m, fmi2Error, "fmi2GetStringStatus: no asynchronous step is pending");
    return fmi2Error;
}

#if defined(OMR_MODEL_EXCHANGE)
/* ------------------------------------------------------------------------------------ */
/* Model Exchange: the plant's right-hand side, the payload as a time event             */
/* ------------------------------------------------------------------------------------ */

/* A Model Exchange call: running (OMR_STEP_COMPLETE), in event mode (OMR_ME_EVENT),
 * continuous-time mode (OMR_ME_CONTINUOUS) or either. */
#define OMR_ME_EVENT 1
#define OMR_ME_CONTINUOUS 2
#define OMR_ME_BEGIN(modes)                                                                                 \
    OMR_BEGIN(OMR_STEP_COMPLETE)                                                                            \
    if (!((m->data.me_continuous ? OMR_ME_CONTINUOUS : OMR_ME_EVENT) & (modes))) {                          \
        omr_log(m, fmi2Error, "%s: not allowed in %s mode", __func__,                                       \
                m->data.me_continuous ? "continuous-time" : "event");                                       \
        return fmi2Error;                                                                                   \
    }
#define OMR_NX_CHECK(n)                                                                                     \
    if ((n) != (size_t)OMR_ME_NX) {                                                                         \
        omr_log(m, fmi2Error, "%s: %s = %lu: expected %d", __func__, #n, (unsigned long)(n), OMR_ME_NX);  \
        return fmi2Error;                                                                                   \
    }

fmi2Status fmi2EnterEventMode(fmi2Component c) {
    OMR_ME_BEGIN(OMR_ME_EVENT | OMR_ME_CONTINUOUS)
    m->data.me_continuous = 0;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *fmi2eventInfo) {
    double when = 0.0;
    int defined;
    OMR_ME_BEGIN(OMR_ME_EVENT)
    OMR_NOT_NULL(fmi2eventInfo)
    m->data.me_payload_on = omr_me_payload_on(m, m->time);
    defined = omr_me_next_event(m, m->time, &when);
    fmi2eventInfo->newDiscreteStatesNeeded = fmi2False;
    fmi2eventInfo->terminateSimulation = fmi2False;
    fmi2eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
    fmi2eventInfo->valuesOfContinuousStatesChanged = fmi2False; /* the payload changes the dynamics, not the state */
    fmi2eventInfo->nextEventTimeDefined = defined ? fmi2True : fmi2False;
    fmi2eventInfo->nextEventTime = defined ? when : 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    OMR_ME_BEGIN(OMR_ME_EVENT)
    m->data.me_continuous = 1;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    OMR_ME_BEGIN(OMR_ME_CONTINUOUS)
    (void)noSetFMUStatePriorToCurrentPoint;
    OMR_NOT_NULL(enterEventMode)
    OMR_NOT_NULL(terminateSimulation)
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    OMR_ME_BEGIN(OMR_ME_EVENT | OMR_ME_CONTINUOUS)
    if (!isfinite(time)) {
        omr_log(m, fmi2Error, "fmi2SetTime: time = %g: expected a finite value", time);
        return fmi2Error;
    }
    m->time = time;
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    size_t i;
    OMR_ME_BEGIN(OMR_ME_CONTINUOUS)
    OMR_NX_CHECK(nx)
    OMR_NOT_NULL(x)
    for (i = 0; i < nx; ++i) {
        if (!isfinite(x[i])) {
            omr_log(m, fmi2Error, "fmi2SetContinuousStates: x[%lu] = %g: expected a finite value", (unsigned long)i,
                    x[i]);
            return fmi2Error;
        }
    }
    for (i = 0; i < nx; ++i) {
        m->data.x[i] = x[i];
    }
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    OMR_ME_BEGIN(OMR_ME_EVENT | OMR_ME_CONTINUOUS)
    OMR_NX_CHECK(nx)
    OMR_NOT_NULL(derivatives)
    return omr_me_derivatives(m, m->data.me_payload_on, derivatives);
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    OMR_ME_BEGIN(OMR_ME_EVENT | OMR_ME_CONTINUOUS)
    (void)eventIndicators;
    if (ni != 0) {
        omr_log(m, fmi2Error, "fmi2GetEventIndicators: ni = %lu: expected 0 (the payload is a time event)",
                (unsigned long)ni);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    size_t i;
    OMR_ME_BEGIN(OMR_ME_EVENT | OMR_ME_CONTINUOUS)
    OMR_NX_CHECK(nx)
    OMR_NOT_NULL(x)
    for (i = 0; i < nx; ++i) {
        x[i] = m->data.x[i];
    }
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    size_t i;
    OMR_ME_BEGIN(OMR_ME_EVENT | OMR_ME_CONTINUOUS)
    OMR_NX_CHECK(nx)
    OMR_NOT_NULL(x_nominal)
    for (i = 0; i < nx; ++i) {
        x_nominal[i] = 1.0;
    }
    return fmi2OK;
}
#else
/* ------------------------------------------------------------------------------------ */
/* Model Exchange: refused, these FMUs are Co-Simulation only                           */
/* ------------------------------------------------------------------------------------ */

static fmi2Status omr_no_model_exchange(fmi2Component c, const char *function) {
    OMR_BEGIN(OMR_ANY_STATE)
    omr_log(m, fmi2Error, "%s: %s supports Co-Simulation only", function, OMR_MODEL_IDENTIFIER);
    return fmi2Error;
}

fmi2Status fmi2EnterEventMode(fmi2Component c) { return omr_no_model_exchange(c, __func__); }

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *fmi2eventInfo) {
    (void)fmi2eventInfo;
    return omr_no_model_exchange(c, __func__);
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { return omr_no_model_exchange(c, __func__); }

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    (void)enterEventMode;
    (void)terminateSimulation;
    return omr_no_model_exchange(c, __func__);
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    (void)time;
    return omr_no_model_exchange(c, __func__);
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    (void)x;
    (void)nx;
    return omr_no_model_exchange(c, __func__);
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    (void)derivatives;
    (void)nx;
    return omr_no_model_exchange(c, __func__);
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    (void)eventIndicators;
    (void)ni;
    return omr_no_model_exchange(c, __func__);
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    (void)x;
    (void)nx;
    return omr_no_model_exchange(c, __func__);
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    (void)x_nominal;
    (void)nx;
    return omr_no_model_exchange(c, __func__);
}
#endif
