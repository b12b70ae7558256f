"""One control cycle with its input guard: observer, law, and what a faulty input or estimate does.

The controller node and the offline runner (:func:`ehb_hil.core.offline.run_closed_loop`) both run
their cycles through :meth:`ControlGuard.step`; with every input present and finite it is exactly
``observer.update`` then ``law.step``, so the two compute the same torques bit for bit.

What happens while an input is missing, stale or not finite, and why:

* The torque is 0 N·m and the law is **not** stepped: its adaptation would otherwise integrate
  tracking errors of a plant it does not drive, and its estimates would be wrong when data returns.
  (The law integrates its estimates over the time since its last call, capped at its ``max_step``,
  so the gap itself cannot make them jump.)
* The observer keeps running every cycle with the torque actually commanded (0 N·m), and a missing
  channel is replaced by the observer's own prediction of that measurement, i.e. a zero innovation:
  the channel that still arrives (normally the Hall sensor during a push-rod dropout) keeps
  correcting, the missing one adds nothing. The estimate therefore follows the coasting plant, its
  velocities and its push-rod delay chain stay consistent, and when the data returns the steady-state
  gain corrects the accumulated drift in a few samples instead of restarting from rest (a reset would
  zero the velocities of a moving load) or from a state frozen at the start of the gap.
* A non-finite estimate resets the observer; a non-finite torque resets the law (estimates back to
  the prior): without that a single NaN would hold the loop at zero torque for good.

With the ``identifying`` adaptation (the law has an ``identifier``), a cycle with both measurements
real also feeds the identifier before the law steps, and the observer predicts the next sample with
the plant identified so far (docs/adaptation.md#into-the-law-and-the-observer); a stand-in
measurement never reaches the identifier.
"""

from __future__ import annotations

from typing import Sequence

from ehb_hil.core.controllers.base import ControlLaw
from ehb_hil.core.observer import TwoMassObserver

__all__ = ["ControlGuard", "Fault"]

NAN = float("nan")
#: A reason for zero torque in one cycle: (input, its age in s or NaN, what is wrong with it).
Fault = tuple[str, float, str]


class ControlGuard:
    """The observer and the law of one controller, stepped once per control cycle.

    Parameters
    ----------
    observer : TwoMassObserver
        The state estimator.
    law : ControlLaw
        The control law.
    dt : float
        The control period (s): the step of the stand-in measurements of a missing channel.

    Attributes
    ----------
    u_prev : float
        The torque of the previous cycle (N·m), the observer's input in this one.
    started : bool
        Whether the observer has had a measurement since its last reset.
    observer_resets, law_resets : int
        Resets after a non-finite estimate or torque.
    """

    __slots__ = ("observer", "law", "u_prev", "started", "observer_resets", "law_resets", "_dt", "_delay_steps",
                 "_identifier")

    def __init__(self, observer: TwoMassObserver, law: ControlLaw, dt: float) -> None:
        self.observer = observer
        self.law = law
        self._dt = dt
        self._delay_steps = observer.push_rod_delay_steps
        #: The law's plant identifier (``identifying`` adaptation): fed each measured cycle, and the
        #: observer predicts with what it has identified.
        self._identifier = getattr(law, "identifier", None)
        self.u_prev = 0.0
        self.started = False
        self.observer_resets = 0
        self.law_resets = 0

    def reset(self) -> None:
        """Observer and law back to their initial state, no torque held (the reset counters stay)."""
        self.observer.reset()
        self.law.reset()
        self.u_prev = 0.0
        self.started = False

    def step(self, t: float, hall: float, hall_ok: bool, x1m: float, rod_ok: bool, xd: Sequence[float],
             faults: list[Fault], reference_what: str = "non-finite"
             ) -> tuple[float, tuple[float, float, float, float]]:
        """One cycle: the torque to command and the state estimate it came from.

        Parameters
        ----------
        t : float
            Law time (s).
        hall : float
            Hall angle of the motor (rad); used only if ``hall_ok``.
        hall_ok : bool
            Whether ``hall`` is a current sample.
        x1m : float
            Driven-gear angle from the push rod (rad); used only if ``rod_ok``.
        rod_ok : bool
            Whether ``x1m`` is a current sample.
        xd : sequence of 5 float
            x_d and its first four derivatives (rad, rad/s, …, rad/s⁴).
        faults : list
            The cycle's reasons for zero torque found so far (stale inputs, :data:`Fault`); a
            non-finite input, estimate or torque is appended. Zero torque whenever it is not empty.
        reference_what : str, optional
            What a non-finite ``xd`` is reported as (the caller may know it was rejected).

        Returns
        -------
        u : float
            The torque (N·m), 0 when ``faults`` is not empty on return; also the next ``u_prev``.
        x_hat : tuple of 4 float
            The estimate (rad, rad/s, rad, rad/s).
        """
        # v − v is 0.0 only for finite v; a non-finite input is a faulty input, never a number.
        if hall_ok and hall - hall != 0.0:
            hall_ok = False
            faults.append(("hall", NAN, "non-finite"))
        if rod_ok and x1m - x1m != 0.0:
            rod_ok = False
            faults.append(("push_rod", NAN, "non-finite"))
        if (xd[0] - xd[0]) + (xd[1] - xd[1]) + (xd[2] - xd[2]) + (xd[3] - xd[3]) + (xd[4] - xd[4]) != 0.0 \
                and not any(f[0] == "reference" for f in faults):
            faults.append(("reference", NAN, reference_what))
        observer = self.observer
        measured = hall_ok and rod_ok  # the identifier takes real samples only, never stand-ins
        if hall_ok or rod_ok or self.started:
            if not (hall_ok and rod_ok):
                hall, x1m = self._predicted_measurements(hall, hall_ok, x1m, rod_ok)
            x_hat = observer.update(self.u_prev, hall, x1m)
            self.started = True
        else:
            x_hat = observer.estimate  # nothing measured yet: the reset state (at rest)
        if (x_hat[0] - x_hat[0]) + (x_hat[1] - x_hat[1]) + (x_hat[2] - x_hat[2]) + (x_hat[3] - x_hat[3]) != 0.0:
            observer.reset()
            self.started = False
            self.observer_resets += 1
            faults.append(("observer", NAN, "non-finite estimate, reset"))
            x_hat = observer.estimate
        if faults:
            u = 0.0
        else:
            identifier = self._identifier
            if identifier is not None and measured:
                identifier.update(t, self.u_prev, hall, x1m)
            u = self.law.step(t, x_hat, xd)
            if u - u != 0.0:
                self.law.reset()
                self.law_resets += 1
                faults.append(("law", NAN, "non-finite torque, reset"))
                u = 0.0
            elif identifier is not None:
                # The next prediction uses the plant identified so far (the gain stays the nominal one).
                observer.set_model(identifier.observer_model(observer.nominal_model))
        self.u_prev = u
        return u, x_hat

    def coast(self) -> None:
        """Account for a control period that had no cycle (a missed realtime tick).

        The plant went on holding the last torque over it, so the observer predicts one period with
        ``u_prev`` and corrects with its own predicted measurements (zero innovation); without it the
        next update would fit a period-long prediction to several periods of motion, and the
        velocity estimates it corrects into would drive the law unstable (measured: 45 % missed ticks
        diverge). The law needs nothing: it integrates its estimates over the elapsed time.
        """
        if not self.started:
            return
        hall, x1m = self._predicted_measurements(0.0, False, 0.0, False)
        u = self.u_prev
        if (hall - hall) + (x1m - x1m) + (u - u) == 0.0:
            x_hat = self.observer.update(u, hall, x1m)
            if (x_hat[0] - x_hat[0]) + (x_hat[1] - x_hat[1]) + (x_hat[2] - x_hat[2]) + (x_hat[3] - x_hat[3]) == 0.0:
                return
        # An estimate that ran away: the same reset as in step(), which then reports the fault.
        self.observer.reset()
        self.started = False
        self.observer_resets += 1

    def _predicted_measurements(self, hall: float, hall_ok: bool, x1m: float, rod_ok: bool) -> tuple[float, float]:
        """Stand-ins for the missing channels: the observer's own prediction (zero innovation).

        After the prediction over one period the observer compares the push rod with the oldest
        entry of its delay chain, which is the chain's second-to-last entry now (its x1 now with one
        step of delay; with no delay, x1 one step ahead, here by Euler), and the Hall sensor with x3
        one step ahead (Euler: the O(dt²) error is far below a Hall sector).
        """
        observer = self.observer
        x1, x2, x3, x4 = observer.estimate
        started = self.started
        if not hall_ok:
            hall = x3 + self._dt * x4 if started else x3
        if not rod_ok:
            n = self._delay_steps
            if n == 0:
                x1m = x1 + self._dt * x2 if started else x1
            elif not started:
                x1m = observer.delayed_load_angles[-1]  # the first update corrects without predicting
            elif n == 1:
                x1m = x1
            else:
                x1m = observer.delayed_load_angles[-2]
        return hall, x1m
