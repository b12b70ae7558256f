"""The HIL campaign: scenario files, the launch-free orchestration of each test, the summary and report.

* :mod:`~ehb_hil.campaign.scenario` reads and validates a scenario file (no ROS).
* :mod:`~ehb_hil.campaign.claims` checks the paper's claims against the scored tests (no ROS).
* :mod:`~ehb_hil.campaign.summary` writes ``summary.json`` and ``report.md`` (no ROS).
* :mod:`~ehb_hil.campaign.foreign` runs and judges a controller that is not ehb_hil's (no rclpy).
* :mod:`~ehb_hil.campaign.layout` says which processes a test's nodes run in (no rclpy).
* :mod:`~ehb_hil.campaign.processes` starts and stops node processes on a reserved ROS domain
  (launch-free; no rclpy import).
* :mod:`~ehb_hil.campaign.probe` is a node of the orchestrating process hearing some topics (rclpy).
* :mod:`~ehb_hil.campaign.runner` runs the tests as node processes and is ``ehb-hil campaign``.
"""

from __future__ import annotations

from ehb_hil.errors import EhbHilError

__all__ = ["CampaignError"]


class CampaignError(EhbHilError):
    """Bad campaign input (scenario, test names, output directory, configuration); one line for the user."""
