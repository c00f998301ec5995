/*
 * c_host_common.h - what the C test hosts fmi_host.c (FMI 2.0) and fmi3_host.c (FMI 3.0) share: the
 * FMU's functions looked up by name, calls that must succeed, and the start of a run's settings.
 * Static functions and macros, for the host that includes this header.
 */
#ifndef C_HOST_COMMON_H
#define C_HOST_COMMON_H

#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>

/* The function `name` of the FMU's library; ends the host (status 1) if it is missing. */
static void *symbol(void *library, const char *name) {
    void *f = dlsym(library, name);
    if (!f) {
        fprintf(stderr, "missing symbol %s\n", name);
        exit(1);
    }
    return f;
}

/* Calls `call`, an FMI function whose status 0 is OK in both versions; on any other status the host
 * says which call returned what and main returns 1. */
#define CHECK(call)                                                               \
    do {                                                                          \
        int status_ = (int)(call);                                                \
        if (status_ != 0) {                                                       \
            fprintf(stderr, "%s returned status %d\n", #call, status_);           \
            return 1;                                                             \
        }                                                                         \
    } while (0)

/* The arguments both hosts take before their variable lists (see their header comments). */
typedef struct {
    const char *unzip_dir, *model, *token;
    double start, step;
    int n_steps, runs;
} RunSettings;

/* The settings of argv, or 0 with the usage on stderr when the number of arguments is wrong. */
static int read_settings(int argc, char **argv, const char *token_name, RunSettings *settings) {
    if (argc < 10 || argc > 11) {
        fprintf(stderr, "usage: %s UNZIP_DIR MODEL %s START STEP N_STEPS RUNS INPUTS OUTPUTS [REJECTED]\n", argv[0],
                token_name);
        return 0;
    }
    settings->unzip_dir = argv[1];
    settings->model = argv[2];
    settings->token = argv[3];
    settings->start = atof(argv[4]);
    settings->step = atof(argv[5]);
    settings->n_steps = atoi(argv[6]);
    settings->runs = atoi(argv[7]);
    return 1;
}

/* dlopen of the FMU's library <unzip_dir>/binaries/<platform>/<model>.so; NULL, said on stderr, if it fails. */
static void *open_fmu_library(const RunSettings *settings, const char *platform) {
    char path[4096];
    snprintf(path, sizeof path, "%s/binaries/%s/%s.so", settings->unzip_dir, platform, settings->model);
    void *library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!library) fprintf(stderr, "cannot load %s: %s\n", path, dlerror());
    return library;
}

#endif
