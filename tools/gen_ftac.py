#!/usr/bin/env python3
"""Derive the FTAC law symbolically and emit ``ehb_hil/core/controllers/_ftac_law.py``.

The paper's backstepping law (Section 3) needs the partial derivatives of the virtual controls
alpha2 and alpha3 with respect to every state, reference derivative and parameter estimate
(eq. 32-33, 42-43), and alpha3 already contains first partials of alpha2, so the control needs
second partials. Writing them by hand is where the paper slipped. Differentiating the expanded
expressions swells beyond what sympy handles in minutes, so the law is built as a straight-line
program of named intermediates and differentiated by the chain rule over that program (symbolic
forward-mode differentiation): every partial is itself a new intermediate. The emitted module is
plain Python and needs no sympy at run time.

Usage: ``python tools/gen_ftac.py`` rewrites the module; ``--check`` exits 1 if the committed
module differs from what this script would write.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import sympy as sp
from sympy.printing.pycode import PythonCodePrinter

OUT = pathlib.Path(__file__).resolve().parents[1] / "ehb_hil" / "core" / "controllers" / "_ftac_law.py"

# The 17 parameter estimates, in the order of the paper (steps 2, 3, 4).
ESTIMATES = (
    "tau1", "a2", "a3", "D1",                                    # step 2 (eq. 26-29)
    "a1", "a21", "a31", "D11",                                   # step 3 (eq. 37-40)
    "tau2", "b1", "b2", "b3", "D2", "a11", "a22", "a32", "D12",  # step 4 (eq. 48-56)
)
STEP2 = ESTIMATES[:4]
STEP23 = ESTIMATES[:8]
GAINS = ("s1", "s2", "s7", "s12", "l1", "l2", "l7", "l12", "e1", "e2", "e3", "e4", "leak_s", "leak_l")


class S0(sp.Function):
    """Singularity-free sig^q switch (value); S1..S3 are its derivatives (bound at run time)."""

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


class Program:
    """A straight-line program: intermediates defined in order from inputs and earlier ones."""

    def __init__(self, inputs):
        self.inputs = list(inputs)
        self.defs: list[tuple[sp.Symbol, sp.Expr]] = []
        self.deps: dict[sp.Symbol, frozenset] = {s: frozenset([s]) for s in self.inputs}
        self._grad: dict[tuple[sp.Symbol, sp.Symbol], sp.Expr] = {}
        self._count = 0
        self._expr: dict[sp.Symbol, sp.Expr] = {}
        self._calls: dict[sp.Expr, sp.Symbol] = {}

    def let(self, expr) -> sp.Expr:
        expr = sp.sympify(expr)
        if expr.is_Atom:
            return expr
        # Each switch or tanh evaluation becomes its own intermediate, so the chain rule reuses
        # it instead of re-evaluating the same call in every partial derivative.
        expr = expr.replace(lambda e: isinstance(e, (S0, S1, S2, S3, sp.tanh)), self._call)
        if expr.is_Atom:
            return expr
        return self._define(expr)

    def _call(self, call: sp.Expr) -> sp.Symbol:
        if call not in self._calls:
            self._calls[call] = self._define(call)
        return self._calls[call]

    def _define(self, expr: sp.Expr) -> sp.Symbol:
        sym = sp.Symbol(f"v{self._count}")
        self._count += 1
        self.deps[sym] = frozenset().union(*(self.deps.get(s, frozenset()) for s in expr.free_symbols))
        self.defs.append((sym, expr))
        self._expr[sym] = expr
        return sym

    def grad(self, value, wrt: sp.Symbol) -> sp.Expr:
        """Total partial derivative of ``value`` (an input, intermediate or expression) w.r.t. an input."""
        value = sp.sympify(value)
        if value.is_Number:
            return sp.Integer(0)
        if isinstance(value, sp.Symbol):
            if value in self.inputs:
                return sp.Integer(1 if value == wrt else 0)
            if value not in self.deps:  # a constant gain
                return sp.Integer(0)
            if wrt not in self.deps[value]:
                return sp.Integer(0)
            key = (value, wrt)
            if key not in self._grad:
                self._grad[key] = self.let(self._chain(self._expr[value], wrt))
            return self._grad[key]
        return self.let(self._chain(value, wrt))

    def _chain(self, expr, wrt):
        total = sp.Integer(0)
        for s in sorted(expr.free_symbols, key=str):
            if s in self.deps and wrt in self.deps[s]:
                total += sp.diff(expr, s) * self.grad(s, wrt)
        return total


def derive():
    x = sp.symbols("x1 x2 x3 x4")
    x1, x2, x3, x4 = x
    xd = sp.symbols("xd0:5")
    th = {name: sp.Symbol("h_" + name) for name in ESTIMATES}
    prior = {name: sp.Symbol("p_" + name) for name in ESTIMATES}
    scale = {name: sp.Symbol("n_" + name) for name in ESTIMATES}
    gam = {name: sp.Symbol("g_" + name) for name in ESTIMATES}
    s1, s2, s7, s12, l1, l2, l7, l12, e1, e2, e3, e4, leak_s, leak_l = sp.symbols(GAINS)
    prog = Program([*x, *xd, *th.values()])
    let, grad = prog.let, prog.grad

    def rate(name, regressor):
        # Implementable update law (docs/model.md#the-update-laws-leakage-to-a-nominal-prior): gradient term plus leakage towards the prior with a
        # finite-time (sig^q) part; the printed laws use the unknown true error theta - theta_hat.
        err = let((prior[name] - th[name]) / scale[name])
        return let(gam[name] * regressor + leak_l * scale[name] * S0(err) + leak_s * scale[name] * err)

    def ref_dot(value, order_max):
        """Time derivative of ``value`` through x_d^(k) -> x_d^(k+1), k = 0..order_max."""
        return sum(grad(value, xd[k]) * xd[k + 1] for k in range(order_max + 1))

    # Step 1 (eq. 9-14).
    z1 = let(x1 - xd[0])
    alpha1 = let(-l1 * S0(z1) - s1 * z1 + xd[1])
    z2 = let(x2 - alpha1)

    # Step 2 (eq. 16-20, 26-29).
    tz2 = let(sp.tanh(z2 / e1))
    alpha2_bar = let(-z1 - l2 * S0(z2) - s2 * z2 + th["a2"] * x1 + th["a3"] * x2 - tz2 * th["D1"]
                     + grad(alpha1, x1) * x2 + ref_dot(alpha1, 1))
    alpha2 = let(th["tau1"] * alpha2_bar)
    z3 = let(x3 - alpha2)
    rates = {
        "tau1": rate("tau1", -z2 * alpha2_bar),
        "a2": rate("a2", -z2 * x1),
        "a3": rate("a3", -z2 * x2),
        "D1": rate("D1", z2 * tz2),
    }

    # Step 3 (eq. 31-40). P2 multiplies the unknown x2' = a1 x3 - a2 x1 - a3 x2 + d1.
    P2 = grad(alpha2, x2)
    H1 = let(grad(alpha2, x1) * x2 + ref_dot(alpha2, 2)
             + sum(grad(alpha2, th[n]) * rates[n] for n in STEP2))
    tz3 = let(sp.tanh(P2 * z3 / e2))
    alpha3 = let(-th["a1"] * z2 - l7 * S0(z3) - s7 * z3 + th["a1"] * P2 * x3 - th["a21"] * P2 * x1
                 - th["a31"] * P2 * x2 - P2 * tz3 * th["D11"] + H1)
    z4 = let(x4 - alpha3)
    rates.update({
        "a1": rate("a1", z2 * z3 - z3 * P2 * x3),
        "a21": rate("a21", z3 * P2 * x1),
        "a31": rate("a31", z3 * P2 * x2),
        "D11": rate("D11", P2 * z3 * tz3),
    })

    # Step 4 (eq. 42-56).
    P3 = grad(alpha3, x2)
    H2 = let(grad(alpha3, x1) * x2 + grad(alpha3, x3) * x4 + ref_dot(alpha3, 3)
             + sum(grad(alpha3, th[n]) * rates[n] for n in STEP23))
    tz4 = let(sp.tanh(z4 / e3))
    tz4b = let(sp.tanh(P3 * z4 / e4))
    u_bar = let(-z3 - l12 * S0(z4) - s12 * z4 - th["b1"] * x1 + th["b2"] * x3 + th["b3"] * x4
                - tz4 * th["D2"] + th["a11"] * P3 * x3 - th["a22"] * P3 * x1 - th["a32"] * P3 * x2
                - P3 * tz4b * th["D12"] + H2)
    u = let(th["tau2"] * u_bar)
    rates.update({
        "tau2": rate("tau2", -z4 * u_bar),
        "b1": rate("b1", z4 * x1),
        "b2": rate("b2", -z4 * x3),
        "b3": rate("b3", -z4 * x4),
        "D2": rate("D2", z4 * tz4),
        "a11": rate("a11", -z4 * P3 * x3),
        "a22": rate("a22", z4 * P3 * x1),
        "a32": rate("a32", z4 * P3 * x2),
        "D12": rate("D12", z4 * P3 * tz4b),
    })

    consts = ([sp.Symbol(g) for g in GAINS] + [prior[n] for n in ESTIMATES]
              + [scale[n] for n in ESTIMATES] + [gam[n] for n in ESTIMATES])
    outputs = [u, z1, z2, z3, z4, alpha1, alpha2, alpha3, P2, P3, H1, H2] + [rates[n] for n in ESTIMATES]
    return prog, (x, xd, [th[n] for n in ESTIMATES]), consts, outputs


def _needed(prog: Program, outputs) -> list[tuple[sp.Symbol, sp.Expr]]:
    need = {o for o in outputs if isinstance(o, sp.Symbol)}
    kept = []
    for sym, expr in reversed(prog.defs):
        if sym in need:
            kept.append((sym, expr))
            need |= expr.free_symbols
    kept.reverse()
    return kept


def emit() -> str:
    prog, (xs, xds, ths), consts, outputs = derive()
    defs = _needed(prog, outputs)
    printer = _LawPrinter({"fully_qualified_modules": False, "allow_unknown_functions": True})

    def code(expr) -> str:
        return printer.doprint(expr).replace("math.tanh", "tanh")

    names = ", ".join
    lines = [
        '"""Generated by tools/gen_ftac.py from the symbolic FTAC derivation. Do not edit."""',
        "",
        "# flake8: noqa",
        "from math import tanh",
        "",
        "from ehb_hil.core.controllers.base import sig, sig_d1, sig_d2, sig_d3",
        "",
        f"ESTIMATES = {ESTIMATES!r}",
        f"CONSTANTS = {tuple(str(c) for c in consts)!r}",
        "OUTPUTS = ('u', 'z1', 'z2', 'z3', 'z4', 'alpha1', 'alpha2', 'alpha3', 'P2', 'P3', 'H1', 'H2') + tuple(",
        "    'rate_' + n for n in ESTIMATES)",
        "",
        "",
        "def law(x, xd, h, constants, switch):",
        '    """The law\'s OUTPUTS at estimate x, reference derivatives xd and parameter estimates h.',
        "",
        "    ``constants`` are the gains and priors in CONSTANTS order, ``switch`` the switch's constants",
        "    (SigSwitch.kernel). Plain floats and tuples: the controller runs this as Python and the batch",
        '    engine (ehb_hil.core.batch) compiles it with numba, so both compute the same law."""',
        f"    ({names(str(c) for c in consts)},) = constants",
        f"    {names(str(s) for s in xs)} = x",
        f"    {names(str(s) for s in xds)} = xd",
        f"    ({names(str(s) for s in ths)},) = h",
    ]
    lines += [f"    {sym} = {code(expr)}" for sym, expr in defs]
    lines.append(f"    return ({names(code(o) for o in outputs)})")
    lines.append("")
    return "\n".join(lines)


class _LawPrinter(PythonCodePrinter):
    """Python code, the switch S0..S3 as calls of sig .. sig_d3 with the switch's constants."""

    _SWITCH = {"S0": "sig", "S1": "sig_d1", "S2": "sig_d2", "S3": "sig_d3"}

    def _print_Function(self, expr):
        name = self._SWITCH.get(type(expr).__name__)
        if name is None:
            return super()._print_Function(expr)
        return f"{name}({self._print(expr.args[0])}, switch)"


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
