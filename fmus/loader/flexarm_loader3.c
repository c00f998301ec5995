/*
 * flexarm_loader3.c - FMI 3.0 co-simulation entry library of the flexarm-cosim FMI 3.0 FMUs (Linux).
 *
 * pythonfmu3's binary (shipped next to this library as pythonfmu3-export.so) runs the Python slave
 * (fmus/base/fmi3_slave.py) but leaves the Python C-API symbols unresolved, like pythonfmu's. This
 * library exports the FMI 3.0 API and forwards every call to that binary, loaded on the first
 * fmi3InstantiateCoSimulation after making Python available (flexarm_python.h), as the FMI 2.0 loader
 * (flexarm_loader.c) does for pythonfmu's. Besides:
 *
 *  - logging: the binary logs to this library, which forwards warnings, discards, errors and fatals
 *    always and other messages when the host enabled logging (fmi3SetDebugLogging categories filter
 *    them); FMI 3.0's logger takes the message as it is (no printf format);
 *  - status mapping: the Python slave reports an invalid call by logging at fmi3Error and returning
 *    normally (the instance stays usable), so a call that logged an fmi3Error returns fmi3Error
 *    unless the binary reported something worse; fmi3Fatal (an unexpected Python exception) is kept;
 *  - the start time: pythonfmu3's binary drops the arguments of fmi3EnterInitializationMode, so this
 *    library writes startTime into the slave's time in the block the slave attached while it was
 *    constructed (flexarm_loader_attach, flexarm_shared.h), forwards the call, and puts the old time
 *    back if the slave refused it; the stop time and tolerance are not used by the models;
 *  - fmi3DoStep: the binary sets lastSuccessfulTime and terminateSimulation only, so
 *    eventHandlingNeeded and earlyReturn are false here (the FMUs have no event mode); early return:
 *    the host's earlyReturnAllowed of fmi3InstantiateCoSimulation is kept with the instance, and while
 *    fmi3DoStep runs the Python slave may ask for it (flexarm_loader3_early_return_allowed) and report
 *    that it stopped inside the step (flexarm_loader3_returned_early, fmus/base/fmi3_early_return.py);
 *    this library then returns earlyReturn = true with lastSuccessfulTime = the time it stopped at;
 *  - Model Exchange and Scheduled Execution are not offered: their fmi3Instantiate* return NULL.
 *
 * This library does not serve calls from the block without Python (the FMI 2.0 loader's fast path):
 * FMI 3.0 value references name whole arrays, which the block does not describe.
 */
#define _GNU_SOURCE
#include <pthread.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "flexarm_log_filter.h"
#include "flexarm_python.h"
#include "flexarm_shared.h"

#define INNER_LIBRARY "pythonfmu3-export.so"
#define FMI3_ATTACH_EXPORT __attribute__((visibility("default")))

/* ---- getters and setters of every type with the same shape: type name, C type -------------------- */
#define FMI3_NUMERIC_TYPES(X) \
    X(Float32, fmi3Float32) X(Float64, fmi3Float64) X(Int8, fmi3Int8) X(UInt8, fmi3UInt8) \
    X(Int16, fmi3Int16) X(UInt16, fmi3UInt16) X(Int32, fmi3Int32) X(UInt32, fmi3UInt32) \
    X(Int64, fmi3Int64) X(UInt64, fmi3UInt64) X(Boolean, fmi3Boolean) X(String, fmi3String)

#define VR_ARGS const fmi3ValueReference valueReferences[], size_t nValueReferences
#define VR_PASS instance_inner, valueReferences, nValueReferences

/* ---- the forwarded functions: name, parameter list (after the instance), arguments passed on ---- */
#define FMI3_FORWARDED(X)                                                                                    \
    X(fmi3ExitInitializationMode, (fmi3Instance instance), (instance_inner))                                 \
    X(fmi3EnterEventMode, (fmi3Instance instance), (instance_inner))                                         \
    X(fmi3Terminate, (fmi3Instance instance), (instance_inner))                                              \
    X(fmi3GetBinary, (fmi3Instance instance, VR_ARGS, size_t valueSizes[], fmi3Binary values[], size_t nValues), \
      (VR_PASS, valueSizes, values, nValues))                                                                \
    X(fmi3SetBinary, (fmi3Instance instance, VR_ARGS, const size_t valueSizes[], const fmi3Binary values[],    \
                      size_t nValues), (VR_PASS, valueSizes, values, nValues))                               \
    X(fmi3GetClock, (fmi3Instance instance, VR_ARGS, fmi3Clock values[]), (VR_PASS, values))                 \
    X(fmi3SetClock, (fmi3Instance instance, VR_ARGS, const fmi3Clock values[]), (VR_PASS, values))           \
    X(fmi3GetNumberOfVariableDependencies, (fmi3Instance instance, fmi3ValueReference valueReference,         \
                                            size_t *nDependencies), (instance_inner, valueReference, nDependencies)) \
    X(fmi3GetVariableDependencies, (fmi3Instance instance, fmi3ValueReference dependent,                       \
                                    size_t elementIndicesOfDependent[], fmi3ValueReference independents[],    \
                                    size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[], \
                                    size_t nDependencies),                                                   \
      (instance_inner, dependent, elementIndicesOfDependent, independents, elementIndicesOfIndependents,      \
       dependencyKinds, nDependencies))                                                                      \
    X(fmi3GetFMUState, (fmi3Instance instance, fmi3FMUState *FMUState), (instance_inner, FMUState))          \
    X(fmi3SetFMUState, (fmi3Instance instance, fmi3FMUState FMUState), (instance_inner, FMUState))           \
    X(fmi3FreeFMUState, (fmi3Instance instance, fmi3FMUState *FMUState), (instance_inner, FMUState))         \
    X(fmi3SerializedFMUStateSize, (fmi3Instance instance, fmi3FMUState FMUState, size_t *size),              \
      (instance_inner, FMUState, size))                                                                      \
    X(fmi3SerializeFMUState, (fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],      \
                              size_t size), (instance_inner, FMUState, serializedState, size))               \
    X(fmi3DeserializeFMUState, (fmi3Instance instance, const fmi3Byte serializedState[], size_t size,        \
                                fmi3FMUState *FMUState), (instance_inner, serializedState, size, FMUState))  \
    X(fmi3GetDirectionalDerivative, (fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns, \
                                     const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], \
                                     size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity),           \
      (instance_inner, unknowns, nUnknowns, knowns, nKnowns, seed, nSeed, sensitivity, nSensitivity))         \
    X(fmi3GetAdjointDerivative, (fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns, \
                                 const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], \
                                 size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity),               \
      (instance_inner, unknowns, nUnknowns, knowns, nKnowns, seed, nSeed, sensitivity, nSensitivity))         \
    X(fmi3EnterConfigurationMode, (fmi3Instance instance), (instance_inner))                                 \
    X(fmi3ExitConfigurationMode, (fmi3Instance instance), (instance_inner))                                  \
    X(fmi3GetIntervalDecimal, (fmi3Instance instance, VR_ARGS, fmi3Float64 intervals[],                      \
                               fmi3IntervalQualifier qualifiers[]), (VR_PASS, intervals, qualifiers))        \
    X(fmi3GetIntervalFraction, (fmi3Instance instance, VR_ARGS, fmi3UInt64 counters[], fmi3UInt64 resolutions[], \
                                fmi3IntervalQualifier qualifiers[]), (VR_PASS, counters, resolutions, qualifiers)) \
    X(fmi3GetShiftDecimal, (fmi3Instance instance, VR_ARGS, fmi3Float64 shifts[]), (VR_PASS, shifts))        \
    X(fmi3GetShiftFraction, (fmi3Instance instance, VR_ARGS, fmi3UInt64 counters[], fmi3UInt64 resolutions[]), \
      (VR_PASS, counters, resolutions))                                                                      \
    X(fmi3SetIntervalDecimal, (fmi3Instance instance, VR_ARGS, const fmi3Float64 intervals[]), (VR_PASS, intervals)) \
    X(fmi3SetIntervalFraction, (fmi3Instance instance, VR_ARGS, const fmi3UInt64 counters[],                 \
                                const fmi3UInt64 resolutions[]), (VR_PASS, counters, resolutions))           \
    X(fmi3SetShiftDecimal, (fmi3Instance instance, VR_ARGS, const fmi3Float64 shifts[]), (VR_PASS, shifts))  \
    X(fmi3SetShiftFraction, (fmi3Instance instance, VR_ARGS, const fmi3UInt64 counters[],                    \
                             const fmi3UInt64 resolutions[]), (VR_PASS, counters, resolutions))              \
    X(fmi3EvaluateDiscreteStates, (fmi3Instance instance), (instance_inner))                                 \
    X(fmi3UpdateDiscreteStates, (fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,                \
                                 fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged, \
                                 fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined, \
                                 fmi3Float64 *nextEventTime),                                                \
      (instance_inner, discreteStatesNeedUpdate, terminateSimulation, nominalsOfContinuousStatesChanged,      \
       valuesOfContinuousStatesChanged, nextEventTimeDefined, nextEventTime))                                \
    X(fmi3EnterContinuousTimeMode, (fmi3Instance instance), (instance_inner))                                \
    X(fmi3CompletedIntegratorStep, (fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,      \
                                    fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation),          \
      (instance_inner, noSetFMUStatePriorToCurrentPoint, enterEventMode, terminateSimulation))               \
    X(fmi3SetTime, (fmi3Instance instance, fmi3Float64 time), (instance_inner, time))                        \
    X(fmi3SetContinuousStates, (fmi3Instance instance, const fmi3Float64 continuousStates[],                 \
                                size_t nContinuousStates), (instance_inner, continuousStates, nContinuousStates)) \
    X(fmi3GetContinuousStateDerivatives, (fmi3Instance instance, fmi3Float64 derivatives[], size_t nContinuousStates), \
      (instance_inner, derivatives, nContinuousStates))                                                      \
    X(fmi3GetEventIndicators, (fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators), \
      (instance_inner, eventIndicators, nEventIndicators))                                                   \
    X(fmi3GetContinuousStates, (fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates), \
      (instance_inner, continuousStates, nContinuousStates))                                                 \
    X(fmi3GetNominalsOfContinuousStates, (fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates), \
      (instance_inner, nominals, nContinuousStates))                                                         \
    X(fmi3GetNumberOfEventIndicators, (fmi3Instance instance, size_t *nEventIndicators),                     \
      (instance_inner, nEventIndicators))                                                                    \
    X(fmi3GetNumberOfContinuousStates, (fmi3Instance instance, size_t *nContinuousStates),                   \
      (instance_inner, nContinuousStates))                                                                   \
    X(fmi3EnterStepMode, (fmi3Instance instance), (instance_inner))                                          \
    X(fmi3GetOutputDerivatives, (fmi3Instance instance, VR_ARGS, const fmi3Int32 orders[], fmi3Float64 values[], \
                                 size_t nValues), (VR_PASS, orders, values, nValues))                        \
    X(fmi3ActivateModelPartition, (fmi3Instance instance, fmi3ValueReference clockReference,                 \
                                   fmi3Float64 activationTime), (instance_inner, clockReference, activationTime))

/* The functions with a body of their own below. */
#define FMI3_OWN(X) X(fmi3EnterInitializationMode) X(fmi3Reset) X(fmi3DoStep)

/* ---- the inner binary's entry points ---------------------------------------------------------------- */
#define POINTER_MEMBER(name, params, args) name##TYPE *name;
#define OWN_POINTER_MEMBER(name) name##TYPE *name;
#define NUMERIC_POINTER_MEMBERS(type, ctype) fmi3Get##type##TYPE *fmi3Get##type; fmi3Set##type##TYPE *fmi3Set##type;
static struct {
    fmi3InstantiateCoSimulationTYPE *fmi3InstantiateCoSimulation;
    fmi3FreeInstanceTYPE *fmi3FreeInstance;
    FMI3_FORWARDED(POINTER_MEMBER)
    FMI3_OWN(OWN_POINTER_MEMBER)
    FMI3_NUMERIC_TYPES(NUMERIC_POINTER_MEMBERS)
} inner;

static pthread_mutex_t load_lock = PTHREAD_MUTEX_INITIALIZER;
static int inner_loaded = 0;

/* pythonfmu3's binary, like pythonfmu's, releases its Python state at exit in a static destructor and
 * again in its library destructor; calling its finalizePythonInterpreter from an exit handler
 * registered after it was loaded leaves both with nothing to do (this library stays loaded). */
static void (*inner_finalize)(void);
static void release_python_state(void) { inner_finalize(); }

/* ---- one instance ------------------------------------------------------------------------------------ */
typedef struct {
    fmi3Instance inner;
    flexarm_shared *shared;             /* the Python slave's block, NULL when it has none (or is gone) */
    fmi3InstanceEnvironment environment; /* the host's */
    fmi3LogMessageCallback logMessage;   /* the host's, may be NULL */
    flexarm_log_filter log_filter;      /* the host's logging choice */
    int error_logged;                    /* the slave logged an fmi3Error during the current call */
    int early_return_allowed;            /* the host's earlyReturnAllowed */
    int returned_early;                  /* the slave stopped the current fmi3DoStep early ... */
    double early_time;                   /* ... at this time */
} Instance;

static void relay_logger(fmi3InstanceEnvironment environment, fmi3Status status, fmi3String category,
                         fmi3String message) {
    Instance *inst = (Instance *)environment;
    if (status == fmi3Error) inst->error_logged = 1;
    if (inst->logMessage && (status >= fmi3Warning || flexarm_log_filter_passes(&inst->log_filter, category)))
        inst->logMessage(inst->environment, status, category, message);
}

static fmi3Status settle(Instance *inst, fmi3Status status) {
    if (status == fmi3Fatal) inst->shared = NULL; /* pythonfmu3 dropped the Python instance and its block */
    return (inst->error_logged && status < fmi3Error) ? fmi3Error : status;
}

/* The instance whose Python slave is being constructed on this thread (fmi3InstantiateCoSimulation, fmi3Reset). */
static __thread Instance *constructing;

/* Called by the Python slave while it is constructed (fmus/base/fast_path.py): the block is this
 * instance's from now on. 1 if attached, 0 if no instance is being constructed or the block is not of
 * this library's version and size. */
FMI3_ATTACH_EXPORT int flexarm_loader_attach(flexarm_shared *shared, size_t size) {
    Instance *inst = constructing;
    if (!inst || !flexarm_shared_fits(shared, size)) return 0;
    inst->shared = shared;
    constructing = NULL;
    return 1;
}

/* The instance whose fmi3DoStep runs on this thread (the Python slave steps on the caller's thread). */
static __thread Instance *stepping;

/* Called by the Python slave inside fmi3DoStep: 1 if the host allowed early return, else 0. */
FMI3_ATTACH_EXPORT int flexarm_loader3_early_return_allowed(void) { return stepping && stepping->early_return_allowed; }

/* Called by the Python slave inside fmi3DoStep when it stopped the step early at `time` (its new
 * time); 1 if taken, 0 if no fmi3DoStep runs on this thread or the host did not allow early return. */
FMI3_ATTACH_EXPORT int flexarm_loader3_returned_early(double time) {
    if (!stepping || !stepping->early_return_allowed) return 0;
    stepping->returned_early = 1;
    stepping->early_time = time;
    return 1;
}

/* ---- loading ---------------------------------------------------------------------------------------- */
static const char *load_inner(char *error, size_t size) {
    char own[4096];
    void *handle = flexarm_open_beside((const void *)&load_inner, INNER_LIBRARY, own, sizeof own, error, size);
    if (!handle) return error;
#define LOAD(name) *(void **)&inner.name = dlsym(handle, #name);
#define LOAD_FORWARDED(name, params, args) LOAD(name)
#define LOAD_NUMERIC(type, ctype) LOAD(fmi3Get##type) LOAD(fmi3Set##type)
    LOAD(fmi3InstantiateCoSimulation)
    LOAD(fmi3FreeInstance)
    FMI3_FORWARDED(LOAD_FORWARDED)
    FMI3_OWN(LOAD)
    FMI3_NUMERIC_TYPES(LOAD_NUMERIC)
    if (!inner.fmi3InstantiateCoSimulation || !inner.fmi3FreeInstance || !inner.fmi3DoStep) {
        snprintf(error, size, "%s beside %s lacks the FMI 3.0 co-simulation functions", INNER_LIBRARY, own);
        return error;
    }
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

/* ---- exported FMI 3.0 functions --------------------------------------------------------------------- */
const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)eventModeUsed, (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables, (void)intermediateUpdate;
    char error[8192];
    const char *problem = prepare(resourcePath ? resourcePath : "", error, sizeof error);
    if (problem) {
        if (logMessage) logMessage(instanceEnvironment, fmi3Fatal, "logStatusFatal", problem);
        return NULL;
    }
    Instance *inst = calloc(1, sizeof *inst);
    if (!inst) return NULL;
    inst->environment = instanceEnvironment;
    inst->logMessage = logMessage;
    inst->log_filter.logging_on = loggingOn;
    inst->early_return_allowed = earlyReturnAllowed != fmi3False;
    constructing = inst;
    inst->inner = inner.fmi3InstantiateCoSimulation(instanceName, instantiationToken, resourcePath, visible,
                                                    fmi3True, fmi3False, fmi3False, NULL, 0, inst, relay_logger,
                                                    NULL);
    constructing = NULL;
    if (!inst->inner) {
        free(inst);
        return NULL;
    }
    return inst;
}

/* The FMUs offer co-simulation only (their modelDescription has no other interface). */
fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", "Model Exchange is not supported");
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    (void)clockUpdate, (void)lockPreemption, (void)unlockPreemption;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError", "Scheduled Execution is not supported");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    Instance *inst = (Instance *)instance;
    if (!inst) return;
    inst->shared = NULL;
    inner.fmi3FreeInstance(inst->inner);
    flexarm_log_filter_clear(&inst->log_filter);
    free(inst);
}

/* Logging is filtered here (the inner binary always logs), so the host's choice stays with the loader. */
fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    Instance *inst = (Instance *)instance;
    if (!inst) return fmi3Error;
    return flexarm_log_filter_set(&inst->log_filter, loggingOn, nCategories, categories) ? fmi3OK : fmi3Error;
}

/* The call forwarded to the inner binary, its status mapped; fmi3Error if the binary lacks it. */
#define FORWARD(name, args)                                                                         \
    do {                                                                                            \
        if (!inner.name) {                                                                          \
            relay_logger(inst, fmi3Error, "logStatusError", #name " is not supported by this FMU"); \
            return fmi3Error;                                                                       \
        }                                                                                           \
        inst->error_logged = 0;                                                                     \
        return settle(inst, inner.name args);                                                       \
    } while (0)

#define DEFINE_FORWARDER(name, params, args)          \
    fmi3Status name params {                          \
        Instance *inst = (Instance *)instance;        \
        if (!inst) return fmi3Error;                  \
        fmi3Instance instance_inner = inst->inner;    \
        FORWARD(name, args);                          \
    }
FMI3_FORWARDED(DEFINE_FORWARDER)

#define DEFINE_NUMERIC(type, ctype)                                                                          \
    DEFINE_FORWARDER(fmi3Get##type, (fmi3Instance instance, VR_ARGS, ctype values[], size_t nValues),         \
                     (VR_PASS, values, nValues))                                                             \
    DEFINE_FORWARDER(fmi3Set##type, (fmi3Instance instance, VR_ARGS, const ctype values[], size_t nValues),   \
                     (VR_PASS, values, nValues))
FMI3_NUMERIC_TYPES(DEFINE_NUMERIC)

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    Instance *inst = (Instance *)instance;
    if (!inst) return fmi3Error;
    flexarm_shared *shared = inst->shared;
    const double before = shared ? shared->time : 0.0;
    if (shared) shared->time = startTime;
    inst->error_logged = 0;
    const fmi3Status status = settle(inst, inner.fmi3EnterInitializationMode(
        inst->inner, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime));
    if (shared && inst->shared && status >= fmi3Error) shared->time = before; /* refused: nothing changed */
    return status;
}

/* pythonfmu3's binary answers fmi3Reset with a new Python instance, which attaches its own block. */
fmi3Status fmi3Reset(fmi3Instance instance) {
    Instance *inst = (Instance *)instance;
    if (!inst) return fmi3Error;
    inst->shared = NULL;
    inst->error_logged = 0;
    constructing = inst;
    const fmi3Status status = settle(inst, inner.fmi3Reset(inst->inner));
    constructing = NULL;
    return status;
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    Instance *inst = (Instance *)instance;
    if (!inst || !eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime) return fmi3Error;
    *eventHandlingNeeded = *terminateSimulation = *earlyReturn = fmi3False;
    *lastSuccessfulTime = currentCommunicationPoint;
    inst->error_logged = 0;
    inst->returned_early = 0;
    Instance *outer = stepping;   /* a host stepping another instance from inside a callback */
    stepping = inst;
    const fmi3Status status = settle(inst, inner.fmi3DoStep(inst->inner, currentCommunicationPoint,
                                                            communicationStepSize, noSetFMUStatePriorToCurrentPoint,
                                                            eventHandlingNeeded, terminateSimulation, earlyReturn,
                                                            lastSuccessfulTime));
    stepping = outer;
    if (inst->returned_early && status <= fmi3Warning) {
        *earlyReturn = fmi3True;
        *lastSuccessfulTime = inst->early_time;
    }
    return status;
}
