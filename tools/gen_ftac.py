#!/usr/bin/env python3
"""Derive the FTAC law symbolically and emit ``ehb_hil/core/controllers/_ftac_law.py``.

The paper's backstepping law (Section 3) needs the partial derivatives of the virtual controls
alpha2 and alpha3 with respect to every state, reference derivative and parameter estimate
(eq. 32-33, 42-43). Writing them by hand is where the paper slipped; here sympy derives them
exactly and emits plain Python (common sub-expressions shared), so the runtime needs no sympy.

Usage: ``python tools/gen_ftac.py`` (rewrites the module); ``--check`` exits 1 if the committed
module differs from what this script would write.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import sympy as sp

OUT = pathlib.Path(__file__).resolve().parents[1] / "ehb_hil" / "core" / "controllers" / "_ftac_law.py"

# The 17 parameter estimates, in the order of the paper (steps 2, 3, 4).
ESTIMATES = (
    "tau1", "a2", "a3", "D1",                        # step 2 (eq. 26-29)
    "a1", "a21", "a31", "D11",                       # step 3 (eq. 37-40)
    "tau2", "b1", "b2", "b3", "D2", "a11", "a22", "a32", "D12",  # step 4 (eq. 48-56)
)
STEP23 = ESTIMATES[:8]


class S0(sp.Function):
    """Singularity-free sig^q switch (value); S1..S3 are its derivatives."""

    def fdiff(self, argindex=1):
        return S1(self.args[0])


class S1(sp.Function):
    def fdiff(self, argindex=1):
        return S2(self.args[0])


class S2(sp.Function):
    def fdiff(self, argindex=1):
        return S3(self.args[0])


class S3(sp.Function):
    def fdiff(self, argindex=1):
        raise RuntimeError("the law must not need the 4th derivative of the switch")


def derive():
    x1, x2, x3, x4 = sp.symbols("x1 x2 x3 x4")
    xd = sp.symbols("xd0:5")
    th = {name: sp.Symbol("h_" + name) for name in ESTIMATES}
    prior = {name: sp.Symbol("p_" + name) for name in ESTIMATES}
    scale = {name: sp.Symbol("n_" + name) for name in ESTIMATES}
    gam = {name: sp.Symbol("g_" + name) for name in ESTIMATES}
    s1, s2, s7, s12 = sp.symbols("s1 s2 s7 s12")
    l1, l2, l7, l12 = sp.symbols("l1 l2 l7 l12")
    e1, e2, e3, e4 = sp.symbols("e1 e2 e3 e4")
    leak_s, leak_l = sp.symbols("leak_s leak_l")

    def rate(name, regressor):
        # Implementable update law (DESIGN §8): gradient term plus leakage towards the prior, with a
        # finite-time (sig^q) part; the printed laws use the unknown true error theta - theta_hat.
        err = prior[name] - th[name]
        return gam[name] * regressor + leak_l * scale[name] * S0(err / scale[name]) + leak_s * err

    # Step 1 (eq. 9-14).
    z1 = x1 - xd[0]
    alpha1 = -l1 * S0(z1) - s1 * z1 + xd[1]
    z2 = x2 - alpha1

    def d_dt_ref(expr, order_max):
        """Time derivative of expr through x_d, x_d', ... (x_d^(k) -> x_d^(k+1))."""
        return sum(sp.diff(expr, xd[k]) * xd[k + 1] for k in range(order_max + 1))

    # Step 2 (eq. 16-20, 26-29).
    alpha1_dot_known = sp.diff(alpha1, x1) * x2 + d_dt_ref(alpha1, 1)
    alpha2_bar = (-z1 - l2 * S0(z2) - s2 * z2 + th["a2"] * x1 + th["a3"] * x2
                  - sp.tanh(z2 / e1) * th["D1"] + alpha1_dot_known)
    alpha2 = th["tau1"] * alpha2_bar
    z3 = x3 - alpha2
    rates = {
        "tau1": rate("tau1", -z2 * alpha2_bar),
        "a2": rate("a2", -z2 * x1),
        "a3": rate("a3", -z2 * x2),
        "D1": rate("D1", z2 * sp.tanh(z2 / e1)),
    }

    # Step 3 (eq. 31-40). P2 multiplies the unknown x2' = a1 x3 - a2 x1 - a3 x2 + d1.
    P2 = sp.diff(alpha2, x2)
    H1 = (sp.diff(alpha2, x1) * x2 + d_dt_ref(alpha2, 2)
          + sum(sp.diff(alpha2, th[n]) * rates[n] for n in ("tau1", "a2", "a3", "D1")))
    alpha3 = (-th["a1"] * z2 - l7 * S0(z3) - s7 * z3 + th["a1"] * P2 * x3 - th["a21"] * P2 * x1
              - th["a31"] * P2 * x2 - P2 * sp.tanh(P2 * z3 / e2) * th["D11"] + H1)
    z4 = x4 - alpha3
    rates.update({
        "a1": rate("a1", z2 * z3 - z3 * P2 * x3),
        "a21": rate("a21", z3 * P2 * x1),
        "a31": rate("a31", z3 * P2 * x2),
        "D11": rate("D11", P2 * z3 * sp.tanh(P2 * z3 / e2)),
    })

    # Step 4 (eq. 42-56).
    P3 = sp.diff(alpha3, x2)
    H2 = (sp.diff(alpha3, x1) * x2 + sp.diff(alpha3, x3) * x4 + d_dt_ref(alpha3, 3)
          + sum(sp.diff(alpha3, th[n]) * rates[n] for n in STEP23))
    u_bar = (-z3 - l12 * S0(z4) - s12 * z4 - th["b1"] * x1 + th["b2"] * x3 + th["b3"] * x4
             - sp.tanh(z4 / e3) * th["D2"] + th["a11"] * P3 * x3 - th["a22"] * P3 * x1
             - th["a32"] * P3 * x2 - P3 * sp.tanh(P3 * z4 / e4) * th["D12"] + H2)
    u = th["tau2"] * u_bar
    rates.update({
        "tau2": rate("tau2", -z4 * u_bar),
        "b1": rate("b1", z4 * x1),
        "b2": rate("b2", -z4 * x3),
        "b3": rate("b3", -z4 * x4),
        "D2": rate("D2", z4 * sp.tanh(z4 / e3)),
        "a11": rate("a11", -z4 * P3 * x3),
        "a22": rate("a22", z4 * P3 * x1),
        "a32": rate("a32", z4 * P3 * x2),
        "D12": rate("D12", z4 * P3 * sp.tanh(P3 * z4 / e4)),
    })

    inputs = ([x1, x2, x3, x4], list(xd), [th[n] for n in ESTIMATES])
    consts = ([s1, s2, s7, s12, l1, l2, l7, l12, e1, e2, e3, e4, leak_s, leak_l]
              + [prior[n] for n in ESTIMATES] + [scale[n] for n in ESTIMATES]
              + [gam[n] for n in ESTIMATES])
    outputs = ([u, z1, z2, z3, z4, alpha1, alpha2, alpha3, P2, P3, H1, H2]
               + [rates[n] for n in ESTIMATES])
    return inputs, consts, outputs


def emit() -> str:
    (xs, xds, ths), consts, outputs = derive()
    reps, reduced = sp.cse(outputs, symbols=sp.numbered_symbols("c"), optimizations="basic")
    printer = sp.printing.pycode.PythonCodePrinter({"fully_qualified_modules": False})

    def code(expr) -> str:
        text = printer.doprint(expr)
        return text.replace("math.tanh", "tanh")

    lines = [
        '"""Generated by tools/gen_ftac.py from the symbolic FTAC derivation. Do not edit."""',
        "",
        "# flake8: noqa",
        "from math import tanh",
        "",
        "ESTIMATES = " + repr(ESTIMATES),
        "CONSTANTS = " + repr(tuple(str(c) for c in consts)),
        "OUTPUTS = ('u', 'z1', 'z2', 'z3', 'z4', 'alpha1', 'alpha2', 'alpha3', 'P2', 'P3', 'H1', 'H2')"
        " + tuple('rate_' + n for n in ESTIMATES)",
        "",
        "",
        "def make_law(constants, S0, S1, S2, S3):",
        '    """Bind the gains and the switch functions; return law(x, xd, estimates) -> outputs."""',
        "    (" + ", ".join(str(c) for c in consts) + ",) = constants",
        "",
        "    def law(x, xd, h):",
        "        " + ", ".join(str(s) for s in xs) + " = x",
        "        " + ", ".join(str(s) for s in xds) + " = xd",
        "        (" + ", ".join(str(s) for s in ths) + ",) = h",
    ]
    for sym, expr in reps:
        lines.append(f"        {sym} = {code(expr)}")
    lines.append("        return (")
    for expr in reduced:
        lines.append(f"            {code(expr)},")
    lines.append("        )")
    lines.append("")
    lines.append("    return law")
    lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="fail if the committed module is stale")
    args = parser.parse_args(argv)
    text = emit()
    if args.check:
        current = OUT.read_text() if OUT.exists() else ""
        if current != text:
            print(f"{OUT} is stale: run python tools/gen_ftac.py", file=sys.stderr)
            return 1
        return 0
    OUT.write_text(text)
    print(f"wrote {OUT} ({len(text.splitlines())} lines)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
