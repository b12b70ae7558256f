"""Scenario files: a campaign's tests, their parameters, thresholds, comparisons and the paper's claims.

A scenario is a YAML file (read with ``yaml.safe_load``: plain data only) in ``config/scenarios/`` or
anywhere on disk::

    scenario: hil
    description: The paper's HIL tests 1-3 (Section 5)
    mode: lockstep                    # clock mode of every test; `--mode` overrides
    parameters:                       # every test: node -> {parameter: value} (params-file names)
      controller: {controller_type: ftac}
    thresholds: {e_ideal_small: 0.1}  # pass/fail limits (`ehb-hil score --thresholds` keys)
    tests:
      - name: hil_2rad
        title: HIL test 1, half-sine 2 rad
        parameters: {reference: {amplitude: 2.0}}
        thresholds: {measured_limits: {max_abs_z1: 0.06}}   # merged over the scenario's
        faults: [{kind: kill_node, node: controller, at: 2.0}]
        controller_command: python3 my_controller.py   # a foreign controller (docs/controller.md)
    comparisons:                      # overlay figures of several tests
      - {name: fig5, title: ..., tests: [exp1_ftac, exp1_adaptive]}
    claims: [...]                     # see ehb_hil.campaign.claims
    controller_command: ros2 run my_pkg my_controller  # every test: this controller instead of ours

``controller_command`` (scenario or test; the test's wins, ``--controller-command`` wins over both)
replaces ehb_hil's controller by any command line starting a node that keeps the contract of
docs/controller.md (:mod:`ehb_hil.campaign.foreign`).

Each test's parameters are: the schema defaults < the ``--config`` files < the scenario's
``parameters`` < the test's ``parameters`` < ``--mode``, stacked by :func:`ehb_hil.params.merge_layers`
(the merge every front end uses). The configuration is the rig; the scenario says what each test does
on it.
"""

from __future__ import annotations

import dataclasses
import math
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ehb_hil.bag import BagError
from ehb_hil.bag.score import Thresholds
from ehb_hil.campaign import CampaignError
from ehb_hil.campaign.claims import Claim, parse_claims
from ehb_hil.campaign.foreign import parse_controller_command
from ehb_hil.core.build import build_rig
from ehb_hil.params import ParamError, file_layers, merge_layers, parse_parameters, read_yaml, show_value

__all__ = ["Scenario", "ScenarioTest", "Comparison", "KillFault", "scenario_dirs", "find_scenario",
           "available_scenarios", "load_scenario", "resolve_tests", "with_controller_command", "configure_tests",
           "run_duration"]

_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
_MODES = ("lockstep", "realtime")
_RIG_NODES = ("plant", "controller", "reference", "recorder")
_TOP_KEYS = {"scenario", "description", "mode", "parameters", "thresholds", "tests", "comparisons", "claims",
             "controller_command"}
_TEST_KEYS = {"name", "title", "parameters", "thresholds", "faults", "controller_command"}


@dataclass(frozen=True)
class KillFault:
    """Kill one node of a test at a simulated time (a crashed process, as the campaign must survive it).

    Attributes
    ----------
    node : str
        ``plant``, ``controller``, ``reference`` or ``recorder``.
    at : float
        Simulated time at which it is killed (s), as the plant's diagnostics report it.
    signal : str
        Signal name, ``SIGKILL`` by default.
    """

    node: str
    at: float
    signal: str = "SIGKILL"


@dataclass(frozen=True)
class ScenarioTest:
    """One test of a scenario: what it changes, how it is judged, what is done to it.

    ``controller_command`` is the command line of a foreign controller that replaces ehb_hil's
    (:mod:`ehb_hil.campaign.foreign`), None for ours.
    """

    name: str
    title: str
    parameters: Mapping[str, Mapping[str, Any]]
    thresholds: Thresholds
    faults: tuple[KillFault, ...] = ()
    controller_command: str | None = None


@dataclass(frozen=True)
class Comparison:
    """Overlay figures of several tests (e.g. paper Fig. 5: FTAC against the adaptive controller)."""

    name: str
    title: str
    tests: tuple[str, ...]


@dataclass(frozen=True)
class Scenario:
    """A validated scenario file."""

    name: str
    description: str
    path: Path
    mode: str
    parameters: Mapping[str, Mapping[str, Any]]
    tests: tuple[ScenarioTest, ...]
    comparisons: tuple[Comparison, ...] = ()
    claims: tuple[Claim, ...] = ()
    test_names: tuple[str, ...] = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "test_names", tuple(t.name for t in self.tests))

    def test(self, name: str) -> ScenarioTest:
        return self.tests[self.test_names.index(name)]


# ------------------------------------------------------------------------------------------ lookup
def scenario_dirs() -> list[Path]:
    """Where scenario names are looked up: the checkout's ``config/scenarios``, then the installed ones."""
    here = Path(__file__).resolve().parents[2] / "config" / "scenarios"
    dirs = [here, Path(sys.prefix) / "share" / "ehb_hil" / "config" / "scenarios"]
    try:
        from ament_index_python.packages import get_package_share_directory

        dirs.append(Path(get_package_share_directory("ehb_hil")) / "config" / "scenarios")
    except Exception:  # no ament index (plain pip install) or the package is not in it
        pass
    return list(dict.fromkeys(dirs))


def available_scenarios() -> list[str]:
    """Names of the scenarios found in :func:`scenario_dirs`."""
    names: set[str] = set()
    for directory in scenario_dirs():
        if directory.is_dir():
            names |= {p.stem for p in directory.glob("*.yaml")}
    return sorted(names)


def find_scenario(name_or_path: str) -> Path:
    """The file of a scenario given by name (``hil``) or by path (``my/scenario.yaml``)."""
    if name_or_path.endswith((".yaml", ".yml")) or "/" in name_or_path:
        path = Path(name_or_path)
        if not path.is_file():
            raise CampaignError(f"scenario file {name_or_path!r} does not exist")
        return path
    for directory in scenario_dirs():
        path = directory / f"{name_or_path}.yaml"
        if path.is_file():
            return path
    raise CampaignError(f"unknown scenario {name_or_path!r}; available: {', '.join(available_scenarios())} "
                        "(or give a path to a scenario .yaml file)")


# ------------------------------------------------------------------------------------------ parsing
def _name(value: Any, where: str) -> str:
    if not isinstance(value, str) or not _NAME.fullmatch(value):
        raise CampaignError(f"{where}: expected a name of letters, digits and '_' starting with a letter, "
                            f"got {show_value(value)}")
    return value


def _text(value: Any, where: str, default: str = "") -> str:
    if value is None:
        return default
    if not isinstance(value, str):
        raise CampaignError(f"{where}: expected a string, got {show_value(value)}")
    return value


def _mapping(value: Any, where: str) -> Mapping[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise CampaignError(f"{where}: expected a mapping, got {type(value).__name__} {show_value(value)}")
    return value


def _unknown_keys(mapping: Mapping[str, Any], allowed: set[str], where: str) -> None:
    unknown = [k for k in mapping if k not in allowed]
    if unknown:
        raise CampaignError(f"{where}: unknown key {show_value(unknown[0])}; valid: {', '.join(sorted(allowed))}")


def _parameters(value: Any, where: str) -> dict[str, dict[str, Any]]:
    try:
        return parse_parameters(value, where)
    except ParamError as exc:
        raise CampaignError(str(exc)) from None


def _thresholds(base: Mapping[str, Any], value: Any, where: str) -> tuple[dict[str, Any], Thresholds]:
    merged = dict(base)
    for key, item in _mapping(value, where).items():
        if key in ("limits", "measured_limits") and isinstance(item, Mapping) \
                and isinstance(merged.get(key), Mapping):
            merged[key] = {**merged[key], **item}
        else:
            merged[key] = item
    try:
        return merged, Thresholds.from_mapping(merged, source=where)
    except BagError as exc:
        raise CampaignError(str(exc)) from None


def _finite(number: int | float) -> bool:
    """math.isfinite, False for an int beyond the float range (a YAML int of 400 digits)."""
    try:
        return math.isfinite(number)
    except OverflowError:
        return False


def _faults(value: Any, where: str) -> tuple[KillFault, ...]:
    if value is None:
        return ()
    if not isinstance(value, list):
        raise CampaignError(f"{where}: expected a list of faults, got {show_value(value)}")
    faults = []
    for i, item in enumerate(value):
        spot = f"{where}[{i}]"
        item = _mapping(item, spot)
        _unknown_keys(item, {"kind", "node", "at", "signal"}, spot)
        if item.get("kind") != "kill_node":
            raise CampaignError(f"{spot}.kind: expected 'kill_node', got {show_value(item.get('kind'))}")
        node = item.get("node")
        if node not in _RIG_NODES:
            raise CampaignError(f"{spot}.node: expected one of {', '.join(_RIG_NODES)}, got {show_value(node)}")
        at = item.get("at")
        if isinstance(at, bool) or not isinstance(at, (int, float)) or not _finite(at) or at < 0:
            raise CampaignError(f"{spot}.at: expected a simulated time >= 0 (s), got {show_value(at)}")
        signal = item.get("signal", "SIGKILL")
        import signal as signal_module

        # Signals only: SIG_DFL, SIG_IGN, SIG_BLOCK, ... are other constants of the module (SIG_DFL = 0
        # would send no signal at all).
        if not isinstance(signal, str) or signal not in signal_module.Signals.__members__:
            raise CampaignError(f"{spot}.signal: expected a signal name such as SIGKILL, got {show_value(signal)}")
        faults.append(KillFault(node, float(at), signal))
    return tuple(faults)


def _controller_command(mapping: Mapping[str, Any], where: str) -> str | None:
    if mapping.get("controller_command") is None:
        return None
    command = mapping["controller_command"]
    parse_controller_command(command, f"{where}: controller_command")
    return command


def with_controller_command(tests: Sequence[ScenarioTest], command: str | None) -> list[ScenarioTest]:
    """The tests with ``command`` as their controller (``--controller-command``); unchanged for None.

    Raises
    ------
    CampaignError
        A command that cannot start (:func:`~ehb_hil.campaign.foreign.parse_controller_command`).
    """
    if command is None:
        return list(tests)
    parse_controller_command(command, "--controller-command")
    return [dataclasses.replace(test, controller_command=command) for test in tests]


def load_scenario(name_or_path: str) -> Scenario:
    """Read and validate a scenario (by name or path); every problem is one :class:`CampaignError` line."""
    path = find_scenario(name_or_path)
    try:
        document = read_yaml(path)
    except ParamError as exc:
        raise CampaignError(str(exc)) from None
    where = str(path)
    document = _mapping(document, where)
    _unknown_keys(document, _TOP_KEYS, where)
    name = _name(document.get("scenario", path.stem), f"{where}: scenario")
    mode = document.get("mode", "lockstep")
    if mode not in _MODES:
        raise CampaignError(f"{where}: mode: expected one of {', '.join(_MODES)}, got {show_value(mode)}")
    common = _parameters(document.get("parameters"), f"{where}: parameters")
    base_thresholds, _ = _thresholds({}, document.get("thresholds"), f"{where}: thresholds")
    common_command = _controller_command(document, where)
    raw_tests = document.get("tests")
    if not isinstance(raw_tests, list) or not raw_tests:
        raise CampaignError(f"{where}: tests: expected a non-empty list of tests")
    tests: list[ScenarioTest] = []
    for i, raw in enumerate(raw_tests):
        spot = f"{where}: tests[{i}]"
        raw = _mapping(raw, spot)
        _unknown_keys(raw, _TEST_KEYS, spot)
        test_name = _name(raw.get("name"), f"{spot}.name")
        if any(t.name == test_name for t in tests):
            raise CampaignError(f"{spot}.name: test {test_name!r} is given twice")
        spot = f"{where}: test {test_name}"
        _, thresholds = _thresholds(base_thresholds, raw.get("thresholds"), f"{spot}: thresholds")
        tests.append(ScenarioTest(name=test_name, title=_text(raw.get("title"), f"{spot}: title", test_name),
                              parameters=_parameters(raw.get("parameters"), f"{spot}: parameters"),
                              thresholds=thresholds, faults=_faults(raw.get("faults"), f"{spot}: faults"),
                              controller_command=_controller_command(raw, spot) or common_command))
    names = [t.name for t in tests]
    comparisons = []
    raw_comparisons = document.get("comparisons") or []
    if not isinstance(raw_comparisons, list):
        raise CampaignError(f"{where}: comparisons: expected a list")
    for i, raw in enumerate(raw_comparisons):
        spot = f"{where}: comparisons[{i}]"
        raw = _mapping(raw, spot)
        _unknown_keys(raw, {"name", "title", "tests"}, spot)
        members = raw.get("tests")
        if not isinstance(members, list) or len(members) < 2:
            raise CampaignError(f"{spot}.tests: expected a list of at least two test names")
        for member in members:
            if member not in names:
                raise CampaignError(f"{spot}.tests: unknown test {show_value(member)}; valid: {', '.join(names)}")
        comparisons.append(Comparison(_name(raw.get("name"), f"{spot}.name"),
                                      _text(raw.get("title"), f"{spot}.title"), tuple(members)))
    claims = parse_claims(document.get("claims"), names, where)
    return Scenario(name=name, description=_text(document.get("description"), f"{where}: description"),
                    path=path, mode=mode, parameters=common, tests=tuple(tests),
                    comparisons=tuple(comparisons), claims=claims)


def resolve_tests(scenario: Scenario, selection: Sequence[str] | None) -> list[ScenarioTest]:
    """The tests to run, in scenario order: all, or those named in ``selection`` (comma lists allowed)."""
    if not selection:
        return list(scenario.tests)
    wanted = [n.strip() for item in selection for n in item.split(",") if n.strip()]
    if not wanted:
        raise CampaignError("--tests: expected test names, got nothing")
    for name in wanted:
        if name not in scenario.test_names:
            raise CampaignError(f"--tests: unknown test {name!r} in scenario {scenario.name}; "
                                f"valid: {', '.join(scenario.test_names)}")
    return [t for t in scenario.tests if t.name in wanted]


def configure_tests(scenario: Scenario, tests: Sequence[ScenarioTest], config_files: Sequence[str | Path] = (),
                 mode: str | None = None) -> dict[str, dict[str, dict[str, Any]]]:
    """The complete, validated parameter set of each test (see the module docstring for the layers).

    Raises
    ------
    CampaignError
        A config file that cannot be read or fails validation, or a test whose combination of
        parameters is inconsistent (naming the test).
    """
    if mode is not None and mode not in _MODES:
        raise CampaignError(f"--mode: expected one of {', '.join(_MODES)}, got {mode!r}")
    try:
        layers = file_layers(config_files)
    except ParamError as exc:
        raise CampaignError(str(exc)) from None
    clock = mode or scenario.mode
    mode_layer = {node: {"clock_mode": clock} for node in ("plant", "controller", "reference")}
    configs = {}
    for test in tests:
        try:
            config = merge_layers(*layers, scenario.parameters, test.parameters, mode_layer)
            build_rig(config)  # the core's constructors catch what the schema cannot see
        except (ParamError, ValueError) as exc:
            raise CampaignError(f"test {test.name}: invalid configuration: {exc}") from None
        configs[test.name] = config
    return configs


def run_duration(config: Mapping[str, Mapping[str, Any]]) -> float:
    """Simulated length of a test (s): the plant's ``run_duration`` if set, else lead-in + profile."""
    explicit = float(config["plant"]["run_duration"])
    if explicit > 0:
        return explicit
    return float(config["reference"]["lead_in"]) + float(config["reference"]["duration"])
