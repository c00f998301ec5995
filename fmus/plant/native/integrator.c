/* ROS34PW2 integration of the flexible arm over one communication step, torque held.
 *
 * The C twin of the step loop in fmus/plant/integrator.py (same method, same coefficients, same error
 * control; see that module's docstring for the method). The plant calls it through ctypes when the
 * library is available and falls back to the Python loop otherwise.
 */
#include <math.h>
#include <string.h>

#include "arm_terms.h"
#include "integrator.h"

enum { H = 0, H_MIN = 1, STEPS = 2, REJECTED = 3 };

static const double GAMMA = 4.3586652150845900e-01;
static const double A[4][4] = {
    {0.0, 0.0, 0.0, 0.0},
    {8.7173304301691801e-01, 0.0, 0.0, 0.0},
    {8.4457060015369423e-01, -1.1299064236484185e-01, 0.0, 0.0},
    {0.0, 0.0, 1.0, 0.0}};
static const double G[4][4] = {
    {0.0, 0.0, 0.0, 0.0},
    {-8.7173304301691801e-01, 0.0, 0.0, 0.0},
    {-9.0338057013044082e-01, 5.4180672388095326e-02, 0.0, 0.0},
    {2.4212380706095346e-01, -1.2232505839045147e+00, 5.4526025533510214e-01, 0.0}};
static const double B[4] = {2.4212380706095346e-01, -1.2232505839045147e+00, 1.5452602553351020e+00,
                            4.3586652150845900e-01};
static const double B_EMBEDDED[4] = {3.7810903145819369e-01, -9.6042292212423178e-02, 5.0e-01,
                                     2.1793326075422950e-01};

/* Solve S out = b for symmetric positive definite S (n x n, row-major, overwritten by its factor). */
static int cholesky_solve(int n, double *S, const double *b, double *out) {
    for (int j = 0; j < n; j++) {
        double d = S[j * n + j];
        for (int k = 0; k < j; k++) d -= S[j * n + k] * S[j * n + k];
        if (!(d > 0.0)) return 0;
        d = sqrt(d);
        S[j * n + j] = d;
        for (int i = j + 1; i < n; i++) {
            double s = S[i * n + j];
            for (int k = 0; k < j; k++) s -= S[i * n + k] * S[j * n + k];
            S[i * n + j] = s / d;
        }
    }
    for (int i = 0; i < n; i++) {
        double s = b[i];
        for (int k = 0; k < i; k++) s -= S[i * n + k] * out[k];
        out[i] = s / S[i * n + i];
    }
    for (int i = n - 1; i >= 0; i--) {
        double s = out[i];
        for (int k = i + 1; k < n; k++) s -= S[k * n + i] * out[k];
        out[i] = s / S[i * n + i];
    }
    return 1;
}

/* M = M(q), F = B tau - C(q, v) v - D v - K q */
static void generalised_force(arm_terms_fn terms, int n, const double *q, const double *v, const double *tau,
                              const double *k, const double *dmp, const double *p, double *M, double *F) {
    terms(q, v, p, M, F);
    for (int i = 0; i < n; i++) F[i] = -F[i] - dmp[i] * v[i] - k[i] * q[i];
    F[0] += tau[0];
    F[1] += tau[1];
}

int flexarm_advance(int n1, int n2, double *x, const double *tau, double duration, double *control,
                    double rtol, double atol, const double *k, const double *dmp, const double *p) {
    arm_terms_fn terms = arm_terms_mass_and_bias(n1, n2);
    if (!terms) return FLEXARM_BAD_SIZE;
    const int n = 2 + n1 + n2, m = 2 * n;
    double M0[MAX_Q * MAX_Q], Mi[MAX_Q * MAX_Q], S[MAX_Q * MAX_Q];
    double F[MAX_Q], acc[MAX_Q], rhs[MAX_Q], kb[MAX_Q];
    double y[MAX_X], g[MAX_X], stages[4][MAX_X], x_new[MAX_X], state[MAX_X];
    memcpy(state, x, sizeof(double) * m);
    double t = 0.0;
    while (duration - t > 1e-15 * fmax(1.0, duration)) {
        const double h = fmin(control[H], duration - t), gh = GAMMA * h;
        generalised_force(terms, n, state, state + n, tau, k, dmp, p, M0, F);
        for (int s = 0; s < 4; s++) {
            if (s == 0) {
                for (int i = 0; i < n; i++) acc[i] = F[i]; /* M0 times the acceleration at the stage */
                for (int i = 0; i < m; i++) { y[i] = state[i]; g[i] = 0.0; }
            } else {
                for (int i = 0; i < m; i++) {
                    double ys = state[i], gs = 0.0;
                    for (int j = 0; j < s; j++) { ys += A[s][j] * stages[j][i]; gs += G[s][j] * stages[j][i]; }
                    y[i] = ys;
                    g[i] = gs;
                }
                generalised_force(terms, n, y, y + n, tau, k, dmp, p, Mi, F);
                if (!cholesky_solve(n, Mi, F, kb)) return FLEXARM_NOT_FINITE;
                for (int i = 0; i < n; i++) {
                    double s_ = 0.0;
                    for (int j = 0; j < n; j++) s_ += M0[i * n + j] * kb[j];
                    acc[i] = s_;
                }
            }
            /* r = h f(y_s) + h J g, then (I - gamma h J) k = r solved through S */
            for (int i = 0; i < n; i++) {
                const double r1 = h * (y[n + i] + g[n + i]);
                stages[s][i] = r1;
                rhs[i] = h * (acc[i] - k[i] * g[i] - dmp[i] * g[n + i]) - gh * k[i] * r1;
                for (int j = 0; j < n; j++) S[i * n + j] = M0[i * n + j];
                S[i * n + i] += gh * dmp[i] + gh * gh * k[i];
            }
            if (!cholesky_solve(n, S, rhs, kb)) return FLEXARM_NOT_FINITE;
            for (int i = 0; i < n; i++) { stages[s][i] += gh * kb[i]; stages[s][n + i] = kb[i]; }
        }
        double err = 0.0;
        for (int i = 0; i < m; i++) {
            double xi = state[i], ei = 0.0;
            for (int j = 0; j < 4; j++) { xi += B[j] * stages[j][i]; ei += (B[j] - B_EMBEDDED[j]) * stages[j][i]; }
            x_new[i] = xi;
            const double scale = atol + rtol * fmax(fabs(state[i]), fabs(xi));
            err += (ei / scale) * (ei / scale);
        }
        err = sqrt(err / m);
        if (!isfinite(err)) err = 1e10;
        const double factor = err > 0.0 ? fmin(4.0, fmax(0.2, 0.9 * pow(err, -1.0 / 3.0))) : 4.0;
        if (err <= 1.0) {
            t += h;
            memcpy(state, x_new, sizeof(double) * m);
            control[STEPS] += 1.0;
            if (h == control[H] || factor < 1.0) control[H] = h * factor; /* a shortened last step says nothing new */
        } else {
            control[REJECTED] += 1.0;
            control[H] = h * factor;
        }
        if (control[H] < control[H_MIN]) return FLEXARM_STEP_UNDERFLOW;
    }
    memcpy(x, state, sizeof(double) * m);
    return FLEXARM_OK;
}

int flexarm_mass_and_bias(int n1, int n2, const double *q, const double *qd, const double *p, double *M,
                          double *h) {
    arm_terms_fn terms = arm_terms_mass_and_bias(n1, n2);
    if (!terms) return FLEXARM_BAD_SIZE;
    terms(q, qd, p, M, h);
    return FLEXARM_OK;
}
