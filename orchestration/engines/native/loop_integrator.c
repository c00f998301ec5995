/* The monolithic engine's integration loop in C, on the closed loop of closed_loop.c.
 *
 * The C twin of what engines/monolithic.py does with scipy's RK45 in _Run._segment: the solver is scipy's
 * RK45 (Dormand-Prince 5(4): the same coefficients, error norm, step-size control, initial step at each
 * (re)start and dense output, scipy/integrate/_ivp/rk.py), and after each accepted step come, in the same
 * order, the event check on the switching functions and its location by regula falsi on the dense output
 * (_Run._locate), the divergence check, the rows on the output grid, and the peak |e_i| since the last
 * crossing (the chattering amplitude). The decisions at an event (_Run._switch) stay in Python.
 */
#include <math.h>
#include <string.h>

#include "closed_loop.h"

enum { CL_RUNNING = 0, CL_FINISHED = 1, CL_EVENT = 2, CL_DIVERGED = 3, CL_FAILED = 4, CL_ROWS_FULL = 5,
       CL_BUDGET = 6 };

#define N_STAGES 6
static const double C_[N_STAGES] = {0.0, 1.0 / 5, 3.0 / 10, 4.0 / 5, 8.0 / 9, 1.0};
static const double A_[N_STAGES][N_STAGES - 1] = {
    {0, 0, 0, 0, 0},
    {1.0 / 5, 0, 0, 0, 0},
    {3.0 / 40, 9.0 / 40, 0, 0, 0},
    {44.0 / 45, -56.0 / 15, 32.0 / 9, 0, 0},
    {19372.0 / 6561, -25360.0 / 2187, 64448.0 / 6561, -212.0 / 729, 0},
    {9017.0 / 3168, -355.0 / 33, 46732.0 / 5247, 49.0 / 176, -5103.0 / 18656}};
static const double B_[N_STAGES] = {35.0 / 384, 0, 500.0 / 1113, 125.0 / 192, -2187.0 / 6784, 11.0 / 84};
static const double E_[N_STAGES + 1] = {-71.0 / 57600, 0, 71.0 / 16695, -71.0 / 1920, 17253.0 / 339200,
                                        -22.0 / 525, 1.0 / 40};
static const double P_[N_STAGES + 1][4] = {
    {1, -8048581381.0 / 2820520608, 8663915743.0 / 2820520608, -12715105075.0 / 11282082432},
    {0, 0, 0, 0},
    {0, 131558114200.0 / 32700410799, -68118460800.0 / 10900136933, 87487479700.0 / 32700410799},
    {0, -1754552775.0 / 470086768, 14199869525.0 / 1410260304, -10690763975.0 / 1880347072},
    {0, 127303824393.0 / 49829197408, -318862633887.0 / 49829197408, 701980252875.0 / 199316789632},
    {0, -282668133.0 / 205662961, 2019193451.0 / 616988883, -1453857185.0 / 822651844},
    {0, 40617522.0 / 29380423, -110615467.0 / 29380423, 69997945.0 / 29380423}};
static const double SAFETY = 0.9, MIN_FACTOR = 0.2, MAX_FACTOR = 10.0, ERROR_EXPONENT = -1.0 / 5.0;

/* One run of the engine: the solver's state between calls, the buffers (owned by the caller: s, f and
 * peak are the engine's own arrays), and what the last call found. */
typedef struct {
    double t, h_abs, end, rtol, atol, event_resolution;
    double t_old, t_dense;   /* the last step, [t_old, t_dense], whose dense output is in Q, y_old */
    int started;             /* 0: the solver starts afresh at (t, s) on the next call, like a new scipy solver */
    int peak_samples;        /* |e_i| is sampled at this many evenly spaced points of each step (the last: its end) */
    long steps;              /* accepted steps */
    int event;               /* joint of the event that ended the last step */
    double t_trial;          /* time of the step whose state (in trial) left the sane range */
    int next_row, n_grid, n_rows, capacity, pending, pending_status;
    double t_rows;           /* rows of the last step are due up to this time */
    double *s, *f, *K, *y_old, *Q, *y_stage, *trial, *dense, *grid, *row_times, *rows, *peak, *work;
} cl_run;

static double py_min(double a, double b) { return b < a ? b : a; }   /* Python's min(a, b) */
static double py_max(double a, double b) { return b > a ? b : a; }   /* Python's max(a, b) */
static double max_nan(double a, double b) { return (a != a || b != b) ? NAN : a > b ? a : b; }   /* np.maximum */

static void rhs(const cl_loop *loop, const cl_mode *mode, double t, const double *y, double *f, double *work) {
    if (cl_derivative(loop, t, y, mode, f, work)) {
        const int n = cl_n_states(loop);
        for (int i = 0; i < n; i++) f[i] = NAN;
    }
}

/* RMS norm of v / scale (scipy's norm) */
static double rms_scaled(int n, const double *v, const double *scale) {
    double sum = 0.0;
    for (int i = 0; i < n; i++) { const double x = v[i] / scale[i]; sum += x * x; }
    return sqrt(sum) / sqrt((double)n);
}

/* scipy's select_initial_step (Hairer, Norsett, Wanner, sec. II.4) for order 4; uses y_stage and trial */
static double initial_step(const cl_loop *loop, const cl_mode *mode, cl_run *run) {
    const int n = cl_n_states(loop);
    const double interval = run->end - run->t;
    if (interval == 0.0) return 0.0;
    double *scale = run->trial, *y1 = run->y_stage, *f1 = run->dense;
    for (int i = 0; i < n; i++) scale[i] = run->atol + fabs(run->s[i]) * run->rtol;
    const double d0 = rms_scaled(n, run->s, scale), d1 = rms_scaled(n, run->f, scale);
    double h0 = (d0 < 1e-5 || d1 < 1e-5) ? 1e-6 : 0.01 * d0 / d1;
    h0 = py_min(h0, interval);
    for (int i = 0; i < n; i++) y1[i] = run->s[i] + h0 * run->f[i];
    rhs(loop, mode, run->t + h0, y1, f1, run->work);
    for (int i = 0; i < n; i++) f1[i] -= run->f[i];
    const double d2 = rms_scaled(n, f1, scale) / h0;
    const double h1 = (d1 <= 1e-15 && d2 <= 1e-15) ? py_max(1e-6, h0 * 1e-3) : pow(0.01 / py_max(d1, d2), 1.0 / 5.0);
    return py_min(py_min(100 * h0, h1), interval);
}

/* The first `count` components of the dense output of the last step at t (RkDenseOutput) */
static void dense_at(const cl_run *run, double t, int count, double *out) {
    const double h = run->t_dense - run->t_old, x = (t - run->t_old) / h;
    const double p1 = x, p2 = p1 * x, p3 = p2 * x, p4 = p3 * x;
    for (int i = 0; i < count; i++) {
        const double *q = run->Q + 4 * i;
        out[i] = h * (q[0] * p1 + q[1] * p2 + q[2] * p3 + q[3] * p4) + run->y_old[i];
    }
}

/* switching function i of mode (cl_switching_functions' value i) on the dense output at t */
static double switching_at(const cl_loop *loop, const cl_mode *mode, const cl_run *run, double t, int i) {
    if (mode->sliding[i]) {
        double margins[CL_JOINTS];
        dense_at(run, t, cl_n_states(loop), run->dense);
        cl_sliding_margins(loop, t, run->dense, mode, 1, margins, run->work);
        return margins[i];
    }
    double e[CL_JOINTS];
    dense_at(run, t, cl_n_q(loop), run->dense);
    cl_errors(loop, t, run->dense, 1, e);
    return mode->signs[i] * e[i];
}

/* _Run._locate: the earliest time in (t_a, t_b] at which a switching function of the candidates becomes
 * negative (regula falsi, Illinois), returning the bracket end on the negative side; its joint in *joint */
static double locate(const cl_loop *loop, const cl_mode *mode, const cl_run *run, double t_a, double t_b,
                     const int *candidate, int *joint) {
    double best = t_b;
    int first = 1;
    for (int i = 0; i < CL_JOINTS; i++) {
        if (!candidate[i]) continue;
        if (first) { *joint = i; first = 0; }
        double a = t_a, b = best, ga = switching_at(loop, mode, run, t_a, i), gb = switching_at(loop, mode, run, best, i);
        if (gb >= 0.0) continue;
        if (ga < 0.0) { best = t_a; *joint = i; continue; }
        int side = 0;
        while (b - a > run->event_resolution * py_max(1.0, fabs(b))) {
            double c = b - gb * (b - a) / (gb - ga);
            if (!(a < c && c < b)) c = 0.5 * (a + b);
            const double gc = switching_at(loop, mode, run, c, i);
            if (gc < 0.0) {
                b = c; gb = gc;
                if (side == -1) ga *= 0.5;
                side = -1;
            } else {
                a = c; ga = gc;
                if (side == 1) gb *= 0.5;
                side = 1;
            }
        }
        best = b;
        *joint = i;
    }
    return best;
}

/* Rows at the grid times up to run->t_rows from the dense output of the last step; 1 when the buffer filled
 * before all were written. */
static int write_rows(const cl_loop *loop, const cl_mode *mode, cl_run *run) {
    const int n = cl_n_states(loop), n_signals = cl_n_signals();
    while (run->next_row < run->n_grid && run->grid[run->next_row] <= run->t_rows) {
        if (run->n_rows == run->capacity) return 1;
        const double t = run->grid[run->next_row];
        dense_at(run, t, n, run->dense);
        cl_signals(loop, t, run->dense, mode, run->rows + (long)run->n_rows * n_signals, run->work);
        run->row_times[run->n_rows++] = t;
        run->next_row++;
    }
    return 0;
}

/* Start the solver at (t, s) towards `end` (constructing scipy's RK45: f, then the initial step). */
static void start(const cl_loop *loop, const cl_mode *mode, cl_run *run) {
    rhs(loop, mode, run->t, run->s, run->f, run->work);
    run->h_abs = initial_step(loop, mode, run);
    run->started = 1;
}

/* One step of scipy's RK45 (_step_impl), leaving y_new in trial and the stages in K; 0, or -1 when the step
 * size fell below the spacing of the floating-point numbers at t. */
static int rk45_step(const cl_loop *loop, const cl_mode *mode, cl_run *run, double *t_new_out) {
    const int n = cl_n_states(loop);
    const double t = run->t, min_step = 10.0 * fabs(nextafter(t, INFINITY) - t);
    double h_abs = run->h_abs < min_step ? min_step : run->h_abs, *K = run->K, *y_new = run->trial;
    int rejected = 0;
    for (;;) {
        if (h_abs < min_step) return -1;
        double t_new = t + h_abs;
        if (t_new - run->end > 0) t_new = run->end;
        const double h = t_new - t;
        h_abs = fabs(h);
        memcpy(K, run->f, sizeof(double) * n);                      /* K[0] = f */
        for (int s = 1; s < N_STAGES; s++) {
            for (int i = 0; i < n; i++) {
                double dy = 0.0;
                for (int j = 0; j < s; j++) dy += K[j * n + i] * A_[s][j];
                run->y_stage[i] = run->s[i] + dy * h;
            }
            rhs(loop, mode, t + C_[s] * h, run->y_stage, K + s * n, run->work);
        }
        for (int i = 0; i < n; i++) {
            double sum = 0.0;
            for (int j = 0; j < N_STAGES; j++) sum += K[j * n + i] * B_[j];
            y_new[i] = run->s[i] + h * sum;
        }
        rhs(loop, mode, t + h, y_new, K + N_STAGES * n, run->work); /* f_new = K[6] */
        double sum = 0.0;
        for (int i = 0; i < n; i++) {
            double err = 0.0;
            for (int j = 0; j <= N_STAGES; j++) err += K[j * n + i] * E_[j];
            const double scale = run->atol + max_nan(fabs(run->s[i]), fabs(y_new[i])) * run->rtol;
            const double x = err * h / scale;
            sum += x * x;
        }
        const double error_norm = sqrt(sum) / sqrt((double)n);
        if (error_norm < 1) {
            double factor = error_norm == 0 ? MAX_FACTOR : py_min(MAX_FACTOR, SAFETY * pow(error_norm, ERROR_EXPONENT));
            if (rejected) factor = py_min(1, factor);
            run->h_abs = h_abs * factor;
            *t_new_out = t_new;
            return 0;
        }
        h_abs *= py_max(MIN_FACTOR, SAFETY * pow(error_norm, ERROR_EXPONENT));
        rejected = 1;
    }
}

/* Integrate from run->t (state s) towards run->end under mode, as _Run._segment does with one solver, until:
 * CL_FINISHED (end reached), CL_EVENT (a switching function became negative: t, s are the located point,
 * event the joint), CL_DIVERGED (t_trial, trial: the step's state left the sane range; t, s unchanged),
 * CL_FAILED (step size underflow), CL_ROWS_FULL (the row buffer is full: empty it and call again) or
 * CL_BUDGET (max_steps accepted steps). */
int cl_advance(const cl_loop *loop, const cl_mode *mode, cl_run *run, int max_steps) {
    const int n = cl_n_states(loop), n_q = cl_n_q(loop);
    if (run->pending) {
        if (write_rows(loop, mode, run)) return CL_ROWS_FULL;
        run->pending = 0;
        if (run->pending_status != CL_RUNNING) return run->pending_status;
    }
    if (!run->started) start(loop, mode, run);
    for (int taken = 0; taken < max_steps; taken++) {
        if (run->n_rows == run->capacity) return CL_ROWS_FULL;
        double t_new;
        const double t_old = run->t;
        if (rk45_step(loop, mode, run, &t_new)) return CL_FAILED;
        run->steps++;
        /* the dense output of the step: Q = K^T P, over [t_old, t_new] from y_old */
        for (int i = 0; i < n; i++)
            for (int c = 0; c < 4; c++) {
                double sum = 0.0;
                for (int j = 0; j <= N_STAGES; j++) sum += run->K[j * n + i] * P_[j][c];
                run->Q[4 * i + c] = sum;
            }
        memcpy(run->y_old, run->s, sizeof(double) * n);
        run->t_old = t_old;
        run->t_dense = t_new;
        int status = t_new - run->end >= 0 ? CL_FINISHED : CL_RUNNING;
        double t_event = t_new;
        if (loop->switching) {
            double g[CL_JOINTS];
            int candidate[CL_JOINTS], any = 0;
            cl_switching_functions(loop, t_new, run->trial, mode, g, run->work);
            for (int i = 0; i < CL_JOINTS; i++) any |= candidate[i] = g[i] < 0.0;
            if (any) {
                t_event = locate(loop, mode, run, t_old, t_new, candidate, &run->event);
                dense_at(run, t_event, n, run->trial);
                status = CL_EVENT;
            }
        }
        if (cl_diverged(loop, run->trial)) {
            run->t_trial = t_event;                                 /* t, s stay the last consistent point */
            return CL_DIVERGED;
        }
        run->t_rows = t_event;
        const int full = write_rows(loop, mode, run);
        memcpy(run->s, run->trial, sizeof(double) * n);
        memcpy(run->f, run->K + N_STAGES * n, sizeof(double) * n);  /* FSAL; a new solver follows an event */
        if (loop->switching) {       /* max |e_i| since the last crossing, sampled at the step's end and inside */
            double e[CL_JOINTS];
            cl_errors(loop, t_event, run->s, 1, e);
            for (int i = 0; i < CL_JOINTS; i++) run->peak[i] = max_nan(run->peak[i], fabs(e[i]));
            for (int k = 1; k < run->peak_samples; k++) {
                const double t_k = t_old + k * (t_event - t_old) / run->peak_samples;
                dense_at(run, t_k, n_q, run->dense);
                cl_errors(loop, t_k, run->dense, 1, e);
                for (int i = 0; i < CL_JOINTS; i++) run->peak[i] = max_nan(run->peak[i], fabs(e[i]));
            }
        }
        run->t = t_event;
        if (status == CL_EVENT) run->started = 0;
        if (full) {
            run->pending = 1;
            run->pending_status = status;
            return CL_ROWS_FULL;
        }
        if (status != CL_RUNNING) return status;
    }
    return CL_BUDGET;
}
