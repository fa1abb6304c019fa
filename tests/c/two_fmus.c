/*
 * Two of omr_codegen's FMUs statically linked into one program, through the FMI 2.0
 * function prefix: the plant (PLANT_PREFIX, "<its modelIdentifier>_") and the POFC
 * controller (POFC_PREFIX) in a closed loop that drives the robot from the origin to
 * (0.5, 0, 0) for 2 s. Prints the final pose. The prefixes, GUIDs and value references
 * come from the compiler command line.
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

#include "fmi2FunctionTypes.h"

#define PASTE_(a, b) a##b
#define PASTE(a, b) PASTE_(a, b)
#define PLANT(name) PASTE(PLANT_PREFIX, name)
#define POFC(name) PASTE(POFC_PREFIX, name)

#define DECLARE(F)                                                                                          \
    fmi2InstantiateTYPE F(fmi2Instantiate);                                                                 \
    fmi2SetupExperimentTYPE F(fmi2SetupExperiment);                                                         \
    fmi2EnterInitializationModeTYPE F(fmi2EnterInitializationMode);                                         \
    fmi2ExitInitializationModeTYPE F(fmi2ExitInitializationMode);                                           \
    fmi2GetRealTYPE F(fmi2GetReal);                                                                         \
    fmi2SetRealTYPE F(fmi2SetReal);                                                                         \
    fmi2DoStepTYPE F(fmi2DoStep);                                                                           \
    fmi2TerminateTYPE F(fmi2Terminate);                                                                     \
    fmi2FreeInstanceTYPE F(fmi2FreeInstance);

DECLARE(PLANT)
DECLARE(POFC)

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

int main(void) {
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    const fmi2ValueReference plant_pose[3] = {VR_PLANT_x, VR_PLANT_y, VR_PLANT_theta};
    const fmi2ValueReference plant_u[3] = {VR_PLANT_u1, VR_PLANT_u2, VR_PLANT_u3};
    const fmi2ValueReference pofc_in[6] = {VR_POFC_x, VR_POFC_y, VR_POFC_theta,
                                           VR_POFC_x_d, VR_POFC_y_d, VR_POFC_theta_d};
    const fmi2ValueReference pofc_u[3] = {VR_POFC_u1, VR_POFC_u2, VR_POFC_u3};
    double in[6] = {0.0, 0.0, 0.0, 0.5, 0.0, 0.0}, u[3];
    fmi2Component plant, pofc;
    int k;

    plant = PLANT(fmi2Instantiate)("plant", fmi2CoSimulation, PLANT_GUID, "", &cb, fmi2False, fmi2False);
    pofc = POFC(fmi2Instantiate)("pofc", fmi2CoSimulation, POFC_GUID, "", &cb, fmi2False, fmi2False);
    if (!plant || !pofc) {
        fprintf(stderr, "instantiation failed\n");
        return 1;
    }
    CHECK(PLANT(fmi2SetupExperiment)(plant, fmi2False, 0.0, 0.0, fmi2False, 0.0))
    CHECK(POFC(fmi2SetupExperiment)(pofc, fmi2False, 0.0, 0.0, fmi2False, 0.0))
    CHECK(PLANT(fmi2EnterInitializationMode)(plant))
    CHECK(POFC(fmi2EnterInitializationMode)(pofc))
    CHECK(PLANT(fmi2ExitInitializationMode)(plant))
    CHECK(POFC(fmi2ExitInitializationMode)(pofc))
    for (k = 0; k < 200; ++k) {
        double t = k * 0.01;
        CHECK(PLANT(fmi2GetReal)(plant, plant_pose, 3, in))
        CHECK(POFC(fmi2SetReal)(pofc, pofc_in, 6, in))
        CHECK(POFC(fmi2GetReal)(pofc, pofc_u, 3, u))
        CHECK(PLANT(fmi2SetReal)(plant, plant_u, 3, u))
        CHECK(PLANT(fmi2DoStep)(plant, t, 0.01, fmi2True))
        CHECK(POFC(fmi2DoStep)(pofc, t, 0.01, fmi2True))
    }
    CHECK(PLANT(fmi2GetReal)(plant, plant_pose, 3, in))
    printf("%.17g %.17g %.17g\n", in[0], in[1], in[2]);
    CHECK(PLANT(fmi2Terminate)(plant))
    CHECK(POFC(fmi2Terminate)(pofc))
    PLANT(fmi2FreeInstance)(plant);
    POFC(fmi2FreeInstance)(pofc);
    return 0;
}
