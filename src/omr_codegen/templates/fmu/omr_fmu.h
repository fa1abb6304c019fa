/*
 * omr_codegen's invariant FMI 2.0 Co-Simulation runtime: the instance type and the
 * hooks each model implements. Copied unchanged into every FMU's sources/.
 */
#ifndef OMR_FMU_H
#define OMR_FMU_H

#include <math.h>

#include "fmi2Functions.h"
#include "config.h"

/* Static linking: compiled with FMI2_FUNCTION_PREFIX = "<modelIdentifier>_", every fmi2
 * function gets that prefix (FMI 2.0, fmi2Functions.h), so several FMUs link into one
 * binary. Some copies of fmi2Functions.h (FMPy's) ignore the prefix; it is applied here
 * the way the standard's header applies it. The shared object defines no prefix. */
#if defined(FMI2_FUNCTION_PREFIX)
#undef fmi2FullName
#define OMR_PASTE_(a, b) a##b
#define OMR_PASTE(a, b) OMR_PASTE_(a, b)
#define fmi2FullName(name) OMR_PASTE(FMI2_FUNCTION_PREFIX, name)
#endif

/* The functions shared by fmi2_glue.c and model_<kind>.c carry the model's prefix
 * (OMR_SYMBOL, from config.h); everything else is static. */
#define omr_log OMR_SYMBOL(log)
#define omr_model_reset OMR_SYMBOL(model_reset)
#define omr_model_start OMR_SYMBOL(model_start)
#define omr_model_outputs OMR_SYMBOL(model_outputs)
#define omr_model_check_step OMR_SYMBOL(model_check_step)
#define omr_model_do_step OMR_SYMBOL(model_do_step)

#if defined(OMR_MODEL_PLANT)
typedef struct omr_model_data {
    double x[OMR_PLANT_NX]; /* [x, y, theta, vx, vy, omega] world frame, then phi1 .. phiN */
    double c[OMR_PLANT_NC]; /* omr_plant_constants at payload flag c_on and substep c_h, if c_valid */
    double c_on, c_h;
    int c_valid;
} omr_model_data;
#elif defined(OMR_MODEL_POFC)
#include "omr_pofc.h"
typedef struct omr_model_data {
    omr_pofc ctrl;    /* the generated controller, unchanged */
    omr_real u[OMR_NU]; /* command of the last executed sample */
    long sample;      /* index of the next sample to execute */
} omr_model_data;
#elif defined(OMR_MODEL_RAC)
#include "omr_rac.h"
typedef struct omr_model_data {
    omr_rac ctrl;
    omr_real u[OMR_NU];
    long sample;
} omr_model_data;
#endif

/* Instance states of the FMI 2.0 Co-Simulation state machine. */
typedef enum {
    OMR_INSTANTIATED = 1 << 0,
    OMR_INITIALIZATION = 1 << 1,
    OMR_STEP_COMPLETE = 1 << 2,
    OMR_TERMINATED = 1 << 3,
    OMR_ERROR = 1 << 4
} omr_state;

typedef struct omr_instance {
    unsigned long magic;            /* OMR_MODEL_MAGIC: guards against foreign pointers */
    char name[128];                 /* instance name (truncated copy) */
    fmi2CallbackFunctions callbacks;
    fmi2Boolean logging_on;
    omr_state state;
    double start_time;
    double time;
    double r[OMR_NVR];              /* every Real variable, indexed by value reference */
    omr_model_data data;
} omr_instance;

/* Log through the environment's logger: errors always, the rest when logging is on. */
void omr_log(const omr_instance *m, fmi2Status status, const char *fmt, ...);

/* Time: every comparison of two times (the controllers' samples, the plant's payload
 * switch, doStep's communication point) goes through omr_time_cmp. Two times are the
 * same instant when they differ by at most OMR_TIME_RTOL of the largest magnitude in
 * play (the two times, the start time, and 1 s): a master that accumulates
 * t += h is off by up to half an ulp per step, i.e. 1.1e-16 of the magnitude, so the
 * tolerance absorbs 1e7 accumulated steps; at 1e5 s it is 0.1 ms. */
#define OMR_TIME_RTOL 1e-9

/* -1, 0 or +1 as a is before, at or after b. */
static inline int omr_time_cmp(const omr_instance *m, double a, double b) {
    double scale = fmax(1.0, fmax(fabs(m->start_time), fmax(fabs(a), fabs(b))));
    double tol = OMR_TIME_RTOL * scale;
    return a < b - tol ? -1 : (a > b + tol ? 1 : 0);
}

#if defined(OMR_MODEL_POFC) || defined(OMR_MODEL_RAC)
/* Sampled controllers: sample k is at start_time + k T_s; data.sample is the next one. */
static inline double omr_sample_time(const omr_instance *m, long k) {
    return m->start_time + (double)k * m->r[OMR_VR_T_s];
}

/* Is the FMU's time the instant of the next sample? */
static inline int omr_at_sample(const omr_instance *m) {
    return omr_time_cmp(m, m->time, omr_sample_time(m, m->data.sample)) == 0;
}

/* Is the next sample due before t_end (not at it)? */
static inline int omr_sample_due(const omr_instance *m, double t_end) {
    return omr_time_cmp(m, omr_sample_time(m, m->data.sample), t_end) < 0;
}

/* May a step of h from t be taken? Not beyond OMR_MAX_STEPS_PER_CALL samples (logged). */
static inline fmi2Status omr_sampled_check_step(omr_instance *m, double t, double h) {
    double due = (t + h - omr_sample_time(m, m->data.sample)) / m->r[OMR_VR_T_s];
    if (!(due <= (double)OMR_MAX_STEPS_PER_CALL)) {
        omr_log(m, fmi2Error, "fmi2DoStep: communicationStepSize = %g spans %.3g samples of T_s = %g s; "
                "at most %ld are executed in one step", h, due, m->r[OMR_VR_T_s], OMR_MAX_STEPS_PER_CALL);
        return fmi2Error;
    }
    return fmi2OK;
}
#endif

/* Hooks implemented by model_<kind>.c. */
void omr_model_reset(omr_instance *m);                      /* data to its initial state */
fmi2Status omr_model_start(omr_instance *m);                /* leaving initialization mode */
void omr_model_outputs(omr_instance *m);                    /* outputs from data and inputs */
/* May a step of h from t be taken? Refuses (logged) a step beyond OMR_MAX_STEPS_PER_CALL
 * substeps or samples, before anything changes. */
fmi2Status omr_model_check_step(omr_instance *m, double t, double h);
fmi2Status omr_model_do_step(omr_instance *m, double t, double h); /* after a check */

#endif /* OMR_FMU_H */
