/*
 * flexarm_shared.h - the block a Python slave shares with its FMU's loader (fmus/base/fast_path.py,
 * SharedBlock, is the same struct; FLEXARM_SHARED_VERSION its layout's version). The FMI 2.0 loader
 * (flexarm_loader.c, whose header comment describes the fast path and the FMU states it keeps) serves
 * calls from it; the FMI 3.0 loader (flexarm_loader3.c) writes the start time into it.
 */
#ifndef FLEXARM_SHARED_H
#define FLEXARM_SHARED_H

#include <stddef.h>
#include <stdint.h>

#define FLEXARM_SHARED_VERSION 2

/* One part of an FMU state that changes without Python (the time, the Real buffer, an array a native
 * step changes in place): where it lives, its length, and where it lies in the serialized snapshot. */
typedef struct {
    void *address;
    size_t size;   /* bytes */
    size_t offset; /* of its bytes in the snapshot */
} flexarm_state_part;

typedef struct {
    uint32_t version;             /* FLEXARM_SHARED_VERSION */
    int32_t stepping;             /* nonzero while the slave is in Step Mode and the tables below exist */
    double time;                  /* the slave's time (its only copy) */
    double time_rtol, time_atol;  /* a step's communication point must be within these of `time` */
    size_t n_vr;                  /* FMI 2.0 value references 0 .. n_vr - 1 */
    double *const *real;          /* per value reference: address of its Real value in the slave's buffer */
    const uint8_t *role;          /* per value reference: role (0: not served) */
    const double *low, *high;     /* per value reference: the bounds of a value set (+-inf when none) */
    int (*step)(void *context, double h); /* the whole step, 0 when taken; NULL: Python steps */
    void *step_context;
    int (*refresh)(void *context); /* brings the computed outputs up to date, 0 on success */
    void *refresh_context;
    /* the parts of the snapshot Python made last (fmu_state.py), written by Python as it makes one;
     * 0: the loader leaves FMU states to Python */
    size_t n_parts;
    const flexarm_state_part *parts;
    void (*restored)(void *context); /* after the loader restored the parts: what Python's restore does
                                      * to the native context (e.g. forget a cached output); NULL: nothing */
    void *restored_context;
} flexarm_shared;

/* Whether a block a slave hands its loader while it is constructed (flexarm_loader_attach) is one of
 * this layout: present, of this size and version. */
static inline int flexarm_shared_fits(const flexarm_shared *shared, size_t size) {
    return shared && size == sizeof *shared && shared->version == FLEXARM_SHARED_VERSION;
}

#endif
