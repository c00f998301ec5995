/*
 * flexarm_loader.c - FMI 2.0 co-simulation entry library of the flexarm-cosim FMUs (Linux).
 *
 * pythonfmu's binary (shipped next to this library as pythonfmu-export.so) runs the Python slave but
 * leaves the Python C-API symbols unresolved, so only a process that already holds Python can load it.
 * This library exports the complete FMI 2.0 co-simulation API and forwards every call to that binary,
 * loaded on the first fmi2Instantiate, after making Python available (flexarm_python.h, shared with
 * the FMI 3.0 loader flexarm_loader3.c):
 *
 *  - if the process has no Python (no Py_IsInitialized symbol), it loads libpython with RTLD_GLOBAL from
 *    $FLEXARM_LIBPYTHON, else from LIBPYTHON in resources/flexarm_python.txt, written at build time;
 *    PYTHONHOME and PYTHONPATH from that file are set only where the environment leaves them unset;
 *  - it wraps the host's logger: the binary always logs to this library (instantiated with loggingOn),
 *    which forwards warnings, discards, errors and fatals always and other messages when the host
 *    enabled logging (fmi2SetDebugLogging categories filter them);
 *  - status mapping: the Python slaves report an invalid call by logging at fmi2Error and returning
 *    normally (the instance stays usable), so a call that logged an fmi2Error returns fmi2Error
 *    unless the binary reported something worse. fmi2Fatal (an unexpected Python exception) is kept.
 *
 * The fast path: this library serves the calls of every communication step itself, without Python.
 * While pythonfmu's binary constructs the Python slave (in fmi2Instantiate and fmi2Reset), the slave
 * finds this library (already loaded, by its path binaries/linux64/<model>.so next to the FMU's
 * resources) and calls flexarm_loader_attach with the address of a flexarm_shared block it owns and
 * keeps for its lifetime (fmus/base/fast_path.py; the struct is in flexarm_shared.h). The block holds the slave's time, whether it is in
 * Step Mode and, from its first entry into Step Mode on, per value reference the address of its Real
 * value in the slave's buffer, its role and its bounds, plus the slave's native step and refresh
 * functions, if it has them. While `stepping` is set:
 *
 *  - fmi2SetReal of inputs only, every value finite and inside its [min, max], writes the values into
 *    the buffer: Python reads them there;
 *  - fmi2GetReal of served variables reads them from the buffer, after one call of `refresh` when an
 *    output the native code computes on demand is among them;
 *  - fmi2DoStep with a finite step size > 0 at the slave's time (the tolerance Python uses) calls
 *    `step`, which takes the whole step and returns 0, or returns nonzero having changed nothing;
 *    the time then advances to t + h, as in Python.
 *
 * Every other call, and any of these that the fast path does not serve (a value Python refuses, a
 * variable without an address, no native step, another state), goes to Python as before, which
 * checks, logs and answers it: the rules and messages stay Python's. Python sets and clears
 * `stepping` with the FMI state; this library forgets the block when the Python instance goes
 * (fmi2Reset, fmi2FreeInstance, an fmi2Fatal). A C host without Python runs the same way: the block
 * is plain memory. FLEXARM_NO_FAST_PATH=1 keeps every call on the Python path (the slave does not
 * attach).
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "flexarm_log_filter.h"
#include "flexarm_python.h"
#include "flexarm_shared.h"
#include "fmi2_api.h"

#define FMI2_EXPORT __attribute__((visibility("default")))

/* ---- the forwarded functions: name, parameter list, arguments passed to the inner binary ---------- */
#define FMI2_FORWARDED(X)                                                                                \
    X(fmi2SetupExperiment, (fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,          \
                            fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime),        \
      (inst->inner, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime))                 \
    X(fmi2EnterInitializationMode, (fmi2Component c), (inst->inner))                                    \
    X(fmi2ExitInitializationMode, (fmi2Component c), (inst->inner))                                     \
    X(fmi2Terminate, (fmi2Component c), (inst->inner))                                                  \
    X(fmi2GetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]), \
      (inst->inner, vr, nvr, value))                                                                    \
    X(fmi2GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]), \
      (inst->inner, vr, nvr, value))                                                                    \
    X(fmi2GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]),  \
      (inst->inner, vr, nvr, value))                                                                    \
    X(fmi2SetInteger,                                                                                   \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]),          \
      (inst->inner, vr, nvr, value))                                                                    \
    X(fmi2SetBoolean,                                                                                   \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]),          \
      (inst->inner, vr, nvr, value))                                                                    \
    X(fmi2SetString,                                                                                    \
      (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]),           \
      (inst->inner, vr, nvr, value))                                                                    \
    X(fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate *state), (inst->inner, state))                    \
    X(fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate state), (inst->inner, state))                     \
    X(fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate *state), (inst->inner, state))                   \
    X(fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate state, size_t *size),                  \
      (inst->inner, state, size))                                                                       \
    X(fmi2SerializeFMUstate, (fmi2Component c, fmi2FMUstate state, fmi2Byte serializedState[],          \
                              size_t size),                                                             \
      (inst->inner, state, serializedState, size))                                                      \
    X(fmi2DeSerializeFMUstate, (fmi2Component c, const fmi2Byte serializedState[], size_t size,         \
                                fmi2FMUstate *state),                                                   \
      (inst->inner, serializedState, size, state))                                                      \
    X(fmi2GetDirectionalDerivative,                                                                     \
      (fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,                       \
       const fmi2ValueReference vKnown_ref[], size_t nKnown, const fmi2Real dvKnown[],                  \
       fmi2Real dvUnknown[]),                                                                           \
      (inst->inner, vUnknown_ref, nUnknown, vKnown_ref, nKnown, dvKnown, dvUnknown))                    \
    X(fmi2SetRealInputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr,         \
                                    const fmi2Integer order[], const fmi2Real value[]),                 \
      (inst->inner, vr, nvr, order, value))                                                             \
    X(fmi2GetRealOutputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr,        \
                                     const fmi2Integer order[], fmi2Real value[]),                      \
      (inst->inner, vr, nvr, order, value))                                                             \
    X(fmi2CancelStep, (fmi2Component c), (inst->inner))                                                 \
    X(fmi2GetStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Status *value), (inst->inner, s, value)) \
    X(fmi2GetRealStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Real *value), (inst->inner, s, value)) \
    X(fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Integer *value),              \
      (inst->inner, s, value))                                                                          \
    X(fmi2GetBooleanStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value),              \
      (inst->inner, s, value))                                                                          \
    X(fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind s, fmi2String *value),                \
      (inst->inner, s, value))

/* ---- the functions the fast path serves, or that start a new Python instance ------------------------- */
#define FMI2_SERVED(X)                                                                                   \
    X(fmi2Reset, (fmi2Component c), (inst->inner))                                                      \
    X(fmi2GetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]),      \
      (inst->inner, vr, nvr, value))                                                                    \
    X(fmi2SetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]), \
      (inst->inner, vr, nvr, value))                                                                    \
    X(fmi2DoStep, (fmi2Component c, fmi2Real currentCommunicationPoint,                                 \
                   fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint),        \
      (inst->inner, currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentPoint))

#define INNER_LIBRARY "pythonfmu-export.so"

/* ---- the inner binary's entry points ------------------------------------------------------------- */
#define POINTER_MEMBER(name, params, args) fmi2Status(*name) params;
static struct {
    fmi2Component (*fmi2Instantiate)(fmi2String, fmi2Type, fmi2String, fmi2String, const fmi2CallbackFunctions *,
                                     fmi2Boolean, fmi2Boolean);
    void (*fmi2FreeInstance)(fmi2Component);
    FMI2_FORWARDED(POINTER_MEMBER)
    FMI2_SERVED(POINTER_MEMBER)
} inner;

static pthread_mutex_t load_lock = PTHREAD_MUTEX_INITIALIZER;
static int inner_loaded = 0;

/*
 * At process exit pythonfmu-export.so releases its Python state twice: once in the destructor of its
 * static shared_ptr and once more in its library destructor (finalizePythonInterpreter), which frees
 * memory already freed and aborts C hosts ("free(): corrupted unsorted chunks"). Calling
 * finalizePythonInterpreter from an exit handler registered after the binary was loaded (so it runs
 * before the binary's static destructors) leaves both later releases with nothing to do. This library
 * pins itself in memory (RTLD_NODELETE) so that the handler is still there at exit.
 */
static void (*inner_finalize)(void);

static void release_python_state(void) { inner_finalize(); }

/* ---- the roles of the value references in the block a Python slave shares (flexarm_shared.h) ------ */
enum { ROLE_NONE = 0, ROLE_READ = 1, ROLE_INPUT = 2, ROLE_COMPUTED = 3 };

/* ---- one instance ---------------------------------------------------------------------------------- */
typedef struct {
    fmi2Component inner;
    flexarm_shared *shared;          /* the Python slave's block, NULL when it has none (or is gone) */
    unsigned long long served[3];    /* calls the fast path answered: fmi2GetReal, fmi2SetReal, fmi2DoStep */
    fmi2CallbackFunctions host;      /* the host's callbacks, copied */
    fmi2CallbackFunctions callbacks; /* handed to the inner binary, which keeps the pointer */
    flexarm_log_filter log_filter;      /* the host's logging choice */
    int error_logged; /* the slave logged an fmi2Error during the current call */
} Instance;

/* Sends an already formatted message to the host, if it has a logger. */
static void host_log(const fmi2CallbackFunctions *host, fmi2String name, fmi2Status status, fmi2String category,
                     fmi2String text) {
    if (host && host->logger) host->logger(host->componentEnvironment, name, status, category, "%s", text);
}

static void relay_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                         fmi2String message, ...) {
    Instance *inst = (Instance *)env;
    va_list args, probe;
    va_start(args, message);
    va_copy(probe, args);
    int length = vsnprintf(NULL, 0, message, probe);
    va_end(probe);
    char *text = length < 0 ? NULL : malloc((size_t)length + 1);
    if (text) vsnprintf(text, (size_t)length + 1, message, args);
    va_end(args);
    if (status == fmi2Error) inst->error_logged = 1;
    if (status >= fmi2Warning || flexarm_log_filter_passes(&inst->log_filter, category))
        host_log(&inst->host, name, status, category, text ? text : message);
    free(text);
}

static fmi2Status settle(Instance *inst, fmi2Status status) {
    if (status == fmi2Fatal) inst->shared = NULL; /* pythonfmu dropped the Python instance and its block */
    return (inst->error_logged && status < fmi2Error) ? fmi2Error : status;
}

/* The instance whose Python slave is being constructed on this thread (in fmi2Instantiate, fmi2Reset). */
static __thread Instance *constructing;

/* Called by the Python slave while it is constructed: this instance's calls may use its block from now
 * on. Returns 1 if attached, 0 if no instance of this library is being constructed or the block is not
 * of this library's version and size. */
FMI2_EXPORT int flexarm_loader_attach(flexarm_shared *shared, size_t size) {
    Instance *inst = constructing;
    if (!inst || !shared || size != sizeof *shared || shared->version != FLEXARM_SHARED_VERSION) return 0;
    inst->shared = shared;
    constructing = NULL;
    return 1;
}

/* ---- the fast path (see the header comment) -------------------------------------------------------- */
enum { SERVED_GET, SERVED_SET, SERVED_STEP };

/* How many fmi2GetReal, fmi2SetReal and fmi2DoStep calls of instance `c` the fast path answered (for
 * flexarm bench and the tests); 0 for a NULL instance. */
FMI2_EXPORT int flexarm_loader_served(fmi2Component c, unsigned long long counts[3]) {
    const Instance *inst = (const Instance *)c;
    if (!inst || !counts) return 0;
    memcpy(counts, inst->served, sizeof inst->served);
    return 1;
}

static int serve_set_real(const flexarm_shared *s, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Real value[]) {
    if (!s || !s->stepping || (nvr && (!vr || !value))) return 0;
    for (size_t i = 0; i < nvr; i++) {
        const fmi2ValueReference r = vr[i];
        /* Python's test (validation.finite_within): low <= v <= high and v finite */
        if (r >= s->n_vr || s->role[r] != ROLE_INPUT || !(s->low[r] <= value[i] && value[i] <= s->high[r]) ||
            !isfinite(value[i]))
            return 0;
    }
    for (size_t i = 0; i < nvr; i++) *s->real[vr[i]] = value[i];
    return 1;
}

static int serve_get_real(const flexarm_shared *s, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    if (!s || !s->stepping || (nvr && (!vr || !value))) return 0;
    int computed = 0;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= s->n_vr || s->role[vr[i]] == ROLE_NONE) return 0;
        computed |= s->role[vr[i]] == ROLE_COMPUTED;
    }
    if (computed && (!s->refresh || s->refresh(s->refresh_context) != 0)) return 0;
    for (size_t i = 0; i < nvr; i++) value[i] = *s->real[vr[i]];
    return 1;
}

static int serve_do_step(flexarm_shared *s, double t, double h) {
    if (!s || !s->stepping || !s->step) return 0;
    /* Python's test (lifecycle.check_step) */
    const double tolerance = s->time_rtol * fmax(1.0, fabs(s->time)) + s->time_atol;
    if (!(isfinite(h) && h > 0.0) || !(isfinite(t) && fabs(t - s->time) <= tolerance)) return 0;
    if (s->step(s->step_context, h) != 0) return 0;
    s->time = t + h;
    return 1;
}

/* ---- locating and loading Python and the inner binary -------------------------------------------- */

/* Decodes a file URI (file:///a%20b, file:/a) into a newly allocated path. */
static char *uri_to_path(const char *uri) {
    if (strncmp(uri, "file://", 7) == 0) uri += 7;
    else if (strncmp(uri, "file:", 5) == 0) uri += 5;
    char *path = malloc(strlen(uri) + 1), *out = path;
    if (!path) return NULL;
    for (const char *p = uri; *p; p++) {
        unsigned int code;
        if (p[0] == '%' && p[1] && p[2] && sscanf(p + 1, "%2x", &code) == 1) {
            *out++ = (char)code;
            p += 2;
        } else {
            *out++ = *p;
        }
    }
    *out = '\0';
    return path;
}

/* Loads the inner binary next to this library; returns an error text or NULL. */
static const char *load_inner(char *error, size_t size) {
    char own[4096];
    void *handle = flexarm_open_beside((const void *)&load_inner, INNER_LIBRARY, own, sizeof own, error, size);
    if (!handle) return error;
#define LOAD_SYMBOL(name, params, args) *(void **)&inner.name = dlsym(handle, #name);
    LOAD_SYMBOL(fmi2Instantiate, , )
    LOAD_SYMBOL(fmi2FreeInstance, , )
    FMI2_FORWARDED(LOAD_SYMBOL)
    FMI2_SERVED(LOAD_SYMBOL)
#define CHECK_SYMBOL(name, params, args) \
    if (!inner.name) { snprintf(error, size, "%s beside %s lacks %s", INNER_LIBRARY, own, #name); return error; }
    CHECK_SYMBOL(fmi2Instantiate, , )
    CHECK_SYMBOL(fmi2FreeInstance, , )
    FMI2_FORWARDED(CHECK_SYMBOL)
    FMI2_SERVED(CHECK_SYMBOL)
    *(void **)&inner_finalize = dlsym(handle, "finalizePythonInterpreter");
    if (inner_finalize && dlopen(own, RTLD_NOW | RTLD_NODELETE)) atexit(release_python_state);
    return NULL;
}

static const char *prepare(const char *resources, char *error, size_t size) {
    const char *problem = NULL;
    pthread_mutex_lock(&load_lock);
    if (!inner_loaded) {
        problem = flexarm_provide_python(resources, error, size);
        if (!problem) problem = load_inner(error, size);
        inner_loaded = problem == NULL;
    }
    pthread_mutex_unlock(&load_lock);
    return problem;
}

/* ---- exported FMI 2.0 functions ------------------------------------------------------------------ */
FMI2_EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }

FMI2_EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

FMI2_EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                          fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                                          fmi2Boolean visible, fmi2Boolean loggingOn) {
    char error[8192];
    char *resources = uri_to_path(fmuResourceLocation ? fmuResourceLocation : "");
    const char *problem = resources ? prepare(resources, error, sizeof error) : "out of memory";
    free(resources);
    if (problem) {
        host_log(functions, instanceName, fmi2Fatal, "logStatusFatal", problem);
        return NULL;
    }
    Instance *inst = calloc(1, sizeof *inst);
    if (!inst) return NULL;
    if (functions) inst->host = *functions;
    inst->callbacks = inst->host;
    inst->callbacks.logger = relay_logger;
    inst->callbacks.componentEnvironment = inst;
    inst->log_filter.logging_on = loggingOn;
    constructing = inst;
    inst->inner = inner.fmi2Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, &inst->callbacks,
                                        visible, fmi2True);
    constructing = NULL;
    if (!inst->inner) {
        free(inst);
        return NULL;
    }
    return inst;
}

FMI2_EXPORT void fmi2FreeInstance(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (!inst) return;
    inst->shared = NULL;
    inner.fmi2FreeInstance(inst->inner);
    flexarm_log_filter_clear(&inst->log_filter);
    free(inst);
}

/* Logging is filtered here (the inner binary always logs), so the host's choice stays with the loader. */
FMI2_EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                                           const fmi2String categories[]) {
    Instance *inst = (Instance *)c;
    if (!inst) return fmi2Error;
    return flexarm_log_filter_set(&inst->log_filter, loggingOn, nCategories, categories) ? fmi2OK : fmi2Error;
}

/* The call forwarded to the inner binary, its status mapped. */
#define FORWARD(name, args)                   \
    do {                                      \
        inst->error_logged = 0;               \
        return settle(inst, inner.name args); \
    } while (0)

#define DEFINE_FORWARDER(name, params, args) \
    FMI2_EXPORT fmi2Status name params {     \
        Instance *inst = (Instance *)c;      \
        if (!inst) return fmi2Error;         \
        FORWARD(name, args);                 \
    }
FMI2_FORWARDED(DEFINE_FORWARDER)

/* pythonfmu's binary answers fmi2Reset with a new Python instance, which attaches its own block. */
FMI2_EXPORT fmi2Status fmi2Reset(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (!inst) return fmi2Error;
    inst->shared = NULL;
    inst->error_logged = 0;
    constructing = inst;
    const fmi2Status status = settle(inst, inner.fmi2Reset(inst->inner));
    constructing = NULL;
    return status;
}

FMI2_EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    Instance *inst = (Instance *)c;
    if (!inst) return fmi2Error;
    if (serve_get_real(inst->shared, vr, nvr, value)) {
        inst->served[SERVED_GET]++;
        return fmi2OK;
    }
    FORWARD(fmi2GetReal, (inst->inner, vr, nvr, value));
}

FMI2_EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                   const fmi2Real value[]) {
    Instance *inst = (Instance *)c;
    if (!inst) return fmi2Error;
    if (serve_set_real(inst->shared, vr, nvr, value)) {
        inst->served[SERVED_SET]++;
        return fmi2OK;
    }
    FORWARD(fmi2SetReal, (inst->inner, vr, nvr, value));
}

FMI2_EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                                  fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    Instance *inst = (Instance *)c;
    if (!inst) return fmi2Error;
    if (serve_do_step(inst->shared, currentCommunicationPoint, communicationStepSize)) {
        inst->served[SERVED_STEP]++;
        return fmi2OK;
    }
    FORWARD(fmi2DoStep, (inst->inner, currentCommunicationPoint, communicationStepSize,
                         noSetFMUStatePriorToCurrentPoint));
}
