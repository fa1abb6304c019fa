/*
 * omr_codegen's native co-simulation master (see omr_master.h): the closed loop of
 * omr_codegen.cosim.closed_loop in C, through the FMI 2.0 C API of two FMU binaries.
 * Every arithmetic step that feeds the FMUs (the times, RAC's differenced velocity,
 * the odometry and the vision frames of omr_codegen.sensing) is the Python master's,
 * operation for operation, so both give the same bits.
 */
#include <math.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "omr_master.h"

#if defined(_WIN32)
#include <windows.h>
typedef HMODULE omr_library;
#else
#include <dlfcn.h>
typedef void *omr_library;
#endif

/* Python's math.pi. */
#define OMR_PI 3.141592653589793

/* Most motors a sensor reads (the fixed work arrays below). */
#define OMR_MAX_MOTORS 64

struct omr_fmu {
    omr_library library;
    fmi2Component instance;
    fmi2CallbackFunctions callbacks;
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup_experiment;
    fmi2EnterInitializationModeTYPE *enter_initialization_mode;
    fmi2ExitInitializationModeTYPE *exit_initialization_mode;
    fmi2TerminateTYPE *terminate;
    fmi2ResetTYPE *reset;
    fmi2GetRealTYPE *get_real;
    fmi2SetRealTYPE *set_real;
    fmi2DoStepTYPE *do_step;
    char last_error[1024];
    char last_message[1024];
};

/* ------------------------------------------------------------------------------------ */
/* Loading                                                                              */
/* ------------------------------------------------------------------------------------ */

static omr_library omr_load(const char *path, char *error, size_t size) {
#if defined(_WIN32)
    omr_library lib = LoadLibraryA(path);
    if (!lib) {
        snprintf(error, size, "cannot load %s (Windows error %lu)", path, (unsigned long)GetLastError());
    }
    return lib;
#else
    omr_library lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        const char *why = dlerror();
        snprintf(error, size, "cannot load %s (%s)", path, why ? why : "unknown reason");
    }
    return lib;
#endif
}

static void omr_unload(omr_library lib) {
#if defined(_WIN32)
    FreeLibrary(lib);
#else
    dlclose(lib);
#endif
}

/* Store the address of `name` in *target (a function pointer); 0 if it is missing. */
static int omr_resolve(omr_library lib, const char *name, void *target, size_t target_size) {
#if defined(_WIN32)
    FARPROC address = GetProcAddress(lib, name);
#else
    void *address = dlsym(lib, name);
#endif
    if (!address || sizeof address != target_size) {
        return 0;
    }
    memcpy(target, &address, target_size);
    return 1;
}

static void omr_copy(char *to, size_t size, const char *from) {
    size_t n = strlen(from);
    if (n >= size) {
        n = size - 1;
    }
    memcpy(to, from, n);
    to[n] = '\0';
}

/* The one logger of every instance: the environment is its omr_fmu. */
static void omr_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                       fmi2String message, ...) {
    omr_fmu *fmu = (omr_fmu *)env;
    char text[1024];
    va_list args;
    (void)name;
    (void)category;
    if (!fmu || !message) {
        return;
    }
    va_start(args, message);
    vsnprintf(text, sizeof text, message, args);
    va_end(args);
    omr_copy(fmu->last_message, sizeof fmu->last_message, text);
    if (status >= fmi2Error) {
        omr_copy(fmu->last_error, sizeof fmu->last_error, text);
    }
}

#define OMR_RESOLVE(field, name)                                                                            \
    if (!omr_resolve(fmu->library, name, &fmu->field, sizeof fmu->field)) {                                 \
        snprintf(error, size, "%s does not export %s", library, name);                                      \
        omr_unload(fmu->library);                                                                           \
        free(fmu);                                                                                          \
        return NULL;                                                                                        \
    }

omr_fmu *omr_fmu_open(const char *library, const char *guid, const char *instance_name, const char *resource_uri,
                      int logging_on, char *error, size_t size) {
    omr_fmu *fmu;
    if (!library || !guid || !instance_name || !resource_uri || !error || size == 0) {
        if (error && size > 0) {
            omr_copy(error, size, "omr_fmu_open: an argument is NULL");
        }
        return NULL;
    }
    fmu = (omr_fmu *)calloc(1, sizeof *fmu);
    if (!fmu) {
        omr_copy(error, size, "out of memory");
        return NULL;
    }
    fmu->library = omr_load(library, error, size);
    if (!fmu->library) {
        free(fmu);
        return NULL;
    }
    OMR_RESOLVE(instantiate, "fmi2Instantiate")
    OMR_RESOLVE(free_instance, "fmi2FreeInstance")
    OMR_RESOLVE(setup_experiment, "fmi2SetupExperiment")
    OMR_RESOLVE(enter_initialization_mode, "fmi2EnterInitializationMode")
    OMR_RESOLVE(exit_initialization_mode, "fmi2ExitInitializationMode")
    OMR_RESOLVE(terminate, "fmi2Terminate")
    OMR_RESOLVE(reset, "fmi2Reset")
    OMR_RESOLVE(get_real, "fmi2GetReal")
    OMR_RESOLVE(set_real, "fmi2SetReal")
    OMR_RESOLVE(do_step, "fmi2DoStep")
    {
        /* initialized, not assigned: the standard's header declares the members const */
        fmi2CallbackFunctions callbacks = {omr_logger, calloc, free, NULL, NULL};
        memcpy(&fmu->callbacks, &callbacks, sizeof callbacks);
        memcpy((char *)&fmu->callbacks + offsetof(fmi2CallbackFunctions, componentEnvironment), &fmu, sizeof fmu);
    }
    fmu->instance = fmu->instantiate(instance_name, fmi2CoSimulation, guid, resource_uri, &fmu->callbacks, fmi2False,
                                     logging_on ? fmi2True : fmi2False);
    if (!fmu->instance) {
        snprintf(error, size, "fmi2Instantiate of %s failed: %s", library,
                 fmu->last_error[0] ? fmu->last_error : "no log message");
        omr_unload(fmu->library);
        free(fmu);
        return NULL;
    }
    return fmu;
}

void omr_fmu_close(omr_fmu *fmu) {
    if (!fmu) {
        return;
    }
    fmu->terminate(fmu->instance); /* refused in some states: as the FMPy master, ignored */
    fmu->free_instance(fmu->instance);
    omr_unload(fmu->library);
    free(fmu);
}

const char *omr_fmu_last_error(const omr_fmu *fmu) {
    if (!fmu) {
        return "no FMU";
    }
    if (fmu->last_error[0]) {
        return fmu->last_error;
    }
    return fmu->last_message[0] ? fmu->last_message : "no log message";
}

/* ------------------------------------------------------------------------------------ */
/* Sensing (omr_codegen.sensing.PoseSensor, operation for operation)                    */
/* ------------------------------------------------------------------------------------ */

double omr_master_fsum(const double *x, size_t n) {
    /* Shewchuk's exact partials, rounded as Python's math.fsum rounds them. */
    double p[64], hi, lo = 0.0, y, yr, t, v, plain = 0.0;
    size_t count = 0, i, j, k;
    for (i = 0; i < n; ++i) {
        if (!isfinite(x[i])) { /* never from finite counts; Python would give inf, nan or raise */
            for (j = 0; j < n; ++j) {
                plain += x[j];
            }
            return plain;
        }
    }
    for (i = 0; i < n && i < 64; ++i) {
        v = x[i];
        for (k = j = 0; j < count; ++j) {
            y = p[j];
            if (fabs(v) < fabs(y)) {
                t = v;
                v = y;
                y = t;
            }
            hi = v + y;
            yr = hi - v;
            lo = y - yr;
            if (lo != 0.0) {
                p[k++] = lo;
            }
            v = hi;
        }
        count = k;
        if (v != 0.0) {
            p[count++] = v;
        }
    }
    hi = 0.0;
    if (count > 0) {
        hi = p[--count];
        while (count > 0) {
            v = hi;
            y = p[--count];
            hi = v + y;
            yr = hi - v;
            lo = y - yr;
            if (lo != 0.0) {
                break;
            }
        }
        if (count > 0 && ((lo < 0.0 && p[count - 1] < 0.0) || (lo > 0.0 && p[count - 1] > 0.0))) {
            y = lo * 2.0;
            v = hi + y;
            yr = v - hi;
            if (y == yr) {
                hi = v;
            }
        }
    }
    return hi;
}

/* Odometry from the encoders' counts (PoseSensor._odometry). */
static void omr_odometry(omr_sensing *s, long k, const double *phi, double *pose) {
    double counts[OMR_MAX_MOTORS], terms[OMR_MAX_MOTORS], d[3];
    double per_rad = (double)s->counts / (2.0 * OMR_PI);
    const double *odo;
    size_t i, r;
    long at;
    for (i = 0; i < s->nu; ++i) {
        double reading = phi[i] * per_rad;
        if (s->noise > 0.0) {
            reading = reading + s->noise * s->noise_draws[(size_t)k * s->nu + i];
        }
        counts[i] = floor(reading);
    }
    if (k == 0) {
        s->odometry[0] = s->true_pose[0];
        s->odometry[1] = s->true_pose[1];
        s->odometry[2] = s->true_pose[2];
    } else {
        double rad = 2.0 * OMR_PI / (double)s->counts, x, y, th, mid;
        for (r = 0; r < 3; ++r) {
            for (i = 0; i < s->nu; ++i) {
                terms[i] = s->pinv[r * s->nu + i] * ((counts[i] - s->last_counts[i]) * rad);
            }
            d[r] = omr_master_fsum(terms, s->nu);
        }
        x = s->odometry[3 * (k - 1)];
        y = s->odometry[3 * (k - 1) + 1];
        th = s->odometry[3 * (k - 1) + 2];
        mid = th + d[2] / 2.0;
        s->odometry[3 * k] = x + cos(mid) * d[0] - sin(mid) * d[1];
        s->odometry[3 * k + 1] = y + sin(mid) * d[0] + cos(mid) * d[1];
        s->odometry[3 * k + 2] = th + d[2];
    }
    for (i = 0; i < s->nu; ++i) {
        s->last_counts[i] = counts[i];
    }
    at = k - s->delay > 0 ? k - s->delay : 0;
    odo = s->odometry + 3 * at;
    pose[0] = odo[0];
    pose[1] = odo[1];
    pose[2] = odo[2];
}

/* The newest camera frame available at sample k, held (PoseSensor._vision): a frame
 * seen for the first time takes the next triple of draws (frames a faster camera
 * captures between two samples are never seen and take none); 0 if none is left. */
static int omr_vision(omr_sensing *s, long k, double T_s, double *pose) {
    double t = (double)k * T_s, newest, smp, w;
    const double *z;
    long frame, i;
    int j;
    newest = floor((t - s->latency) * s->rate + 1e-9 * T_s * s->rate);
    if (newest < 0.0) {
        pose[0] = s->true_pose[0];
        pose[1] = s->true_pose[1];
        pose[2] = s->true_pose[2];
        return 1;
    }
    frame = (long)newest;
    if (frame != s->frame) {
        if (s->seen >= s->frames) {
            return 0;
        }
        smp = (double)frame / s->rate / T_s;
        if (!(smp <= (double)k)) {
            smp = (double)k;
        }
        if (k > 0) {
            i = (long)floor(smp);
            if (i > k - 1) {
                i = k - 1;
            }
        } else {
            i = 0;
        }
        w = smp - (double)i;
        z = s->frame_draws + 3 * s->seen;
        s->seen += 1;
        for (j = 0; j < 3; ++j) {
            double p = k == 0 ? s->true_pose[3 * i + j]
                              : (1.0 - w) * s->true_pose[3 * i + j] + w * s->true_pose[3 * (i + 1) + j];
            s->held[j] = p + (j < 2 ? s->noise_xy : s->noise_theta) * z[j];
        }
        s->frame = frame;
    }
    pose[0] = s->held[0];
    pose[1] = s->held[1];
    pose[2] = s->held[2];
    return 1;
}

/* ------------------------------------------------------------------------------------ */
/* The loop                                                                             */
/* ------------------------------------------------------------------------------------ */

#define OMR_CALL(fmu, who_, t, name, call)                                                                 \
    if ((call) > fmi2Warning) {                                                                             \
        failure->who = (who_);                                                                              \
        failure->time = (t);                                                                                \
        omr_copy(failure->function, sizeof failure->function, name);                                        \
        return OMR_MASTER_FMU_FAILED;                                                                       \
    }

static int omr_loop_ok(const omr_fmu *plant, const omr_fmu *controller, const omr_loop *loop,
                       const omr_failure *failure) {
    const omr_sensing *s = loop ? loop->sensing : NULL;
    if (!plant || !controller || !loop || !failure || loop->n < 0 || !loop->y || !loop->c_in || !loop->c_out) {
        return 0;
    }
    if (loop->y_n < 6 || loop->i_n < 3 || loop->o_n < loop->u_n || (loop->n_params > 0 && !loop->param_vr)) {
        return 0;
    }
    if (loop->differenced && loop->vel_at + 3 > loop->i_n) {
        return 0;
    }
    if (s && s->kind == OMR_SENSING_ENCODERS &&
        (s->counts < 1 || s->delay < 0 || s->nu > OMR_MAX_MOTORS || loop->y_n < 6 + s->nu || !s->pinv ||
         !s->odometry || !s->last_counts || !s->true_pose || (s->noise > 0.0 && !s->noise_draws))) {
        return 0;
    }
    if (s && s->kind == OMR_SENSING_VISION && (!(s->rate > 0.0) || !s->true_pose || !s->held ||
                                               (s->frames > 0 && !s->frame_draws))) {
        return 0;
    }
    return 1;
}

int omr_master_start(omr_fmu *plant, omr_fmu *controller, omr_loop *loop, omr_failure *failure) {
    if (!omr_loop_ok(plant, controller, loop, failure)) {
        return OMR_MASTER_BAD_ARGUMENT;
    }
    plant->last_error[0] = plant->last_message[0] = '\0';
    controller->last_error[0] = controller->last_message[0] = '\0';
    if (loop->reset_plant) {
        OMR_CALL(plant, 0, 0.0, "fmi2Reset", plant->reset(plant->instance))
    }
    if (loop->reset_controller) {
        OMR_CALL(controller, 1, 0.0, "fmi2Reset", controller->reset(controller->instance))
    }
    OMR_CALL(plant, 0, 0.0, "fmi2SetupExperiment",
             plant->setup_experiment(plant->instance, fmi2False, 0.0, 0.0, fmi2False, 0.0))
    if (loop->n_params > 0) {
        OMR_CALL(plant, 0, 0.0, "fmi2SetReal",
                 plant->set_real(plant->instance, loop->param_vr, loop->n_params, loop->param_value))
    }
    OMR_CALL(plant, 0, 0.0, "fmi2EnterInitializationMode", plant->enter_initialization_mode(plant->instance))
    OMR_CALL(plant, 0, 0.0, "fmi2ExitInitializationMode", plant->exit_initialization_mode(plant->instance))
    OMR_CALL(controller, 1, 0.0, "fmi2SetupExperiment",
             controller->setup_experiment(controller->instance, fmi2False, 0.0, 0.0, fmi2False, 0.0))
    OMR_CALL(controller, 1, 0.0, "fmi2EnterInitializationMode",
             controller->enter_initialization_mode(controller->instance))
    OMR_CALL(controller, 1, 0.0, "fmi2ExitInitializationMode",
             controller->exit_initialization_mode(controller->instance))
    if (loop->sensing) {
        loop->sensing->frame = -1;
        loop->sensing->seen = 0;
    }
    return OMR_MASTER_OK;
}

int omr_master_steps(omr_fmu *plant, omr_fmu *controller, omr_loop *loop, long first, long last,
                     omr_failure *failure) {
    omr_sensing *s;
    long k;
    size_t j;
    if (!omr_loop_ok(plant, controller, loop, failure) || first < 0 || last < first || last > loop->n + 1) {
        return OMR_MASTER_BAD_ARGUMENT;
    }
    s = loop->sensing && loop->sensing->kind != OMR_SENSING_NONE ? loop->sensing : NULL;
    for (k = first; k < last; ++k) {
        double t = (double)k * loop->T_s;
        double *y = loop->y + (size_t)k * loop->y_n;
        double *in = loop->c_in + (size_t)k * loop->i_n;
        double *out = loop->c_out + (size_t)k * loop->o_n;
        OMR_CALL(plant, 0, t, "fmi2GetReal", plant->get_real(plant->instance, loop->y_vr, loop->y_n, y))
        if (!s) {
            OMR_CALL(plant, 0, t, "fmi2GetReal", plant->get_real(plant->instance, loop->d_vr, loop->d_n, in))
        } else {
            for (j = 0; j < 3; ++j) {
                s->true_pose[3 * (size_t)k + j] = y[j];
            }
            if (s->kind == OMR_SENSING_ENCODERS) {
                omr_odometry(s, k, y + 6, in);
            } else if (!omr_vision(s, k, loop->T_s, in)) {
                return OMR_MASTER_BAD_ARGUMENT;
            }
        }
        if (loop->differenced && k > 0) {
            for (j = 0; j < 3; ++j) {
                in[loop->vel_at + j] = (in[j] - in[(ptrdiff_t)j - (ptrdiff_t)loop->i_n]) / loop->T_s;
            }
        }
        OMR_CALL(controller, 1, t, "fmi2SetReal",
                 controller->set_real(controller->instance, loop->i_vr, loop->i_n, in))
        OMR_CALL(controller, 1, t, "fmi2GetReal",
                 controller->get_real(controller->instance, loop->o_vr, loop->o_n, out))
        if (k == loop->n) {
            break;
        }
        OMR_CALL(plant, 0, t, "fmi2SetReal", plant->set_real(plant->instance, loop->u_vr, loop->u_n, out))
        OMR_CALL(plant, 0, t, "fmi2DoStep", plant->do_step(plant->instance, t, loop->T_s, fmi2True))
        OMR_CALL(controller, 1, t, "fmi2DoStep", controller->do_step(controller->instance, t, loop->T_s, fmi2True))
    }
    return OMR_MASTER_OK;
}

int omr_master_replay(omr_fmu *plant, omr_loop *loop, const double *u, omr_failure *failure) {
    long k;
    if (!plant || !loop || !failure || !u || loop->n < 0 || !loop->y || (loop->n_params > 0 && !loop->param_vr)) {
        return OMR_MASTER_BAD_ARGUMENT;
    }
    plant->last_error[0] = plant->last_message[0] = '\0';
    if (loop->reset_plant) {
        OMR_CALL(plant, 0, 0.0, "fmi2Reset", plant->reset(plant->instance))
    }
    OMR_CALL(plant, 0, 0.0, "fmi2SetupExperiment",
             plant->setup_experiment(plant->instance, fmi2False, 0.0, 0.0, fmi2False, 0.0))
    if (loop->n_params > 0) {
        OMR_CALL(plant, 0, 0.0, "fmi2SetReal",
                 plant->set_real(plant->instance, loop->param_vr, loop->n_params, loop->param_value))
    }
    OMR_CALL(plant, 0, 0.0, "fmi2EnterInitializationMode", plant->enter_initialization_mode(plant->instance))
    OMR_CALL(plant, 0, 0.0, "fmi2ExitInitializationMode", plant->exit_initialization_mode(plant->instance))
    for (k = 0; k <= loop->n; ++k) {
        double t = (double)k * loop->T_s;
        OMR_CALL(plant, 0, t, "fmi2GetReal",
                 plant->get_real(plant->instance, loop->y_vr, loop->y_n, loop->y + (size_t)k * loop->y_n))
        if (k == loop->n) {
            break;
        }
        OMR_CALL(plant, 0, t, "fmi2SetReal",
                 plant->set_real(plant->instance, loop->u_vr, loop->u_n, u + (size_t)k * loop->u_n))
        OMR_CALL(plant, 0, t, "fmi2DoStep", plant->do_step(plant->instance, t, loop->T_s, fmi2True))
    }
    return OMR_MASTER_OK;
}

#if defined(OMR_MASTER_PROGRAM)
/* ------------------------------------------------------------------------------------ */
/* The program: omr_master RUN_FILE RECORD_FILE (formats: omr_codegen.native_master)     */
/* ------------------------------------------------------------------------------------ */

typedef struct omr_reader {
    FILE *file;
    int ok;
} omr_reader;

static long long omr_int(omr_reader *r) {
    long long v = 0;
    if (r->ok && fread(&v, sizeof v, 1, r->file) != 1) {
        r->ok = 0;
    }
    return v;
}

static double omr_real(omr_reader *r) {
    double v = 0.0;
    if (r->ok && fread(&v, sizeof v, 1, r->file) != 1) {
        r->ok = 0;
    }
    return v;
}

/* A counted array of `width`-byte items (malloc'd, at least one byte); *count its length. */
static void *omr_array(omr_reader *r, size_t width, size_t *count) {
    long long n = omr_int(r);
    void *data;
    if (!r->ok || n < 0 || (unsigned long long)n > ((size_t)-1) / (width + 1)) {
        r->ok = 0;
        return NULL;
    }
    data = calloc((size_t)n + 1, width);
    if (!data || fread(data, width, (size_t)n, r->file) != (size_t)n) {
        r->ok = 0;
        free(data);
        return NULL;
    }
    if (count) {
        *count = (size_t)n;
    }
    return data;
}

static void omr_put_int(FILE *f, long long v) { fwrite(&v, sizeof v, 1, f); }
static void omr_put_real(FILE *f, double v) { fwrite(&v, sizeof v, 1, f); }
static void omr_put_text(FILE *f, const char *text) {
    omr_put_int(f, (long long)strlen(text));
    fwrite(text, 1, strlen(text), f);
}
static void omr_put_reals(FILE *f, const double *v, size_t n) {
    omr_put_int(f, (long long)n);
    fwrite(v, sizeof *v, n, f);
}

int main(int argc, char **argv) {
    omr_reader r;
    omr_loop loop;
    omr_sensing sensing;
    omr_failure failure;
    omr_fmu *fmu[2] = {NULL, NULL};
    char *text[6] = {NULL, NULL, NULL, NULL, NULL, NULL}, error[1024];
    size_t count, rows, i;
    int status = OMR_MASTER_BAD_ARGUMENT, kind;
    FILE *out;
    char magic[8];

    if (argc != 3) {
        fprintf(stderr, "usage: %s RUN_FILE RECORD_FILE\n", argv[0]);
        return 2;
    }
    memset(&loop, 0, sizeof loop);
    memset(&sensing, 0, sizeof sensing);
    memset(&failure, 0, sizeof failure);
    r.file = fopen(argv[1], "rb");
    r.ok = r.file != NULL && fread(magic, 1, 8, r.file) == 8 && memcmp(magic, "OMRRUN01", 8) == 0;
    for (i = 0; i < 6; ++i) {
        text[i] = (char *)omr_array(&r, 1, NULL);
    }
    loop.n = (long)omr_int(&r);
    loop.T_s = omr_real(&r);
    loop.param_vr = (fmi2ValueReference *)omr_array(&r, sizeof(fmi2ValueReference), &loop.n_params);
    loop.param_value = (double *)omr_array(&r, sizeof(double), &count);
    r.ok = r.ok && count == loop.n_params;
    loop.y_vr = (fmi2ValueReference *)omr_array(&r, sizeof(fmi2ValueReference), &loop.y_n);
    loop.d_vr = (fmi2ValueReference *)omr_array(&r, sizeof(fmi2ValueReference), &loop.d_n);
    loop.u_vr = (fmi2ValueReference *)omr_array(&r, sizeof(fmi2ValueReference), &loop.u_n);
    loop.i_vr = (fmi2ValueReference *)omr_array(&r, sizeof(fmi2ValueReference), &loop.i_n);
    loop.o_vr = (fmi2ValueReference *)omr_array(&r, sizeof(fmi2ValueReference), &loop.o_n);
    loop.differenced = (int)omr_int(&r);
    loop.vel_at = (size_t)omr_int(&r);
    rows = (size_t)loop.n + 1;
    loop.c_in = (double *)omr_array(&r, sizeof(double), &count);
    r.ok = r.ok && loop.n >= 0 && count == rows * loop.i_n;
    kind = (int)omr_int(&r);
    if (r.ok && kind != OMR_SENSING_NONE) {
        sensing.kind = kind;
        sensing.counts = (long)omr_int(&r);
        sensing.delay = (long)omr_int(&r);
        sensing.noise = omr_real(&r);
        sensing.noise_draws = (double *)omr_array(&r, sizeof(double), &count);
        sensing.pinv = (double *)omr_array(&r, sizeof(double), &count);
        sensing.nu = count / 3;
        sensing.rate = omr_real(&r);
        sensing.latency = omr_real(&r);
        sensing.noise_xy = omr_real(&r);
        sensing.noise_theta = omr_real(&r);
        sensing.frame_draws = (double *)omr_array(&r, sizeof(double), &count);
        sensing.frames = (long)(count / 3);
        sensing.true_pose = (double *)calloc(3 * rows, sizeof(double));
        sensing.odometry = (double *)calloc(3 * rows, sizeof(double));
        sensing.last_counts = (double *)calloc(OMR_MAX_MOTORS, sizeof(double));
        sensing.held = (double *)calloc(3, sizeof(double));
        loop.sensing = &sensing;
    }
    if (r.file) {
        fclose(r.file);
    }
    if (!r.ok) {
        fprintf(stderr, "%s: not a run file of this master\n", argv[1]);
        return 2;
    }
    loop.y = (double *)calloc(rows * loop.y_n + 1, sizeof(double));
    loop.c_out = (double *)calloc(rows * loop.o_n + 1, sizeof(double));
    for (i = 0; i < 2 && loop.y && loop.c_out; ++i) {
        fmu[i] = omr_fmu_open(text[3 * i], text[3 * i + 1], i == 0 ? "plant" : "controller", text[3 * i + 2], 0,
                              error, sizeof error);
        if (!fmu[i]) {
            fprintf(stderr, "%s\n", error);
            return 1;
        }
    }
    if (fmu[0] && fmu[1]) {
        status = omr_master_start(fmu[0], fmu[1], &loop, &failure);
        if (status == OMR_MASTER_OK) {
            status = omr_master_steps(fmu[0], fmu[1], &loop, 0, loop.n + 1, &failure);
        }
    }
    out = fopen(argv[2], "wb");
    if (!out) {
        fprintf(stderr, "cannot write %s\n", argv[2]);
        return 2;
    }
    fwrite("OMROUT01", 1, 8, out);
    omr_put_int(out, status);
    if (status == OMR_MASTER_FMU_FAILED) {
        omr_put_int(out, failure.who);
        omr_put_real(out, failure.time);
        omr_put_text(out, failure.function);
        omr_put_text(out, omr_fmu_last_error(fmu[failure.who]));
    }
    omr_put_reals(out, loop.y, rows * loop.y_n);
    omr_put_reals(out, loop.c_in, rows * loop.i_n);
    omr_put_reals(out, loop.c_out, rows * loop.o_n);
    if (fclose(out) != 0) {
        return 2;
    }
    omr_fmu_close(fmu[0]);
    omr_fmu_close(fmu[1]);
    return status == OMR_MASTER_OK ? 0 : (status == OMR_MASTER_FMU_FAILED ? 1 : 2);
}
#endif /* OMR_MASTER_PROGRAM */
