/* The NN tip controllers' network, tuning laws and weight integration (C twin of laws.py, integrator.py).
 *
 * Conventions of fmus/controller/nn.py: two joints, h hidden neurons, NN input
 * x = [1, e, e_dot, y_d, y_d_dot, y_d_ddot] (11), weights as one flat vector z = [vec(W); vec(V)]
 * (row-major, W (h+1) x 2, V 11 x h). Every function takes the controller inputs as one array
 * in = [e1, e2, e_dot1, e_dot2, y_d1, y_d2, y_d_dot1, y_d_dot2, y_d_ddot1, y_d_ddot2] and a workspace
 * of nn_work_size(h) doubles.
 */
#ifndef FLEXARM_NN_LAWS_H
#define FLEXARM_NN_LAWS_H

#define NN_JOINTS 2
#define NN_INPUTS 11
#define NN_CONTROLLER_INPUTS 10

enum { NN_PROPOSED = 0, NN_LEWIS = 1 };
enum { NN_OK = 0, NN_DIVERGED = 1 };

/* Gains of one law (field names as in laws.py; both learning rates are scalar in the paper). */
typedef struct {
    int kind;          /* NN_PROPOSED (eq. 8-10) or NN_LEWIS (eq. 11) */
    int h;             /* hidden neurons */
    double gamma_w;    /* E (eq. 9) or F (eq. 11) */
    double gamma_v;    /* Q (eq. 10) or G (eq. 11) */
    double tau_max;    /* torque limit, 0 for none */
    double kp[NN_JOINTS], phi;                             /* proposed: Kp sgn(e), boundary layer */
    double kv[NN_JOINTS], lambda[NN_JOINTS], kappa, kz, zm; /* Lewis: Kv r - v, r = e_dot + Lambda e */
} nn_law;

/* Length of the flat weight vector z, and of the workspace the functions below need. */
int nn_n_states(int h);
int nn_work_size(int h);

/* g = W^T sigma_hat(V^T x) (section 2) and, when dz is not null, the weight derivative dz/dt. */
void nn_network_and_derivative(const nn_law *law, const double *z, const double *in, double *g, double *dz,
                               double *work);

/* The torque with its robust term and limit (eq. 8 or 11) and, when dz is not null, dz/dt. */
void nn_torque_and_derivative(const nn_law *law, const double *z, const double *in, double *tau, double *dz,
                              double *work);

/* tau clipped to [-tau_max, tau_max] when tau_max > 0 (a NaN stays NaN). */
double nn_limited(const nn_law *law, double tau);

/* Upper bound (1/s) of the spectral radius of d(dz/dt)/dz (laws.NNTuningLaw.rate_bound). */
double nn_rate_bound(const nn_law *law, const double *z, const double *in, double *work);

/* z_out = the weights after a step of length step from z with the inputs held: RK4 substeps dt <= max_substep
 * with dt * rate bound <= rate_step_product (integrator.integrate_weights, whose constants the caller passes).
 * NN_OK, or NN_DIVERGED (not finite, or more than max_substeps substeps; z_out then undefined). */
int nn_integrate_weights(const nn_law *law, const double *z, double step, const double *in, double max_substep,
                         double rate_step_product, double max_substeps, double *z_out, double *work);

#endif
