/*
 * omr_codegen's invariant FMI 2.0 Co-Simulation runtime: the instance type and the
 * hooks each model implements. Copied unchanged into every FMU's sources/.
 */
#ifndef OMR_FMU_H
#define OMR_FMU_H

#include <math.h>

#include "fmi2Functions.h"
#include "config.h"

#if defined(OMR_MODEL_PLANT)
typedef struct omr_model_data {
    double x[6]; /* [x, y, theta, vx, vy, omega], world frame */
} omr_model_data;
#elif defined(OMR_MODEL_POFC)
#include "omr_pofc.h"
typedef struct omr_model_data {
    omr_pofc ctrl;    /* the generated controller, unchanged */
    double u[3];      /* command of the last executed sample */
    long sample;      /* index of the next sample to execute */
} omr_model_data;
#elif defined(OMR_MODEL_RAC)
#include "omr_rac.h"
typedef struct omr_model_data {
    omr_rac ctrl;
    double u[3];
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

#if defined(OMR_MODEL_POFC) || defined(OMR_MODEL_RAC)
/* Sampled controllers: sample k is at start_time + k T_s; data.sample is the next one. */
static inline int omr_at_sample(const omr_instance *m) {
    double ts = m->r[OMR_VR_T_s];
    return fabs(m->time - (m->start_time + (double)m->data.sample * ts)) <= 1e-9 * ts;
}

/* Is the next sample due before t_end? */
static inline int omr_sample_due(const omr_instance *m, double t_end) {
    double ts = m->r[OMR_VR_T_s];
    return m->start_time + (double)m->data.sample * ts < t_end - 1e-9 * ts;
}
#endif

/* Hooks implemented by model_<kind>.c. */
void omr_model_reset(omr_instance *m);                      /* data to its initial state */
fmi2Status omr_model_start(omr_instance *m);                /* leaving initialization mode */
void omr_model_outputs(omr_instance *m);                    /* outputs from data and inputs */
fmi2Status omr_model_do_step(omr_instance *m, double t, double h);

#endif /* OMR_FMU_H */
