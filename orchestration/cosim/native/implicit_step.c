/*
 * implicit_step.c - the implicit master's communication steps over FMI 2.0 co-simulation instances
 * (orchestration/cosim/implicit_native.py is its Python side).
 *
 * One step is `implicit_master._ImplicitRun._step` with `interface_solver.InterfaceSolver.solve`
 * (Newton, the Jacobian's refresh, the `_Bracket` search of the switching components, the learning
 * of their coupling) and `interface_solver.Predictor`, written in the same order with the same
 * arithmetic as the Python (whose docstrings are the contract; the shared small operations are
 * `interface_solver.matvec`, `dot` and `inverse`), so the two give the same numbers. The FMUs are
 * called only through their own fmi2SetReal, fmi2GetReal, fmi2DoStep, fmi2GetFMUstate,
 * fmi2SetFMUstate and fmi2FreeFMUstate: nothing here knows the models. Everything that carries
 * from step to step lives in buffers the Python side owns (laid out as `_ImplicitRun.state`).
 *
 * A step ends early when a call returns a status above fmi2Warning (the instance and the call are
 * named in the result, the saved states freed), when the row after a sweep or the step
 * sensitivities become non-finite, or when the model leaves the finite numbers (its U kept in
 * `bad_U`); the Python side turns these into the Python path's StepFault, FmuCallError and
 * _Diverged messages.
 */
#include <math.h>
#include <string.h>

#include "fmi2_port.h"

/* The pseudo-inverse of an m x m matrix (row-major) into out: numpy's, for a singular J only. */
typedef void (*pinv_fn)(size_t m, const double *J, double *out);

/* One instance: its `master.Port` buffers and, for a follower, its `_Feedthrough`'s. */
typedef struct {
    fmi2_port io;
    get_state_fn get_state;
    set_state_fn set_state;
    free_state_fn free_state;
    size_t ft_in;                /* feedthrough: inputs whose sources depend on U */
    const unsigned int *ft_in_vr;
    double *ft_in_buf;
    const long *ft_sources;
    size_t ft_out;               /* feedthrough: outputs the model needs */
    const unsigned int *ft_out_vr;
    double *ft_out_buf;
    const long *ft_targets;
    void *state;                 /* saved at the step's start */
} im_port;

enum { IM_DONE = 0, IM_CALL_FAILED = 1, IM_ROW_NOT_FINITE = 2, IM_S_NOT_FINITE = 3, IM_MODEL_NOT_FINITE = 4 };
enum { IM_SET_REAL = 0, IM_DO_STEP = 1, IM_GET_REAL = 2, IM_GET_STATE = 3, IM_SET_STATE = 4, IM_FREE_STATE = 5 };

typedef struct {
    long steps;                  /* steps completed (the failing one not counted) */
    int reason;                  /* IM_* above */
    int port;                    /* index of the failing instance */
    int call;                    /* IM_SET_REAL .. IM_FREE_STATE */
    int status;                  /* its fmi2Status */
} im_result;

/* Counts, laid out as `_ImplicitRun.state()["counts"]`. */
enum { C_SWEEPS, C_SENSITIVITY_SWEEPS, C_FOLLOWER_STEPS, C_REFRESHES, C_SWITCHING_STEPS, C_UNCONVERGED,
       C_LARGEST_UNCONVERGED, C_SENSITIVITIES_DUE };

#define DEPTH 6                  /* Predictor.DEPTH */
#define N_RULES 6

typedef struct {
    im_port *ports;
    size_t n_ports;
    double *row, *prev, *base_row;
    size_t n_row;
    size_t n;                    /* interface values */
    const long *interface;
    size_t n_probes;
    const long *probes;
    const long *first_sweep; size_t n_first;
    const long *sensed; size_t n_sensed;
    const long *trailing; size_t n_trailing;
    const long *looped; size_t n_looped;
    const long *followers; size_t n_followers;
    const double *nominal;
    const double *atol;          /* atol * nominal */
    double rtol;
    const double *drifting;      /* 1 where the interface output's owner trails */
    const double *coefficients;  /* Predictor.COEFFICIENTS, N_RULES x DEPTH */
    const double *rule_lengths;  /* len of each rule */
    pinv_fn pinv;
    /* carried from step to step (`_ImplicitRun.state`) */
    double *S;                   /* n_probes x n */
    double *drift;
    double *counts;
    double *dG, *dG_known, *coupling, *switching, *solver_counts;   /* evaluations, jacobians */
    double *history, *history_len, *errors, *chosen;
    /* of the step being taken */
    double *U_b, *Y_b, *bad_U;
    double step_size;
    int stale, trailed;
    im_result *result;
} im_run;

/* The interface solver's constants (interface_solver.py). */
#define JUMP_RATIO 0.1
#define JUMP_SLOPE 10.0
#define SLOW_CONTRACTION 0.3
#define PRECISION 0.5
#define COUPLING_EVIDENCE 4.0
#define WIDEN 4.0
#define PREDICTION_MARGIN 2.0
#define MAX_PASSES 8
#define MAX_NEWTON 8
#define MAX_WIDENINGS 12
#define MAX_REFINEMENTS 80
/* The master's (implicit_master.py). */
#define SENSITIVITY_INCREMENT 1e-3
#define SLOW_ITERATION 0.2
#define SWEEPS_BEFORE_REFRESH 3
#define MAX_SWEEPS 12

#define N1 (run->n + 1)          /* VLA sizes (never zero) */

/* -- small shared operations (interface_solver.matvec, dot, inverse) ------------------------------- */
static double dot(const double *a, const double *b, size_t n) {
    double s = 0.0;
    for (size_t i = 0; i < n; i++) s += a[i] * b[i];
    return s;
}

/* out = M v, M rows x cols row-major with row stride `stride`, each sum from 0 over the columns in order */
static void matvec(const double *M, size_t stride, const double *v, size_t rows, size_t cols, double *out) {
    for (size_t i = 0; i < rows; i++) {
        double s = 0.0;
        for (size_t j = 0; j < cols; j++) s += M[i * stride + j] * v[j];
        out[i] = s;
    }
}

/* Gauss-Jordan elimination with partial pivoting of the m x m J into inv; the pseudo-inverse on a zero pivot. */
static void inverse(const im_run *run, const double *J, size_t m, double *inv) {
    double A[m + 1][2 * m + 1];
    for (size_t i = 0; i < m; i++)
        for (size_t j = 0; j < 2 * m; j++) A[i][j] = j < m ? J[i * m + j] : (j - m == i ? 1.0 : 0.0);
    for (size_t c = 0; c < m; c++) {
        size_t p = c;
        for (size_t r = c + 1; r < m; r++) if (fabs(A[r][c]) > fabs(A[p][c])) p = r;
        if (A[p][c] == 0.0) { run->pinv(m, J, inv); return; }
        if (p != c) for (size_t j = 0; j < 2 * m; j++) { double x = A[c][j]; A[c][j] = A[p][j]; A[p][j] = x; }
        double pivot = A[c][c];
        for (size_t j = 0; j < 2 * m; j++) A[c][j] = A[c][j] / pivot;
        for (size_t r = 0; r < m; r++) {
            if (r == c) continue;
            double f = A[r][c];
            for (size_t j = 0; j < 2 * m; j++) A[r][j] = A[r][j] - f * A[c][j];
        }
    }
    for (size_t i = 0; i < m; i++) for (size_t j = 0; j < m; j++) inv[i * m + j] = A[i][m + j];
}

static int sign_int(double x) { return (x > 0) - (x < 0); }
static double sign_np(double x) { return x > 0 ? 1.0 : x < 0 ? -1.0 : x == 0 ? 0.0 : x; }   /* np.sign */
static double max_np(double a, double b) { return isnan(a) || isnan(b) ? NAN : (b > a ? b : a); } /* np.max */
static double max_py(double a, double b) { return b > a ? b : a; }                                  /* max(a, b) */

static double tolerance(const im_run *run, const double *U, size_t k) { return run->atol[k] + run->rtol * fabs(U[k]); }

/* -- FMI calls -------------------------------------------------------------------------------------- */
static int failed(im_run *run, size_t p, int call, int status) {
    run->result->reason = IM_CALL_FAILED;
    run->result->port = (int)p;
    run->result->call = call;
    run->result->status = status;
    return 1;
}

#define CHECK(p, call, expression) do { int status_ = (expression); \
    if (status_ > FMI2_WARNING) return failed(run, (p), (call), status_); } while (0)
#define TRY(expression) do { if (expression) return 1; } while (0)

static int push(im_run *run, size_t p) {
    im_port *port = &run->ports[p];
    if (!port->io.n_in) return 0;
    for (size_t i = 0; i < port->io.n_in; i++) port->io.in_buf[i] = run->row[port->io.feeds[i]];
    CHECK(p, IM_SET_REAL, port->io.set_real(port->io.component, port->io.in_vr, port->io.n_in, port->io.in_buf));
    return 0;
}

static int fetch(im_run *run, size_t p) {
    im_port *port = &run->ports[p];
    if (!port->io.n_out) return 0;
    CHECK(p, IM_GET_REAL, port->io.get_real(port->io.component, port->io.out_vr, port->io.n_out, run->row + port->io.offset));
    return 0;
}

/* _Feedthrough.set_inputs */
static int feed_inputs(im_run *run, size_t p) {
    im_port *port = &run->ports[p];
    if (!port->ft_in) return 0;
    for (size_t i = 0; i < port->ft_in; i++) port->ft_in_buf[i] = run->row[port->ft_sources[i]];
    CHECK(p, IM_SET_REAL, port->io.set_real(port->io.component, port->ft_in_vr, port->ft_in, port->ft_in_buf));
    return 0;
}

/* _Feedthrough.__call__ */
static int feed_through(im_run *run, size_t p) {
    TRY(feed_inputs(run, p));
    im_port *port = &run->ports[p];
    if (!port->ft_out) return 0;
    CHECK(p, IM_GET_REAL, port->io.get_real(port->io.component, port->ft_out_vr, port->ft_out, port->ft_out_buf));
    for (size_t i = 0; i < port->ft_out; i++) run->row[port->ft_targets[i]] = port->ft_out_buf[i];
    return 0;
}

/* -- Predictor ------------------------------------------------------------------------------------- */
static void predictions(const im_run *run, double *rows /* N_RULES x n */) {
    size_t n = run->n, length = (size_t)run->history_len[0];
    for (size_t i = 0; i < N_RULES * n; i++) rows[i] = 0.0;
    for (size_t age = 0; age < length; age++)
        for (size_t rule = 0; rule < N_RULES; rule++) {
            if (!(run->rule_lengths[rule] > (double)age)) continue;
            double c = run->coefficients[rule * DEPTH + age];
            for (size_t i = 0; i < n; i++) rows[rule * n + i] += c * run->history[age * n + i];
        }
    if (length < DEPTH)
        for (size_t rule = 0; rule < N_RULES; rule++)
            if (run->rule_lengths[rule] > (double)length)
                for (size_t i = 0; i < n; i++) rows[rule * n + i] = run->history[i];
}

static void predict(const im_run *run, double *U, double *widths) {
    size_t n = run->n;
    if (run->history_len[0] == 0.0) {
        for (size_t i = 0; i < n; i++) { U[i] = run->row[run->interface[i]]; widths[i] = 0.0; }
        return;
    }
    double rows[N_RULES * N1];
    predictions(run, rows);
    for (size_t i = 0; i < n; i++) {
        size_t rule = (size_t)run->chosen[i];
        U[i] = rows[rule * n + i];
        widths[i] = PREDICTION_MARGIN * run->errors[rule * n + i];
    }
}

static void accept(im_run *run, const double *U) {
    size_t n = run->n, length = (size_t)run->history_len[0];
    if (length) {
        double rows[N_RULES * N1];
        predictions(run, rows);
        for (size_t i = 0; i < N_RULES * n; i++) run->errors[i] = 0.5 * run->errors[i] + 0.5 * fabs(rows[i] - U[i % n]);
        for (size_t i = 0; i < n; i++) {
            size_t best = 0;       /* argmin: the first smallest, NaN wins as in numpy */
            for (size_t rule = 1; rule < N_RULES; rule++) {
                double e = run->errors[rule * n + i], b = run->errors[best * n + i];
                if (!isnan(b) && (isnan(e) || e < b)) best = rule;
            }
            run->chosen[i] = (double)best;
        }
    }
    size_t kept = length < DEPTH ? length : DEPTH - 1;
    memmove(run->history + n, run->history, kept * n * sizeof(double));
    memcpy(run->history, U, n * sizeof(double));
    run->history_len[0] = (double)(kept + 1);
}

/* -- the master's model ---------------------------------------------------------------------------- */
static void interface_values(const im_run *run, double *G) {
    for (size_t i = 0; i < run->n; i++) {
        G[i] = run->row[run->interface[i]];
        if (!run->trailed) G[i] = G[i] + run->drift[i];
    }
}

/* _ImplicitRun._evaluate: G(U) */
static int evaluate(im_run *run, const double *U, double *G) {
    size_t n = run->n, np_ = run->n_probes;
    double d[N1], Y[np_ + 1];
    for (size_t j = 0; j < n; j++) d[j] = U[j] - run->U_b[j];
    matvec(run->S, n, d, np_, n, Y);
    for (size_t i = 0; i < np_; i++) Y[i] = run->Y_b[i] + Y[i];
    for (size_t i = 0; i < np_; i++)
        if (!isfinite(Y[i])) {
            memcpy(run->bad_U, U, n * sizeof(double));
            run->result->reason = IM_MODEL_NOT_FINITE;
            return 1;
        }
    for (size_t i = 0; i < np_; i++) run->row[run->probes[i]] = Y[i];
    for (size_t f = 0; f < run->n_followers; f++) TRY(feed_through(run, (size_t)run->followers[f]));
    interface_values(run, G);
    return 0;
}

/* InterfaceSolver._residual */
static int residual(im_run *run, const double *U, double *r) {
    double G[N1];
    run->solver_counts[0] += 1.0;
    TRY(evaluate(run, U, G));
    for (size_t i = 0; i < run->n; i++) r[i] = U[i] - G[i];
    return 0;
}

/* -- InterfaceSolver ------------------------------------------------------------------------------- */
static int refresh_jacobian(im_run *run, const double *U, const double *r, const double *tol) {
    size_t n = run->n;
    double G[N1], Up[N1], Um[N1], rp[N1], rm[N1];
    run->solver_counts[1] += 1.0;
    for (size_t i = 0; i < n; i++) G[i] = U[i] - r[i];
    for (size_t j = 0; j < n; j++) {
        for (size_t i = 0; i < n; i++) Up[i] = U[i] + (i == j ? tol[j] : 0.0);
        TRY(residual(run, Up, rp));
        for (size_t i = 0; i < n; i++) Um[i] = U[i] - (i == j ? tol[j] : 0.0);
        TRY(residual(run, Um, rm));
        for (size_t i = 0; i < n; i++) {
            double forward = (Up[i] - rp[i] - G[i]) / tol[j];
            double backward = (G[i] - (Um[i] - rm[i])) / tol[j];
            int agree = fabs(forward - backward) <= 0.5 * (fabs(forward) + fabs(backward));
            double one_sided = fabs(forward) < fabs(backward) ? forward : backward;
            run->dG[i * n + j] = agree ? 0.5 * (forward + backward) : one_sided;
        }
    }
    run->dG_known[0] = 1.0;
    return 0;
}

static double slope(const im_run *run, size_t k) {
    double s = 1.0 - run->dG[k * run->n + k];
    return s != 0.0 ? s : 1.0;
}

static void newton_step(const im_run *run, const double *r, const size_t *smooth, size_t m, double *step) {
    size_t n = run->n;
    double J[m * m + 1], inv[m * m + 1], rs[m + 1];
    for (size_t a = 0; a < m; a++) {
        rs[a] = r[smooth[a]];
        for (size_t b = 0; b < m; b++) J[a * m + b] = (a == b ? 1.0 : 0.0) - run->dG[smooth[a] * n + smooth[b]];
    }
    inverse(run, J, m, inv);
    matvec(inv, m, rs, m, m, step);
    for (size_t a = 0; a < m; a++) step[a] = -step[a];
}

static double step_size_of(const double *step, const size_t *smooth, size_t m, const double *tol) {
    double size = -INFINITY;
    for (size_t a = 0; a < m; a++) size = max_np(size, fabs(step[a]) / tol[smooth[a]]);
    return size;
}

/* InterfaceSolver._newton: jump_k[k] gets the step length of each component found crossing a jump. */
static int newton(im_run *run, double *U, double *r, const size_t *smooth, size_t m, const double *tol,
                  int *jumped, double *jump_width) {
    size_t n = run->n;
    double previous = 0.0, step[N1], trial[N1], r_trial[N1];
    int has_previous = 0;
    *jumped = 0;
    for (int it = 0; it < MAX_NEWTON; it++) {
        newton_step(run, r, smooth, m, step);
        double size = step_size_of(step, smooth, m, tol);
        if (size <= 1.0) break;
        if (has_previous && size > SLOW_CONTRACTION * previous) {
            TRY(refresh_jacobian(run, U, r, tol));
            newton_step(run, r, smooth, m, step);
            size = step_size_of(step, smooth, m, tol);
        }
        memcpy(trial, U, n * sizeof(double));
        for (size_t a = 0; a < m; a++) trial[smooth[a]] += step[a];
        TRY(residual(run, trial, r_trial));
        int any = 0;
        for (size_t a = 0; a < m; a++) {
            size_t k = smooth[a];
            int crossed = sign_np(r_trial[k]) == -sign_np(r[k]) && fabs(r_trial[k]) > JUMP_RATIO * fabs(r[k])
                          && fabs(step[a]) > tol[k];
            jump_width[k] = crossed ? fabs(step[a]) : -1.0;
            any |= crossed;
        }
        memcpy(U, trial, n * sizeof(double));
        memcpy(r, r_trial, n * sizeof(double));
        previous = size;
        has_previous = 1;
        if (any) { *jumped = 1; return 0; }
    }
    return 0;
}

/* _Bracket */
enum { PHASE_CENTRE, PHASE_WALK, PHASE_REFINE };
enum { KIND_NONE, KIND_SMOOTH, KIND_JUMP };

typedef struct {
    size_t k, n;
    double x0, width, goal, slope, expected, x;
    int done, kind, has_residual, reversed, widenings, refinements, phase, kept;
    double direction, step, a, b, r_a_k, r_b_k, f_a, f_b, widths[3];
    double *residual, *r0, *r_a, *r_b;     /* n each */
} bracket;

static void b_finish_if_narrow(bracket *br, int force) {
    if (force || fabs(br->b - br->a) <= 2.0 * br->goal) {
        double theta = br->r_a_k / (br->r_a_k - br->r_b_k);
        br->x = br->a + theta * (br->b - br->a);
        for (size_t i = 0; i < br->n; i++) br->residual[i] = br->r_a[i] + theta * (br->r_b[i] - br->r_a[i]);
        br->has_residual = 1;
        int jump = fabs(br->r_b_k - br->r_a_k) > JUMP_SLOPE * fabs(br->slope) * fabs(br->b - br->a);
        br->kind = jump ? KIND_JUMP : KIND_SMOOTH;
        br->done = 1;
    }
}

static int b_holds_jump(const bracket *br) {
    return fabs(br->r_b_k - br->r_a_k) > JUMP_SLOPE * fabs(br->slope) * fabs(br->b - br->a);
}

static void b_walk(bracket *br, double a, const double *r_a, double direction) {
    br->phase = PHASE_WALK;
    br->a = a;
    if (br->r_a != r_a) memcpy(br->r_a, r_a, br->n * sizeof(double));
    br->direction = direction;
    br->r_a_k = r_a[br->k];
    br->step = max_py(br->width, direction * (br->expected - br->x0) + br->width);
}

static void b_centre(bracket *br, const double *r0) {
    memcpy(br->r0, r0, br->n * sizeof(double));
    double r0_k = r0[br->k];
    if (r0_k == 0.0) {
        br->kind = KIND_SMOOTH;
        br->done = 1;
        memcpy(br->residual, r0, br->n * sizeof(double));
        br->has_residual = 1;
    } else {
        b_walk(br, br->x0, r0, (double)(-sign_int(r0_k * br->slope)));
    }
}

static void b_refine(bracket *br, double b, const double *r_b) {
    br->phase = PHASE_REFINE;
    br->b = b;
    memcpy(br->r_b, r_b, br->n * sizeof(double));
    br->r_a_k = br->r_a[br->k];
    br->r_b_k = r_b[br->k];
    br->f_a = br->r_a_k;
    br->f_b = br->r_b_k;
    br->kept = 0;
    br->widths[0] = br->widths[1] = INFINITY;
    br->widths[2] = fabs(b - br->a);
    b_finish_if_narrow(br, 0);
}

static double b_next_point(const bracket *br) {
    if (br->done || br->phase == PHASE_CENTRE) return br->x;
    if (br->phase == PHASE_WALK) return br->x0 + br->direction * br->step;
    double a = br->a, b = br->b;
    if (b_holds_jump(br)) return 0.5 * (a + b);
    double c = b - br->f_b * (b - a) / (br->f_b - br->f_a);
    double lo = b < a ? b : a, hi = b > a ? b : a;
    if (br->widths[2] > 0.5 * br->widths[0] || !(lo < c && c < hi)) c = 0.5 * (a + b);
    return c;
}

static void b_update(bracket *br, double c, const double *r) {
    if (br->done) return;
    double r_k = r[br->k];
    if (br->phase == PHASE_CENTRE) {
        b_centre(br, r);
    } else if (br->phase == PHASE_WALK) {
        if (sign_int(r_k) != sign_int(br->r_a_k)) {
            b_refine(br, c, r);
        } else if (br->widenings >= MAX_WIDENINGS) {
            br->done = 1;
        } else if (fabs(r_k) > fabs(br->r_a_k) && !br->reversed) {
            br->reversed = 1;
            b_walk(br, br->x0, br->r0, -br->direction);
        } else {
            br->a = c;
            memcpy(br->r_a, r, br->n * sizeof(double));
            br->r_a_k = r_k;
            br->step *= WIDEN;
            br->widenings += 1;
        }
    } else if (fabs(r_k) <= fabs(br->slope) * br->goal) {
        br->x = c;
        br->kind = KIND_SMOOTH;
        br->done = 1;
        memcpy(br->residual, r, br->n * sizeof(double));
        br->has_residual = 1;
    } else {
        if (sign_int(r_k) == sign_int(br->r_b_k)) {
            br->b = c;
            memcpy(br->r_b, r, br->n * sizeof(double));
            br->f_b = br->r_b_k = r_k;
            br->f_a = br->kept == -1 ? 0.5 * br->f_a : br->f_a;
            br->kept = -1;
        } else {
            br->a = c;
            memcpy(br->r_a, r, br->n * sizeof(double));
            br->f_a = br->r_a_k = r_k;
            br->f_b = br->kept == 1 ? 0.5 * br->f_b : br->f_b;
            br->kept = 1;
        }
        br->widths[0] = br->widths[1];
        br->widths[1] = br->widths[2];
        br->widths[2] = fabs(br->b - br->a);
        br->refinements += 1;
        b_finish_if_narrow(br, br->refinements >= MAX_REFINEMENTS);
    }
}

/* InterfaceSolver._learn_coupling */
static void learn_coupling(im_run *run, size_t k, const double *previous, const double *located, const double *goal) {
    size_t n = run->n;
    double moved[N1], largest = -INFINITY;
    for (size_t i = 0; i < n; i++) moved[i] = located[i] - previous[i];
    moved[k] = 0.0;
    double norm2 = dot(moved, moved, n);
    for (size_t i = 0; i < n; i++) largest = max_py(largest, fabs(moved[i] / goal[i]));
    if (norm2 == 0.0 || largest < COUPLING_EVIDENCE) return;
    double *row = run->coupling + k * n;
    double mismatch = located[k] - previous[k] + dot(row, moved, n);
    for (size_t i = 0; i < n; i++) row[i] -= mismatch * moved[i] / norm2;
}

/* InterfaceSolver._search; *r_known says whether r holds the residual at U. */
static int search(im_run *run, double *U, double *r, int *r_known, size_t *components, size_t m,
                  const double *widths, const double *goal, double *last, int *has_last) {
    size_t n = run->n;
    if (m > 1) {      /* the least coupled first: a stable sort on the dependence (NaN last) */
        double dependence[m], magnitude[N1];
        for (size_t a = 0; a < m; a++) {
            size_t k = components[a];
            for (size_t j = 0; j < n; j++) magnitude[j] = fabs(run->coupling[k * n + j]);
            dependence[a] = dot(magnitude, goal, n) / goal[k];
        }
        for (size_t a = 1; a < m; a++) {
            double d = dependence[a];
            size_t c = components[a], b = a;
            while (b > 0 && (isnan(dependence[b - 1]) ? !isnan(d) : d < dependence[b - 1])) {
                dependence[b] = dependence[b - 1];
                components[b] = components[b - 1];
                b--;
            }
            dependence[b] = d;
            components[b] = c;
        }
    }
    double residual_buf[N1], r0[N1], r_a[N1], r_b[N1], trial[N1], r_trial[N1], diff[N1];
    for (size_t a = 0; a < m; a++) {
        size_t k = components[a];
        double expected = U[k];
        if (has_last[k]) {
            for (size_t j = 0; j < n; j++) diff[j] = last[k * n + j] - U[j];
            expected = last[k * n + k] + dot(run->coupling + k * n, diff, n);
        }
        bracket br = {0};
        br.k = k; br.n = n; br.x0 = br.x = U[k]; br.width = widths[k]; br.goal = goal[k];
        br.slope = slope(run, k); br.expected = expected; br.phase = PHASE_CENTRE; br.kind = KIND_NONE;
        br.residual = residual_buf; br.r0 = r0; br.r_a = r_a; br.r_b = r_b;
        if (*r_known) b_centre(&br, r);
        memcpy(trial, U, n * sizeof(double));
        int trial_known = *r_known;
        if (trial_known) memcpy(r_trial, r, n * sizeof(double));
        while (!br.done) {
            trial[k] = b_next_point(&br);
            TRY(residual(run, trial, r_trial));
            trial_known = 1;
            double sum = 0.0;
            for (size_t i = 0; i < n; i++) sum += r_trial[i];
            if (!isfinite(sum)) break;
            b_update(&br, trial[k], r_trial);
        }
        run->switching[k] = br.kind == KIND_JUMP ? 1.0 : 0.0;
        int evaluated_there = trial[k] == br.x;
        U[k] = br.x;
        if (br.has_residual) { memcpy(r, br.residual, n * sizeof(double)); *r_known = 1; }
        else if (evaluated_there && trial_known) { memcpy(r, r_trial, n * sizeof(double)); *r_known = 1; }
        else *r_known = 0;
        if (run->switching[k] != 0.0) {
            if (has_last[k]) learn_coupling(run, k, last + k * n, U, goal);
            memcpy(last + k * n, U, n * sizeof(double));
            has_last[k] = 1;
        }
    }
    return 0;
}

/* InterfaceSolver.solve: found from U_b with G(U_b) = G_b; widths NULL for none. */
static int solve(im_run *run, const double *U_b, const double *G_b, const double *widths_in, double *U) {
    size_t n = run->n;
    double goal[N1], tol[N1], widths[N1], r[N1], start[N1], last[n * n + 1], jump_width[N1];
    int has_last[N1], r_known = 1;
    size_t switching[N1], smooth[N1];
    for (size_t k = 0; k < n; k++) {
        tol[k] = tolerance(run, U_b, k);
        goal[k] = PRECISION * tol[k];
        widths[k] = widths_in == NULL ? goal[k] : max_np(widths_in[k], goal[k]);
        U[k] = U_b[k];
        r[k] = U_b[k] - G_b[k];
    }
    if (run->dG_known[0] == 0.0) TRY(refresh_jacobian(run, U, r, tol));
    for (size_t k = 0; k < n; k++) {
        has_last[k] = run->switching[k] != 0.0;
        if (has_last[k]) memcpy(last + k * n, U_b, n * sizeof(double));
    }
    for (int pass = 0; pass < MAX_PASSES; pass++) {
        memcpy(start, U, n * sizeof(double));
        size_t m = 0;
        for (size_t k = 0; k < n; k++) if (run->switching[k] != 0.0) switching[m++] = k;
        if (m) {
            TRY(search(run, U, r, &r_known, switching, m, widths, goal, last, has_last));
            for (size_t a = 0; a < m; a++) widths[switching[a]] = goal[switching[a]];
        }
        size_t s = 0;
        for (size_t k = 0; k < n; k++) if (run->switching[k] == 0.0) smooth[s++] = k;
        if (s) {
            if (!r_known) { TRY(residual(run, U, r)); r_known = 1; }
            int jumped;
            TRY(newton(run, U, r, smooth, s, goal, &jumped, jump_width));
            if (jumped)
                for (size_t a = 0; a < s; a++)
                    if (jump_width[smooth[a]] >= 0.0) {
                        run->switching[smooth[a]] = 1.0;
                        widths[smooth[a]] = jump_width[smooth[a]];
                    }
        }
        int moved = 0;
        for (size_t k = 0; k < n; k++) moved |= !(fabs(U[k] - start[k]) <= goal[k]);
        if (!moved) break;
    }
    return 0;
}

/* -- the master's step ----------------------------------------------------------------------------- */
static int sweep(im_run *run, const double *U, const long *indices, size_t count, double t, int restore) {
    for (size_t i = 0; i < run->n; i++) run->row[run->interface[i]] = U[i];
    for (size_t a = 0; a < count; a++) {
        size_t p = (size_t)indices[a];
        im_port *port = &run->ports[p];
        if (restore) CHECK(p, IM_SET_STATE, port->set_state(port->io.component, port->state));
        TRY(push(run, p));
        CHECK(p, IM_DO_STEP, port->io.do_step(port->io.component, t, run->step_size, port->io.no_set_fmu_state_prior));
        TRY(fetch(run, p));
    }
    return 0;
}

static int step_trailing(im_run *run, const double *U, double t, const double *before) {
    size_t n = run->n;
    TRY(sweep(run, U, run->trailing, run->n_trailing, t, run->trailed));
    if (before != NULL)
        for (size_t i = 0; i < n; i++) {
            int smooth = run->drifting[i] != 0.0 && run->switching[i] == 0.0;
            run->drift[i] = smooth ? run->row[run->interface[i]] - before[i] : 0.0;
        }
    run->counts[C_FOLLOWER_STEPS] += (double)run->n_trailing;
    run->trailed = 1;
    return 0;
}

static int take_base(im_run *run, const double *U) {
    double sum = 0.0;
    for (size_t i = 0; i < run->n_row; i++) sum += run->row[i];
    if (!isfinite(sum)) { run->result->reason = IM_ROW_NOT_FINITE; return 1; }
    memcpy(run->U_b, U, run->n * sizeof(double));
    for (size_t i = 0; i < run->n_probes; i++) run->Y_b[i] = run->row[run->probes[i]];
    memcpy(run->base_row, run->row, run->n_row * sizeof(double));
    return 0;
}

static int sensitivities(im_run *run, double t) {
    size_t n = run->n;
    double moved[N1];
    for (size_t j = 0; j < n; j++) {
        double increment = SENSITIVITY_INCREMENT * max_py(fabs(run->U_b[j]), run->nominal[j]);
        memcpy(moved, run->U_b, n * sizeof(double));
        moved[j] += increment;
        TRY(sweep(run, moved, run->sensed, run->n_sensed, t, 1));
        run->counts[C_SENSITIVITY_SWEEPS] += 1.0;
        for (size_t i = 0; i < run->n_probes; i++)
            run->S[i * n + j] = (run->row[run->probes[i]] - run->Y_b[i]) / increment;
    }
    memcpy(run->row, run->base_row, run->n_row * sizeof(double));
    for (size_t i = 0; i < run->n_probes * n; i++)
        if (!isfinite(run->S[i])) { run->result->reason = IM_S_NOT_FINITE; return 1; }
    run->stale = 1;
    run->counts[C_SENSITIVITIES_DUE] = 0.0;
    run->counts[C_REFRESHES] += 1.0;
    run->dG_known[0] = 0.0;
    return 0;
}

static int settle(im_run *run, const double *U, const double *consistent, double t) {
    if (run->stale) {
        TRY(sweep(run, U, run->sensed, run->n_sensed, t, 1));
        run->counts[C_SENSITIVITY_SWEEPS] += 1.0;
        run->stale = 0;
    }
    memcpy(run->row, run->base_row, run->n_row * sizeof(double));
    for (size_t f = 0; f < run->n_followers; f++) TRY(feed_inputs(run, (size_t)run->followers[f]));
    for (size_t i = 0; i < run->n; i++) run->row[run->interface[i]] = U[i];
    accept(run, consistent);
    int any = 0;
    for (size_t i = 0; i < run->n; i++) any |= run->switching[i] != 0.0;
    run->counts[C_SWITCHING_STEPS] += (double)any;
    return 0;
}

/* The step after the states are saved (_ImplicitRun._step inside its try). */
static int iterate(im_run *run, double t) {
    size_t n = run->n;
    double U[N1], widths[N1], found[N1], G[N1], before[N1], previous = 0.0;
    int has_widths = 1, has_previous = 0, sweeps = 1;
    predict(run, U, widths);
    TRY(sweep(run, U, run->first_sweep, run->n_first, t, 0));
    run->counts[C_SWEEPS] += 1.0;
    for (size_t a = 0; a < run->n_trailing; a++) {      /* _set_trailing_inputs */
        TRY(push(run, (size_t)run->trailing[a]));
        TRY(fetch(run, (size_t)run->trailing[a]));
    }
    run->trailed = run->n_trailing == 0;
    for (;;) {
        TRY(take_base(run, U));
        if (run->counts[C_SENSITIVITIES_DUE] != 0.0) TRY(sensitivities(run, t));
        interface_values(run, G);
        TRY(solve(run, U, G, has_widths ? widths : NULL, found));
        double correction = 0.0;
        for (size_t i = 0; i < n; i++) correction = max_np(correction, fabs(found[i] - U[i]) / tolerance(run, U, i));
        has_widths = 0;
        if (correction <= 1.0 && run->trailed) break;
        if (correction <= 1.0) {
            memcpy(run->row, run->base_row, run->n_row * sizeof(double));
            for (size_t i = 0; i < n; i++) before[i] = run->row[run->interface[i]];
            TRY(step_trailing(run, U, t, before));
            continue;
        }
        if (sweeps >= MAX_SWEEPS) {
            run->counts[C_UNCONVERGED] += 1.0;
            run->counts[C_LARGEST_UNCONVERGED] = max_py(run->counts[C_LARGEST_UNCONVERGED], correction);
            break;
        }
        run->counts[C_SENSITIVITIES_DUE] = (sweeps >= SWEEPS_BEFORE_REFRESH ||
                                            (has_previous && correction > SLOW_ITERATION * previous)) ? 1.0 : 0.0;
        memcpy(U, found, n * sizeof(double));
        previous = correction;
        has_previous = 1;
        TRY(sweep(run, U, run->sensed, run->n_sensed, t, 1));
        run->stale = 0;
        run->counts[C_SWEEPS] += 1.0;
        sweeps += 1;
        int was_trailed = run->trailed;
        for (size_t i = 0; i < n; i++) before[i] = U[i] - run->drift[i];
        TRY(step_trailing(run, U, t, was_trailed ? NULL : before));
    }
    return settle(run, U, found, t);
}

/* One communication step from t by h (_ImplicitRun._step); 0 when it succeeded. */
static int step(im_run *run, double t, double h) {
    run->step_size = h;
    size_t saved = 0;
    int ended = 0;
    for (; saved < run->n_looped; saved++) {
        size_t p = (size_t)run->looped[saved];
        im_port *port = &run->ports[p];
        port->state = NULL;
        int status = port->get_state(port->io.component, &port->state);
        if (status > FMI2_WARNING) { ended = failed(run, p, IM_GET_STATE, status); break; }
    }
    if (!ended) ended = iterate(run, t);
    for (size_t a = 0; a < saved; a++) {     /* the finally: a failing free ends the run with its own error */
        size_t p = (size_t)run->looped[a];
        im_port *port = &run->ports[p];
        int status = port->free_state(port->io.component, &port->state);
        port->state = NULL;
        if (status > FMI2_WARNING) ended = failed(run, p, IM_FREE_STATE, status);
    }
    return ended;
}

/* Steps k = k0 .. k0 + n_steps - 1 of size h from t0 + k h, the row copied to `prev` before each. */
void im_run_steps(im_run *run, double t0, double h, long k0, long n_steps, im_result *result) {
    run->result = result;
    result->steps = 0;
    result->reason = IM_DONE;
    for (long s = 0; s < n_steps; s++) {
        memcpy(run->prev, run->row, run->n_row * sizeof(double));
        if (step(run, t0 + (double)(k0 + s) * h, h)) return;
        result->steps = s + 1;
    }
}

/* One step from t by h (`_ImplicitRun.take_step`). */
void im_take_step(im_run *run, double t, double h, im_result *result) {
    run->result = result;
    result->steps = 0;
    result->reason = IM_DONE;
    if (!step(run, t, h)) result->steps = 1;
}
