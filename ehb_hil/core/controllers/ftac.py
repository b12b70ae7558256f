"""The paper's finite-time adaptive backstepping controller (FTAC, Section 3) and its adaptive baseline.

The law is eq. 14, 19-20, 35, 45-46 with the 17 update laws of eq. 26-29, 37-40, 48-56, resolved as in
docs/model.md#corrections-to-the-paper-by-equation-number:

- z^(2β−1) is sig^q(z) = sign(z)·|z|^q with q = 2β − 1, replaced inside |z| < φ by a polynomial that
  keeps three derivatives (``SigSwitch``), because the virtual controls differentiate it;
- the printed update laws use the unknown true error θ − θ̂; the implementable form leaks towards a
  nominal prior θ0 instead (σ-modification plus a finite-time sig^q leakage, relative to |θ0|):
  θ̂' = γ·|θ0|·ρ + λ_l·|θ0|·S((θ0 − θ̂)/|θ0|) + σ_l·(θ0 − θ̂);
- the sign and typo fixes (regressors of â2, â3, â1; the b̂3·x4 term; the H1/H2 terms) are in the
  symbolic derivation, ``tools/gen_ftac.py``, which differentiates the program exactly and emits
  ``_ftac_law.py``.

The adaptive baseline ("[33]-style", the paper's comparison) is the same law with every finite-time
gain λ (controller and leakage) set to zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Mapping, Sequence

from ehb_hil.core.controllers._ftac_law import CONSTANTS, ESTIMATES, OUTPUTS, law
from ehb_hil.core.controllers.base import SigSwitch, integration_interval

if TYPE_CHECKING:
    from ehb_hil.core.identifier import PlantIdentifier

__all__ = ["ESTIMATES", "FtacGains", "FiniteTimeAdaptiveController", "integrate_estimates", "nominal_prior"]

#: Where the estimates' rates start in the law's outputs (they are its tail, in ESTIMATES order).
_RATE_OFFSET = OUTPUTS.index("rate_" + ESTIMATES[0])
assert OUTPUTS[_RATE_OFFSET:] == tuple("rate_" + n for n in ESTIMATES)


def nominal_prior(coefficients: Mapping[str, float]) -> dict[str, float]:
    """Priors θ0 of the 17 estimates from the nominal state-form coefficients (eq. 6-8, 18, 44).

    The law estimates a1, a2, a3 and D1 several times (once per step that needs them); each copy
    starts from the same nominal value.
    """
    c = coefficients
    return {
        "tau1": c["tau1"], "a2": c["a2"], "a3": c["a3"], "D1": c["D1"],
        "a1": c["a1"], "a21": c["a2"], "a31": c["a3"], "D11": c["D1"],
        "tau2": c["tau2"], "b1": c["b1"], "b2": c["b2"], "b3": c["b3"], "D2": c["D2"],
        "a11": c["a1"], "a22": c["a2"], "a32": c["a3"], "D12": c["D1"],
    }


@dataclass(frozen=True, kw_only=True)
class FtacGains:
    """Design constants of the FTAC law (paper notation; docs/model.md#default-gains).

    Attributes
    ----------
    beta : float
        Finite-time power β in (0.5, 1); the law uses q = 2β − 1.
    s1, s2, s7, s12 : float
        Linear backstepping gains of steps 1-4 (1/s).
    lambda1, lambda2, lambda7, lambda12 : float
        Finite-time gains of steps 1-4 (≥ 0; all zero gives the adaptive baseline).
    phi : float
        Half-width of the singularity-free switch (in the unit of each error).
    eps1, eps2, eps3, eps4 : float
        Widths of the tanh robust terms.
    leakage_sigma, leakage_lambda : float
        Linear and finite-time leakage towards the prior (1/s).
    gamma : Mapping[str, float]
        Relative adaptation gain of each of the 17 estimates (θ̂'/|θ0| per unit regressor).
    """

    beta: float = 0.67
    s1: float = 20.0
    s2: float = 15.0
    s7: float = 15.0
    s12: float = 25.0
    lambda1: float = 0.8
    lambda2: float = 0.3
    lambda7: float = 0.2
    lambda12: float = 0.05
    phi: float = 0.25
    eps1: float = 0.7
    eps2: float = 0.2
    eps3: float = 1.3
    eps4: float = 1.0
    leakage_sigma: float = 0.3
    leakage_lambda: float = 0.05
    gamma: Mapping[str, float] = field(default_factory=lambda: dict.fromkeys(ESTIMATES, 0.0))

    def __post_init__(self) -> None:
        if not 0.5 < self.beta < 1.0:
            raise ValueError(f"beta must be in (0.5, 1), got {self.beta!r}")
        for f in fields(self):
            if f.name in ("beta", "gamma"):
                continue
            value = getattr(self, f.name)
            strict = f.name.startswith(("s", "eps", "phi")) and f.name != "leakage_sigma"
            if not math.isfinite(value) or value < 0.0 or (strict and value == 0.0):
                raise ValueError(f"{f.name} must be {'> 0' if strict else '≥ 0'}, got {value!r}")
        missing = set(ESTIMATES) - set(self.gamma)
        unknown = set(self.gamma) - set(ESTIMATES)
        if missing or unknown:
            raise ValueError(f"gamma needs exactly the estimates {ESTIMATES}; missing {sorted(missing)}, "
                             f"unknown {sorted(unknown)}")
        for name, value in self.gamma.items():
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"gamma.{name} must be ≥ 0, got {value!r}")

    def without_gradient_laws(self) -> FtacGains:
        """The same gains with every adaptation gain Γ and both leakage rates zero (estimates held)."""
        return FtacGains(**{**{f.name: getattr(self, f.name) for f in fields(self)},
                            "leakage_sigma": 0.0, "leakage_lambda": 0.0,
                            "gamma": dict.fromkeys(ESTIMATES, 0.0)})

    def without_finite_time(self) -> FtacGains:
        """The adaptive baseline: the same gains with every λ set to zero."""
        return FtacGains(**{**{f.name: getattr(self, f.name) for f in fields(self)},
                            "lambda1": 0.0, "lambda2": 0.0, "lambda7": 0.0, "lambda12": 0.0,
                            "leakage_lambda": 0.0})


def integrate_estimates(estimates, last_output: tuple[float, ...], dt: float) -> None:
    """Forward Euler over dt (s) of the estimates with the rates of the law's previous outputs.

    ``estimates`` (a list, or an array in the compiled batch engine) is updated in place;
    ``last_output`` is the law's whole output tuple (``OUTPUTS`` order: the rates are its tail).
    """
    offset = _RATE_OFFSET
    for i in range(len(estimates)):
        estimates[i] += dt * last_output[offset + i]


class FiniteTimeAdaptiveController:
    """FTAC law with its 17 parameter estimates (paper Section 3).

    Parameters
    ----------
    gains : FtacGains
        Design constants.
    prior : Mapping[str, float]
        Nominal value θ0 of each estimate (see ``nominal_prior``); the estimates start there.
    finite_time : bool, optional
        False gives the adaptive baseline (every λ forced to zero).
    max_step : float, optional
        Longest interval (s) the estimates are integrated over in one call; a stalled caller
        must not make them jump.
    identifier : PlantIdentifier, optional
        The ``identifying`` adaptation (:mod:`ehb_hil.core.identifier`): the 17 estimates are the
        identified plant's at each step, the gradient laws and the leakage are off. The caller
        (:class:`~ehb_hil.core.guard.ControlGuard`) feeds it the measurements. None: the paper's
        gradient laws.
    """

    def __init__(self, gains: FtacGains, prior: Mapping[str, float], *, finite_time: bool = True,
                 max_step: float = 0.01, identifier: PlantIdentifier | None = None) -> None:
        if not finite_time:
            gains = gains.without_finite_time()
        if identifier is not None:
            # The estimates come from the identifier each step: the gradient laws and their leakage are off.
            gains = gains.without_gradient_laws()
        self.name = "ftac" if finite_time else "adaptive"
        #: The ``identifying`` adaptation's identifier, None for the paper's gradient laws.
        self.identifier = identifier
        self.adaptation = "paper" if identifier is None else "identifying"
        self.gains = gains
        missing = set(ESTIMATES) - set(prior)
        if missing:
            raise ValueError(f"prior lacks the estimates {sorted(missing)}")
        self.prior = tuple(float(prior[n]) for n in ESTIMATES)
        for name, value in zip(ESTIMATES, self.prior):
            if not math.isfinite(value) or value == 0.0:
                raise ValueError(f"prior.{name} must be finite and non-zero, got {value!r}")
        self.max_step = max_step
        switch = SigSwitch(2.0 * gains.beta - 1.0, gains.phi)
        scale = tuple(abs(p) for p in self.prior)
        values = {
            "s1": gains.s1, "s2": gains.s2, "s7": gains.s7, "s12": gains.s12,
            "l1": gains.lambda1, "l2": gains.lambda2, "l7": gains.lambda7, "l12": gains.lambda12,
            "e1": gains.eps1, "e2": gains.eps2, "e3": gains.eps3, "e4": gains.eps4,
            "leak_s": gains.leakage_sigma, "leak_l": gains.leakage_lambda,
        }
        for name, p, n in zip(ESTIMATES, self.prior, scale):
            values["p_" + name] = p
            values["n_" + name] = n
            values["g_" + name] = gains.gamma[name] * n
        #: The generated law's constants (gains and priors, CONSTANTS order) and the switch's.
        self.law_constants = tuple(values[c] for c in CONSTANTS)
        self.switch = switch
        self.telemetry_labels = ("z1", "z2", "z3", "z4") + tuple("est_" + n for n in ESTIMATES)
        self.reset()

    def reset(self) -> None:
        """Estimates back to the prior (the identifier's too); forget the last call time."""
        self.estimates = list(self.prior)
        if self.identifier is not None:
            self.identifier.reset()
        self._t_last: float | None = None
        self.last_output: tuple[float, ...] = (0.0,) * len(OUTPUTS)

    def evaluate(self, x: Sequence[float], xd: Sequence[float],
                 estimates: Sequence[float] | None = None) -> tuple[float, ...]:
        """All outputs of the law (``OUTPUTS`` order) without integrating the estimates."""
        return law(x, xd, self.estimates if estimates is None else estimates, self.law_constants,
                   self.switch.kernel)

    def step(self, t: float, x: Sequence[float], xd: Sequence[float]) -> float:
        """Torque (N·m) for state estimate ``x`` and reference derivatives ``xd`` at time ``t`` (s).

        The estimates are integrated (forward Euler) over the time since the previous call with the
        rates of that call, so the torque returned uses the estimates valid at ``t``.
        """
        if self.identifier is not None:
            self.identifier.fill_law_estimates(self.estimates)
        elif self._t_last is not None:
            integrate_estimates(self.estimates, self.last_output,
                                integration_interval(t, self._t_last, self.max_step))
        self._t_last = t
        out = law(x, xd, self.estimates, self.law_constants, self.switch.kernel)
        self.last_output = out
        return out[0]

    @property
    def errors(self) -> tuple[float, float, float, float]:
        """Backstepping errors z1..z4 of the last step (rad, rad/s, rad, rad/s)."""
        return self.last_output[1:5]

    def telemetry(self) -> tuple[float, ...]:
        return tuple(self.last_output[1:5]) + tuple(self.estimates)
