/* One communication step of the NN controller FMUs (NNTipController, LewisNNController) in C, and their
 * direct-feedthrough outputs, on the slave's own buffer.
 *
 * The step of fmus/controller/slave.py's `advance`: the weights z integrated over the step with the
 * inputs held (nn_integrate_weights: RK4 substeps of the tuning ODE, eq. 9-10 or eq. 11), refused when
 * they diverge, then the outputs W_norm = ||W||_F and V_norm = ||V||_F of the new weights. The
 * direct-feedthrough outputs, the torque (eq. 8 or 11) and the tracking error e = y_d - y (eq. 6), are
 * computed from the inputs as currently set and the current weights when they are read
 * (nn_controller_refresh).
 *
 * The slave calls nn_controller_step, then, on success, nn_controller_commit, and logs a divergence
 * itself; the FMU's loader calls nn_controller_native_step (its fast path, fmus/loader/flexarm_loader.c),
 * which commits a step that succeeded and otherwise changes nothing, so that the slave takes that step
 * and logs why it failed. Both paths run this code and give the same numbers bit for bit. The context is
 * filled by fmus/controller/native_step.py (ControllerContext, same fields in the same order).
 */
#include <math.h>
#include <string.h>

#include "nn_laws.h"

typedef struct {
    nn_law law;
    double max_substep, rate_step_product, max_substeps;  /* the substep rule (integrator.py) */
    const double *y, *y_dot, *y_d, *y_d_dot, *y_d_ddot;    /* the inputs (2 each) in the slave's buffer */
    double *z;                                             /* the weights [vec(W); vec(V)] */
    double *z_new;                                         /* the weights after the last step, until committed */
    double *work;                                          /* nn_work_size(h) doubles */
    double *tau, *e, *w_norm, *v_norm;                     /* the outputs in the slave's buffer */
} nn_controller;

/* in = [e, e_dot, y_d, y_d_dot, y_d_ddot] with e = y_d - y, e_dot = y_d_dot - y_dot (eq. 6, 7) */
static void controller_inputs(const nn_controller *c, double in[NN_CONTROLLER_INPUTS]) {
    for (int k = 0; k < NN_JOINTS; k++) {
        in[k] = c->y_d[k] - c->y[k];
        in[NN_JOINTS + k] = c->y_d_dot[k] - c->y_dot[k];
        in[2 * NN_JOINTS + k] = c->y_d[k];
        in[3 * NN_JOINTS + k] = c->y_d_dot[k];
        in[4 * NN_JOINTS + k] = c->y_d_ddot[k];
    }
}

/* The weights after a step h from z with the inputs held, into z_new (z unchanged): NN_OK or NN_DIVERGED. */
int nn_controller_step(nn_controller *c, double h) {
    double in[NN_CONTROLLER_INPUTS];
    controller_inputs(c, in);
    return nn_integrate_weights(&c->law, c->z, h, in, c->max_substep, c->rate_step_product, c->max_substeps,
                                c->z_new, c->work);
}

/* W_norm = ||W||_F, V_norm = ||V||_F of the weights z. */
void nn_controller_publish(nn_controller *c) {
    const int n_w = (c->law.h + 1) * NN_JOINTS, n = nn_n_states(c->law.h);
    double ww = 0.0, vv = 0.0;
    for (int i = 0; i < n_w; i++) ww += c->z[i] * c->z[i];
    for (int i = n_w; i < n; i++) vv += c->z[i] * c->z[i];
    *c->w_norm = sqrt(ww);
    *c->v_norm = sqrt(vv);
}

/* The weights of the last nn_controller_step become the weights; their norms are published. */
void nn_controller_commit(nn_controller *c) {
    memcpy(c->z, c->z_new, sizeof(double) * nn_n_states(c->law.h));
    nn_controller_publish(c);
}

/* The loader's step: 0 when the step is taken, else 1 and nothing changed. */
int nn_controller_native_step(void *context, double h) {
    nn_controller *c = (nn_controller *)context;
    if (nn_controller_step(c, h) != NN_OK) return 1;
    nn_controller_commit(c);
    return 0;
}

/* The direct-feedthrough outputs of the inputs as set and the weights z: tau (eq. 8 or 11), e; 0. */
int nn_controller_refresh(void *context) {
    nn_controller *c = (nn_controller *)context;
    double in[NN_CONTROLLER_INPUTS];
    controller_inputs(c, in);
    nn_torque_and_derivative(&c->law, c->z, in, c->tau, NULL, c->work);
    for (int k = 0; k < NN_JOINTS; k++) c->e[k] = in[k];
    return 0;
}
