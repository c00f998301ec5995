/* The NN tip controllers' hot path in C: network, tuning laws, rate bound and the RK4 substep loop.
 *
 * The C twin of fmus/controller/laws.py and integrator.py (same equations, same operation order where it
 * matters, same substep rule; see those modules' docstrings). Both laws share one structure, written in
 * terms of a training signal q:
 *
 *   tau   = W^T sigma_hat(V^T x) + robust term
 *   W_dot = Gamma_W (sigma_hat - sigma_hat' V^T x) q^T - leak_W W
 *   V_dot = Gamma_V x (sigma_hat'^T W q)^T             - leak_V V
 *
 * proposed law: q = e, robust term Kp sgn(e) (eq. 8), no leakage (eq. 9, 10);
 * Lewis's law:  q = r = e_dot + Lambda e, robust term Kv r - v, v = -Kz (||Z||_F + Zm) r,
 *               leak_W = kappa F ||r||, leak_V = kappa G ||r|| (eq. 11 and the laws after it).
 */
#include <math.h>
#include <string.h>

#include "nn_laws.h"

/* workspace layout: x (11), a = V^T x, s = sigma(a), ds = diag of sigma_hat', wq = W_1 q (h each),
 * then the five RK4 vectors of nn_integrate_weights (n_states each) */
enum { WORK_X = 0, WORK_A = NN_INPUTS };

int nn_n_states(int h) { return (h + 1) * NN_JOINTS + NN_INPUTS * h; }

int nn_work_size(int h) { return NN_INPUTS + 4 * h + 5 * nn_n_states(h); }

/* x = [1, e, e_dot, y_d, y_d_dot, y_d_ddot] (section 5) */
static void nn_input(const double *in, double *x) {
    x[0] = 1.0;
    memcpy(x + 1, in, sizeof(double) * NN_CONTROLLER_INPUTS);
}

/* the training signal: e for the proposed law, r = e_dot + Lambda e for Lewis's */
static void training_signal(const nn_law *law, const double *in, double q[NN_JOINTS]) {
    for (int k = 0; k < NN_JOINTS; k++)
        q[k] = law->kind == NN_LEWIS ? in[NN_JOINTS + k] + law->lambda[k] * in[k] : in[k];
}

/* leakage gains (leak_W, leak_V): kappa F ||r||, kappa G ||r|| for Lewis's law, none for the proposed */
static void leakage(const nn_law *law, const double q[NN_JOINTS], double *leak_w, double *leak_v) {
    if (law->kind != NN_LEWIS) {
        *leak_w = *leak_v = 0.0;
        return;
    }
    const double norm_r = sqrt(q[0] * q[0] + q[1] * q[1]);
    *leak_w = law->kappa * law->gamma_w * norm_r;
    *leak_v = law->kappa * law->gamma_v * norm_r;
}

/* sigma(a) = 1 / (1 + exp(-a)) written as (1 + tanh(a / 2)) / 2, which cannot overflow (section 2) */
static double sigmoid(double a) { return 0.5 + 0.5 * tanh(0.5 * a); }

/* the larger of m and v, NaN as soon as either is NaN (like numpy's max) */
static double max_nan(double m, double v) { return (v > m || v != v) ? v : m; }

void nn_network_and_derivative(const nn_law *law, const double *z, const double *in, double *g, double *dz,
                               double *work) {
    const int h = law->h, n_w = (h + 1) * NN_JOINTS, n = nn_n_states(h);
    const double *W = z, *V = z + n_w;                      /* W[i][k] = W[i * 2 + k], V[l][j] = V[l * h + j] */
    double *x = work + WORK_X, *a = work + WORK_A, *s = a + h, *ds = s + h, *wq = ds + h;
    nn_input(in, x);
    for (int j = 0; j < h; j++) {                           /* a = V^T x, s = sigma(a); sigma_hat = [1; s] */
        double sum = 0.0;
        for (int l = 0; l < NN_INPUTS; l++) sum += x[l] * V[l * h + j];
        a[j] = sum;
        s[j] = sigmoid(sum);
    }
    for (int k = 0; k < NN_JOINTS; k++) {                   /* g = W^T sigma_hat (section 2) */
        double sum = 0.0;
        for (int j = 0; j < h; j++) sum += s[j] * W[(j + 1) * NN_JOINTS + k];
        g[k] = W[k] + sum;
    }
    if (!dz) return;
    double q[NN_JOINTS], qw[NN_JOINTS], qv[NN_JOINTS], leak_w, leak_v;
    training_signal(law, in, q);
    for (int k = 0; k < NN_JOINTS; k++) {
        qw[k] = law->gamma_w * q[k];
        qv[k] = law->gamma_v * q[k];
    }
    for (int j = 0; j < h; j++) {
        ds[j] = s[j] * (1.0 - s[j]);                        /* diagonal of sigma_hat' (its first row is zero) */
        wq[j] = W[(j + 1) * NN_JOINTS] * qv[0] + W[(j + 1) * NN_JOINTS + 1] * qv[1];   /* (W_1 Gamma_V q)_j */
    }
    /* eq. 9: W_dot = E (sigma_hat - sigma_hat' V^T x) e^T; the bias row has sigma_hat_0 = 1, sigma_hat'_0 = 0 */
    dz[0] = qw[0];
    dz[1] = qw[1];
    for (int j = 0; j < h; j++) {
        const double c = s[j] - ds[j] * a[j];
        dz[(j + 1) * NN_JOINTS] = c * qw[0];
        dz[(j + 1) * NN_JOINTS + 1] = c * qw[1];
    }
    /* eq. 10: V_dot = Q x e^T W^T sigma_hat' = Q x (sigma_hat'^T W e)^T */
    for (int l = 0; l < NN_INPUTS; l++)
        for (int j = 0; j < h; j++) dz[n_w + l * h + j] = x[l] * (ds[j] * wq[j]);
    leakage(law, q, &leak_w, &leak_v);                      /* eq. 11's -kappa F ||r|| W, -kappa G ||r|| V */
    if (leak_w != 0.0 || leak_v != 0.0) {
        for (int i = 0; i < n_w; i++) dz[i] -= leak_w * z[i];
        for (int i = n_w; i < n; i++) dz[i] -= leak_v * z[i];
    }
}

double nn_limited(const nn_law *law, double tau) {
    const double m = law->tau_max;
    if (!(m > 0.0)) return tau;
    return tau < -m ? -m : tau > m ? m : tau;
}

/* sgn(e) with sgn(0) = 0, or sat(e / phi) in a boundary layer phi > 0 */
static double switching(double e, double phi) {
    if (phi > 0.0) {
        const double u = e / phi;
        return u < -1.0 ? -1.0 : u > 1.0 ? 1.0 : u;
    }
    return e > 0.0 ? 1.0 : e < 0.0 ? -1.0 : e;
}

void nn_torque_and_derivative(const nn_law *law, const double *z, const double *in, double *tau, double *dz,
                              double *work) {
    double g[NN_JOINTS];
    nn_network_and_derivative(law, z, in, g, dz, work);
    if (law->kind == NN_LEWIS) {                            /* eq. 11: tau = g + Kv r - v, v = -Kz (||Z|| + Zm) r */
        double q[NN_JOINTS], zz = 0.0;
        const int n = nn_n_states(law->h);
        for (int i = 0; i < n; i++) zz += z[i] * z[i];
        training_signal(law, in, q);
        for (int k = 0; k < NN_JOINTS; k++)
            tau[k] = nn_limited(law, g[k] + (law->kv[k] + law->kz * (sqrt(zz) + law->zm)) * q[k]);
    } else {                                                /* eq. 8: tau = g + Kp sgn(e) */
        for (int k = 0; k < NN_JOINTS; k++) tau[k] = nn_limited(law, g[k] + law->kp[k] * switching(in[k], law->phi));
    }
}

/* The sum of the norms of the Jacobian blocks (laws.NNTuningLaw.rate_bound), with d = s (1 - s),
 * d' = d (1 - 2 s), g' = -a d': Gamma_W ||q|| ||x|| max|g'| + Gamma_V ||x|| ||q|| max d
 * + Gamma_V ||x||^2 max|d' (W_1 q)| + leak_W + leak_V. */
double nn_rate_bound(const nn_law *law, const double *z, const double *in, double *work) {
    const int h = law->h, n_w = (h + 1) * NN_JOINTS;
    const double *V = z + n_w, *W1 = z + NN_JOINTS;
    double *x = work + WORK_X, q[NN_JOINTS], leak_w, leak_v;
    nn_input(in, x);
    training_signal(law, in, q);
    double max_ad = -INFINITY, max_d = -INFINITY, max_dwq = -INFINITY, xx = 0.0;
    for (int j = 0; j < h; j++) {
        double a = 0.0;
        for (int l = 0; l < NN_INPUTS; l++) a += x[l] * V[l * h + j];
        const double s = sigmoid(a), d = s * (1.0 - s), d_prime = d * (1.0 - 2.0 * s);
        max_ad = max_nan(max_ad, fabs(a * d_prime));
        max_d = max_nan(max_d, d);
        max_dwq = max_nan(max_dwq, fabs(d_prime * (W1[j * NN_JOINTS] * q[0] + W1[j * NN_JOINTS + 1] * q[1])));
    }
    for (int l = 0; l < NN_INPUTS; l++) xx += x[l] * x[l];
    const double norm_x = sqrt(xx), norm_q = sqrt(q[0] * q[0] + q[1] * q[1]);
    leakage(law, q, &leak_w, &leak_v);
    return norm_x * (law->gamma_w * norm_q * max_ad + law->gamma_v * norm_q * max_d
                     + law->gamma_v * norm_x * max_dwq) + leak_w + leak_v;
}

/* One classic RK4 step of dz/dt = f(z) from z to z_out (may alias z); k holds four vectors and a stage. */
static void rk4_step(const nn_law *law, const double *z, double dt, const double *in, double *z_out, double *k,
                     double *work) {
    const int n = nn_n_states(law->h);
    double *k1 = k, *k2 = k + n, *k3 = k + 2 * n, *k4 = k + 3 * n, *stage = k + 4 * n;
    double g[NN_JOINTS];
    const double half = 0.5 * dt, sixth = dt / 6.0;
    nn_network_and_derivative(law, z, in, g, k1, work);
    for (int i = 0; i < n; i++) stage[i] = z[i] + half * k1[i];
    nn_network_and_derivative(law, stage, in, g, k2, work);
    for (int i = 0; i < n; i++) stage[i] = z[i] + half * k2[i];
    nn_network_and_derivative(law, stage, in, g, k3, work);
    for (int i = 0; i < n; i++) stage[i] = z[i] + dt * k3[i];
    nn_network_and_derivative(law, stage, in, g, k4, work);
    for (int i = 0; i < n; i++) z_out[i] = z[i] + sixth * ((k1[i] + 2.0 * (k2[i] + k3[i])) + k4[i]);
}

int nn_integrate_weights(const nn_law *law, const double *z, double step, const double *in, double max_substep,
                         double rate_step_product, double max_substeps, double *z_out, double *work) {
    const int n = nn_n_states(law->h);
    double *k = work + NN_INPUTS + 4 * law->h;
    double remaining = step, substeps = 0.0;
    memmove(z_out, z, sizeof(double) * n);
    while (remaining > 0.0) {
        const double rate = nn_rate_bound(law, z_out, in, work);
        if (!isfinite(rate)) return NN_DIVERGED;
        const double dt_allowed = rate > 0.0 ? fmin(max_substep, rate_step_product / rate) : max_substep;
        const double n_left = fmax(1.0, ceil(remaining / dt_allowed - 1e-9));
        substeps += 1.0;
        if (substeps + n_left > max_substeps) return NN_DIVERGED;
        const double dt = remaining / n_left;
        rk4_step(law, z_out, dt, in, z_out, k, work);
        remaining = n_left > 1.0 ? remaining - dt : 0.0;
    }
    for (int i = 0; i < n; i++)
        if (!isfinite(z_out[i])) return NN_DIVERGED;
    return NN_OK;
}
