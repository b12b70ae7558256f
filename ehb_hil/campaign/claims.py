"""The paper's claims, stated in a scenario file and checked against the scored tests (no ROS).

A claim is one of four kinds::

    - text: "HIL test 1 (2 rad): max tracking error < 0.1 rad"
      source: "Section 5, Fig. 15"
      kind: below            # metric(test) < bound
      test: hil_2rad
      metric: max_abs_e_ideal
      bound: 0.1
    - text: "the paper's law breaks the 6 rad limit on this plant"
      kind: above            # metric(test) >= bound (a baseline that fails where the claim says)
      test: off_6rad_paper
      metric: max_abs_e_ideal
      bound: 0.2
    - text: "ramp: FTAC's overshoot about 30 % below the adaptive controller's"
      kind: reduction        # 1 - metric(test) / metric(baseline) >= at_least
      test: exp2_ftac
      baseline: exp2_adaptive
      metric: overshoot
      paper: 0.30            # the paper's figure, shown next to the measured one
      at_least: 0.2
    - text: "β = 0.67 converges fastest"
      kind: best             # test has the smallest metric among `among`
      test: beta_0p67_ramp
      among: [beta_0p6_ramp, beta_0p67_ramp, beta_0p7_ramp]
      metric: settling_time
      band: 0.005

``metric`` is a name of :data:`ehb_hil.core.metrics.METRIC_NAMES` (of the true x1, or of the
measured one with ``x1: measured``), or ``settling_time``: the time after the profile start from
which |z1| stays within ``band`` (rad) to the end of the run. A claim whose tests did not run, or
whose metric is undefined, is reported as not checked (``holds: null``), never as holding.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ehb_hil.campaign import CampaignError
from ehb_hil.core.metrics import METRIC_NAMES
from ehb_hil.params import show_value

__all__ = ["Claim", "parse_claims", "settling_key", "evaluate_claims", "SETTLING_TIME"]

KINDS = ("below", "above", "reduction", "best")
SETTLING_TIME = "settling_time"
_KEYS = {"text", "source", "kind", "test", "baseline", "among", "metric", "x1", "band", "bound", "at_least",
         "paper"}


@dataclass(frozen=True)
class Claim:
    """One claim of the paper, checkable against the campaign's results."""

    text: str
    source: str
    kind: str
    test: str
    metric: str
    x1: str = "true"
    band: float | None = None
    bound: float | None = None
    baseline: str | None = None
    among: tuple[str, ...] = ()
    at_least: float | None = None
    paper: float | None = None

    @property
    def tests(self) -> tuple[str, ...]:
        """Every test the claim needs."""
        if self.kind == "reduction":
            return (self.test, self.baseline or "")
        if self.kind == "best":
            return self.among
        return (self.test,)

    @property
    def metric_key(self) -> str:
        """How the metric is named in a test's figures (``settling_time@0.005`` for a band)."""
        return settling_key(self.band) if self.metric == SETTLING_TIME else self.metric


def settling_key(band: float | None) -> str:
    return f"{SETTLING_TIME}@{band:g}"


def _finite(value: int | float) -> bool:
    """math.isfinite, False for an int beyond the float range (a YAML int of 400 digits)."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def _number(value: Any, where: str, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not _finite(value) \
            or (positive and value <= 0):
        raise CampaignError(f"{where}: expected a finite number{' > 0' if positive else ''}, got {show_value(value)}")
    return float(value)


def parse_claims(value: Any, test_names: Sequence[str], where: str) -> tuple[Claim, ...]:
    """Validate the ``claims`` list of a scenario file."""
    if value is None:
        return ()
    if not isinstance(value, list):
        raise CampaignError(f"{where}: claims: expected a list")
    claims = []
    for i, raw in enumerate(value):
        spot = f"{where}: claims[{i}]"
        if not isinstance(raw, Mapping):
            raise CampaignError(f"{spot}: expected a mapping, got {show_value(raw)}")
        unknown = [k for k in raw if k not in _KEYS]
        if unknown:
            raise CampaignError(f"{spot}: unknown key {show_value(unknown[0])}; valid: {', '.join(sorted(_KEYS))}")
        kind = raw.get("kind")
        if kind not in KINDS:
            raise CampaignError(f"{spot}.kind: expected one of {', '.join(KINDS)}, got {show_value(kind)}")
        text = raw.get("text")
        if not isinstance(text, str) or not text:
            raise CampaignError(f"{spot}.text: expected the claim as a string")
        metric = raw.get("metric")
        if metric not in METRIC_NAMES and metric != SETTLING_TIME or metric == "diverged":
            raise CampaignError(f"{spot}.metric: expected one of {', '.join(METRIC_NAMES[:-1])}, "
                                f"{SETTLING_TIME}; got {show_value(metric)}")
        band = None
        if metric == SETTLING_TIME:
            band = _number(raw.get("band"), f"{spot}.band", positive=True)
        elif "band" in raw:
            raise CampaignError(f"{spot}.band: only the {SETTLING_TIME} metric takes a band")
        x1 = raw.get("x1", "true")
        if x1 not in ("true", "measured"):
            raise CampaignError(f"{spot}.x1: expected 'true' or 'measured', got {show_value(x1)}")

        def known(name: Any, key: str) -> str:
            if name not in test_names:
                raise CampaignError(f"{spot}.{key}: unknown test {show_value(name)}; valid: {', '.join(test_names)}")
            return name

        test = known(raw.get("test"), "test")
        source = raw.get("source", "")
        if isinstance(source, (Mapping, list, set)) or (isinstance(source, int) and not _finite(source)):
            # str() of a tree or a huge int may never end or raise: a source is a short text.
            raise CampaignError(f"{spot}.source: expected a string, got {show_value(source)}")
        claim: dict[str, Any] = {"text": text, "source": str(source), "kind": kind, "test": test,
                                 "metric": metric, "x1": x1, "band": band}
        if "paper" in raw:
            claim["paper"] = _number(raw["paper"], f"{spot}.paper")
        if kind in ("below", "above"):
            claim["bound"] = _number(raw.get("bound"), f"{spot}.bound")
        elif kind == "reduction":
            claim["baseline"] = known(raw.get("baseline"), "baseline")
            claim["at_least"] = _number(raw.get("at_least"), f"{spot}.at_least")
        else:
            among = raw.get("among")
            if not isinstance(among, list) or len(among) < 2:
                raise CampaignError(f"{spot}.among: expected a list of at least two test names")
            claim["among"] = tuple(known(n, "among") for n in among)
            if test not in claim["among"]:
                raise CampaignError(f"{spot}.among: must include the claimed test {test!r}")
        claims.append(Claim(**claim))
    return tuple(claims)


def _value(results: Mapping[str, Mapping[str, Any]], test: str, claim: Claim) -> float | None:
    result = results.get(test)
    if not result or result.get("score") is None:
        return None
    if claim.metric == SETTLING_TIME:
        value = result.get("figures", {}).get(claim.metric_key)
        if value is None and claim.metric_key in result.get("figures", {}):
            return math.inf  # scored, but |z1| was outside the band at the end: it never settled
    else:
        value = result["score"]["metrics"][claim.x1].get(claim.metric)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return None
    return float(value)


def _fmt(value: float | None) -> str:
    if value is None:
        return "undefined"
    return "never" if value == math.inf else f"{value:.4g}"


def evaluate_claims(claims: Sequence[Claim], results: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Check each claim against the campaign's per-test results.

    Parameters
    ----------
    claims : sequence of Claim
    results : mapping
        Test name -> its summary entry: ``score`` (a :func:`~ehb_hil.bag.score.score_run` result, or
        None if the test could not be scored) and ``figures`` (extra figures such as
        ``settling_time@0.005``).

    Returns
    -------
    list of dict
        Per claim: ``text``, ``source``, ``kind``, ``tests``, ``metric``, ``paper``, ``measured``
        (the number the verdict rests on), ``values`` (per test), ``measured_text`` (for the
        report), ``holds`` (True, False, or None when it could not be checked) and ``why``.
    """
    out = []
    for claim in claims:
        values = {test: _value(results, test, claim) for test in claim.tests}
        entry: dict[str, Any] = {"text": claim.text, "source": claim.source, "kind": claim.kind,
                                 "tests": list(claim.tests), "metric": claim.metric_key, "x1": claim.x1,
                                 "paper": claim.paper, "values": values, "measured": None, "holds": None}
        missing = [test for test in claim.tests if test not in results]
        undefined = [test for test, value in values.items() if value is None and test in results]
        if missing:
            entry["why"] = f"not run: {', '.join(missing)}"
            entry["measured_text"] = "not run"
        elif undefined:
            entry["why"] = f"{claim.metric_key} undefined for {', '.join(undefined)}"
            entry["measured_text"] = "undefined"
        elif claim.kind in ("below", "above"):
            value = values[claim.test]
            under = value < claim.bound
            entry.update(measured=value, holds=under if claim.kind == "below" else not under,
                         measured_text=f"{_fmt(value)} (bound {claim.bound:g})",
                         why=f"{claim.metric_key} = {_fmt(value)} {'<' if under else '≥'} {claim.bound:g}")
        elif claim.kind == "reduction":
            value, base = values[claim.test], values[claim.baseline]
            reduction = 1.0 - value / base if 0 < base < math.inf and value < math.inf else None
            entry["measured"] = reduction
            if reduction is None:
                entry.update(measured_text="undefined", why=f"{claim.baseline}'s {claim.metric_key} is 0")
            else:
                change = (f"{reduction * 100:.1f} % lower" if reduction >= 0
                          else f"{-reduction * 100:.1f} % higher")
                entry.update(holds=reduction >= claim.at_least,
                             measured_text=f"{change} ({_fmt(value)} vs {_fmt(base)})",
                             why=f"needs ≥ {claim.at_least * 100:g} % lower")
        else:
            ordered = sorted(claim.among, key=lambda t: values[t])
            best = ordered[0]
            # Strictly best: a tie with another test does not make the claim hold.
            strictly = all(values[claim.test] < values[t] for t in claim.among if t != claim.test)
            entry.update(measured=values[claim.test], holds=strictly,
                         measured_text=", ".join(f"{t} {_fmt(values[t])}" for t in ordered),
                         why=f"smallest: {best}")
        out.append(entry)
    return out
