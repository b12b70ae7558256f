"""The viewer layouts (ehb_hil/layouts/, docs/viewing.md) against a bag the rig really recorded.

A short half-sine run is recorded by ``ehb-hil campaign`` (the real nodes over Fast DDS, the campaign's
own domain reservation) and decoded with ``mcap`` and ``mcap-ros2-support``, independently of
ehb_hil's reader. Every topic and field that a layout names must exist in it and be numeric:

* Foxglove: every ``paths[*].value`` and ``xAxisPath`` of every Plot panel, as a Foxglove message path
  (``/ehb/truth.position[0]``), resolved in every decoded message of its topic (indices inside the
  arrays); the User Script's inputs and its table of source fields likewise, and every
  ``/studio_script/ehb_hil.<field>`` a plot draws must be a numeric field of the script's output.
  The raw plots' labels must name what the bag holds at that index (``position[4]`` is ``z1``).
* PlotJuggler: every curve is a custom series of ``customMathEquations`` or a series of the bag, and
  every snippet source (``linked_source``, ``additional_sources``) is a series PlotJuggler's ROS
  parser makes of the bag: ``/topic/<joint>/position|velocity|effort`` for a JointState (the joint
  in ``name``, its index inside the array), ``/topic/header/stamp/sec``, and
  ``/topic/points[0]/positions[0]`` for other messages.

The files are found through :func:`ehb_hil.layouts.layout_paths` (the installed package) and named
by setup.py's ``package_data`` and ``data_files`` (read by running setup.py with ``setup`` captured).
What cannot run here (Foxglove's TypeScript compiler, PlotJuggler's Lua) was checked by hand: see
docs/viewing.md#how-the-layouts-were-checked.
"""

from __future__ import annotations

import fnmatch
import json
import math
import re
import runpy
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from ehb_hil.layouts import LAYOUT_FILES, layout_paths

REPO = Path(__file__).resolve().parents[1]
LAYOUT_DIR = REPO / "ehb_hil" / "layouts"
SCRIPT_TOPIC = "/studio_script/ehb_hil"
# What /ehb/truth holds at each index (docs/interface.md#topics), for the raw plots' labels.
TRUTH_MEANING = {"position[0]": "x1", "position[1]": "x3", "velocity[0]": "x2", "velocity[1]": "x4",
                 "effort[0]": "D", "effort[1]": "u applied"}
REFERENCE_MEANING = {"points[0].positions[0]": "x_d", "points[0].effort[2]": "r"}
COMMAND_MEANING = {"effort[0]": "u command"}


# --------------------------------------------------------------------------- the recorded bag
@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> dict[str, list]:
    """Topic -> decoded messages of a 1.25 s half-sine run recorded by the rig (lockstep)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    tmp = tmp_path_factory.mktemp("layouts")
    scenario = tmp / "viewing.yaml"
    scenario.write_text(textwrap.dedent("""\
        scenario: viewing
        parameters:
          controller: {controller_type: ftac, beta: 0.67}
          reference: {profile: half_sine, amplitude: 2.0, duration: 1.0}
        thresholds: {max_dropped_samples: 0}
        tests:
          - name: viewing
        """))
    out = tmp / "out"
    result = subprocess.run([sys.executable, "-m", "ehb_hil.cli", "campaign", str(scenario), "--out", str(out),
                             "--quiet"], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    [mcap_file] = (out / "viewing" / "bag").glob("*.mcap")
    messages: dict[str, list] = {}
    with mcap_file.open("rb") as stream:
        for _, channel, _, decoded in make_reader(stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            messages.setdefault(channel.topic, []).append(decoded)
    assert len(messages["/ehb/truth"]) == 1250, {t: len(m) for t, m in messages.items()}
    return messages


def _numeric(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _walk(message, segments: list[tuple[str, int | None]]):
    """The value at a field path in a decoded message: [(field, index or None), ...]."""
    value = message
    for name, index in segments:
        assert hasattr(value, name), f"no field {name!r} in {type(value).__name__}"
        value = getattr(value, name)
        if index is not None:
            assert index < len(value), f"index {index} outside {name} (length {len(value)})"
            value = value[index]
    return value


_SEGMENT = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")


def _segments(text: str, separator: str) -> list[tuple[str, int | None]]:
    out = []
    for part in text.split(separator):
        match = _SEGMENT.match(part)
        assert match, f"cannot read the field {part!r} of {text!r}"
        out.append((match[1], None if match[2] is None else int(match[2])))
    return out


def _resolve_everywhere(bag: dict[str, list], topic: str, segments: list[tuple[str, int | None]], what: str) -> None:
    assert topic in bag, f"{what}: topic {topic} is not in the bag"
    for message in bag[topic]:
        value = _walk(message, segments)
        assert _numeric(value), f"{what}: {value!r} is not a number"


# --------------------------------------------------------------------------- Foxglove
@pytest.fixture(scope="module")
def foxglove() -> dict:
    return json.loads((LAYOUT_DIR / LAYOUT_FILES["foxglove"]).read_text(encoding="utf-8"))


def _mosaic_ids(node) -> list[str]:
    if node is None:
        return []
    if isinstance(node, str):
        return [node]
    assert set(node) >= {"first", "second", "direction"} and node["direction"] in ("row", "column"), node
    return _mosaic_ids(node["first"]) + _mosaic_ids(node["second"])


def _placed_panels(layout: dict) -> list[str]:
    """Every panel id reachable from the root layout, through Tab panels."""
    out = []
    for panel in _mosaic_ids(layout["layout"]):
        out.append(panel)
        if panel.startswith("Tab!"):
            config = layout["configById"][panel]
            assert 0 <= config["activeTabIdx"] < len(config["tabs"])
            for tab in config["tabs"]:
                assert tab["title"]
                out += _mosaic_ids(tab.get("layout"))
    return out


def _script(foxglove: dict) -> str:
    [node] = foxglove["userNodes"].values()
    assert node["name"]
    return node["sourceCode"]


def _script_output_fields(source: str) -> dict[str, str]:
    """The fields of the type the script's default export returns: name -> TypeScript type."""
    match = re.search(r"export default function \w+\([^)]*\):\s*(\w+)\s*\|\s*undefined", source)
    assert match, "the script must default-export a function returning <Type> | undefined"
    body = re.search(rf"type {match[1]} = \{{(.*?)\n\}};", source, re.S)
    assert body, f"type {match[1]} not found"
    return dict(re.findall(r"^\s+(\w+): (\w+);", body[1], re.M))


def test_foxglove_layout_is_a_complete_layout_document(foxglove):
    assert set(foxglove) >= {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"}
    placed = _placed_panels(foxglove)
    assert len(placed) == len(set(placed)), "a panel placed twice"
    assert set(placed) == set(foxglove["configById"]), "every panel placed, every placed panel configured"
    plots = [p for p in placed if p.startswith("Plot!")]
    assert len(plots) >= 4
    for panel in plots:
        config = foxglove["configById"][panel]
        title = config["foxglovePanelTitle"]
        assert re.search(r"\[(rad|rad/s|N·m)[],]", title) and re.search(r"time.*\[s\]", title), title
        assert config["xAxisVal"] in ("timestamp", "custom")
        for path in config["paths"]:
            assert path["enabled"] is True and path["timestampMethod"] in ("receiveTime", "headerStamp"), path
            assert re.search(r"\[(rad|rad/s|N·m)\]$", path["label"]), path["label"]  # units in every legend entry
            assert "[mm]" not in path["label"]  # no push rod plotted


def test_every_foxglove_plot_path_resolves_in_the_recorded_bag(foxglove, bag):
    source = _script(foxglove)
    fields = _script_output_fields(source)
    checked = 0
    for panel, config in foxglove["configById"].items():
        if not panel.startswith("Plot!"):
            continue
        values = [p["value"] for p in config["paths"]]
        if config["xAxisVal"] == "custom":
            assert config["xAxisPath"]["value"] == f"{SCRIPT_TOPIC}.t"  # the sample time
            values.append(config["xAxisPath"]["value"])
        for value in values:
            topic, _, field = value.partition(".")
            if topic == SCRIPT_TOPIC:
                assert fields.get(field) == "number", f"{panel}: {value} is not a numeric field of the script"
                if config["xAxisVal"] == "custom":
                    # The x and y values are paired message by message: one topic per plot.
                    assert all(v.startswith(SCRIPT_TOPIC + ".") for v in values), panel
            else:
                _resolve_everywhere(bag, topic, _segments(field, "."), f"{panel}: {value}")
            checked += 1
    assert checked >= 20


def test_foxglove_raw_plot_labels_name_what_the_bag_holds_there(foxglove, bag):
    state_names = list(bag["/ehb/controller/state"][0].name)
    meanings = {"/ehb/truth": TRUTH_MEANING, "/ehb/reference": REFERENCE_MEANING, "/ehb/command": COMMAND_MEANING,
                "/ehb/controller/state": {f"position[{i}]": name for i, name in enumerate(state_names)}}
    raw = 0
    for panel, config in foxglove["configById"].items():
        for path in config.get("paths", []):
            topic, _, field = path["value"].partition(".")
            if topic in meanings:
                assert path["timestampMethod"] == "receiveTime", f"{panel}: lockstep stamps start at 0 (docs/viewing.md)"
                assert path["label"].startswith(meanings[topic][field] + " "), (path["value"], path["label"])
                raw += 1
    assert raw >= 10


def test_foxglove_script_inputs_and_source_fields_resolve_in_the_bag(foxglove, bag):
    source = _script(foxglove)
    inputs = json.loads(re.search(r"^export const inputs = (\[.*?\]);$", source, re.M)[1])
    assert inputs == ["/ehb/truth", "/ehb/reference", "/ehb/command", "/ehb/controller/state"]
    assert re.search(rf'^export const output = "{SCRIPT_TOPIC}";$', source, re.M)
    table = source.split("// FIELDS-BEGIN")[1].split("// FIELDS-END")[0]
    blocks = dict(re.findall(r"const (\w+) = \{(.*?)\} as const;", table, re.S))
    sources = {"TRUTH": ("/ehb/truth", "{}[{}]", TRUTH_MEANING), "COMMAND": ("/ehb/command", "{}[{}]", COMMAND_MEANING),
               "REFERENCE": ("/ehb/reference", "points[0].{}[{}]", REFERENCE_MEANING)}
    for block, (topic, pattern, meaning) in sources.items():
        entries = re.findall(r'(\w+): \["(\w+)", (\d+)\]', blocks[block])
        assert entries, block
        for out_field, array, index in entries:
            field = pattern.format(array, index)
            _resolve_everywhere(bag, topic, _segments(field, "."), f"{block}.{out_field}")
            assert meaning[field].replace(" ", "_") == out_field, (block, out_field, field)
    state = json.loads(re.search(r"const STATE = (\[.*?\]) as const;", table)[1])
    for message in bag["/ehb/controller/state"]:
        assert set(state) <= set(message.name) and len(message.position) == len(message.name)
    # Every output field is numeric (the header aside) and has a source; the plotted ones all.
    fields = _script_output_fields(source)
    assert fields.pop("header") == "Header" and all(kind == "number" for kind in fields.values()), fields
    sourced = {f for b in ("TRUTH", "COMMAND", "REFERENCE") for f, _, _ in re.findall(r'(\w+): \["(\w+)", (\d+)\]', blocks[b])}
    derived = {"t", "e_ideal", "e"}
    assert set(fields) == sourced | set(state) | derived, set(fields) ^ (sourced | set(state) | derived)
    assert re.search(r"e_ideal: x1 - reference\.r,", source) and re.search(r"e: x1 - reference\.x_d,", source)


def test_foxglove_script_does_not_wait_for_a_topic_the_bag_lacks(foxglove):
    """A foreign controller need not publish /ehb/controller/state (docs/controller.md), and a script
    learns of no end of the bag: a sample must not wait for the state, nor the command, unless the
    bag has shown that topic. Checked on the script's text (no JavaScript engine here): every guard
    that holds a sample back names the command or the state only through ``awaits()``, which waits
    only for a topic seen (``latest``, empty at first, set by that topic's messages alone) and not
    past a later stamp of it; and those fields are NaN without their message."""
    code = re.sub(r"//[^\n]*", "", _script(foxglove))  # the comments left out
    guards = re.findall(r"if \(([^\n]*)\) \{\n\s*return undefined;", code)
    assert len(guards) >= 3, guards
    for guard in guards:
        rest = re.sub(r"\bawaits\([^()]*\)", "", guard)
        assert not re.search(r"state|command", rest, re.I), f"a sample held back for its state or command: {guard}"
    gate = re.findall(r"\bawaits\((\w+), latest\.(\w+), \w+\.stamp\)", code)
    assert sorted(gate) == [("command", "command"), ("state", "state")], gate
    body = re.search(r"function awaits\((\w+): JointState \| undefined, (\w+): Time \| undefined, (\w+): Time\)"
                     r": boolean \{(.*?)\n\}", code, re.S)
    assert body, "awaits(message, topicLatest, stamp) not found"
    _, seen, stamp, text = body.groups()
    assert f"{seen} !== undefined" in text and f"!after({seen}, {stamp})" in text, text
    assert re.search(r"^const latest: \{ command\?: Time; state\?: Time \} = \{\};$", code, re.M)
    assert sorted(re.findall(r"\blatest\.(\w+) =", code)) == ["command", "state"]
    for topic, field in (("/ehb/command", "command"), ("/ehb/controller/state", "state")):
        assert re.search(rf'event\.topic === "{re.escape(topic)}"\) \{{\s*latest\.{field} = stamp;', code), topic
    # Without its message a field is NaN, not a thrown error: the state's by name, the command's here.
    assert re.search(r"return state && index >= 0 \? at\(state\.position, index\) : NaN;", code)
    assert re.search(r"u_command: command \? at\(.*\) : NaN,", code)
    # The recorder registers every input topic at its start, so a bag holds the topic even when no
    # message of it came: Foxglove disables a script whose input is missing from the data source.
    from ehb_hil.bag import DEFAULT_TOPICS
    from ehb_hil.nodes.recorder_node import KNOWN_TYPES

    inputs = json.loads(re.search(r"^export const inputs = (\[.*?\]);$", code, re.M)[1])
    assert set(inputs) <= set(DEFAULT_TOPICS) & set(KNOWN_TYPES), set(inputs) - (set(DEFAULT_TOPICS) & set(KNOWN_TYPES))


# --------------------------------------------------------------------------- PlotJuggler
@pytest.fixture(scope="module")
def plotjuggler() -> ET.Element:
    return ET.parse(LAYOUT_DIR / LAYOUT_FILES["plotjuggler"]).getroot()


def _plotjuggler_series(bag: dict[str, list], name: str) -> None:
    """Assert that PlotJuggler's ROS parser makes the series `name` of every message of its topic, numeric."""
    joint_state = re.match(r"^(/.+)/([^/]+)/(position|velocity|effort)$", name)
    header = re.match(r"^(/.+)/header/stamp/(sec|nanosec)$", name)
    if header:
        topic = header[1]
        _resolve_everywhere(bag, topic, [("header", None), ("stamp", None), (header[2], None)], name)
        return
    if joint_state and joint_state[1] in bag and type(bag[joint_state[1]][0]).__name__ == "JointState":
        topic, joint, array = joint_state.groups()
        for message in bag[topic]:
            assert joint in message.name, f"{name}: joint {joint!r} not in {list(message.name)}"
            index = list(message.name).index(joint)
            values = getattr(message, array)
            assert index < len(values), f"{name}: {array} has {len(values)} values"
            assert _numeric(values[index]) and math.isfinite(values[index]), f"{name}: {values[index]!r}"
        return
    topic = next((t for t in sorted(bag, key=len, reverse=True) if name.startswith(t + "/")), None)
    assert topic is not None, f"{name}: no topic of the bag"
    _resolve_everywhere(bag, topic, _segments(name[len(topic) + 1:], "/"), name)


def _splitter_areas(splitter: ET.Element) -> list[ET.Element]:
    assert splitter.get("orientation") in ("|", "-")
    children = list(splitter)
    count = int(splitter.get("count"))
    sizes = [float(s) for s in splitter.get("sizes").split(";")]
    assert count == len(children) == len(sizes) and abs(sum(sizes) - 1.0) < 1e-3, splitter.attrib
    areas = []
    for child in children:
        assert child.tag in ("DockArea", "DockSplitter"), child.tag
        areas += [child] if child.tag == "DockArea" else _splitter_areas(child)
    return areas


def _snippets(root: ET.Element) -> dict[str, tuple[str, list[str], str]]:
    out = {}
    for snippet in root.find("customMathEquations").findall("snippet"):
        assert snippet.get("language", "lua") == "lua"
        extra = snippet.find("additional_sources")
        sources = [extra.find(f"v{i}").text for i in range(1, len(extra) + 1)] if extra is not None else []
        assert extra is None or [e.tag for e in extra] == [f"v{i}" for i in range(1, len(extra) + 1)]
        out[snippet.get("name")] = (snippet.find("linked_source").text, sources, snippet.find("function").text)
    return out


def test_plotjuggler_layout_structure_is_what_plotjuggler_3_loads(plotjuggler):
    assert plotjuggler.tag == "root"
    [tabbed] = plotjuggler.findall("tabbed_widget")
    assert tabbed.get("parent") == "main_window" and tabbed.get("name")
    tabs = tabbed.findall("Tab")
    assert len(tabs) == 2 and 0 <= int(tabbed.find("currentTabIndex").get("index")) < len(tabs)
    areas = []
    for tab in tabs:
        containers = tab.findall("Container")
        assert tab.get("tab_name") and int(tab.get("containers")) == len(containers) == 1
        areas += _splitter_areas(containers[0].find("DockSplitter"))
    assert len(areas) == 7
    for area in areas:
        title = area.get("name")
        assert re.search(r"\[(rad|rad·s⁻¹|N·m)\]", title) and "time t [s]" in title, title
        [plot] = area.findall("plot")
        assert plot.get("mode") == "TimeSeries" and plot.find("range") is not None
        curves = plot.findall("curve")
        assert curves and all(c.get("name") and re.fullmatch(r"#[0-9a-f]{6}", c.get("color")) for c in curves)
    # The sample time itself on the axis: no offset removed (t = 0 is the run's start).
    assert plotjuggler.find("use_relative_time_offset").get("enabled") == "0"


def test_every_plotjuggler_curve_and_snippet_source_exists_in_the_recorded_bag(plotjuggler, bag):
    snippets = _snippets(plotjuggler)
    curves = {c.get("name") for c in plotjuggler.iter("curve")}
    assert curves <= set(snippets) | set(), curves - set(snippets)  # every curve a custom series (t = 0 handled)
    assert set(snippets) <= curves, "every custom series is plotted"
    for name, (linked, sources, function) in snippets.items():
        assert "/" not in name, f"{name}: a slash would split the name in PlotJuggler's curve tree"
        assert re.search(r"\[(rad|rad·s⁻¹|N·m)\]$", name), name
        for series in (linked, *sources):
            _plotjuggler_series(bag, series)
        used = {int(v) for v in re.findall(r"\bv(\d+)\b", function)}
        assert used == set(range(1, len(sources) + 1)), (name, used, sources)
        # The sample stamped 0 is left out by its own header stamp (PlotJuggler would put it at the
        # receive time): the last two sources are the header stamp of the linked series' topic.
        topic = linked.rsplit("/", 2)[0] if "/points[" not in linked else linked.split("/points[")[0]
        assert sources[-2:] == [f"{topic}/header/stamp/sec", f"{topic}/header/stamp/nanosec"], (name, sources)
        n = len(sources)
        assert f"if v{n - 1} == 0 and v{n} == 0 then return {{}} end" in function, function


def test_plotjuggler_derived_errors_subtract_the_reference_of_the_same_sample(plotjuggler):
    snippets = _snippets(plotjuggler)
    expected = {"x1 − r (true) [rad]": "/ehb/reference/points[0]/effort[2]",
                "x1 − x_d (true) [rad]": "/ehb/reference/points[0]/positions[0]"}
    for name, reference in expected.items():
        linked, sources, function = snippets[name]
        assert linked == "/ehb/truth/driven_gear/position" and sources[0] == reference
        assert function.rstrip().endswith("return value - v1")


# --------------------------------------------------------------------------- installed, packaged, command
def test_layouts_are_found_through_the_installed_package():
    paths = layout_paths()
    assert set(paths) == set(LAYOUT_FILES) == {"foxglove", "plotjuggler"}
    import ehb_hil.layouts

    for viewer, path in paths.items():
        assert path.is_file() and path.name == LAYOUT_FILES[viewer]
        assert path.parent == Path(ehb_hil.layouts.__file__).parent
        assert path.read_bytes() == (LAYOUT_DIR / LAYOUT_FILES[viewer]).read_bytes()


def test_setup_py_installs_the_layouts_for_pip_and_colcon(monkeypatch):
    import setuptools

    captured = {}
    monkeypatch.setattr(setuptools, "setup", lambda **kwargs: captured.update(kwargs))
    monkeypatch.chdir(REPO)
    runpy.run_path(str(REPO / "setup.py"), run_name="__main__")
    patterns = captured["package_data"]["ehb_hil"]
    data_files = dict(captured["data_files"])
    for name in LAYOUT_FILES.values():
        assert any(fnmatch.fnmatch(f"layouts/{name}", p) for p in patterns), (name, patterns)
        assert f"ehb_hil/layouts/{name}" in data_files["share/ehb_hil/layouts"]
    assert sorted(data_files["share/ehb_hil/layouts"]) == sorted(f"ehb_hil/layouts/{n}" for n in LAYOUT_FILES.values())


def test_layouts_command_prints_and_copies(tmp_path, capsys):
    from ehb_hil.cli import main

    assert main(["layouts"]) == 0
    printed = dict(line.split(": ", 1) for line in capsys.readouterr().out.splitlines())
    assert {k: Path(v) for k, v in printed.items()} == layout_paths()
    out = tmp_path / "views"
    assert main(["layouts", "--copy", str(out)]) == 0
    for viewer, path in layout_paths().items():
        assert (out / path.name).read_bytes() == path.read_bytes()
    capsys.readouterr()
    assert main(["layouts", "--copy", str(out)]) == 2  # never overwritten without --force
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "--force" in err
    assert main(["layouts", "--copy", str(out), "--force"]) == 0
    capsys.readouterr()


@pytest.mark.parametrize("args, needle", [(["--copy"], "expected one argument"), (["--nosuch"], "unrecognized"),
                                          (["--copy", "{file}"], "not a directory")])
def test_layouts_command_bad_input_is_one_line_and_exit_2(args, needle, tmp_path, capsys):
    from ehb_hil.cli import main

    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    assert main(["layouts", *(a.format(file=blocker) for a in args)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and needle in err and "Traceback" not in err, err
