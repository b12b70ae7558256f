"""The HIL campaign: scenario files, the launch-free orchestration of each test, the summary and report.

* :mod:`~ehb_hil.campaign.scenario` reads and validates a scenario file (no ROS).
* :mod:`~ehb_hil.campaign.claims` checks the paper's claims against the scored tests (no ROS).
* :mod:`~ehb_hil.campaign.summary` writes ``summary.json`` and ``report.md`` (no ROS).
* :mod:`~ehb_hil.campaign.runner` runs the tests as node processes and is ``ehb-hil campaign``.
"""

from __future__ import annotations

__all__ = ["CampaignError"]


class CampaignError(Exception):
    """Bad campaign input (scenario, test names, output directory, configuration); one line for the user."""
