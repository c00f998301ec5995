"""Generate ``fmus/plant/arm_terms/`` and ``fmus/plant/native/arm_terms.c``: closed-form inertia and Coriolis terms of the flexible arm.

Development-time tool (needs sympy; the generated modules need nothing but the standard library).
Run from the repository root:  python tools/generate_arm_terms.py

Kinematics (planar, horizontal, De Luca and Siciliano's assumed-modes model, kept exact):
- link i is a beam along the x-axis of its frame; a point at abscissa x is at (x, w_i(x)) with
  w_i = sum_j phi_ij(x) delta_ij; frame 1 turns by theta1 about the origin;
- frame 2 sits at the tip of link 1 and is turned, relative to frame 1, by theta2 plus link 1's tip slope
  s1 = w_1'(l_1), with the exact rotation R(theta2 + s1) (De Luca and Siciliano linearise it);
- hub 1 (J_h1) turns with theta1; hub 2 (mass m_h2, rotor J_h2) sits at the tip of link 1 and turns with
  frame 2; an optional stator inertia J_s2 turns with the tip of link 1 (theta1 + s1);
- the payload (m_p, J_p) sits at the tip of link 2 and turns with its tip slope.

The kinetic energy T = 1/2 qdot^T M(q) qdot is assembled from these velocities; the integrals over each
link reduce, exactly, to the modal integrals int rho {1, x, x^2, phi_j, x phi_j, phi_j phi_k}. Then
M = d^2 T / d qdot^2 and C_ij = sum_k Gamma_ijk qdot_k with the Christoffel symbols of M, so that
Mdot - 2 C is skew-symmetric. q = [theta1, theta2, delta_1 (N1), delta_2 (N2)].
"""
from itertools import product
from pathlib import Path

import sympy as sp

MAX_MODES = 4
OUTPUT = Path(__file__).resolve().parent.parent / "fmus" / "plant" / "arm_terms"
C_OUTPUT = OUTPUT.parent / "native" / "arm_terms.c"


def link_parameters(i, n):
    """Symbols of link i: mass, first and second moments, modal integrals, tip values."""
    return dict(
        m=sp.Symbol(f"m{i}"), mc=sp.Symbol(f"mc{i}"), Jo=sp.Symbol(f"Jo{i}"), l=sp.Symbol(f"l{i}"),
        sigma=[sp.Symbol(f"sigma{i}_{j}") for j in range(n)],
        psi=[sp.Symbol(f"psi{i}_{j}") for j in range(n)],
        Phi=[[sp.Symbol(f"Phi{i}_{min(j, k)}{max(j, k)}") for k in range(n)] for j in range(n)],
        tip=[sp.Symbol(f"tip{i}_{j}") for j in range(n)],
        slope=[sp.Symbol(f"slope{i}_{j}") for j in range(n)],
    )


def parameter_symbols(link1, link2, lumped):
    """Flat, ordered list of every parameter symbol (the layout of the generated functions' ``p``)."""
    out = []
    for link in (link1, link2):
        out += [link["m"], link["mc"], link["Jo"], link["l"]]
        out += link["sigma"] + link["psi"] + link["tip"] + link["slope"]
        n = len(link["sigma"])
        out += [link["Phi"][j][k] for j in range(n) for k in range(j, n)]
    return out + list(lumped)


def distributed_energy(link, omega, base_velocity, w_syms, wdot_syms):
    """1/2 int rho |v(x)|^2 dx for v(x) = base + omega (-w, x) + (0, wdot), frame-local components.

    Expanded as a polynomial in X (abscissa) and P_j (phi_j(x)); each monomial is replaced by its
    modal integral, which is exact because v is linear in {1, x, phi_j(x)}.
    """
    X = sp.Symbol("X")
    P = sp.symbols(f"P0:{len(link['sigma'])}")
    w = sum(Pj * dj for Pj, dj in zip(P, w_syms))
    wdot = sum(Pj * dj for Pj, dj in zip(P, wdot_syms))
    vx = base_velocity[0] - omega * w
    vy = base_velocity[1] + omega * X + wdot
    poly = sp.Poly(sp.expand(vx ** 2 + vy ** 2), X, *P)
    total = 0
    for monomial, coeff in poly.terms():
        x_power, p_powers = monomial[0], monomial[1:]
        modes = [j for j, k in enumerate(p_powers) for _ in range(k)]
        if not modes:
            integral = {0: link["m"], 1: link["mc"], 2: link["Jo"]}[x_power]
        elif len(modes) == 1:
            integral = {0: link["sigma"], 1: link["psi"]}[x_power][modes[0]]
        else:
            assert x_power == 0 and len(modes) == 2
            integral = link["Phi"][modes[0]][modes[1]]
        total += coeff * integral
    return total / 2


def derive(n1, n2):
    """Return (q, qd, parameter symbols, M, C) for N1 = n1, N2 = n2 modes."""
    link1, link2 = link_parameters(1, n1), link_parameters(2, n2)
    m_h2, J_h1, J_h2, J_s2, m_p, J_p = sp.symbols("m_h2 J_h1 J_h2 J_s2 m_p J_p")
    th1, th2 = sp.symbols("th1 th2")
    d1 = list(sp.symbols(f"a0:{n1}"))
    d2 = list(sp.symbols(f"b0:{n2}"))
    q = [th1, th2] + d1 + d2
    qd = list(sp.symbols(f"qd0:{len(q)}"))
    rate = dict(zip(q, qd))
    dot = lambda e: sum(sp.diff(e, v) * rate[v] for v in q)  # noqa: E731

    tip1 = sum(t * a for t, a in zip(link1["tip"], d1))
    s1 = sum(t * a for t, a in zip(link1["slope"], d1))
    tip2 = sum(t * b for t, b in zip(link2["tip"], d2))
    s2 = sum(t * b for t, b in zip(link2["slope"], d2))
    w1 = rate[th1]
    T = J_h1 * w1 ** 2 / 2
    T += distributed_energy(link1, w1, (0, 0), d1, [rate[a] for a in d1])
    # velocity of link 1's tip in frame 1
    v1t = (-w1 * tip1, w1 * link1["l"] + dot(tip1))
    # the same vector in frame 2 (exact rotation by theta2 + s1)
    beta = th2 + s1
    u = (sp.cos(beta) * v1t[0] + sp.sin(beta) * v1t[1], -sp.sin(beta) * v1t[0] + sp.cos(beta) * v1t[1])
    w2 = w1 + dot(s1) + rate[th2]
    T += m_h2 * (v1t[0] ** 2 + v1t[1] ** 2) / 2 + J_h2 * w2 ** 2 / 2 + J_s2 * (w1 + dot(s1)) ** 2 / 2
    T += distributed_energy(link2, w2, u, d2, [rate[b] for b in d2])
    v2t = (u[0] - w2 * tip2, u[1] + w2 * link2["l"] + dot(tip2))
    T += m_p * (v2t[0] ** 2 + v2t[1] ** 2) / 2 + J_p * (w2 + dot(s2)) ** 2 / 2

    T = sp.expand(T)
    n = len(q)
    M = sp.Matrix(n, n, lambda i, j: sp.diff(T, qd[i], qd[j]))
    dM = [M.diff(v) for v in q]
    C = sp.zeros(n, n)
    for i, j in product(range(n), range(n)):
        C[i, j] = sum((dM[k][i, j] + dM[j][i, k] - dM[i][j, k]) * qd[k] for k in range(n)) / 2
    params = parameter_symbols(link1, link2, (m_h2, J_h1, J_h2, J_s2, m_p, J_p))
    return q, qd, params, M, C


def cse_outputs(outputs):
    """Common-subexpression elimination over a list of (target, expr): (replacements, reduced exprs)."""
    return sp.cse([e for _, e in outputs], symbols=sp.numbered_symbols("x"))


def emit_python(name, doc, params, outputs, reduced_form, q, qd):
    """Python source of ``name(q, qd, p, *out)`` assigning each (target, expr) of ``outputs``.

    Scalar arithmetic into preallocated arrays: the slow but dependency-free fallback of the C code.
    """
    replacements, reduced = reduced_form
    arrays = sorted({t.split("[")[0] for t, _ in outputs})
    lines = [f"def {name}(q, qd, p, {', '.join(arrays)}):", f'    """{doc}"""']
    lines.append(f"    {', '.join(map(str, params))}, = p")
    lines.append(f"    {', '.join(map(str, q))}, = q")
    lines.append(f"    {', '.join(map(str, qd))}, = qd")
    for sym, expr in replacements:
        lines.append(f"    {sym} = {sp.pycode(expr, fully_qualified_modules=False)}")
    for (target, _), expr in zip(outputs, reduced):
        lines.append(f"    {target} = {sp.pycode(expr, fully_qualified_modules=False)}")
    return lines


def emit_c(name, params, outputs, reduced_form, q, qd, n):
    """C source of ``void name(q, qd, p, M, h)`` with M row-major n x n; outputs use Python-style targets."""
    replacements, reduced = reduced_form
    lines = [f"static void {name}(const double *q, const double *qd, const double *p, double *M, double *h) {{"]
    lines += [f"    const double {s} = p[{i}];" for i, s in enumerate(params)]
    lines += [f"    const double {s} = q[{i}];" for i, s in enumerate(q)]
    lines += [f"    const double {s} = qd[{i}];" for i, s in enumerate(qd)]
    lines += [f"    const double {sym} = {sp.ccode(expr)};" for sym, expr in replacements]
    for (target, _), expr in zip(outputs, reduced):
        array, index = target.split("[")
        idx = [int(v) for v in index.rstrip("]").split(",")]
        flat = idx[0] * n + idx[1] if len(idx) == 2 else idx[0]
        lines.append(f"    {array}[{flat}] = {sp.ccode(expr)};")
    lines += [f"    M[{j * n + i}] = M[{i * n + j}];" for i in range(n) for j in range(i + 1, n)]
    return lines + ["}"]


def module_sources(n1, n2):
    """(Python module source, C function source) of the terms for N1 = n1, N2 = n2 modes."""
    q, qd, params, M, C = derive(n1, n2)
    n = len(q)
    lines = [
        f'"""Closed-form M(q) and C(q, qdot) of the flexible arm with N = ({n1}, {n2}) modes.',
        "",
        "GENERATED by tools/generate_arm_terms.py from the exact kinetic energy; do not edit by hand.",
        "The same expressions are compiled from native/arm_terms.c when a C compiler is available.",
        '"""',
        "from math import cos, sin",
        "",
        f"PARAMETER_NAMES = {tuple(str(s) for s in params)!r}",
        "", "",
    ]
    h = C * sp.Matrix(qd)
    outs = [(f"M[{i}, {j}]", M[i, j]) for i in range(n) for j in range(i, n)]
    outs += [(f"h[{i}]", h[i]) for i in range(n)]
    reduced = cse_outputs(outs)
    lines += emit_python("mass_and_bias", "Fill M with M(q) and h with C(q, qd) qd.", params, outs, reduced, q, qd)
    lines += [f"    M[{j}, {i}] = M[{i}, {j}]" for i in range(n) for j in range(i + 1, n)]
    lines += ["", ""]
    c_source = emit_c(f"mass_and_bias_{n1}{n2}", params, outs, reduced, q, qd, n)
    outs = [(f"C[{i}, {j}]", C[i, j]) for i in range(n) for j in range(n)]
    lines += emit_python("coriolis_matrix", "Fill C with C(q, qd) in Christoffel form.", params, outs,
                         cse_outputs(outs), q, qd)
    lines += [""]
    return "\n".join(lines), "\n".join(c_source)


PACKAGE_INIT = '''"""Closed-form inertia M(q) and Coriolis/centrifugal terms of the two-link flexible arm.

GENERATED by tools/generate_arm_terms.py from the exact kinetic energy; do not edit by hand.
One module per number of modes (N1, N2), 1..4 each, imported on first use by ``terms``.
q = [theta1, theta2, delta_1j (N1), delta_2j (N2)]; ``p`` is the flat parameter tuple laid out as the
module's ``PARAMETER_NAMES``.
"""
from importlib import import_module


def terms(n1, n2):
    """The generated module for N1 = n1, N2 = n2 modes.

    ``mass_and_bias(q, qd, p, M, h)`` fills M (n x n) and h = C(q, qd) qd (n);
    ``coriolis_matrix(q, qd, p, C)`` fills C; ``PARAMETER_NAMES`` is the layout of the tuple p.
    """
    return import_module(f".n{n1}{n2}", __name__)
'''


C_HEADER = """/* Closed-form M(q) and C(q, qdot) qdot of the flexible arm, N1, N2 = 1..4 modes.
 *
 * GENERATED by tools/generate_arm_terms.py from the exact kinetic energy; do not edit by hand.
 * Parameter layout p: PARAMETER_NAMES of fmus/plant/arm_terms/nN1N2.py. M is row-major.
 */
#include <math.h>

#include "arm_terms.h"
"""


def generate():
    OUTPUT.mkdir(exist_ok=True)
    (OUTPUT / "__init__.py").write_text(PACKAGE_INIT)
    c_functions, table = [], []
    for n1, n2 in product(range(1, MAX_MODES + 1), repeat=2):
        python_source, c_source = module_sources(n1, n2)
        (OUTPUT / f"n{n1}{n2}.py").write_text(python_source)
        c_functions.append(c_source)
        table.append(f"    if (n1 == {n1} && n2 == {n2}) return mass_and_bias_{n1}{n2};")
        print(f"generated N = ({n1}, {n2})", flush=True)
    lookup = ["arm_terms_fn arm_terms_mass_and_bias(int n1, int n2) {", *table, "    return 0;", "}", ""]
    C_OUTPUT.write_text("\n\n".join([C_HEADER, *c_functions, "\n".join(lookup)]))


if __name__ == "__main__":
    generate()
