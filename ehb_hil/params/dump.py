"""Generated params files: a node's defaults as ``config/<node>.yaml`` (``python -m ehb_hil.params``).

:func:`dump_yaml` writes the ROS 2 layout ``node: {ros__parameters: {...}}``, dotted names as nested
maps in schema order, each value under a comment with its description and what it accepts;
:func:`~ehb_hil.params.files.load_yaml` of it gives the node's defaults. test/test_params.py keeps
``config/`` equal to it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from ehb_hil.params.files import ROS_PARAMETERS
from ehb_hil.params.lookup import node_name, valid_nodes
from ehb_hil.params.schema import GROUP_DESCRIPTIONS, NODES, SCHEMA
from ehb_hil.params.spec import ParamSpec, ParamValue

__all__ = ["dump_yaml", "params_file_text", "main"]

#: The header of every generated file. It still names the module's old place: config/*.yaml are kept
#: byte for byte as they were generated (change the two together, then regenerate config/).
_HEADER = ("# Generated from the schema in ehb_hil/params/schema.py by "
           "`python -m ehb_hil.params --write config`;",
           "# test/test_params.py fails when this file and the schema differ: edit the schema, then regenerate.")


def _yaml_scalar(value: ParamValue) -> str:
    """A value or key as one YAML token that reads back as the same value and type (2e-06 -> 2.0e-06)."""
    text = yaml.safe_dump(value, allow_unicode=True, width=1_000_000)
    # safe_dump ends a bare scalar document with "...".
    text = text.removesuffix("\n").removesuffix("\n...")
    if "\n" in text:
        raise ValueError(f"{value!r} does not fit on one YAML line")
    return text


class _Quoted(str):
    """A string value written in double quotes: rcl types a plain scalar by its look (``nan`` is a double)."""


class _ParamsDumper(yaml.SafeDumper):
    pass


_ParamsDumper.add_representer(_Quoted, lambda dumper, data: dumper.represent_scalar("tag:yaml.org,2002:str",
                                                                                     str(data), style='"'))


def _quote_strings(value: Any) -> Any:
    if isinstance(value, str):
        return _Quoted(value)
    if isinstance(value, Mapping):
        return {key: _quote_strings(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_quote_strings(item) for item in value]
    return value


def params_file_text(document: Mapping[str, Mapping[str, Any]], comment: str = "") -> str:
    """A ROS 2 params file of ``{node: {ros__parameters: {...}}}`` whose string values stay strings.

    A test named ``nan`` once reached the recorder as a double: rcl reads a plain ``nan``, ``1e3`` or
    ``.inf`` as a number whatever the schema says, so every string value is written quoted.
    """
    text = yaml.dump(_quote_strings(document), Dumper=_ParamsDumper, sort_keys=False, allow_unicode=True)
    return (f"# {comment}\n" if comment else "") + text


def dump_yaml(node: str) -> str:
    """A node's defaults as a ROS 2 params file, each value under a comment with its description.

    Parameters
    ----------
    node : str
        Node name.

    Returns
    -------
    str
        YAML text ``node: {ros__parameters: {...}}`` with dotted names as nested maps in schema
        order; :func:`load_yaml` of it gives :func:`defaults` of the node.
    """
    node = node_name(node)
    tree: dict[str, Any] = {}
    for name, spec in SCHEMA[node].items():
        *groups, leaf = name.split(".")
        branch = tree
        for group in groups:
            branch = branch.setdefault(group, {})
        branch[leaf] = spec

    lines = [
        f"# Parameters of the ehb_hil `{node}` node, ROS 2 params-file layout (--ros-args --params-file).",
        *_HEADER,
        f"{_yaml_scalar(node)}:",
        f"  {ROS_PARAMETERS}:",
    ]

    def emit(branch: Mapping[str, Any], prefix: str, indent: str) -> None:
        for key, item in branch.items():
            if isinstance(item, ParamSpec):
                lines.append(f"{indent}# {item.description}; {item.constraint}")
                lines.append(f"{indent}{_yaml_scalar(key)}: {_yaml_scalar(item.default)}")
            else:
                description = GROUP_DESCRIPTIONS.get((node, prefix + key))
                if description:
                    lines.append(f"{indent}# {description}")
                lines.append(f"{indent}{_yaml_scalar(key)}:")
                emit(item, f"{prefix}{key}.", indent + "  ")

    emit(tree, "", "    ")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m ehb_hil.params [--write DIR] [NODE ...]``: print or write the params files."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m ehb_hil.params", description=main.__doc__)
    parser.add_argument("nodes", nargs="*", metavar="NODE",
                        help=f"nodes to dump (default: all of {', '.join(NODES)})")
    parser.add_argument("--write", metavar="DIR", help="write DIR/<node>.yaml instead of printing")
    args = parser.parse_args(argv)
    unknown = [node for node in args.nodes if node not in SCHEMA]
    if unknown:
        parser.error(f"unknown node {unknown[0]!r} (valid nodes: {valid_nodes()})")
    for node in args.nodes or NODES:
        text = dump_yaml(node)
        if args.write:
            Path(args.write, f"{node}.yaml").write_text(text, encoding="utf-8")
        else:
            print(text, end="")
    return 0

