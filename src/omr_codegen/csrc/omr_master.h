/*
 * omr_codegen's native co-simulation master: loads two FMI 2.0 Co-Simulation FMU
 * binaries (a plant and a controller) with dlopen / LoadLibrary and runs the closed
 * loop of omr_codegen.cosim.closed_loop on the same schedule, sample for sample:
 *
 *     read the plant's outputs (pose, velocities; shaft angles for encoders) at t_k
 *     the pose the controller is given: the true one, or the sensing's
 *     set the controller's inputs for sample k; get u_k (direct feedthrough)
 *     step the plant over [t_k, t_k + T_s] with u_k held; step the controller
 *
 * with t_k = k T_s. The caller owns every array (no allocation here but the FMUs'
 * own); a run is omr_master_start, then omr_master_steps over consecutive ranges of
 * samples. Built as a shared library (loaded by omr_codegen.native_master through
 * ctypes) or, with OMR_MASTER_PROGRAM defined, as a program that reads a run file and
 * writes the record (the win64 build, run under wine).
 */
#ifndef OMR_MASTER_H
#define OMR_MASTER_H

#include <stddef.h>

#include "fmi2FunctionTypes.h"

#ifdef __cplusplus
extern "C" {
#endif

#if defined(_WIN32)
#define OMR_MASTER_API __declspec(dllexport)
#else
#define OMR_MASTER_API __attribute__((visibility("default")))
#endif

/* Status codes of the functions below. */
enum { OMR_MASTER_OK = 0, OMR_MASTER_FMU_FAILED = 1, OMR_MASTER_BAD_ARGUMENT = 2 };

/* One FMU binary, loaded and instantiated (fmi2CoSimulation). */
typedef struct omr_fmu omr_fmu;

/* The pose source of a run (omr_codegen.sensing), with every random draw made by the
 * caller (numpy's generators, in the order the Python master draws them). */
enum { OMR_SENSING_NONE = 0, OMR_SENSING_ENCODERS = 1, OMR_SENSING_VISION = 2 };

typedef struct omr_sensing {
    int kind;
    /* encoders: counts per motor turn, delay (samples), reading noise (counts, std) */
    long counts;
    long delay;
    double noise;
    const double *noise_draws; /* (n + 1) x nu standard normals, or NULL when noise is 0 */
    const double *pinv;        /* 3 x nu: the nominal wheel map's pseudo-inverse, row-major */
    size_t nu;
    /* vision: frames at rate Hz, each latency s late, noise (m, rad; std) */
    double rate;
    double latency;
    double noise_xy;
    double noise_theta;
    const double *frame_draws; /* frames x 3 standard normals: the m-th triple for the m-th frame seen */
    long frames;
    /* the caller's work arrays: the true pose and the odometry at every sample ((n + 1)
     * x 3 each), the last counts (nu), the held frame (3); the held frame's index and how
     * many frames the run has seen */
    double *true_pose;
    double *odometry;
    double *last_counts;
    double *held;
    long frame;
    long seen;
} omr_sensing;

/* A run: its samples, the plant's start values, the value references of each transfer
 * and the record, one row per sample k = 0 .. n (C order). */
typedef struct omr_loop {
    long n;
    double T_s;
    size_t n_params;
    const fmi2ValueReference *param_vr;
    const double *param_value;
    size_t y_n; /* plant outputs recorded: x, y, theta, vx, vy, omega, then the shafts */
    const fmi2ValueReference *y_vr;
    size_t d_n; /* plant outputs read straight into the controller's first inputs */
    const fmi2ValueReference *d_vr;
    size_t u_n; /* the plant's motor inputs (the first u_n controller outputs) */
    const fmi2ValueReference *u_vr;
    size_t i_n; /* controller inputs (the pose first) */
    const fmi2ValueReference *i_vr;
    size_t o_n; /* controller outputs (the motors first) */
    const fmi2ValueReference *o_vr;
    int differenced;   /* RAC's velocity: (q_k - q_{k-1}) / T_s of the pose it is given */
    size_t vel_at;     /* where that velocity goes among the controller inputs */
    int reset_plant;   /* the instances are reused: fmi2Reset before the run */
    int reset_controller;
    double *y;         /* (n + 1) x y_n */
    double *c_in;      /* (n + 1) x i_n, the reference columns filled in by the caller */
    double *c_out;     /* (n + 1) x o_n */
    omr_sensing *sensing; /* NULL: the true pose */
} omr_loop;

/* Where a run stopped: the FMU (0 plant, 1 controller), the time and the FMI function
 * that returned more than fmi2Warning. */
typedef struct omr_failure {
    int who;
    double time;
    char function[64];
} omr_failure;

/* Load `library`, resolve the FMI 2.0 functions and instantiate it. NULL on failure,
 * with the reason in error[size]. */
OMR_MASTER_API omr_fmu *omr_fmu_open(const char *library, const char *guid, const char *instance_name,
                                     const char *resource_uri, int logging_on, char *error, size_t size);

/* Terminate (if initialized), free the instance and unload the library. */
OMR_MASTER_API void omr_fmu_close(omr_fmu *fmu);

/* The FMU's latest error log message since the last omr_master_start (else its latest
 * message, else "no log message"). */
OMR_MASTER_API const char *omr_fmu_last_error(const omr_fmu *fmu);

/* Reset the instances the loop reuses, set the plant's start values and initialize
 * both (start time 0). OMR_MASTER_FMU_FAILED with *failure filled in when an FMU
 * refuses. */
OMR_MASTER_API int omr_master_start(omr_fmu *plant, omr_fmu *controller, omr_loop *loop, omr_failure *failure);

/* Samples first .. last - 1 of the run (0 <= first <= last <= n + 1, in order). */
OMR_MASTER_API int omr_master_steps(omr_fmu *plant, omr_fmu *controller, omr_loop *loop, long first, long last,
                                    omr_failure *failure);

/* The plant alone, open loop: reset it (if loop->reset_plant), set its start values,
 * initialize it (start time 0), then for k = 0 .. n - 1 set its inputs u_vr to row k of
 * u (n x u_n) and step it over [k T_s, (k + 1) T_s]; its outputs y_vr are recorded in
 * loop->y before every step and after the last ((n + 1) x y_n). The controller fields
 * of the loop are not used. */
OMR_MASTER_API int omr_master_replay(omr_fmu *plant, omr_loop *loop, const double *u, omr_failure *failure);

/* Python's math.fsum of x[0 .. n - 1] (n <= 64): the correctly rounded sum. */
OMR_MASTER_API double omr_master_fsum(const double *x, size_t n);

#ifdef __cplusplus
}
#endif

#endif /* OMR_MASTER_H */
