/*
 * fmi2_port.h - one FMI 2.0 co-simulation instance as the masters' C steps see it (gauss_seidel.c,
 * implicit_step.c): the addresses of its own fmi2 functions, taken from the library fmpy loaded, and
 * the buffers of its `master.Port` (orchestration/cosim/native_steps.py, `Fmi2Port`, is the ctypes
 * twin of `fmi2_port`).
 */
#ifndef FLEXARM_FMI2_PORT_H
#define FLEXARM_FMI2_PORT_H

#include <stddef.h>

typedef int (*set_real_fn)(void *component, const unsigned int vr[], size_t nvr, const double value[]);
typedef int (*get_real_fn)(void *component, const unsigned int vr[], size_t nvr, double value[]);
typedef int (*do_step_fn)(void *component, double t, double h, int no_set_fmu_state_prior);
typedef int (*get_state_fn)(void *component, void **state);
typedef int (*set_state_fn)(void *component, void *state);
typedef int (*free_state_fn)(void *component, void **state);

/* A status above this ends a step (fmi2Discard, fmi2Error, fmi2Fatal). */
#define FMI2_WARNING 1

/* The instance's inputs are set from the output row, its outputs got into its slice of the row. */
typedef struct {
    void *component;
    set_real_fn set_real;
    get_real_fn get_real;
    do_step_fn do_step;
    size_t n_in;
    const unsigned int *in_vr;
    double *in_buf;
    const long *feeds;          /* row position of each input */
    size_t n_out;
    const unsigned int *out_vr;
    long offset;                /* row position of the first output */
    int no_set_fmu_state_prior;
} fmi2_port;

#endif
