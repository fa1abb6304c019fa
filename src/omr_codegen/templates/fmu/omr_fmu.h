/*
 * omr_codegen's invariant FMI runtime: the instance type and the hooks each model
 * implements (the FMI 2.0 runtime's, which the FMI 3.0 one wraps). Copied unchanged
 * into every FMU's sources/.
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
#if defined(OMR_MODEL_EXCHANGE)
    int me_continuous;    /* FMI 2.0 Model Exchange: in continuous-time mode (else event mode), when running */
    double me_payload_on; /* FMI 2.0 Model Exchange: the payload flag, a discrete state */
#endif
} omr_model_data;
#elif defined(OMR_MODEL_POFC)
/* The generated controller's functions, compiled into model_pofc.c (which includes
 * omr_pofc.c), carry the model's prefix too: two POFC FMUs link into one binary. */
#define omr_pofc_init OMR_SYMBOL(pofc_init)
#define omr_pofc_step OMR_SYMBOL(pofc_step)
#define omr_pofc_disturbance OMR_SYMBOL(pofc_disturbance)
#include "omr_pofc.h"
typedef struct omr_model_data {
    omr_pofc ctrl;    /* the generated controller, unchanged */
    omr_real u[OMR_NU]; /* command of the last executed sample */
    long sample;      /* index of the next sample to execute */
} omr_model_data;
#elif defined(OMR_MODEL_RAC)
#define omr_rac_init OMR_SYMBOL(rac_init) /* as for POFC: model_rac.c includes omr_rac.c */
#define omr_rac_step OMR_SYMBOL(rac_step)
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

struct omr_snapshot;

typedef struct omr_instance {
    unsigned long magic;            /* OMR_MODEL_MAGIC: tells this model's instances from another's */
    const char *name;               /* instance name, allocated with the instance (whole) */
    fmi2CallbackFunctions callbacks;
    fmi2Boolean logging_on;
    omr_state state;
    double start_time;
    double time;
    fmi2Boolean stop_defined;
    double stop_time;
    struct omr_snapshot *snapshots; /* the live FMU states this instance took (fmi2GetFMUstate) */
    double r[OMR_NVR];              /* every Real variable, indexed by value reference */
    omr_model_data data;
} omr_instance;

/* Log through the environment's logger: errors always, the rest when logging is on. */
void omr_log(const omr_instance *m, fmi2Status status, const char *fmt, ...);

/* Time. Every comparison of two times (the controllers' samples, the plant's payload
 * switch, fmi2DoStep's communication point and the stop time) goes through
 * omr_time_cmp, relative to the start time: two times are the same instant when they
 * differ by at most
 *     tol = max(OMR_TIME_ULPS ulps of the largest time in play, OMR_TIME_RTOL x unit),
 * unit = T_s (controllers) or h_max (plant). The first term is the master's rounding of
 * a communication point (t0 + k h or t + h: one rounding each); the second the drift of
 * a master that accumulates t += h (half an ulp per step at most: 1e-8 s at T_s = 10 ms
 * is 500 steps at 1e5 s). Sample k is at the offset k T_s from the start (counted as an
 * integer, never accumulated), so a late start samples exactly as a start at 0 does.
 * The controllers refuse start and stop times (and steps without a stop time ending at
 * times) where the first term would exceed OMR_TIME_MAX_RTOL T_s: at T_s = 10 ms, beyond
 * 2^31 s, a double no longer resolves a sample instant to 1e-4 T_s. */
#define OMR_TIME_ULPS 4.0
#define OMR_TIME_RTOL 1e-6
#define OMR_TIME_MAX_RTOL 1e-4

#if defined(OMR_MODEL_POFC) || defined(OMR_MODEL_RAC)
#define OMR_SAMPLED 1
#define OMR_TIME_UNIT(m) ((m)->r[OMR_VR_T_s])
#else
#define OMR_TIME_UNIT(m) ((m)->r[OMR_VR_h_max])
#endif

/* The spacing of doubles at |t| (finite t). */
static inline double omr_ulp(double t) {
    double a = fabs(t);
    return nextafter(a, HUGE_VAL) - a;
}

/* How finely a double resolves times around t (and the start time): OMR_TIME_ULPS ulps. */
static inline double omr_time_resolution(const omr_instance *m, double t) {
    return OMR_TIME_ULPS * omr_ulp(fmax(fabs(t), fabs(m->start_time)));
}

/* The tolerance of a comparison at time t (the larger magnitude of the two). */
static inline double omr_time_tol(const omr_instance *m, double t) {
    return fmax(omr_time_resolution(m, t), OMR_TIME_RTOL * OMR_TIME_UNIT(m));
}

/* -1, 0 or +1 as the offsets from the start time a - t0 and b - t0 are before, at or
 * after each other. */
static inline int omr_time_cmp(const omr_instance *m, double a, double b) {
    double tol = omr_time_tol(m, fmax(fabs(a), fabs(b)));
    double da = a - m->start_time, db = b - m->start_time;
    return da < db - tol ? -1 : (da > db + tol ? 1 : 0);
}

#if defined(OMR_SAMPLED)
/* The first magnitude of time at which a double resolves it more coarsely than
 * OMR_TIME_MAX_RTOL T_s (a power of two): start, stop and step end times stay below. */
static inline double omr_time_limit(const omr_instance *m) {
    return ldexp(1.0, ilogb(OMR_TIME_MAX_RTOL * m->r[OMR_VR_T_s] / OMR_TIME_ULPS) + 53);
}

/* -1, 0 or +1 as time t is before, at or after sample k (at the offset k T_s). */
static inline int omr_sample_cmp(const omr_instance *m, double t, long k) {
    double d = t - m->start_time, s = (double)k * m->r[OMR_VR_T_s], tol = omr_time_tol(m, t);
    return d < s - tol ? -1 : (d > s + tol ? 1 : 0);
}

/* Is the FMU's time the instant of the next sample? */
static inline int omr_at_sample(const omr_instance *m) {
    return omr_sample_cmp(m, m->time, m->data.sample) == 0;
}

/* Is the next sample due before t_end (not at it)? */
static inline int omr_sample_due(const omr_instance *m, double t_end) {
    return omr_sample_cmp(m, t_end, m->data.sample) > 0;
}

/* May a step of h from t be taken? Not beyond OMR_MAX_STEPS_PER_CALL samples (logged). */
static inline fmi2Status omr_sampled_check_step(omr_instance *m, double t, double h) {
    double due = ((t + h - m->start_time) - (double)m->data.sample * m->r[OMR_VR_T_s]) / m->r[OMR_VR_T_s];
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
