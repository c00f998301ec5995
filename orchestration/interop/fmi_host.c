/*
 * fmi_host.c - a minimal FMI 2.0 co-simulation host in C, used to check that our FMUs run in a process
 * without Python (as in Dymola or OMSimulator); `flexarm check` and the tests run it.
 *
 * usage: fmi_host UNZIP_DIR MODEL_IDENTIFIER GUID START STEP N_STEPS RUNS INPUTS OUTPUTS [REJECTED]
 *   INPUTS    real inputs set before every step, "vr=value,vr=value" ("-" for none)
 *   OUTPUTS   real outputs read after initialization and after every step, "vr,vr"
 *   REJECTED  real values that must be refused with fmi2Error after initialization, "vr=value,..."
 * The run (instantiate, setup, initialize, steps) is repeated RUNS times, with fmi2Reset in between.
 * Prints "run,time,<output vr>..." as CSV on stdout; the FMU is instantiated with logging on and its
 * messages go to stderr as "[instance|status|category] message".
 * A step that does not return fmi2OK (an FMU that discards a step whose state left its range, or fails)
 * ends the host: it prints "stopped: fmi2DoStep(T, H) returned status S" on stderr, after the rows of
 * the steps before.
 * At the end, for an FMU whose loader has a fast path, it prints on stderr how many calls the loader
 * answered without Python: "served by the loader: fmi2GetReal G, fmi2SetReal S, fmi2DoStep D".
 * Exit status: 0 on success, 1 on another failed call, 2 on bad usage, 3 when a step stopped the host.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "c_host_common.h"
#include "fmi2_api.h"

#define MAX_VARIABLES 256

typedef struct {
    size_t n;
    fmi2ValueReference vr[MAX_VARIABLES];
    fmi2Real value[MAX_VARIABLES];
} Assignments;

static void log_message(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                        fmi2String message, ...) {
    va_list args;
    (void)env;
    fprintf(stderr, "[%s|%d|%s] ", name ? name : "", (int)status, category ? category : "");
    va_start(args, message);
    vfprintf(stderr, message, args);
    va_end(args);
    fputc('\n', stderr);
}

/* Parses "vr=value,..." (with_values) or "vr,..." into `out`; returns 0 on a syntax error. */
static int parse_list(const char *text, int with_values, Assignments *out) {
    out->n = 0;
    if (strcmp(text, "-") == 0) return 1;
    const char *p = text;
    while (*p) {
        char *end;
        if (out->n == MAX_VARIABLES) return 0;
        out->vr[out->n] = (fmi2ValueReference)strtoul(p, &end, 10);
        if (end == p) return 0;
        p = end;
        if (with_values) {
            if (*p++ != '=') return 0;
            out->value[out->n] = strtod(p, &end);
            if (end == p) return 0;
            p = end;
        }
        out->n++;
        if (*p == ',') p++;
        else if (*p) return 0;
    }
    return 1;
}

int main(int argc, char **argv) {
    RunSettings settings;
    if (!read_settings(argc, argv, "GUID", &settings)) return 2;
    const double start = settings.start, step = settings.step;
    Assignments inputs, outputs, rejected = {0};
    if (!parse_list(argv[8], 1, &inputs) || !parse_list(argv[9], 0, &outputs) ||
        (argc == 11 && !parse_list(argv[10], 1, &rejected))) {
        fprintf(stderr, "malformed variable list\n");
        return 2;
    }

    char resources[4096];
    snprintf(resources, sizeof resources, "file://%s/resources", settings.unzip_dir);
    void *library = open_fmu_library(&settings, "linux64");
    if (!library) return 1;
    fmi2Component (*instantiate)(fmi2String, fmi2Type, fmi2String, fmi2String, const fmi2CallbackFunctions *,
                                 fmi2Boolean, fmi2Boolean) = symbol(library, "fmi2Instantiate");
    void (*free_instance)(fmi2Component) = symbol(library, "fmi2FreeInstance");
    fmi2Status (*setup)(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real, fmi2Boolean, fmi2Real) =
        symbol(library, "fmi2SetupExperiment");
    fmi2Status (*enter)(fmi2Component) = symbol(library, "fmi2EnterInitializationMode");
    fmi2Status (*leave)(fmi2Component) = symbol(library, "fmi2ExitInitializationMode");
    fmi2Status (*set_real)(fmi2Component, const fmi2ValueReference *, size_t, const fmi2Real *) =
        symbol(library, "fmi2SetReal");
    fmi2Status (*get_real)(fmi2Component, const fmi2ValueReference *, size_t, fmi2Real *) =
        symbol(library, "fmi2GetReal");
    fmi2Status (*do_step)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean) = symbol(library, "fmi2DoStep");
    fmi2Status (*reset)(fmi2Component) = symbol(library, "fmi2Reset");
    fmi2Status (*terminate)(fmi2Component) = symbol(library, "fmi2Terminate");

    fmi2CallbackFunctions callbacks = {log_message, calloc, free, NULL, NULL};
    fmi2Component c =
        instantiate("host", fmi2CoSimulation, settings.token, resources, &callbacks, fmi2False, fmi2True);
    if (!c) {
        fprintf(stderr, "fmi2Instantiate failed\n");
        return 1;
    }
    fmi2Real values[MAX_VARIABLES];
    printf("run,time");
    for (size_t i = 0; i < outputs.n; i++) printf(",%u", outputs.vr[i]);
    printf("\n");
    for (int run = 0; run < settings.runs; run++) {
        if (run > 0) CHECK(reset(c));
        CHECK(setup(c, fmi2False, 0.0, start, fmi2False, 0.0));
        CHECK(enter(c));
        CHECK(leave(c));
        for (size_t i = 0; i < rejected.n; i++) {
            fmi2Status status = set_real(c, &rejected.vr[i], 1, &rejected.value[i]);
            if (status != fmi2Error) {
                fprintf(stderr, "setting %u to %g returned %d, not fmi2Error\n", rejected.vr[i],
                        rejected.value[i], (int)status);
                return 1;
            }
        }
        for (int k = 0; k <= settings.n_steps; k++) {
            double time = start + k * step;
            if (k > 0) {
                if (inputs.n) CHECK(set_real(c, inputs.vr, inputs.n, inputs.value));
                fmi2Status status = do_step(c, start + (k - 1) * step, step, fmi2True);
                if (status != fmi2OK) {
                    fprintf(stderr, "stopped: fmi2DoStep(%.17g, %.17g) returned status %d\n", start + (k - 1) * step,
                            step, (int)status);
                    return 3;
                }
            }
            if (outputs.n) CHECK(get_real(c, outputs.vr, outputs.n, values));
            printf("%d,%.17g", run, time);
            for (size_t i = 0; i < outputs.n; i++) printf(",%.17g", values[i]);
            printf("\n");
        }
        CHECK(terminate(c));
    }
    int (*served)(fmi2Component, unsigned long long *) = dlsym(library, "flexarm_loader_served");
    unsigned long long counts[3];
    if (served && served(c, counts))
        fprintf(stderr, "served by the loader: fmi2GetReal %llu, fmi2SetReal %llu, fmi2DoStep %llu\n", counts[0],
                counts[1], counts[2]);
    free_instance(c);
    return 0;
}
