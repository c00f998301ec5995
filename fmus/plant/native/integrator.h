/* ROS34PW2 integration of the flexible arm over one communication step (integrator.c). */
#ifndef FLEXARM_INTEGRATOR_H
#define FLEXARM_INTEGRATOR_H

#define MAX_Q 10          /* generalised coordinates: 2 joints + up to 4 modes per link */
#define MAX_X (2 * MAX_Q) /* the state [q, qdot] */

enum { FLEXARM_OK = 0, FLEXARM_STEP_UNDERFLOW = 1, FLEXARM_NOT_FINITE = 2, FLEXARM_BAD_SIZE = 3 };

/* Integrate x (2 n, n = 2 + n1 + n2) over `duration` with the torque `tau` held; `control` = [h, h_min,
 * accepted steps, rejected steps] carries the step size between calls. x is updated only on success. */
int flexarm_advance(int n1, int n2, double *x, const double *tau, double duration, double *control,
                    double rtol, double atol, const double *k, const double *dmp, const double *p);

#endif
