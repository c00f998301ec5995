/* The loop of Fig. 1 as one ODE in C: plant (eq. 1), NN controller (eq. 8-11) and trajectory together.
 *
 * The C twin of orchestration/engines/closed_loop.py (ClosedLoop); see that module for the equations, the
 * Filippov modes and the state s = [q, q_dot, z]. The trajectory is the TipTrajectory FMU's own C
 * (fmus/reference/native/trajectory.c), the law the controllers' (nn_laws.c). The integration loop built on
 * it is loop_integrator.c.
 */
#ifndef FLEXARM_CLOSED_LOOP_H
#define FLEXARM_CLOSED_LOOP_H

#include "arm_terms.h"
#include "nn_laws.h"
#include "trajectory.h"

#define CL_JOINTS 2
#define CL_MAX_Q 10
#define CL_MAX_MODES 4

/* Everything the right-hand side needs; the arrays are owned by the caller. */
typedef struct {
    /* plant, eq. 1: M(q) q_ddot + C(q, q_dot) q_dot + D q_dot + K q = B tau */
    int n1, n2;                 /* assumed modes of links 1 and 2; n_q = 2 + n1 + n2 */
    arm_terms_fn mass_and_bias; /* the generated M(q) and C(q, q_dot) q_dot (the plant library's arm_terms.c) */
    const double *terms;        /* their parameters */
    const double *stiffness;    /* diagonal of K (n_q) */
    const double *damping;      /* diagonal of D (n_q) */
    const double *output;       /* y = output q, 2 x n_q row-major (section 3's redefined output) */
    const double *tip;          /* d = tip q, the tip deflections, 2 x n_q */
    const double *tip_slope;    /* slope of link 1's tip = tip_slope q (n_q) */
    double length[CL_JOINTS];
    double alpha;
    double divergence_ratio;    /* the plant's rule: |d_i| / l_i above it ends the run */
    /* controller */
    nn_law law;
    int switching;              /* 1: the torque's term gains_i sgn(e_i) is held per mode (Filippov) */
    double gains[CL_JOINTS];
    double sliding_omega;       /* Baumgarte rate of a sliding constraint */
    /* trajectory */
    flexarm_trajectory trajectory;
    double left_limit;          /* the trajectory is evaluated at t >= left_limit as at its left limit; +inf: never */
} cl_loop;

/* The treatment of the switching term per joint: sign held (signs[i] = +-1) or sliding on e_i = 0. */
typedef struct {
    double signs[CL_JOINTS];
    int sliding[CL_JOINTS];
} cl_mode;

int cl_n_q(const cl_loop *loop);
int cl_n_states(const cl_loop *loop);
int cl_work_size(const cl_loop *loop);

/* y_d, y_d_dot, y_d_ddot at t (2 each, in that order), at the left limit when `limited` and t >= left_limit */
void cl_desired(const cl_loop *loop, double t, int limited, double *desired);

/* tau, q_ddot, tau - g (the switching term's part of the torque) and, when dz is not null, dz/dt under mode
 * (ClosedLoop._equivalent); 0, or -1 when an inertia solve fails. */
int cl_equivalent(const cl_loop *loop, double t, const double *s, const cl_mode *mode, int limited, double *tau,
                  double *qdd, double *switched, double *dz, double *work);

/* ds/dt under mode (ClosedLoop.derivative); 0 or -1 */
int cl_derivative(const cl_loop *loop, double t, const double *s, const cl_mode *mode, double *ds, double *work);

/* e = y_d - y (trajectory at its left limit when `limited`) */
void cl_errors(const cl_loop *loop, double t, const double *q, int limited, double *e);

/* per joint: how far a sliding joint's equivalent torque lies inside the switching term's range, +inf for
 * the others (ClosedLoop.sliding_margins) */
void cl_sliding_margins(const cl_loop *loop, double t, const double *s, const cl_mode *mode, int limited,
                        double *margins, double *work);

/* the functions that stay >= 0 while mode holds (ClosedLoop.switching_functions) */
void cl_switching_functions(const cl_loop *loop, double t, const double *s, const cl_mode *mode, double *values,
                            double *work);

/* 1 when s has left the plant's sane range (non-finite, or |d_i| / l_i > divergence_ratio), else 0 */
int cl_diverged(const cl_loop *loop, const double *s);

/* the recorded signals at (t, s) in the order of native_loop.SIGNALS (ClosedLoop._signals) */
int cl_n_signals(void);
void cl_signals(const cl_loop *loop, double t, const double *s, const cl_mode *mode, double *out, double *work);

#endif
