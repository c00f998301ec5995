/* The loop of Fig. 1 as one ODE in C (see closed_loop.h): the C twin of engines/closed_loop.py.
 *
 * State s = [q, q_dot, z] (n_q, n_q, the controller's weights). One evaluation: the trajectory, the errors
 * e = y_d - C q, e_dot = y_d_dot - C q_dot (eq. 6, 7), the network and its tuning law (nn_laws.c), the torque
 * and the arm's accelerations from eq. 1 with M(q) and C(q, q_dot) q_dot from the generated terms.
 */
#include <math.h>
#include <string.h>

#include "closed_loop.h"

int cl_n_q(const cl_loop *loop) { return 2 + loop->n1 + loop->n2; }

int cl_n_states(const cl_loop *loop) { return 2 * cl_n_q(loop) + nn_n_states(loop->law.h); }

int cl_work_size(const cl_loop *loop) { return nn_work_size(loop->law.h); }

/* ---- trajectory (fmus/reference/native/trajectory.c) ---------------------------------------------------- */
void cl_desired(const cl_loop *loop, double t, int limited, double *desired) {
    if (limited && t >= loop->left_limit) t = nextafter(loop->left_limit, -INFINITY);
    flexarm_trajectory_evaluate(&loop->trajectory, t, desired);
}

/* ---- small dense algebra --------------------------------------------------------------------------------- */
/* out (2) = A (2 x n, row-major) v */
static void times_vector(const double *A, int n, const double *v, double *out) {
    for (int i = 0; i < CL_JOINTS; i++) {
        double sum = 0.0;
        for (int k = 0; k < n; k++) sum += A[i * n + k] * v[k];
        out[i] = sum;
    }
}

/* Solve A X = B in place (A n x n, B n x m, row-major; X overwrites B) by Gaussian elimination with partial
 * pivoting, the method of numpy.linalg.solve; 0, or -1 for a singular or non-finite A. */
static int solve(int n, double *A, int m, double *B) {
    for (int c = 0; c < n; c++) {
        int pivot = c;
        for (int r = c + 1; r < n; r++)
            if (fabs(A[r * n + c]) > fabs(A[pivot * n + c])) pivot = r;
        if (!(A[pivot * n + c] != 0.0) || !isfinite(A[pivot * n + c])) return -1;
        if (pivot != c) {
            for (int k = 0; k < n; k++) { double x = A[c * n + k]; A[c * n + k] = A[pivot * n + k]; A[pivot * n + k] = x; }
            for (int k = 0; k < m; k++) { double x = B[c * m + k]; B[c * m + k] = B[pivot * m + k]; B[pivot * m + k] = x; }
        }
        for (int r = c + 1; r < n; r++) {
            const double f = A[r * n + c] / A[c * n + c];
            for (int k = c + 1; k < n; k++) A[r * n + k] -= f * A[c * n + k];
            for (int k = 0; k < m; k++) B[r * m + k] -= f * B[c * m + k];
        }
    }
    for (int c = n - 1; c >= 0; c--)
        for (int k = 0; k < m; k++) {
            double x = B[c * m + k];
            for (int j = c + 1; j < n; j++) x -= A[c * n + j] * B[j * m + k];
            B[c * m + k] = x / A[c * n + c];
        }
    return 0;
}

/* NaN-propagating min, like numpy.minimum */
static double min_nan(double a, double b) { return (a < b || a != a) ? a : b; }

/* ---- the closed loop --------------------------------------------------------------------------------- */
void cl_errors(const cl_loop *loop, double t, const double *q, int limited, double *e) {
    double desired[3 * CL_JOINTS], y[CL_JOINTS];
    cl_desired(loop, t, limited, desired);
    times_vector(loop->output, cl_n_q(loop), q, y);
    for (int i = 0; i < CL_JOINTS; i++) e[i] = desired[i] - y[i];
}

int cl_equivalent(const cl_loop *loop, double t, const double *s, const cl_mode *mode, int limited, double *tau,
                  double *qdd, double *switched, double *dz, double *work) {
    const int n = cl_n_q(loop);
    const double *q = s, *qd = s + n, *z = s + 2 * n;
    double desired[3 * CL_JOINTS], in[NN_CONTROLLER_INPUTS], y[CL_JOINTS], y_dot[CL_JOINTS], g[CL_JOINTS];
    cl_desired(loop, t, limited, desired);
    times_vector(loop->output, n, q, y);
    times_vector(loop->output, n, qd, y_dot);
    for (int i = 0; i < CL_JOINTS; i++) {
        in[i] = desired[i] - y[i];                                   /* e = y_d - y (eq. 6) */
        in[CL_JOINTS + i] = desired[CL_JOINTS + i] - y_dot[i];       /* e_dot (eq. 7) */
    }
    memcpy(in + 2 * CL_JOINTS, desired, sizeof(double) * 3 * CL_JOINTS);
    if (loop->switching) {        /* g + Kp sigma_i with the sign sigma_i held by the mode (eq. 8) */
        nn_network_and_derivative(&loop->law, z, in, g, dz, work);
        for (int i = 0; i < CL_JOINTS; i++) tau[i] = nn_limited(&loop->law, g[i] + loop->gains[i] * mode->signs[i]);
    } else {
        nn_torque_and_derivative(&loop->law, z, in, tau, dz, work);
        g[0] = g[1] = 0.0;        /* unused: a smooth law has no switching part */
    }
    /* eq. 1: M q_ddot = B tau + f, f = -C(q, q_dot) q_dot - D q_dot - K q, B = [I_2; 0] */
    double M[CL_MAX_Q * CL_MAX_Q], bias[CL_MAX_Q], X[CL_MAX_Q * 3];
    loop->mass_and_bias(q, qd, loop->terms, M, bias);
    const int sliding = mode->sliding[0] || mode->sliding[1];
    for (int k = 0; k < n; k++) {
        const double f = -bias[k] - loop->damping[k] * qd[k] - loop->stiffness[k] * q[k];
        if (sliding) {
            X[k * 3] = f;
            X[k * 3 + 1] = k == 0 ? 1.0 : 0.0;
            X[k * 3 + 2] = k == 1 ? 1.0 : 0.0;
        } else {
            X[k] = f + (k < CL_JOINTS ? tau[k] : 0.0);
        }
    }
    if (!sliding) {
        if (solve(n, M, 1, X)) return -1;
        memcpy(qdd, X, sizeof(double) * n);
    } else {
        /* q_ddot = a0 + M^-1 B tau and d2y/dt2 = C q_ddot = P tau + r, P = C M^-1 B, r = C a0; a sliding
         * joint's torque makes d2y_i/dt2 = y_d_ddot_i + 2 omega e_dot_i + omega^2 e_i */
        if (solve(n, M, 3, X)) return -1;
        double P[4] = {0.0, 0.0, 0.0, 0.0}, r[CL_JOINTS] = {0.0, 0.0}, target[CL_JOINTS];
        for (int i = 0; i < CL_JOINTS; i++) {
            for (int k = 0; k < n; k++) {
                const double c = loop->output[i * n + k];
                r[i] += c * X[k * 3];
                P[i * 2] += c * X[k * 3 + 1];
                P[i * 2 + 1] += c * X[k * 3 + 2];
            }
            const double w = loop->sliding_omega;
            target[i] = desired[2 * CL_JOINTS + i] + 2.0 * w * in[CL_JOINTS + i] + w * w * in[i];
        }
        if (mode->sliding[0] && mode->sliding[1]) {
            double rhs[CL_JOINTS] = {target[0] - r[0], target[1] - r[1]};
            if (solve(CL_JOINTS, P, 1, rhs)) return -1;
            tau[0] = rhs[0];
            tau[1] = rhs[1];
        } else {
            const int i = mode->sliding[0] ? 0 : 1, j = 1 - i;
            tau[i] = (target[i] - r[i] - P[i * 2 + j] * tau[j]) / P[i * 2 + i];
        }
        for (int k = 0; k < n; k++) qdd[k] = X[k * 3] + (X[k * 3 + 1] * tau[0] + X[k * 3 + 2] * tau[1]);
    }
    for (int i = 0; i < CL_JOINTS; i++) switched[i] = tau[i] - g[i];
    return 0;
}

int cl_derivative(const cl_loop *loop, double t, const double *s, const cl_mode *mode, double *ds, double *work) {
    const int n = cl_n_q(loop);
    double tau[CL_JOINTS], switched[CL_JOINTS];
    memcpy(ds, s + n, sizeof(double) * n);
    return cl_equivalent(loop, t, s, mode, 1, tau, ds + n, switched, ds + 2 * n, work);
}

void cl_sliding_margins(const cl_loop *loop, double t, const double *s, const cl_mode *mode, int limited,
                        double *margins, double *work) {
    double tau[CL_JOINTS], qdd[CL_MAX_Q], switched[CL_JOINTS];
    const int failed = cl_equivalent(loop, t, s, mode, limited, tau, qdd, switched, NULL, work);
    for (int i = 0; i < CL_JOINTS; i++) {
        if (!mode->sliding[i]) {
            margins[i] = INFINITY;
            continue;
        }
        const double g = tau[i] - switched[i];      /* the network output, as ClosedLoop recovers it */
        const double low = nn_limited(&loop->law, g - loop->gains[i]), high = nn_limited(&loop->law, g + loop->gains[i]);
        margins[i] = failed ? NAN : min_nan(tau[i] - low, high - tau[i]);
    }
}

void cl_switching_functions(const cl_loop *loop, double t, const double *s, const cl_mode *mode, double *values,
                            double *work) {
    double e[CL_JOINTS];
    cl_errors(loop, t, s, 1, e);
    for (int i = 0; i < CL_JOINTS; i++) values[i] = mode->signs[i] * e[i];
    if (mode->sliding[0] || mode->sliding[1]) {
        double margins[CL_JOINTS];
        cl_sliding_margins(loop, t, s, mode, 1, margins, work);
        for (int i = 0; i < CL_JOINTS; i++)
            if (mode->sliding[i]) values[i] = margins[i];
    }
}

int cl_diverged(const cl_loop *loop, const double *s) {
    const int n = cl_n_states(loop), n_q = cl_n_q(loop);
    for (int k = 0; k < n; k++)
        if (!isfinite(s[k])) return 1;
    double d[CL_JOINTS];
    times_vector(loop->tip, n_q, s, d);
    for (int i = 0; i < CL_JOINTS; i++)
        if (fabs(d[i]) / loop->length[i] > loop->divergence_ratio) return 1;
    return 0;
}

/* ---- recorded signals (ClosedLoop._signals: the trajectory's, the controller's and ArmModel.outputs) -------
 * order: y_d, y_d_dot, y_d_ddot | tau, e, W_norm, V_norm | theta, theta_dot, delta (2 x 4), delta_dot (2 x 4),
 * d, d_dot, y, y_dot, y_tip, tip_x, tip_y, deflection_ratio, energy */
#define CL_N_SIGNALS (6 + 6 + 4 + 2 * 2 * CL_MAX_MODES + 10 + 2 + 2 + 1)

int cl_n_signals(void) { return CL_N_SIGNALS; }

void cl_signals(const cl_loop *loop, double t, const double *s, const cl_mode *mode, double *out, double *work) {
    const int n = cl_n_q(loop), n_w = (loop->law.h + 1) * NN_JOINTS, n_z = nn_n_states(loop->law.h);
    const double *q = s, *qd = s + n, *z = s + 2 * n;
    double *o = out, qdd[CL_MAX_Q], switched[CL_JOINTS], d[CL_JOINTS], d_dot[CL_JOINTS], M[CL_MAX_Q * CL_MAX_Q],
        bias[CL_MAX_Q];
    cl_desired(loop, t, 0, o);                                   /* the trajectory at t itself */
    const double *y_d = o;
    o += 3 * CL_JOINTS;
    if (cl_equivalent(loop, t, s, mode, 0, o, qdd, switched, NULL, work)) o[0] = o[1] = NAN;   /* tau */
    times_vector(loop->tip, n, q, d);
    times_vector(loop->tip, n, qd, d_dot);
    double y[CL_JOINTS], y_dot[CL_JOINTS], ww = 0.0, vv = 0.0;
    for (int i = 0; i < CL_JOINTS; i++) {
        y[i] = q[i] + loop->alpha * d[i] / loop->length[i];
        y_dot[i] = qd[i] + loop->alpha * d_dot[i] / loop->length[i];
        o[CL_JOINTS + i] = y_d[i] - y[i];                        /* e */
    }
    for (int k = 0; k < n_w; k++) ww += z[k] * z[k];
    for (int k = n_w; k < n_z; k++) vv += z[k] * z[k];
    o[4] = sqrt(ww);
    o[5] = sqrt(vv);
    o += 6;
    for (int i = 0; i < CL_JOINTS; i++) { o[i] = q[i]; o[CL_JOINTS + i] = qd[i]; }
    o += 2 * CL_JOINTS;
    memset(o, 0, sizeof(double) * 4 * CL_MAX_MODES);            /* delta, delta_dot: zero beyond N_i */
    for (int k = 0; k < loop->n1; k++) { o[k] = q[2 + k]; o[2 * CL_MAX_MODES + k] = qd[2 + k]; }
    for (int k = 0; k < loop->n2; k++) {
        o[CL_MAX_MODES + k] = q[2 + loop->n1 + k];
        o[3 * CL_MAX_MODES + k] = qd[2 + loop->n1 + k];
    }
    o += 4 * CL_MAX_MODES;
    const double *l = loop->length;
    double s1 = 0.0;
    for (int k = 0; k < n; k++) s1 += loop->tip_slope[k] * q[k];
    const double a1 = q[0], a2 = q[0] + s1 + q[1];
    for (int i = 0; i < CL_JOINTS; i++) {
        o[i] = d[i];
        o[2 + i] = d_dot[i];
        o[4 + i] = y[i];
        o[6 + i] = y_dot[i];
        o[8 + i] = q[i] + d[i] / l[i];                           /* y_tip */
        o[12 + i] = fabs(d[i]) / l[i];                           /* deflection_ratio */
    }
    o[10] = l[0] * cos(a1) - d[0] * sin(a1) + l[1] * cos(a2) - d[1] * sin(a2);   /* tip_x */
    o[11] = l[0] * sin(a1) + d[0] * cos(a1) + l[1] * sin(a2) + d[1] * cos(a2);   /* tip_y */
    /* energy: kinetic 1/2 q_dot^T M q_dot plus elastic 1/2 q^T K q */
    static const double rest[CL_MAX_Q] = {0.0};
    loop->mass_and_bias(q, rest, loop->terms, M, bias);
    double kinetic = 0.0, elastic = 0.0;
    for (int i = 0; i < n; i++) {
        double row = 0.0;
        for (int k = 0; k < n; k++) row += M[i * n + k] * qd[k];
        kinetic += qd[i] * row;
        elastic += q[i] * (loop->stiffness[i] * q[i]);
    }
    o[14] = 0.5 * kinetic + 0.5 * elastic;
}
