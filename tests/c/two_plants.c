/*
 * Two robots' plant FMUs statically linked into one program, each compiled from its
 * sources with its own FMI 2.0 function prefix (A_PREFIX, B_PREFIX: "<modelIdentifier>_").
 * Instantiates both, drives each with the same voltages for 0.5 s and prints, per
 * plant, its mass parameter and its final x. GUIDs and value references come from the
 * compiler command line (both plants have three wheels: the same value references).
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

#include "fmi2FunctionTypes.h"

#define PASTE_(a, b) a##b
#define PASTE(a, b) PASTE_(a, b)
#define A(name) PASTE(A_PREFIX, name)
#define B(name) PASTE(B_PREFIX, name)

#define DECLARE(F)                                                                                          \
    fmi2InstantiateTYPE F(fmi2Instantiate);                                                                 \
    fmi2SetupExperimentTYPE F(fmi2SetupExperiment);                                                         \
    fmi2EnterInitializationModeTYPE F(fmi2EnterInitializationMode);                                         \
    fmi2ExitInitializationModeTYPE F(fmi2ExitInitializationMode);                                           \
    fmi2GetRealTYPE F(fmi2GetReal);                                                                         \
    fmi2SetRealTYPE F(fmi2SetReal);                                                                         \
    fmi2DoStepTYPE F(fmi2DoStep);                                                                           \
    fmi2FreeInstanceTYPE F(fmi2FreeInstance);

DECLARE(A)
DECLARE(B)

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...) {
    va_list args;
    (void)env;
    (void)category;
    va_start(args, message);
    fprintf(stderr, "%s [%d]: ", name, (int)status);
    vfprintf(stderr, message, args);
    fputc('\n', stderr);
    va_end(args);
}

#define CHECK(call)                                                                                         \
    if ((call) != fmi2OK) {                                                                                 \
        fprintf(stderr, "failed: %s\n", #call);                                                             \
        return 1;                                                                                           \
    }

#define RUN(F, GUID)                                                                                        \
    {                                                                                                       \
        const fmi2ValueReference out[2] = {VR_m, VR_x}, u_vr[3] = {VR_u1, VR_u2, VR_u3};                    \
        const double u[3] = {6.0, -3.0, 1.5};                                                               \
        double y[2];                                                                                        \
        int k;                                                                                              \
        fmi2Component c = F(fmi2Instantiate)("plant", fmi2CoSimulation, GUID, "", &cb, fmi2False, fmi2False); \
        if (!c) {                                                                                           \
            fprintf(stderr, "instantiation failed\n");                                                      \
            return 1;                                                                                       \
        }                                                                                                   \
        CHECK(F(fmi2SetupExperiment)(c, fmi2False, 0.0, 0.0, fmi2False, 0.0))                               \
        CHECK(F(fmi2EnterInitializationMode)(c))                                                            \
        CHECK(F(fmi2ExitInitializationMode)(c))                                                             \
        CHECK(F(fmi2SetReal)(c, u_vr, 3, u))                                                                \
        for (k = 0; k < 50; ++k) {                                                                          \
            CHECK(F(fmi2DoStep)(c, k * 0.01, 0.01, fmi2True))                                               \
        }                                                                                                   \
        CHECK(F(fmi2GetReal)(c, out, 2, y))                                                                 \
        printf("%.17g %.17g\n", y[0], y[1]);                                                                \
        F(fmi2FreeInstance)(c);                                                                             \
    }

int main(void) {
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    RUN(A, A_GUID)
    RUN(B, B_GUID)
    return 0;
}
