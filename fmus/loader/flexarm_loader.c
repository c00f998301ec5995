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
 *
 * FMU states. Every fmi2FMUstate this library hands out is its own `State`: either a state of the
 * inner binary (Python's bytes object, as pythonfmu makes it) or a snapshot in the serialized format
 * of fmus/base/fmu_state.py held in C. The contract:
 *
 *  - generations: an instance's generation changes (to a number no instance had before) at every call
 *    Python answers but fmi2GetFMUstate, fmi2FreeFMUstate and the serialization functions (which
 *    change nothing); only Python changes what
 *    a snapshot holds beyond its parts (the FMI state, Integer and Boolean values, warnings given,
 *    start and stop time, internal arrays no native step changes, Python's own objects), so within a
 *    generation a snapshot differs from another only in its parts;
 *  - parts: each time Python makes a snapshot of a slave that is attached, it writes into the block
 *    the parts of it that change without Python (time, the Real buffer, the arrays the native step
 *    changes in place): address, length and offset in the snapshot (fmu_state.py, fast_path.py);
 *  - fmi2GetFMUstate in Step Mode with a native step: once per generation the library takes Python's
 *    snapshot (through the inner binary's fmi2GetFMUstate and fmi2SerializeFMUstate) and copies the
 *    parts table; a state is then a copy of that snapshot with the parts copied in from memory, which
 *    is exactly the snapshot Python would make (its CRC-32 is written when it leaves this library);
 *  - fmi2SetFMUstate of such a state, of the same instance and the current generation: the parts are
 *    copied back and `restored` is called; any other state goes to Python: a C snapshot through the
 *    inner binary's fmi2DeSerializeFMUstate and fmi2SetFMUstate, which checks it (a state of another
 *    instance of the same model restores as before, a state of another model is refused as before);
 *  - serialization gives and takes the bytes of fmu_state.py: a C state serializes to the bytes Python
 *    would give, fmi2DeSerializeFMUstate goes to Python; fmi2FreeFMUstate frees either kind.
 *
 * With FLEXARM_NO_FAST_PATH=1 (no block) every State holds Python's state.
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

/* ---- the functions the fast path serves or that start a new Python instance, and the FMU states ----- */
#define FMI2_SERVED(X)                                                                                   \
    X(fmi2Reset, (fmi2Component c), (inst->inner))                                                      \
    X(fmi2GetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]),      \
      (inst->inner, vr, nvr, value))                                                                    \
    X(fmi2SetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]), \
      (inst->inner, vr, nvr, value))                                                                    \
    X(fmi2DoStep, (fmi2Component c, fmi2Real currentCommunicationPoint,                                 \
                   fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint),        \
      (inst->inner, currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentPoint)) \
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
      (inst->inner, serializedState, size, state))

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
    unsigned long long generation;   /* changes at each call Python answers (see the header comment) */
    unsigned long long snapshot_generation; /* the generation of `snapshot` (0: none) */
    unsigned char *snapshot;         /* Python's snapshot of that generation, serialized */
    size_t snapshot_size;
    flexarm_state_part *parts;       /* its parts (copied from the block); n_parts 0: states stay Python's */
    size_t n_parts;
    unsigned long long served_states[2]; /* calls the loader answered itself: fmi2GetFMUstate, fmi2SetFMUstate */
} Instance;

/* A new generation: a number no instance of this library had before. */
static unsigned long long next_generation(void) {
    static unsigned long long last = 0;
    return __atomic_add_fetch(&last, 1, __ATOMIC_RELAXED);
}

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
    if (!inst || !flexarm_shared_fits(shared, size)) return 0;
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

/* ---- FMU states (see the header comment) --------------------------------------------------------- */
#define STATE_MAGIC 0x4554415453584c46ULL /* "FLXSTATE" */
/* Where the CRC-32 of a snapshot lies (fmu_state.py PREFIX: magic, format version, CRC-32 of the rest). */
#define SNAPSHOT_CRC_AT 12
#define SNAPSHOT_CRC_FROM 16

/* This copy of the library (each extracted FMU loads its own): a state it made carries its address. */
static const char library_copy;

typedef struct {
    uint64_t magic;               /* STATE_MAGIC while the state exists */
    const void *library;          /* &library_copy of the library that made a C snapshot */
    const Instance *owner;        /* the instance a C snapshot was taken of */
    unsigned long long generation; /* the owner's generation then */
    fmi2FMUstate python;          /* Python's state (the inner binary's), or NULL */
    unsigned char *bytes;         /* a C snapshot in the serialized format, or NULL */
    size_t size;
    int checksum_written;         /* the CRC-32 in `bytes` is that of its contents */
} State;

/* The State behind a handle a host passed; NULL (and an fmi2Error logged) if it is none of this library's. */
static State *as_state(Instance *inst, fmi2FMUstate handle, const char *function) {
    State *state = (State *)handle;
    if (state && state->magic == STATE_MAGIC) return state;
    char text[160];
    snprintf(text, sizeof text, "%s: the FMU state %p is not one of this FMU's", function, handle);
    host_log(&inst->host, "flexarm_loader", fmi2Error, "logStatusError", text);
    return NULL;
}

static uint32_t crc_table[256];
static pthread_once_t crc_once = PTHREAD_ONCE_INIT;

static void fill_crc_table(void) {
    for (uint32_t n = 0; n < 256; n++) {
        uint32_t c = n;
        for (int k = 0; k < 8; k++) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
        crc_table[n] = c;
    }
}

/* CRC-32 (ISO-HDLC, zlib's crc32) of `size` bytes. */
static uint32_t crc32_of(const unsigned char *data, size_t size) {
    pthread_once(&crc_once, fill_crc_table);
    uint32_t c = 0xFFFFFFFFu;
    for (size_t i = 0; i < size; i++) c = crc_table[(c ^ data[i]) & 0xFF] ^ (c >> 8);
    return c ^ 0xFFFFFFFFu;
}

/* The snapshot's bytes with its CRC-32 (little-endian) written, as Python would give them. */
static const unsigned char *snapshot_bytes(State *state) {
    if (!state->checksum_written) {
        const uint32_t crc = crc32_of(state->bytes + SNAPSHOT_CRC_FROM, state->size - SNAPSHOT_CRC_FROM);
        for (int k = 0; k < 4; k++) state->bytes[SNAPSHOT_CRC_AT + k] = (unsigned char)(crc >> (8 * k));
        state->checksum_written = 1;
    }
    return state->bytes;
}

/* What a State holds goes (a Python state freed through the inner binary); the State stays. */
static fmi2Status clear_state(Instance *inst, State *state) {
    fmi2Status status = fmi2OK;
    if (state->python) status = settle(inst, inner.fmi2FreeFMUstate(inst->inner, &state->python));
    state->python = NULL;
    free(state->bytes);
    state->bytes = NULL;
    state->size = 0;
    return status;
}

/* Python's snapshot of the current generation and its parts, taken through the inner binary; 1 if the
 * loader can keep this generation's states (a snapshot whose parts all lie inside it). */
static int take_snapshot(Instance *inst) {
    const flexarm_shared *s = inst->shared;
    fmi2FMUstate python = NULL;
    size_t size = 0;
    unsigned char *bytes = NULL;
    inst->error_logged = 0;
    int ok = settle(inst, inner.fmi2GetFMUstate(inst->inner, &python)) == fmi2OK && python &&
             settle(inst, inner.fmi2SerializedFMUstateSize(inst->inner, python, &size)) == fmi2OK &&
             size > SNAPSHOT_CRC_FROM && (bytes = malloc(size)) != NULL &&
             settle(inst, inner.fmi2SerializeFMUstate(inst->inner, python, (fmi2Byte *)bytes, size)) == fmi2OK &&
             inst->shared == s && s->n_parts > 0;
    if (python && inst->shared == s) inner.fmi2FreeFMUstate(inst->inner, &python);
    flexarm_state_part *parts = ok ? malloc(s->n_parts * sizeof *parts) : NULL;
    if (parts) {
        memcpy(parts, s->parts, s->n_parts * sizeof *parts);
        for (size_t k = 0; k < s->n_parts; k++)
            ok &= parts[k].address != NULL && parts[k].offset >= SNAPSHOT_CRC_FROM && parts[k].offset <= size &&
                  parts[k].size <= size - parts[k].offset;
    }
    ok &= parts != NULL;
    free(inst->snapshot);
    free(inst->parts);
    inst->snapshot = ok ? bytes : NULL;
    inst->parts = ok ? parts : NULL;
    inst->snapshot_size = ok ? size : 0;
    inst->n_parts = ok ? s->n_parts : 0;
    inst->snapshot_generation = inst->generation;
    if (!ok) {
        free(bytes);
        free(parts);
    }
    return ok;
}

/* The status of a call that made Python's state in *handle; when it failed, or made none, the State
 * goes and *handle is NULL. */
static fmi2Status keep_state(fmi2FMUstate *handle, fmi2Status status) {
    State *state = (State *)*handle;
    if (status < fmi2Error && state->python) return status;
    state->magic = 0;
    free(state);
    *handle = NULL;
    return status < fmi2Error ? fmi2Error : status;
}

/* fmi2GetFMUstate in C: `state` becomes a copy of this generation's snapshot with the parts as they are
 * now; 0 (nothing changed) when the loader does not keep this instance's states. */
static int serve_get_state(Instance *inst, State *state) {
    const flexarm_shared *s = inst->shared;
    if (!s || !s->stepping || !s->step) return 0;
    if (inst->snapshot_generation != inst->generation && !take_snapshot(inst)) return 0;
    if (!inst->n_parts) return 0;
    unsigned char *bytes = malloc(inst->snapshot_size);
    if (!bytes) return 0;
    memcpy(bytes, inst->snapshot, inst->snapshot_size);
    for (size_t k = 0; k < inst->n_parts; k++)
        memcpy(bytes + inst->parts[k].offset, inst->parts[k].address, inst->parts[k].size);
    state->library = &library_copy;
    state->owner = inst;
    state->generation = inst->generation;
    state->bytes = bytes;
    state->size = inst->snapshot_size;
    state->checksum_written = 0;
    return 1;
}

/* fmi2SetFMUstate in C: a C snapshot of this instance and generation, made by this copy of the library
 * (an instance of another copy may lie at a freed instance's address, with the same generation
 * number), has its parts copied back; 0 (nothing changed) for any other state. */
static int serve_set_state(Instance *inst, const State *state) {
    const flexarm_shared *s = inst->shared;
    if (!s || !s->stepping || !state->bytes || state->library != &library_copy || state->owner != inst ||
        state->generation != inst->generation ||
        inst->snapshot_generation != inst->generation || state->size != inst->snapshot_size)
        return 0;
    for (size_t k = 0; k < inst->n_parts; k++)
        memcpy(inst->parts[k].address, state->bytes + inst->parts[k].offset, inst->parts[k].size);
    if (s->restored) s->restored(s->restored_context);
    return 1;
}

/* How many fmi2GetFMUstate and fmi2SetFMUstate calls of instance `c` the loader answered itself (for
 * the tests); 0 for a NULL instance. */
FMI2_EXPORT int flexarm_loader_served_states(fmi2Component c, unsigned long long counts[2]) {
    const Instance *inst = (const Instance *)c;
    if (!inst || !counts) return 0;
    memcpy(counts, inst->served_states, sizeof inst->served_states);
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
    inst->generation = next_generation();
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
    free(inst->snapshot);
    free(inst->parts);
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
        inst->generation = next_generation(); \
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
    inst->generation = next_generation();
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

FMI2_EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *handle) {
    Instance *inst = (Instance *)c;
    if (!inst || !handle) return fmi2Error;
    /* FMI 2.0: a state given in *handle (one of this library's) is updated in place */
    State *state = *handle ? as_state(inst, *handle, "fmi2GetFMUstate") : calloc(1, sizeof(State));
    if (!state) return fmi2Error;
    fmi2Status status = clear_state(inst, state);
    state->magic = STATE_MAGIC;
    *handle = state;
    if (status < fmi2Error && serve_get_state(inst, state)) {
        inst->served_states[0]++;
        return status;
    }
    inst->error_logged = 0;
    const fmi2Status got = settle(inst, inner.fmi2GetFMUstate(inst->inner, &state->python));
    return keep_state(handle, got > status ? got : status);
}

FMI2_EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate handle) {
    Instance *inst = (Instance *)c;
    if (!inst) return fmi2Error;
    State *state = as_state(inst, handle, "fmi2SetFMUstate");
    if (!state) return fmi2Error;
    if (serve_set_state(inst, state)) {
        inst->served_states[1]++;
        return fmi2OK;
    }
    if (state->python) FORWARD(fmi2SetFMUstate, (inst->inner, state->python));
    if (!state->bytes) return fmi2Error;
    /* a C snapshot Python restores: deserialized by the inner binary, set and freed */
    const unsigned char *bytes = snapshot_bytes(state);
    fmi2FMUstate python = NULL;
    inst->error_logged = 0;
    inst->generation = next_generation();
    fmi2Status status = settle(inst, inner.fmi2DeSerializeFMUstate(inst->inner, (const fmi2Byte *)bytes,
                                                                      state->size, &python));
    if (status < fmi2Error) {
        const fmi2Status set = settle(inst, inner.fmi2SetFMUstate(inst->inner, python));
        if (set > status) status = set;
    }
    if (python && status != fmi2Fatal) inner.fmi2FreeFMUstate(inst->inner, &python);
    return status;
}

FMI2_EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *handle) {
    Instance *inst = (Instance *)c;
    if (!inst || !handle) return fmi2Error;
    if (!*handle) return fmi2OK;
    State *state = as_state(inst, *handle, "fmi2FreeFMUstate");
    if (!state) return fmi2Error;
    inst->error_logged = 0;
    const fmi2Status status = clear_state(inst, state);
    state->magic = 0;
    free(state);
    *handle = NULL;
    return status;
}

FMI2_EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate handle, size_t *size) {
    Instance *inst = (Instance *)c;
    if (!inst || !size) return fmi2Error;
    State *state = as_state(inst, handle, "fmi2SerializedFMUstateSize");
    if (!state) return fmi2Error;
    if (state->bytes) {
        *size = state->size;
        return fmi2OK;
    }
    inst->error_logged = 0;
    return settle(inst, inner.fmi2SerializedFMUstateSize(inst->inner, state->python, size));
}

FMI2_EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate handle, fmi2Byte serializedState[],
                                             size_t size) {
    Instance *inst = (Instance *)c;
    if (!inst) return fmi2Error;
    State *state = as_state(inst, handle, "fmi2SerializeFMUstate");
    if (!state) return fmi2Error;
    if (state->bytes) {
        if (!serializedState || size < state->size) {
            char text[160];
            snprintf(text, sizeof text, "fmi2SerializeFMUstate: size = %zu bytes given for a state of %zu bytes",
                     size, state->size);
            host_log(&inst->host, "flexarm_loader", fmi2Error, "logStatusError", text);
            return fmi2Error;
        }
        memcpy(serializedState, snapshot_bytes(state), state->size);
        return fmi2OK;
    }
    inst->error_logged = 0;
    return settle(inst, inner.fmi2SerializeFMUstate(inst->inner, state->python, serializedState, size));
}

/* Deserialized by Python, which checks the bytes when the state is set (fmu_state.py). */
FMI2_EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                               fmi2FMUstate *handle) {
    Instance *inst = (Instance *)c;
    if (!inst || !handle) return fmi2Error;
    State *state = *handle ? as_state(inst, *handle, "fmi2DeSerializeFMUstate") : calloc(1, sizeof(State));
    if (!state) return fmi2Error;
    const fmi2Status cleared = clear_state(inst, state);
    state->magic = STATE_MAGIC;
    *handle = state;
    inst->error_logged = 0;
    const fmi2Status status = settle(inst, inner.fmi2DeSerializeFMUstate(inst->inner, serializedState, size,
                                                                         &state->python));
    return keep_state(handle, status > cleared ? status : cleared);
}
