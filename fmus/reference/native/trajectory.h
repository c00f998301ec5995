/* The desired tip trajectory in C: the twin of fmus/reference/trajectory.py (Trajectory.evaluate at one
 * time; the profiles and their equations are described there). Used by the TipTrajectory FMU's outputs
 * (trajectory_step.c) and compiled into the monolithic engine's closed loop
 * (orchestration/engines/native/closed_loop.c).
 */
#ifndef FLEXARM_TRAJECTORY_H
#define FLEXARM_TRAJECTORY_H

#define TRAJECTORY_JOINTS 2

enum { TRAJECTORY_PAPER = 0, TRAJECTORY_STEP = 1, TRAJECTORY_SINUSOID = 2, TRAJECTORY_QUINTIC = 3 };

/* A trajectory's parameters (Trajectory's attributes; the paper profile's amplitude, frequency and phase
 * are those of its sinusoid, as Trajectory sets them). */
typedef struct {
    int profile;
    double t_switch;
    double amplitude[TRAJECTORY_JOINTS], frequency[TRAJECTORY_JOINTS], phase[TRAJECTORY_JOINTS];
} flexarm_trajectory;

/* y_d, y_d_dot, y_d_ddot at t (TRAJECTORY_JOINTS each, in that order) */
void flexarm_trajectory_evaluate(const flexarm_trajectory *trajectory, double t, double *desired);

#endif
