/*
 * A minimal FMI 2.0 co-simulation host in C, the kind of program a non-Python tool is.
 *
 * It loads an extracted FMU's binaries/linux64/<id>.so with dlopen, instantiates it, steps it
 * with a fixed communication step and prints one real variable on stdout (17 significant
 * digits). Used by tests/fmi/test_fmu_env.py to check `dropfoot fmu-env`, and by
 * tests/fmi/test_c_host_lifecycle.py to check that the FMU survives the life cycles tools put
 * it through (many instances in one process, no fmi2FreeInstance, dlclose, a host that runs
 * Python itself).
 *
 * usage: fmu_host [OPTION ...] FMU_DIR MODEL_ID GUID STEPS STEP_SIZE READ_VR [VR=VALUE ...]
 *   FMU_DIR    folder the .fmu was unzipped into (absolute path)
 *   VR=VALUE   real inputs or parameters, set in initialization mode and held
 * options (before the positional arguments):
 *   --loop N   run the whole life cycle (instantiate ... fmi2FreeInstance) N times in this
 *              process; every run must print the same value as the first (else EXIT_MISMATCH)
 *   --no-free  leave the last instance alive: no fmi2Terminate, no fmi2FreeInstance
 *   --dlclose  dlclose the library before returning (default: leave it loaded, as most tools do)
 *   --host-python  act as a Python host does: start the interpreter before loading the FMU
 *              (Py_InitializeEx, from the preloaded libpython) and finalize it (Py_FinalizeEx)
 *              before returning, so that the FMU finds Python running and exit() runs after
 *              Python is gone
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
    EXIT_MISMATCH = 9,    /* --loop: a later run gave another value than the first */
    EXIT_DLCLOSE = 10,    /* --dlclose: dlclose failed */
    EXIT_PYTHON = 11,     /* --host-python: libpython's functions not found (not preloaded) */
};

/* --host-python: the few CPython functions a Python host's own start and end amount to, taken
 * from the process (the preloaded libpython), so that the host needs no Python headers. */
struct python {
    void (*initialize)(int);
    void *(*save_thread)(void);
    void (*restore_thread)(void *);
    int (*finalize)(void);
};

static int find_python(struct python *py) {
    void *process = dlopen(NULL, RTLD_NOW); /* the global scope, LD_PRELOAD included */
    if (process == NULL) return 0;
    void *symbols[4] = {dlsym(process, "Py_InitializeEx"), dlsym(process, "PyEval_SaveThread"),
                        dlsym(process, "PyEval_RestoreThread"), dlsym(process, "Py_FinalizeEx")};
    for (int i = 0; i < 4; i++) {
        if (symbols[i] == NULL) return 0;
    }
    /* POSIX allows converting dlsym's result to a function pointer; C needs the copy. */
    memcpy(&py->initialize, &symbols[0], sizeof symbols[0]);
    memcpy(&py->save_thread, &symbols[1], sizeof symbols[1]);
    memcpy(&py->restore_thread, &symbols[2], sizeof symbols[2]);
    memcpy(&py->finalize, &symbols[3], sizeof symbols[3]);
    return 1;
}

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

/* The fmi2 functions the host calls. */
struct fmu {
    fmi2InstantiateTYPE *instantiate;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter_init;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2SetRealTYPE *set_real;
    fmi2GetRealTYPE *get_real;
    fmi2DoStepTYPE *do_step;
    fmi2TerminateTYPE *terminate;
    fmi2FreeInstanceTYPE *free_instance;
};

/* What one run does: which instance, how long, what to set and what to read. */
struct run {
    const char *guid, *resources;
    long steps;
    double h;
    fmi2ValueReference read_vr;
    int n_sets;
    char **sets; /* "VR=VALUE" */
};

/* One life cycle of one instance; returns an exit code, the value read in *value. The instance
 * is terminated and freed unless keep_alive. */
static int run_once(const struct fmu *f, const struct run *r, int keep_alive, fmi2Real *value) {
    /* FMI 2.0 requires the memory functions even when the FMU does not use them. */
    static fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = f->instantiate("host", fmi2CoSimulation, r->guid, r->resources,
                                     &callbacks, fmi2False, fmi2True);
    if (c == NULL) {
        fprintf(stderr, "fmu_host: fmi2Instantiate returned NULL\n");
        return EXIT_INSTANTIATE;
    }
    if (failed(f->setup(c, fmi2False, 0.0, 0.0, fmi2True, r->steps * r->h)) ||
        failed(f->enter_init(c))) {
        fprintf(stderr, "fmu_host: entering initialization mode failed\n");
        return EXIT_INIT;
    }
    for (int i = 0; i < r->n_sets; i++) {
        char *equals = strchr(r->sets[i], '=');
        fmi2ValueReference vr = (fmi2ValueReference)strtoul(r->sets[i], NULL, 10);
        fmi2Real set = equals ? strtod(equals + 1, NULL) : 0.0;
        if (equals == NULL || failed(f->set_real(c, &vr, 1, &set))) {
            fprintf(stderr, "fmu_host: cannot set '%s'\n", r->sets[i]);
            return EXIT_INIT;
        }
    }
    if (failed(f->exit_init(c))) {
        fprintf(stderr, "fmu_host: fmi2ExitInitializationMode failed\n");
        return EXIT_INIT;
    }
    for (long k = 0; k < r->steps; k++) {
        if (failed(f->do_step(c, k * r->h, r->h, fmi2True))) {
            fprintf(stderr, "fmu_host: fmi2DoStep failed at t = %g s\n", k * r->h);
            return EXIT_STEP;
        }
    }
    if (failed(f->get_real(c, &r->read_vr, 1, value))) {
        fprintf(stderr, "fmu_host: fmi2GetReal failed\n");
        return EXIT_GET;
    }
    if (!keep_alive) {
        f->terminate(c);
        f->free_instance(c);
    }
    return EXIT_OK;
}

static int usage(const char *program) {
    fprintf(stderr,
            "usage: %s [--loop N] [--no-free] [--dlclose] [--host-python] "
            "FMU_DIR MODEL_ID GUID STEPS STEP_SIZE READ_VR [VR=VALUE ...]\n",
            program);
    return EXIT_USAGE;
}

int main(int argc, char **argv) {
    long loops = 1;
    int no_free = 0, close_library = 0, host_python = 0, a = 1;
    for (; a < argc && strncmp(argv[a], "--", 2) == 0; a++) {
        if (strcmp(argv[a], "--loop") == 0 && a + 1 < argc) {
            loops = strtol(argv[++a], NULL, 10);
            if (loops < 1) return usage(argv[0]);
        } else if (strcmp(argv[a], "--no-free") == 0) {
            no_free = 1;
        } else if (strcmp(argv[a], "--dlclose") == 0) {
            close_library = 1;
        } else if (strcmp(argv[a], "--host-python") == 0) {
            host_python = 1;
        } else {
            return usage(argv[0]);
        }
    }
    if (argc - a < 6) return usage(argv[0]);
    const char *fmu_dir = argv[a], *model_id = argv[a + 1];
    char path[4096], resources[4096];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", fmu_dir, model_id);
    snprintf(resources, sizeof resources, "file://%s/resources", fmu_dir);
    struct run r = {argv[a + 2], resources, strtol(argv[a + 3], NULL, 10),
                    strtod(argv[a + 4], NULL), (fmi2ValueReference)strtoul(argv[a + 5], NULL, 10),
                    argc - (a + 6), argv + a + 6};

    struct python py;
    void *python_thread = NULL;
    if (host_python) {
        if (!find_python(&py)) {
            fprintf(stderr, "fmu_host: --host-python: libpython not loaded (LD_PRELOAD)\n");
            return EXIT_PYTHON;
        }
        py.initialize(0);                   /* no signal handlers, as an embedding host */
        python_thread = py.save_thread();   /* release the GIL for the FMU's threads */
    }

    void *library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (library == NULL) {
        fprintf(stderr, "fmu_host: dlopen failed: %s\n", dlerror());
        return EXIT_DLOPEN;
    }
    struct fmu f = {
        (fmi2InstantiateTYPE *)resolve(library, "fmi2Instantiate"),
        (fmi2SetupExperimentTYPE *)resolve(library, "fmi2SetupExperiment"),
        (fmi2EnterInitializationModeTYPE *)resolve(library, "fmi2EnterInitializationMode"),
        (fmi2ExitInitializationModeTYPE *)resolve(library, "fmi2ExitInitializationMode"),
        (fmi2SetRealTYPE *)resolve(library, "fmi2SetReal"),
        (fmi2GetRealTYPE *)resolve(library, "fmi2GetReal"),
        (fmi2DoStepTYPE *)resolve(library, "fmi2DoStep"),
        (fmi2TerminateTYPE *)resolve(library, "fmi2Terminate"),
        (fmi2FreeInstanceTYPE *)resolve(library, "fmi2FreeInstance"),
    };

    fmi2Real first = 0.0, value = 0.0;
    for (long i = 0; i < loops; i++) {
        int code = run_once(&f, &r, no_free && i == loops - 1, &value);
        if (code != EXIT_OK) return code;
        if (i == 0) {
            first = value;
        } else if (value != first) {
            fprintf(stderr, "fmu_host: run %ld read %.17g, the first run %.17g\n", i + 1, value,
                    first);
            return EXIT_MISMATCH;
        }
    }
    printf("%.17g\n", value);
    fflush(stdout); /* on the terminal even if unloading crashes */
    if (close_library && dlclose(library) != 0) {
        fprintf(stderr, "fmu_host: dlclose failed: %s\n", dlerror());
        return EXIT_DLCLOSE;
    }
    if (host_python) {
        py.restore_thread(python_thread);
        py.finalize(); /* as python does before exit(): the FMU's atexit handlers come after */
    }
    /* By default no dlclose: tools keep FMU libraries loaded until they exit. */
    return EXIT_OK;
}
