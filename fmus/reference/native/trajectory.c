/* The desired tip trajectory at one time (see trajectory.h): the same expressions, in the same order, as
 * fmus/reference/trajectory.py's Trajectory.evaluate. */
#include <math.h>

#include "trajectory.h"

void flexarm_trajectory_evaluate(const flexarm_trajectory *trajectory, double t, double *desired) {
    double *y = desired, *dy = desired + TRAJECTORY_JOINTS, *ddy = desired + 2 * TRAJECTORY_JOINTS;
    const double T = trajectory->t_switch;
    for (int i = 0; i < TRAJECTORY_JOINTS; i++) {
        const double amp = trajectory->amplitude[i];
        if (trajectory->profile == TRAJECTORY_STEP) {          /* y_id = A_i for t >= T, else 0 */
            y[i] = amp * (t >= T ? 1.0 : 0.0);
            dy[i] = ddy[i] = 0.0;
        } else if (trajectory->profile == TRAJECTORY_QUINTIC) { /* A_i p(t / T), p(u) = 10 u^3 - 15 u^4 + 6 u^5 */
            const double u0 = t / T, u = u0 < 0.0 ? 0.0 : u0 > 1.0 ? 1.0 : u0;
            const double moving = (t > 0.0 && t < T) ? 1.0 : 0.0;
            const double p = u * u * u * (10.0 + u * (-15.0 + 6.0 * u));
            const double dp = moving * 30.0 * (u * u) * ((1.0 - u) * (1.0 - u)) / T;
            const double ddp = moving * 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (T * T);
            y[i] = amp * p;
            dy[i] = amp * dp;
            ddy[i] = amp * ddp;
        } else {                                               /* PAPER, SINUSOID: a sinusoid held from T on */
            const double omega = 2.0 * M_PI * trajectory->frequency[i];
            const double moving = t < T ? 1.0 : 0.0;
            const double arg = omega * (t < T ? t : T) + trajectory->phase[i];
            y[i] = amp * sin(arg);
            dy[i] = moving * amp * omega * cos(arg);
            ddy[i] = moving * -amp * (omega * omega) * sin(arg);
        }
    }
}
