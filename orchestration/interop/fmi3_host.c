/*
 * fmi3_host.c - a minimal FMI 3.0 co-simulation host in C, the FMI 3.0 twin of fmi_host.c: it checks that
 * our FMI 3.0 FMUs run in a process without Python (their loader, fmus/loader/flexarm_loader3.c, loads
 * libpython itself); `flexarm check` and the tests run it.
 *
 * usage: fmi3_host UNZIP_DIR MODEL_IDENTIFIER TOKEN START STEP N_STEPS RUNS INPUTS OUTPUTS [REJECTED]
 *   INPUTS    Float64 arrays set whole before every step, "vr=v1:v2:...,vr=v1" ("-" for none)
 *   OUTPUTS   Float64 elements read after initialization and after every step, "vr:position:size,..."
 *             (array value reference, 0-based position in it, number of values of the array)
 *   REJECTED  Float64 arrays that must be refused with fmi3Error after initialization, as INPUTS
 * The run (instantiate, initialize, steps) is repeated RUNS times, with fmi3Reset in between.
 * Prints "run,time,<output>..." as CSV on stdout; the FMU is instantiated with logging on and its
 * messages go to stderr as "[instance|status|category] message".
 * A step that does not return fmi3OK (an FMU that discards a step whose state left its range, or fails)
 * ends the host: it prints "stopped: fmi3DoStep(T, H) returned status S" on stderr, after the rows of
 * the steps before.
 * With FLEXARM_HOST_EARLY_RETURN=1 in the environment the FMU is instantiated with earlyReturnAllowed;
 * a step that returns early (the plant stopping where the arm diverges) ends the host too, after the
 * row at the time it returned at: "stopped: fmi3DoStep(T, H) returned early at L (terminateSimulation
 * = B)" on stderr, L being lastSuccessfulTime.
 * Exit status: 0 on success, 1 on another failed call, 2 on bad usage, 3 when a step stopped the host.
 */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "c_host_common.h"
#include "fmi3FunctionTypes.h"

#define MAX_ITEMS 256
#define MAX_VALUES 4096

/* Float64 arrays, each whole: value reference and its values (INPUTS, REJECTED). */
typedef struct {
    size_t n, n_values;
    fmi3ValueReference vr[MAX_ITEMS];
    size_t first[MAX_ITEMS], count[MAX_ITEMS]; /* the values of array i: value[first[i] .. + count[i]] */
    fmi3Float64 value[MAX_VALUES];
} Arrays;

/* Float64 elements (OUTPUTS). */
typedef struct {
    size_t n;
    fmi3ValueReference vr[MAX_ITEMS];
    size_t position[MAX_ITEMS], size[MAX_ITEMS];
} Elements;

static void log_message(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message) {
    (void)env;
    fprintf(stderr, "[host|%d|%s] %s\n", (int)status, category ? category : "", message ? message : "");
}

/* Parses "vr=v:v,..." into `out`; returns 0 on a syntax error. */
static int parse_arrays(const char *text, Arrays *out) {
    out->n = out->n_values = 0;
    if (strcmp(text, "-") == 0) return 1;
    const char *p = text;
    while (*p) {
        char *end;
        if (out->n == MAX_ITEMS) return 0;
        out->vr[out->n] = (fmi3ValueReference)strtoul(p, &end, 10);
        if (end == p || *end != '=') return 0;
        p = end + 1;
        out->first[out->n] = out->n_values;
        do {
            if (out->n_values == MAX_VALUES) return 0;
            out->value[out->n_values++] = strtod(p, &end);
            if (end == p) return 0;
            p = end;
        } while (*p == ':' && *++p);
        out->count[out->n] = out->n_values - out->first[out->n];
        out->n++;
        if (*p == ',') p++;
        else if (*p) return 0;
    }
    return 1;
}

/* Parses "vr:position:size,..." into `out`; returns 0 on a syntax error. */
static int parse_elements(const char *text, Elements *out) {
    out->n = 0;
    if (strcmp(text, "-") == 0) return 1;
    const char *p = text;
    while (*p) {
        char *end;
        unsigned long fields[3];
        if (out->n == MAX_ITEMS) return 0;
        for (int k = 0; k < 3; k++) {
            fields[k] = strtoul(p, &end, 10);
            if (end == p || (k < 2 && *end != ':')) return 0;
            p = k < 2 ? end + 1 : end;
        }
        if (fields[1] >= fields[2] || fields[2] > MAX_VALUES) return 0;
        out->vr[out->n] = (fmi3ValueReference)fields[0];
        out->position[out->n] = fields[1];
        out->size[out->n] = fields[2];
        out->n++;
        if (*p == ',') p++;
        else if (*p) return 0;
    }
    return 1;
}

int main(int argc, char **argv) {
    RunSettings settings;
    if (!read_settings(argc, argv, "TOKEN", &settings)) return 2;
    const double start = settings.start, step = settings.step;
    static Arrays inputs, rejected;
    static Elements outputs;
    if (!parse_arrays(argv[8], &inputs) || !parse_elements(argv[9], &outputs) ||
        (argc == 11 && !parse_arrays(argv[10], &rejected))) {
        fprintf(stderr, "malformed variable list\n");
        return 2;
    }

    char resources[4096];
    snprintf(resources, sizeof resources, "%s/resources/", settings.unzip_dir);
    void *library = open_fmu_library(&settings, "x86_64-linux");
    if (!library) return 1;
    fmi3InstantiateCoSimulationTYPE *instantiate = symbol(library, "fmi3InstantiateCoSimulation");
    fmi3FreeInstanceTYPE *free_instance = symbol(library, "fmi3FreeInstance");
    fmi3EnterInitializationModeTYPE *enter = symbol(library, "fmi3EnterInitializationMode");
    fmi3ExitInitializationModeTYPE *leave = symbol(library, "fmi3ExitInitializationMode");
    fmi3SetFloat64TYPE *set_float64 = symbol(library, "fmi3SetFloat64");
    fmi3GetFloat64TYPE *get_float64 = symbol(library, "fmi3GetFloat64");
    fmi3DoStepTYPE *do_step = symbol(library, "fmi3DoStep");
    fmi3ResetTYPE *reset = symbol(library, "fmi3Reset");
    fmi3TerminateTYPE *terminate = symbol(library, "fmi3Terminate");

    const char *early_setting = getenv("FLEXARM_HOST_EARLY_RETURN");
    const fmi3Boolean early_return_allowed = early_setting && strcmp(early_setting, "1") == 0;
    fmi3Instance c = instantiate("host", settings.token, resources, fmi3False, fmi3True, fmi3False,
                                 early_return_allowed, NULL, 0, NULL, log_message, NULL);
    if (!c) {
        fprintf(stderr, "fmi3InstantiateCoSimulation failed\n");
        return 1;
    }
    static fmi3Float64 values[MAX_VALUES];
    printf("run,time");
    for (size_t i = 0; i < outputs.n; i++) printf(",%u:%zu", outputs.vr[i], outputs.position[i]);
    printf("\n");
    for (int run = 0; run < settings.runs; run++) {
        if (run > 0) CHECK(reset(c));
        CHECK(enter(c, fmi3False, 0.0, start, fmi3False, 0.0));
        CHECK(leave(c));
        for (size_t i = 0; i < rejected.n; i++) {
            fmi3Status status = set_float64(c, &rejected.vr[i], 1, &rejected.value[rejected.first[i]],
                                            rejected.count[i]);
            if (status != fmi3Error) {
                fprintf(stderr, "setting %u to %g ... returned %d, not fmi3Error\n", rejected.vr[i],
                        rejected.value[rejected.first[i]], (int)status);
                return 1;
            }
        }
        int returned_early = 0;
        for (int k = 0; k <= settings.n_steps && !returned_early; k++) {
            double time = start + k * step;
            if (k > 0) {
                for (size_t i = 0; i < inputs.n; i++)
                    CHECK(set_float64(c, &inputs.vr[i], 1, &inputs.value[inputs.first[i]], inputs.count[i]));
                fmi3Boolean event, stop, early;
                fmi3Float64 last;
                fmi3Status status = do_step(c, start + (k - 1) * step, step, fmi3True, &event, &stop, &early, &last);
                if (status != fmi3OK) {
                    fprintf(stderr, "stopped: fmi3DoStep(%.17g, %.17g) returned status %d\n", start + (k - 1) * step,
                            step, (int)status);
                    return 3;
                }
                if (early) {
                    fprintf(stderr, "stopped: fmi3DoStep(%.17g, %.17g) returned early at %.17g (terminateSimulation = %d)\n",
                            start + (k - 1) * step, step, last, (int)stop);
                    time = last;
                    returned_early = 1;
                }
            }
            printf("%d,%.17g", run, time);
            for (size_t i = 0; i < outputs.n; i++) {
                CHECK(get_float64(c, &outputs.vr[i], 1, values, outputs.size[i]));
                printf(",%.17g", values[outputs.position[i]]);
            }
            printf("\n");
        }
        if (returned_early) {
            CHECK(terminate(c));
            free_instance(c);
            return 3;
        }
        CHECK(terminate(c));
    }
    free_instance(c);
    return 0;
}
