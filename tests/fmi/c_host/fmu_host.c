/*
 * A minimal FMI 2.0 co-simulation host in C, the kind of program a non-Python tool is.
 *
 * It loads an extracted FMU's binaries/linux64/<id>.so with dlopen, instantiates it, steps it
 * with a fixed communication step and prints one real variable on stdout (17 significant
 * digits). Used by tests/test_fmu_env.py to check `dropfoot fmu-env`.
 *
 * usage: fmu_host FMU_DIR MODEL_ID GUID STEPS STEP_SIZE READ_VR [VR=VALUE ...]
 *   FMU_DIR    folder the .fmu was unzipped into (absolute path)
 *   VR=VALUE   real inputs or parameters, set in initialization mode and held
 *
 * Build: gcc -std=c99 -Wall -I<fmpy>/c-code fmu_host.c -ldl -o fmu_host
 */
#define _POSIX_C_SOURCE 200809L

#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

/* Exit codes: one per kind of failure, so a test can tell them apart. */
enum {
    EXIT_OK = 0,
    EXIT_USAGE = 2,
    EXIT_DLOPEN = 3,      /* the shared library did not load (e.g. undefined _Py_NoneStruct) */
    EXIT_SYMBOL = 4,      /* an fmi2 function is missing */
    EXIT_INSTANTIATE = 5, /* fmi2Instantiate returned NULL (e.g. the Python import failed) */
    EXIT_INIT = 6,        /* setup, set or enter/exit initialization mode failed */
    EXIT_STEP = 7,        /* fmi2DoStep failed */
    EXIT_GET = 8,         /* fmi2GetReal failed */
};

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    va_list args;
    (void)env;
    fprintf(stderr, "%s [%s] status %d: ", instance ? instance : "?",
            category ? category : "", (int)status);
    va_start(args, message);
    vfprintf(stderr, message, args);
    va_end(args);
    fputc('\n', stderr);
}

/* Resolve one fmi2 function or leave the host with EXIT_SYMBOL. */
static void *resolve(void *library, const char *name) {
    void *symbol = dlsym(library, name);
    if (symbol == NULL) {
        fprintf(stderr, "fmu_host: symbol %s missing: %s\n", name, dlerror());
        exit(EXIT_SYMBOL);
    }
    return symbol;
}

static int failed(fmi2Status status) { return status != fmi2OK && status != fmi2Warning; }

int main(int argc, char **argv) {
    if (argc < 7) {
        fprintf(stderr, "usage: %s FMU_DIR MODEL_ID GUID STEPS STEP_SIZE READ_VR [VR=VALUE ...]\n",
                argv[0]);
        return EXIT_USAGE;
    }
    const char *fmu_dir = argv[1], *model_id = argv[2], *guid = argv[3];
    long steps = strtol(argv[4], NULL, 10);
    double h = strtod(argv[5], NULL);
    fmi2ValueReference read_vr = (fmi2ValueReference)strtoul(argv[6], NULL, 10);

    char path[4096], resources[4096];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", fmu_dir, model_id);
    snprintf(resources, sizeof resources, "file://%s/resources", fmu_dir);

    void *library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (library == NULL) {
        fprintf(stderr, "fmu_host: dlopen failed: %s\n", dlerror());
        return EXIT_DLOPEN;
    }
    fmi2InstantiateTYPE *instantiate = (fmi2InstantiateTYPE *)resolve(library, "fmi2Instantiate");
    fmi2SetupExperimentTYPE *setup =
        (fmi2SetupExperimentTYPE *)resolve(library, "fmi2SetupExperiment");
    fmi2EnterInitializationModeTYPE *enter_init =
        (fmi2EnterInitializationModeTYPE *)resolve(library, "fmi2EnterInitializationMode");
    fmi2ExitInitializationModeTYPE *exit_init =
        (fmi2ExitInitializationModeTYPE *)resolve(library, "fmi2ExitInitializationMode");
    fmi2SetRealTYPE *set_real = (fmi2SetRealTYPE *)resolve(library, "fmi2SetReal");
    fmi2GetRealTYPE *get_real = (fmi2GetRealTYPE *)resolve(library, "fmi2GetReal");
    fmi2DoStepTYPE *do_step = (fmi2DoStepTYPE *)resolve(library, "fmi2DoStep");
    fmi2TerminateTYPE *terminate = (fmi2TerminateTYPE *)resolve(library, "fmi2Terminate");
    fmi2FreeInstanceTYPE *free_instance =
        (fmi2FreeInstanceTYPE *)resolve(library, "fmi2FreeInstance");

    /* FMI 2.0 requires the memory functions even when the FMU does not use them. */
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = instantiate("host", fmi2CoSimulation, guid, resources, &callbacks,
                                  fmi2False, fmi2True);
    if (c == NULL) {
        fprintf(stderr, "fmu_host: fmi2Instantiate returned NULL\n");
        return EXIT_INSTANTIATE;
    }
    if (failed(setup(c, fmi2False, 0.0, 0.0, fmi2True, steps * h)) || failed(enter_init(c))) {
        fprintf(stderr, "fmu_host: entering initialization mode failed\n");
        return EXIT_INIT;
    }
    for (int i = 7; i < argc; i++) {
        char *equals = strchr(argv[i], '=');
        fmi2ValueReference vr = (fmi2ValueReference)strtoul(argv[i], NULL, 10);
        fmi2Real value = equals ? strtod(equals + 1, NULL) : 0.0;
        if (equals == NULL || failed(set_real(c, &vr, 1, &value))) {
            fprintf(stderr, "fmu_host: cannot set '%s'\n", argv[i]);
            return EXIT_INIT;
        }
    }
    if (failed(exit_init(c))) {
        fprintf(stderr, "fmu_host: fmi2ExitInitializationMode failed\n");
        return EXIT_INIT;
    }
    for (long k = 0; k < steps; k++) {
        if (failed(do_step(c, k * h, h, fmi2True))) {
            fprintf(stderr, "fmu_host: fmi2DoStep failed at t = %g s\n", k * h);
            return EXIT_STEP;
        }
    }
    fmi2Real value;
    if (failed(get_real(c, &read_vr, 1, &value))) {
        fprintf(stderr, "fmu_host: fmi2GetReal failed\n");
        return EXIT_GET;
    }
    printf("%.17g\n", value);
    terminate(c);
    free_instance(c);
    /* No dlclose: the embedded Python interpreter cannot be unloaded safely. */
    return EXIT_OK;
}
