/*
 * FMU-state driver (run under valgrind memcheck): loads a plant FMU binary with dlopen
 * and misuses its FMU states the ways a master might by mistake: frees a state twice
 * through a copy of its pointer, sets and refills a freed one, sets and frees another
 * instance's, and frees an instance with a state still live. Every misuse must return
 * fmi2Error (with a log line) without touching the pointer; memcheck then reports no
 * invalid read or double free, and no leak. Prints "misuses refused: N, log lines: M".
 * Usage: fmu_states PLANT.so PLANT_GUID
 */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>

#include "fmi2Functions.h"

static int errors_logged;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...) {
    (void)env;
    (void)name;
    (void)category;
    (void)message;
    errors_logged += status >= fmi2Error;
}

static const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

static void *sym(void *lib, const char *name) {
    void *p = dlsym(lib, name);
    if (!p) {
        fprintf(stderr, "missing %s\n", name);
        exit(2);
    }
    return p;
}

#define EXPECT(call, status)                                                                                \
    if ((call) != (status)) {                                                                               \
        fprintf(stderr, "line %d: %s did not return %s\n", __LINE__, #call, #status);                       \
        return 1;                                                                                           \
    }

int main(int argc, char **argv) {
    void *lib;
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2DoStepTYPE *do_step;
    fmi2GetFMUstateTYPE *get_state;
    fmi2SetFMUstateTYPE *set_state;
    fmi2FreeFMUstateTYPE *free_state;
    fmi2Component a, b;
    fmi2FMUstate first = NULL, copy, second = NULL, theirs = NULL, refill;
    int refused = 0;

    if (argc != 3 || !(lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL))) {
        fprintf(stderr, "usage: %s PLANT.so GUID (%s)\n", argv[0], argc == 3 ? dlerror() : "");
        return 2;
    }
    *(void **)&instantiate = sym(lib, "fmi2Instantiate");
    *(void **)&free_instance = sym(lib, "fmi2FreeInstance");
    *(void **)&setup = sym(lib, "fmi2SetupExperiment");
    *(void **)&enter = sym(lib, "fmi2EnterInitializationMode");
    *(void **)&exit_init = sym(lib, "fmi2ExitInitializationMode");
    *(void **)&do_step = sym(lib, "fmi2DoStep");
    *(void **)&get_state = sym(lib, "fmi2GetFMUstate");
    *(void **)&set_state = sym(lib, "fmi2SetFMUstate");
    *(void **)&free_state = sym(lib, "fmi2FreeFMUstate");

    a = instantiate("a", fmi2CoSimulation, argv[2], "", &callbacks, fmi2False, fmi2False);
    b = instantiate("b", fmi2CoSimulation, argv[2], "", &callbacks, fmi2False, fmi2False);
    if (!a || !b) {
        fprintf(stderr, "instantiation failed\n");
        return 1;
    }
    EXPECT(setup(a, fmi2False, 0.0, 0.0, fmi2False, 0.0), fmi2OK)
    EXPECT(enter(a), fmi2OK)
    EXPECT(exit_init(a), fmi2OK)
    EXPECT(do_step(a, 0.0, 0.01, fmi2True), fmi2OK)

    EXPECT(get_state(a, &first), fmi2OK)
    EXPECT(get_state(a, &second), fmi2OK)
    copy = first;
    EXPECT(free_state(a, &first), fmi2OK)
    if (first != NULL) {
        fprintf(stderr, "fmi2FreeFMUstate left the pointer set\n");
        return 1;
    }
    EXPECT(free_state(a, &copy), fmi2Error) /* the second free, through a copy */
    ++refused;
    EXPECT(set_state(a, copy), fmi2Error) /* a freed state */
    ++refused;
    refill = copy;
    EXPECT(get_state(a, &refill), fmi2Error) /* refilling a freed state */
    ++refused;
    EXPECT(get_state(b, &theirs), fmi2OK)
    EXPECT(set_state(a, theirs), fmi2Error) /* another instance's state */
    ++refused;
    copy = theirs;
    EXPECT(free_state(a, &copy), fmi2Error)
    ++refused;
    EXPECT(set_state(a, second), fmi2OK)
    EXPECT(do_step(a, 0.01, 0.01, fmi2True), fmi2OK)
    EXPECT(free_state(b, &theirs), fmi2OK)

    free_instance(a); /* with `second` still live: freed with the instance */
    free_instance(b);
    printf("misuses refused: %d, log lines: %d\n", refused, errors_logged);
    return errors_logged == refused ? 0 : 1;
}
