"""Viewer layouts that show a rig bag as the paper's Fig. 15-17, installed with the package.

* ``foxglove_hil.json``: a Foxglove (or Lichtblick) layout, imported with "Import layout". Its User
  Script ``ehb_hil samples`` joins ``/ehb/truth``, ``/ehb/reference``, ``/ehb/command`` and
  ``/ehb/controller/state`` by header stamp into ``/studio_script/ehb_hil``, one message per sample
  with its sample time ``t``; the plots draw its fields against ``t``. A third tab plots the raw
  topics against their receive time.
* ``plotjuggler_hil.xml``: a PlotJuggler 3 layout (File > Load layout); the bag is opened with the
  header stamp as time, and every curve is a Lua custom series of the rig topics.

:func:`layout_paths` gives the installed files; ``ehb-hil layouts [--copy DIR]`` prints them or
copies them. After ``colcon build`` they are also under ``share/ehb_hil/layouts``. What each panel
shows, and why the time axis is built this way, is in docs/viewing.md. No ROS import.
"""

from __future__ import annotations

import shutil
import sys
from collections.abc import Sequence
from importlib import resources
from pathlib import Path

from ehb_hil.cliargs import OneLineParser, parse_or_exit
from ehb_hil.errors import EXIT_USAGE

__all__ = ["LAYOUT_FILES", "layout_paths", "main"]

#: Viewer -> file name of its layout in this package.
LAYOUT_FILES: dict[str, str] = {"foxglove": "foxglove_hil.json", "plotjuggler": "plotjuggler_hil.xml"}


def layout_paths() -> dict[str, Path]:
    """The installed layout files, viewer -> path (``foxglove``, ``plotjuggler``).

    Raises
    ------
    FileNotFoundError
        A layout file is missing from the installed package (a broken install).
    """
    package = resources.files(__name__)
    paths = {}
    for viewer, name in LAYOUT_FILES.items():
        path = Path(str(package / name))
        if not path.is_file():
            raise FileNotFoundError(f"{path}: layout missing from the installed ehb_hil package")
        paths[viewer] = path
    return paths


def _parser(prog: str) -> OneLineParser:
    p = OneLineParser(prog=prog, description="Print the installed Foxglove and PlotJuggler layouts that show a "
                      "bag as the paper's Fig. 15-17 (docs/viewing.md), or copy them into a directory.")
    p.add_argument("--copy", metavar="DIR", help="copy the layouts into DIR (created if missing)")
    p.add_argument("--force", action="store_true", help="replace layouts already in DIR")
    return p


def main(argv: Sequence[str] | None = None, *, prog: str = "ehb-hil layouts") -> int:
    """``ehb-hil layouts [--copy DIR] [--force]``: 0 done, 2 bad input (one line on stderr)."""
    args = parse_or_exit(_parser(prog), argv)
    if isinstance(args, int):
        return args
    try:
        paths = layout_paths()
    except FileNotFoundError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.copy is None:
        for viewer, path in paths.items():
            print(f"{viewer}: {path}")
        return 0
    out = Path(args.copy)
    if out.exists() and not out.is_dir():
        print(f"{prog}: error: {out}: not a directory", file=sys.stderr)
        return EXIT_USAGE
    targets = {viewer: out / path.name for viewer, path in paths.items()}
    existing = [str(t) for t in targets.values() if t.exists()]
    if existing and not args.force:
        print(f"{prog}: error: {', '.join(existing)} exists (--force replaces it)", file=sys.stderr)
        return EXIT_USAGE
    try:
        out.mkdir(parents=True, exist_ok=True)
        for viewer, target in targets.items():
            shutil.copyfile(paths[viewer], target)
    except OSError as exc:
        print(f"{prog}: error: {out}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    for viewer, target in targets.items():
        print(f"{viewer}: {target}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
