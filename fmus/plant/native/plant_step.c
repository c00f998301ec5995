/* One communication step of the plant FMU (FlexibleArm) in C, on the slave's own buffer.
 *
 * The step of fmus/plant/slave.py's `advance`: integrate the arm over the step with the torque held
 * (flexarm_advance, integrator.c), refuse a state that left the model's range (non-finite, or a tip
 * deflection ratio |d_i| / l_i above divergence_ratio: ArmModel.divergence) and compute the outputs
 * of the new state (ArmModel.outputs: theta, delta, the tip deflections d, the redefined output
 * y = theta + alpha d / l of section 3, the tip position, |d| / l). The energy output is computed when
 * it is read (flexarm_plant_refresh).
 *
 * The slave calls flexarm_plant_step, then, on success, flexarm_plant_commit, and writes the messages
 * of a failure or of the first pass of deflection_ratio_limit itself. The FMU's loader calls
 * flexarm_plant_native_step (its fast path, fmus/loader/flexarm_loader.c), which commits only a step
 * with nothing to say and otherwise changes nothing, so that the slave takes that step instead: both
 * paths run this code and give the same numbers bit for bit. The context is filled by
 * fmus/plant/native_step.py (PlantContext, same fields in the same order).
 */
#include <math.h>
#include <string.h>

#include "arm_terms.h"
#include "integrator.h"

#define MAX_MODES 4

/* Results of flexarm_plant_step beyond flexarm_advance's (FLEXARM_OK .. FLEXARM_BAD_SIZE). */
enum { PLANT_DIVERGED = 4, PLANT_STATE_NOT_FINITE = 5, PLANT_PASSES_LIMIT = 6 };

typedef struct {
    int n1, n2;                   /* assumed modes of link 1 and link 2 */
    double alpha, rtol, atol, divergence_ratio, deflection_ratio_limit;   /* parameters */
    int warned;                   /* the slave already warned that deflection_ratio_limit was passed */
    int energy_current;           /* *energy is the energy of x */
    double *x, *control;          /* the state [q, qdot] and the integrator's control vector */
    const double *tau;            /* the torque input (2) */
    const double *k, *dmp, *p;    /* diagonals of K and D, parameters of the generated terms */
    double tip[2][MAX_MODES];     /* phi_ij(l_i): tip deflection of mode j of link i */
    double slope[MAX_MODES];      /* phi_1j'(l_1): tip slope of mode j of link 1 */
    double length[2];             /* l_i */
    double *theta, *theta_dot, *delta, *delta_dot, *d, *y, *y_dot, *y_tip, *tip_x, *tip_y, *ratio, *energy;
    /* the result of the last flexarm_plant_step, until committed */
    double x_new[MAX_X], control_new[4], ratio_new[2];
} flexarm_plant;

/* d_i = sum_j phi_ij(l_i) delta_ij and its rate, for the state x. */
static void tip_deflections(const flexarm_plant *c, const double *x, double d[2], double d_dot[2]) {
    const int n = 2 + c->n1 + c->n2, count[2] = {c->n1, c->n2}, first[2] = {2, 2 + c->n1};
    for (int i = 0; i < 2; i++) {
        double s = 0.0, s_dot = 0.0;
        for (int j = 0; j < count[i]; j++) {
            s += c->tip[i][j] * x[first[i] + j];
            s_dot += c->tip[i][j] * x[n + first[i] + j];
        }
        d[i] = s;
        d_dot[i] = s_dot;
    }
}

int flexarm_plant_step(flexarm_plant *c, double h) {
    const int m = 2 * (2 + c->n1 + c->n2);
    memcpy(c->x_new, c->x, sizeof(double) * m);
    memcpy(c->control_new, c->control, sizeof c->control_new);
    const int status = flexarm_advance(c->n1, c->n2, c->x_new, c->tau, h, c->control_new, c->rtol, c->atol, c->k,
                                       c->dmp, c->p);
    if (status != FLEXARM_OK) return status;
    for (int i = 0; i < m; i++)
        if (!isfinite(c->x_new[i])) return PLANT_STATE_NOT_FINITE;
    double d[2], d_dot[2];
    tip_deflections(c, c->x_new, d, d_dot);
    int diverged = 0, passes = 0;
    for (int i = 0; i < 2; i++) {
        c->ratio_new[i] = fabs(d[i]) / c->length[i];
        diverged |= c->ratio_new[i] > c->divergence_ratio;
        passes |= c->ratio_new[i] > c->deflection_ratio_limit;
    }
    return diverged ? PLANT_DIVERGED : passes ? PLANT_PASSES_LIMIT : FLEXARM_OK;
}

/* The outputs of the state x (section 3: y = theta + alpha d / l, tip angle theta + d / l). */
void flexarm_plant_publish(flexarm_plant *c) {
    const int n = 2 + c->n1 + c->n2, count[2] = {c->n1, c->n2}, first[2] = {2, 2 + c->n1};
    const double *x = c->x, *l = c->length;
    double d_dot[2];
    tip_deflections(c, x, c->d, d_dot);
    for (int i = 0; i < 2; i++) {
        c->theta[i] = x[i];
        c->theta_dot[i] = x[n + i];
        for (int j = 0; j < MAX_MODES; j++) {
            c->delta[i * MAX_MODES + j] = j < count[i] ? x[first[i] + j] : 0.0;
            c->delta_dot[i * MAX_MODES + j] = j < count[i] ? x[n + first[i] + j] : 0.0;
        }
        c->y[i] = x[i] + c->alpha * c->d[i] / l[i];
        c->y_dot[i] = x[n + i] + c->alpha * d_dot[i] / l[i];
        c->y_tip[i] = x[i] + c->d[i] / l[i];
        c->ratio[i] = fabs(c->d[i]) / l[i];
    }
    double s1 = 0.0;
    for (int j = 0; j < c->n1; j++) s1 += c->slope[j] * x[2 + j];
    const double a1 = x[0], a2 = x[0] + s1 + x[1];
    *c->tip_x = l[0] * cos(a1) - c->d[0] * sin(a1) + l[1] * cos(a2) - c->d[1] * sin(a2);
    *c->tip_y = l[0] * sin(a1) + c->d[0] * cos(a1) + l[1] * sin(a2) + c->d[1] * cos(a2);
    c->energy_current = 0;
}

/* The step of the last flexarm_plant_step becomes the state; its outputs are published. */
void flexarm_plant_commit(flexarm_plant *c) {
    memcpy(c->x, c->x_new, sizeof(double) * 2 * (2 + c->n1 + c->n2));
    memcpy(c->control, c->control_new, sizeof c->control_new);
    flexarm_plant_publish(c);
}

/* The loader's step: 0 when the step is taken with nothing to log, else 1 and nothing changed. */
int flexarm_plant_native_step(void *context, double h) {
    flexarm_plant *c = (flexarm_plant *)context;
    const int status = flexarm_plant_step(c, h);
    if (status != FLEXARM_OK && !(status == PLANT_PASSES_LIMIT && c->warned)) return 1;
    flexarm_plant_commit(c);
    return 0;
}

/* After the FMU's loader restored a state (the buffer): the energy output is that of another state,
 * as the slave's restore makes it (native_step.py, PlantStep.resync). */
void flexarm_plant_restored(void *context) { ((flexarm_plant *)context)->energy_current = 0; }

/* The energy output: kinetic 1/2 qdot^T M(q) qdot plus elastic 1/2 q^T K q, of the state x; 0 on success. */
int flexarm_plant_refresh(void *context) {
    flexarm_plant *c = (flexarm_plant *)context;
    if (c->energy_current) return 0;
    arm_terms_fn terms = arm_terms_mass_and_bias(c->n1, c->n2);
    if (!terms) return 1;
    const int n = 2 + c->n1 + c->n2;
    const double *q = c->x, *qd = c->x + n;
    double M[MAX_Q * MAX_Q], bias[MAX_Q], kinetic = 0.0, elastic = 0.0;
    terms(q, qd, c->p, M, bias);
    for (int i = 0; i < n; i++) {
        double row = 0.0;
        for (int j = 0; j < n; j++) row += M[i * n + j] * qd[j];
        kinetic += qd[i] * row;
        elastic += q[i] * (c->k[i] * q[i]);
    }
    *c->energy = 0.5 * kinetic + 0.5 * elastic;
    c->energy_current = 1;
    return 0;
}
