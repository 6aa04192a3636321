/*
 * fmi2_exit_shim.c: a forwarding FMI 2.0 co-simulation library that makes pythonfmu 0.7.0's
 * prebuilt wrapper leave the process cleanly (see README.md beside this file).
 *
 * In a built FMU this library is binaries/linux64/<modelIdentifier>.so; pythonfmu's wrapper,
 * unmodified, sits beside it as WRAPPER_FILE. The shim
 *
 *  - names the wrapper as a load-time dependency (DT_NEEDED "$ORIGIN/" WRAPPER_FILE, set when
 *    linking; see dropfoot/fmi/native_wrapper.py): the host's dlopen loads both or fails as the
 *    wrapper alone would (e.g. "undefined symbol: _Py_NoneStruct" without libpython);
 *  - resolves the wrapper's fmi2 functions once, in its constructor, and exports functions of the
 *    same names and types that only call them;
 *  - registers an atexit handler that calls the wrapper's exported finalizePythonInterpreter().
 *
 * Why that fixes the crash: the wrapper keeps its interpreter in a static std::shared_ptr whose
 * destructor it registers with __cxa_atexit when it is loaded, and its library destructor calls
 * finalizePythonInterpreter() again after that destructor has run (a double release of a freed
 * block at every exit). The loader initializes the wrapper before the shim, so the shim's handler
 * is registered after the wrapper's destructor and runs before it: it empties the shared_ptr
 * through the wrapper's own function while the object is alive, and the two later calls find an
 * empty pointer and free nothing. finalizePythonInterpreter() only shuts the interpreter down
 * when the wrapper started it (a C host); under a Python host it ends the wrapper's bookkeeping
 * and touches no Python state, so the handler needs no guard there.
 *
 * The shim is linked with -z nodelete, like the wrapper (which glibc never unloads because of its
 * STB_GNU_UNIQUE symbols): dlclose unloads neither, so the handler runs once, at exit, and a
 * host that dlcloses and reopens the FMU finds the interpreter as it left it.
 *
 * Plain C11; needs only the FMI 2.0 headers (fmi2Functions.h) and <dlfcn.h>.
 */
#define _GNU_SOURCE /* dladdr */

#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifndef WRAPPER_FILE
#define WRAPPER_FILE "libpythonfmu-export.so"
#endif

#if defined(__GLIBC__) && defined(__x86_64__)
/* Bind the oldest versions of the dl* functions (glibc 2.34 moved them into libc with new
 * version tags), so that the shim needs no newer glibc than the wrapper beside it. */
__asm__(".symver dladdr,dladdr@GLIBC_2.2.5");
__asm__(".symver dlerror,dlerror@GLIBC_2.2.5");
__asm__(".symver dlopen,dlopen@GLIBC_2.2.5");
__asm__(".symver dlsym,dlsym@GLIBC_2.2.5");
#endif

/* Every fmi2 function the wrapper exports (those of FMI 2.0 co-simulation, with the common ones)
 * that returns a value: X(return type, name, (parameters), (arguments), value if unresolved).
 * fmi2FreeInstance, the one returning void, is written out below. */
#define FMI2_FORWARDED(X)                                                                        \
    X(const char *, fmi2GetTypesPlatform, (void), (), fmi2TypesPlatform)                           \
    X(const char *, fmi2GetVersion, (void), (), fmi2Version)                                       \
    X(fmi2Status, fmi2SetDebugLogging,                                                             \
      (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String categories[]),                 \
      (c, on, n, categories), fmi2Error)                                                           \
    X(fmi2Component, fmi2Instantiate,                                                              \
      (fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,                      \
       const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean logging),         \
      (name, type, guid, resources, functions, visible, logging), NULL)                            \
    X(fmi2Status, fmi2SetupExperiment,                                                             \
      (fmi2Component c, fmi2Boolean has_tolerance, fmi2Real tolerance, fmi2Real start,           \
       fmi2Boolean has_stop, fmi2Real stop),                                                       \
      (c, has_tolerance, tolerance, start, has_stop, stop), fmi2Error)                             \
    X(fmi2Status, fmi2EnterInitializationMode, (fmi2Component c), (c), fmi2Error)                 \
    X(fmi2Status, fmi2ExitInitializationMode, (fmi2Component c), (c), fmi2Error)                  \
    X(fmi2Status, fmi2Terminate, (fmi2Component c), (c), fmi2Error)                               \
    X(fmi2Status, fmi2Reset, (fmi2Component c), (c), fmi2Error)                                   \
    X(fmi2Status, fmi2GetReal,                                                                     \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]), (c, vr, n, v),    \
      fmi2Error)                                                                                   \
    X(fmi2Status, fmi2GetInteger,                                                                  \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]), (c, vr, n, v), \
      fmi2Error)                                                                                   \
    X(fmi2Status, fmi2GetBoolean,                                                                  \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]), (c, vr, n, v), \
      fmi2Error)                                                                                   \
    X(fmi2Status, fmi2GetString,                                                                   \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]), (c, vr, n, v),  \
      fmi2Error)                                                                                   \
    X(fmi2Status, fmi2SetReal,                                                                     \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]),             \
      (c, vr, n, v), fmi2Error)                                                                    \
    X(fmi2Status, fmi2SetInteger,                                                                  \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]),          \
      (c, vr, n, v), fmi2Error)                                                                    \
    X(fmi2Status, fmi2SetBoolean,                                                                  \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]),          \
      (c, vr, n, v), fmi2Error)                                                                    \
    X(fmi2Status, fmi2SetString,                                                                   \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]),           \
      (c, vr, n, v), fmi2Error)                                                                    \
    X(fmi2Status, fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s), fmi2Error)         \
    X(fmi2Status, fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s), (c, s), fmi2Error)          \
    X(fmi2Status, fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s), fmi2Error)        \
    X(fmi2Status, fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t *size),    \
      (c, s, size), fmi2Error)                                                                     \
    X(fmi2Status, fmi2SerializeFMUstate,                                                           \
      (fmi2Component c, fmi2FMUstate s, fmi2Byte bytes[], size_t size), (c, s, bytes, size),      \
      fmi2Error)                                                                                   \
    X(fmi2Status, fmi2DeSerializeFMUstate,                                                         \
      (fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *s),                    \
      (c, bytes, size, s), fmi2Error)                                                              \
    X(fmi2Status, fmi2GetDirectionalDerivative,                                                    \
      (fmi2Component c, const fmi2ValueReference unknown[], size_t n_unknown,                     \
       const fmi2ValueReference known[], size_t n_known, const fmi2Real dv_known[],               \
       fmi2Real dv_unknown[]),                                                                     \
      (c, unknown, n_unknown, known, n_known, dv_known, dv_unknown), fmi2Error)                    \
    X(fmi2Status, fmi2SetRealInputDerivatives,                                                     \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[],       \
       const fmi2Real v[]),                                                                        \
      (c, vr, n, order, v), fmi2Error)                                                             \
    X(fmi2Status, fmi2GetRealOutputDerivatives,                                                    \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[],       \
       fmi2Real v[]),                                                                              \
      (c, vr, n, order, v), fmi2Error)                                                             \
    X(fmi2Status, fmi2DoStep,                                                                      \
      (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_set_prior), (c, t, h, no_set_prior),\
      fmi2Error)                                                                                   \
    X(fmi2Status, fmi2CancelStep, (fmi2Component c), (c), fmi2Error)                              \
    X(fmi2Status, fmi2GetStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Status *v),        \
      (c, s, v), fmi2Error)                                                                        \
    X(fmi2Status, fmi2GetRealStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Real *v),      \
      (c, s, v), fmi2Error)                                                                        \
    X(fmi2Status, fmi2GetIntegerStatus,                                                            \
      (fmi2Component c, const fmi2StatusKind s, fmi2Integer *v), (c, s, v), fmi2Error)            \
    X(fmi2Status, fmi2GetBooleanStatus,                                                            \
      (fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v), (c, s, v), fmi2Error)            \
    X(fmi2Status, fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind s, fmi2String *v),  \
      (c, s, v), fmi2Error)

/* The wrapper's functions, as resolved by the constructor (NULL if it could not). */
#define POINTER(ret, name, params, args, fail) name##TYPE *name;
static struct {
    FMI2_FORWARDED(POINTER)
    fmi2FreeInstanceTYPE *fmi2FreeInstance;
    void (*finalize)(void); /* finalizePythonInterpreter */
} wrapper;
#undef POINTER

#define FORWARD(ret, name, params, args, fail) \
    ret name params { return wrapper.name ? wrapper.name args : (fail); }
FMI2_FORWARDED(FORWARD)
#undef FORWARD

void fmi2FreeInstance(fmi2Component c) {
    if (wrapper.fmi2FreeInstance) wrapper.fmi2FreeInstance(c);
}

/* Runs at exit, before the wrapper's static destructor (registered earlier): see the top. */
static void release_interpreter(void) {
    void (*finalize)(void) = wrapper.finalize;
    wrapper.finalize = NULL;
    if (finalize) finalize();
}

static void complain(const char *what, const char *detail) {
    fprintf(stderr, "fmi2_exit_shim: %s: %s\n", what, detail ? detail : "unknown error");
}

/* dlsym for a function: POSIX guarantees the conversion, C does not, so copy the bits. */
static void resolve(void *library, const char *name, void *pointer) {
    void *found = dlsym(library, name);
    if (found == NULL) complain("symbol not found in " WRAPPER_FILE, name);
    memcpy(pointer, &found, sizeof found);
}

__attribute__((constructor)) static void open_wrapper(void) {
    Dl_info self;
    if (dladdr((void *)&wrapper, &self) == 0 || self.dli_fname == NULL) {
        complain("cannot find this library's path", dlerror());
        return;
    }
    const char *slash = strrchr(self.dli_fname, '/');
    size_t folder = slash ? (size_t)(slash - self.dli_fname) + 1 : 0;
    char path[4096];
    if (folder + sizeof WRAPPER_FILE > sizeof path) {
        complain("path too long", self.dli_fname);
        return;
    }
    memcpy(path, self.dli_fname, folder);
    memcpy(path + folder, WRAPPER_FILE, sizeof WRAPPER_FILE);
    /* Already loaded as this library's dependency: RTLD_NOLOAD never loads a second copy. */
    void *library = dlopen(path, RTLD_NOW | RTLD_LOCAL | RTLD_NOLOAD);
    if (library == NULL) {
        complain("wrapper not loaded", dlerror());
        return;
    }
#define RESOLVE(ret, name, params, args, fail) resolve(library, #name, &wrapper.name);
    FMI2_FORWARDED(RESOLVE)
#undef RESOLVE
    resolve(library, "fmi2FreeInstance", &wrapper.fmi2FreeInstance);
    resolve(library, "finalizePythonInterpreter", &wrapper.finalize);
    if (wrapper.finalize != NULL && atexit(release_interpreter) != 0) {
        complain("atexit failed", "the wrapper may crash the process at exit");
    }
}
