/*
 * Two of omr_codegen's FMUs statically linked into one program, through the FMI 2.0
 * function prefix: the plant (omr_plant_) and the POFC controller (omr_pofc_) in a
 * closed loop that drives the robot from the origin to (0.5, 0, 0) for 2 s. Prints
 * the final pose. The GUIDs and value references come from the compiler command line.
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

#include "fmi2FunctionTypes.h"

#define DECLARE(prefix)                                                                                     \
    fmi2InstantiateTYPE prefix##fmi2Instantiate;                                                            \
    fmi2SetupExperimentTYPE prefix##fmi2SetupExperiment;                                                    \
    fmi2EnterInitializationModeTYPE prefix##fmi2EnterInitializationMode;                                    \
    fmi2ExitInitializationModeTYPE prefix##fmi2ExitInitializationMode;                                      \
    fmi2GetRealTYPE prefix##fmi2GetReal;                                                                    \
    fmi2SetRealTYPE prefix##fmi2SetReal;                                                                    \
    fmi2DoStepTYPE prefix##fmi2DoStep;                                                                      \
    fmi2TerminateTYPE prefix##fmi2Terminate;                                                                \
    fmi2FreeInstanceTYPE prefix##fmi2FreeInstance;

DECLARE(omr_plant_)
DECLARE(omr_pofc_)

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

    plant = omr_plant_fmi2Instantiate("plant", fmi2CoSimulation, PLANT_GUID, "", &cb, fmi2False, fmi2False);
    pofc = omr_pofc_fmi2Instantiate("pofc", fmi2CoSimulation, POFC_GUID, "", &cb, fmi2False, fmi2False);
    if (!plant || !pofc) {
        fprintf(stderr, "instantiation failed\n");
        return 1;
    }
    CHECK(omr_plant_fmi2SetupExperiment(plant, fmi2False, 0.0, 0.0, fmi2False, 0.0))
    CHECK(omr_pofc_fmi2SetupExperiment(pofc, fmi2False, 0.0, 0.0, fmi2False, 0.0))
    CHECK(omr_plant_fmi2EnterInitializationMode(plant))
    CHECK(omr_pofc_fmi2EnterInitializationMode(pofc))
    CHECK(omr_plant_fmi2ExitInitializationMode(plant))
    CHECK(omr_pofc_fmi2ExitInitializationMode(pofc))
    for (k = 0; k < 200; ++k) {
        double t = k * 0.01;
        CHECK(omr_plant_fmi2GetReal(plant, plant_pose, 3, in))
        CHECK(omr_pofc_fmi2SetReal(pofc, pofc_in, 6, in))
        CHECK(omr_pofc_fmi2GetReal(pofc, pofc_u, 3, u))
        CHECK(omr_plant_fmi2SetReal(plant, plant_u, 3, u))
        CHECK(omr_plant_fmi2DoStep(plant, t, 0.01, fmi2True))
        CHECK(omr_pofc_fmi2DoStep(pofc, t, 0.01, fmi2True))
    }
    CHECK(omr_plant_fmi2GetReal(plant, plant_pose, 3, in))
    printf("%.17g %.17g %.17g\n", in[0], in[1], in[2]);
    CHECK(omr_plant_fmi2Terminate(plant))
    CHECK(omr_pofc_fmi2Terminate(pofc))
    omr_plant_fmi2FreeInstance(plant);
    omr_pofc_fmi2FreeInstance(pofc);
    return 0;
}
