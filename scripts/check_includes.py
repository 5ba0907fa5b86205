#!/usr/bin/env python3
"""Fails, naming file:line, on an #include that crosses a module edge the build forbids.

The module rules (ARCHITECTURE.md, "Modules"), for the files under control/, rt/, db/, hardware/
and server/ of ROOT:

  control/   control/ only; of the rest, the C++ standard library and Eigen, but no threads,
             locks or I/O (<thread>, <mutex>, <fstream>, ...)
  rt/        rt/ only; the C++ standard library only, and of it no threads, locks or I/O
             (header-only, wait-free real-time primitives)
  db/        db/, control/types.hpp and rt/
  hardware/  hardware/, control/ and rt/
  server/    anything of ours

Third-party headers only where their target links them: MuJoCo in the simulated plant's files,
OpenCV in the server's plot files, SQLite in db/, libmodbus and OpenIGTLink in hardware/,
Boost in hardware/ and server/, nlohmann_json in db/ and server/, zlib and zstd in server/.

  check_includes.py [ROOT]            exit 1 and one line per forbidden include if there are any
  check_includes.py --expect-marked ROOT
      for the test's fixture tree: passes only if the forbidden includes found are exactly the
      lines that end in the comment "// forbidden" (so the check is shown to catch each kind)
"""

import argparse
import pathlib
import re
import sys

MODULES = ("control", "rt", "db", "hardware", "server")
SOURCE_SUFFIXES = (".hpp", ".cpp", ".h", ".cc")

# Quoted includes: which of our paths each module may name.
OURS = {
    "control": lambda path: path.startswith("control/"),
    "rt": lambda path: path.startswith("rt/"),
    "db": lambda path: path.startswith(("db/", "rt/")) or path == "control/types.hpp",
    "hardware": lambda path: path.startswith(("hardware/", "control/", "rt/")),
    "server": lambda path: path.split("/")[0] in MODULES,
}

# Third-party headers: (pattern of the header, where it may be included, why) in order; the
# first pattern that matches decides. `where` is matched against the file's path under ROOT.
THIRD_PARTY = [
    (r"Eigen/", r"(control|db|hardware|server)/", "Eigen"),
    (r"mujoco/", r"hardware/(mjcf|sim_plant)\.(hpp|cpp)$", "MuJoCo (hardware/mjcf.*, hardware/sim_plant.*)"),
    (r"opencv2/imgcodecs", r"$^", "OpenCV imgcodecs (not linked into softarm: server/png.* encodes)"),
    (r"opencv2/", r"server/plot\.(hpp|cpp)$", "OpenCV (server/plot.*)"),
    (r"sqlite3\.h$", r"db/", "SQLite (db/)"),
    (r"modbus", r"hardware/", "libmodbus (hardware/)"),
    (r"igtl", r"hardware/", "OpenIGTLink (hardware/)"),
    (r"boost/", r"(hardware|server)/", "Boost (hardware/, server/)"),
    (r"nlohmann/", r"(db|server)/", "nlohmann_json (db/, server/)"),
    (r"(zlib|zstd)\.h$", r"server/", "zlib/zstd (server/)"),
]

# Standard headers that control/ (pure maths: no threads, no I/O, STYLE.md) and rt/ (wait-free:
# no lock, no I/O) may not include.
NO_THREADS_OR_IO = {"thread", "mutex", "shared_mutex", "condition_variable", "future", "semaphore",
                    "fstream", "iostream", "cstdio", "filesystem"}
STD_FORBIDDEN = {"control": NO_THREADS_OR_IO, "rt": NO_THREADS_OR_IO}

INCLUDE = re.compile(r'^\s*#\s*include\s*([<"])([^>"]+)[>"]')
MARK = re.compile(r"//\s*forbidden\s*$")


def standard_header(name):
    """A C++ standard library header: no folder and no .h (<vector>, <cmath>)."""
    return "/" not in name and "." not in name


def verdict(rel, module, kind, name):
    """None if allowed, else why not."""
    if kind == '"':
        if OURS[module](name):
            return None
        return f"{module}/ may not include {name}"
    for pattern, where, what in THIRD_PARTY:
        if re.match(pattern, name):
            if re.match(where, rel):
                return None
            return f"{what} may not be included here"
    if name in STD_FORBIDDEN.get(module, ()):
        return f"{module}/ has no threads, locks or I/O (<{name}>)"
    if module in ("control", "rt") and not standard_header(name):
        return f"{module}/ includes only the standard library{' and Eigen' if module == 'control' else ''}"
    return None


def scan(root):
    """[(file:line, message, marked)] for every forbidden include under root."""
    found = []
    for module in MODULES:
        folder = root / module
        if not folder.is_dir():
            continue
        for path in sorted(folder.rglob("*")):
            if path.suffix not in SOURCE_SUFFIXES or not path.is_file():
                continue
            rel = path.relative_to(root).as_posix()
            with open(path, encoding="utf-8") as f:
                for number, line in enumerate(f, 1):
                    match = INCLUDE.match(line)
                    if not match:
                        continue
                    why = verdict(rel, module, match.group(1), match.group(2))
                    if why:
                        found.append((f"{rel}:{number}", f"{match.group(0).strip()}: {why}",
                                      bool(MARK.search(line))))
    return found


def marked_lines(root):
    lines = []
    for module in MODULES:
        for path in sorted((root / module).rglob("*")) if (root / module).is_dir() else []:
            if path.suffix in SOURCE_SUFFIXES and path.is_file():
                with open(path, encoding="utf-8") as f:
                    for number, line in enumerate(f, 1):
                        if INCLUDE.match(line) and MARK.search(line):
                            lines.append(f"{path.relative_to(root).as_posix()}:{number}")
    return lines


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", nargs="?", default=pathlib.Path(__file__).resolve().parent.parent, type=pathlib.Path)
    parser.add_argument("--expect-marked", action="store_true")
    args = parser.parse_args()
    root = args.root.resolve()
    found = scan(root)
    for where, message, _ in found:
        print(f"{where}: {message}")
    if args.expect_marked:
        expected = set(marked_lines(root))
        got = {where for where, _, _ in found}
        missed = sorted(expected - got)
        extra = sorted(got - expected)
        for where in missed:
            print(f"{where}: marked forbidden, but the check let it through")
        for where in extra:
            print(f"{where}: flagged, but not marked forbidden")
        if missed or extra or not expected:
            return 1
        print(f"check_includes: the {len(expected)} marked forbidden includes, and only those, were found")
        return 0
    if found:
        print(f"check_includes: {len(found)} forbidden include(s)")
        return 1
    print("check_includes: no forbidden include")
    return 0


if __name__ == "__main__":
    sys.exit(main())
