/* The TipTrajectory FMU's communication step and outputs in C, on the slave's own buffer.
 *
 * The trajectory has no state: a step only advances the time (which the FMU's loader, or Python, does),
 * and the outputs y_d, y_d_dot, y_d_ddot are the trajectory at the slave's current time, computed when
 * they are read (flexarm_trajectory_refresh) from the time in the block the slave shares with its loader
 * (fmus/base/fast_path.py). After a step from t of size h that time is t + h, the time Python's step
 * (fmus/reference/slave.py) evaluates at, so both paths give the same numbers bit for bit. The context is
 * filled by fmus/reference/native_step.py (TrajectoryContext, same fields in the same order).
 */
#include "trajectory.h"

typedef struct {
    flexarm_trajectory trajectory;
    const double *time;                  /* the slave's time (in its shared block) */
    double *y_d, *y_d_dot, *y_d_ddot;    /* the outputs (TRAJECTORY_JOINTS each) in the slave's buffer */
} trajectory_outputs;

/* The loader's step: nothing to integrate, always taken (0). */
int flexarm_trajectory_native_step(void *context, double h) {
    (void)context;
    (void)h;
    return 0;
}

/* The outputs at the slave's current time; 0. */
int flexarm_trajectory_refresh(void *context) {
    const trajectory_outputs *c = (const trajectory_outputs *)context;
    double desired[3 * TRAJECTORY_JOINTS];
    flexarm_trajectory_evaluate(&c->trajectory, *c->time, desired);
    for (int i = 0; i < TRAJECTORY_JOINTS; i++) {
        c->y_d[i] = desired[i];
        c->y_d_dot[i] = desired[TRAJECTORY_JOINTS + i];
        c->y_d_ddot[i] = desired[2 * TRAJECTORY_JOINTS + i];
    }
    return 0;
}
