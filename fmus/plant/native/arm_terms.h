/* Closed-form inertia and Coriolis terms of the flexible arm (generated in arm_terms.c). */
#ifndef FLEXARM_ARM_TERMS_H
#define FLEXARM_ARM_TERMS_H

/* Fill M (n x n, row-major) with M(q) and h (n) with C(q, qd) qd; n = 2 + N1 + N2. */
typedef void (*arm_terms_fn)(const double *q, const double *qd, const double *p, double *M, double *h);

/* The terms for N1 = n1, N2 = n2 modes (1..4 each), or 0. */
arm_terms_fn arm_terms_mass_and_bias(int n1, int n2);

#endif
