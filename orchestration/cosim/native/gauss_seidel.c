/*
 * gauss_seidel.c - the Gauss-Seidel master's fixed-step loop over FMI 2.0 co-simulation instances,
 * for the steps between two output rows (orchestration/cosim/native_steps.py is its Python side).
 *
 * It makes exactly the calls of the Python loop (orchestration/cosim/master.py, `macro_step`), in the
 * same order and with the same arguments, through the instances' own fmi2SetReal, fmi2DoStep and
 * fmi2GetReal: per step, for each instance in the visiting order, its inputs are copied from the
 * output row into its input buffer and set, it steps from t_k = t0 + k h, and its outputs are got
 * into its slice of the row. Before each step the row is copied to `previous` (the last consistent
 * communication point). It stops after the step in which a call returned a status above fmi2Warning
 * (naming the instance and the call) or the row became non-finite. Nothing here knows the models.
 */
#include <math.h>
#include <string.h>

#include "fmi2_port.h"


/* Where a loop stopped early. */
enum { GS_DONE = 0, GS_CALL_FAILED = 1, GS_NOT_FINITE = 2 };
enum { GS_SET_REAL = 0, GS_DO_STEP = 1, GS_GET_REAL = 2 };

typedef struct {
    long steps;                 /* steps completed (the failing one not counted) */
    int reason;                 /* GS_DONE, GS_CALL_FAILED, GS_NOT_FINITE */
    int port;                   /* index of the failing instance */
    int call;                   /* GS_SET_REAL, GS_DO_STEP, GS_GET_REAL */
    int status;                 /* its fmi2Status */
} gs_result;

static int row_finite(const double *row, size_t n) {
    double sum = 0.0;
    for (size_t i = 0; i < n; i++) sum += row[i];
    return isfinite(sum);
}

/* Steps k = k0 .. k0 + n_steps - 1 of size h from t0 + k h; see the header comment. */
void gs_run(const fmi2_port *ports, size_t n_ports, double *row, double *previous, size_t n_row, double t0,
            double h, long k0, long n_steps, gs_result *result) {
    result->steps = 0;
    result->reason = GS_DONE;
    for (long s = 0; s < n_steps; s++) {
        double t = t0 + (double)(k0 + s) * h;
        memcpy(previous, row, n_row * sizeof(double));
        for (size_t p = 0; p < n_ports; p++) {
            const fmi2_port *port = &ports[p];
            int status;
            if (port->n_in) {
                for (size_t i = 0; i < port->n_in; i++) port->in_buf[i] = row[port->feeds[i]];
                status = port->set_real(port->component, port->in_vr, port->n_in, port->in_buf);
                if (status > FMI2_WARNING) { result->reason = GS_CALL_FAILED; result->port = (int)p;
                                             result->call = GS_SET_REAL; result->status = status; return; }
            }
            status = port->do_step(port->component, t, h, port->no_set_fmu_state_prior);
            if (status > FMI2_WARNING) { result->reason = GS_CALL_FAILED; result->port = (int)p;
                                         result->call = GS_DO_STEP; result->status = status; return; }
            if (port->n_out) {
                status = port->get_real(port->component, port->out_vr, port->n_out, row + port->offset);
                if (status > FMI2_WARNING) { result->reason = GS_CALL_FAILED; result->port = (int)p;
                                             result->call = GS_GET_REAL; result->status = status; return; }
            }
        }
        if (!row_finite(row, n_row)) { result->reason = GS_NOT_FINITE; return; }
        result->steps = s + 1;
    }
}
