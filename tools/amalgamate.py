#!/usr/bin/env python3
# SPDX-License-Identifier: MIT
"""Generate single_include/samor/samor.hpp from include/samor/samor.hpp.

Every `#include <samor/...>` is inlined recursively, each header once (#pragma once
semantics); system and third-party includes are kept as they are; `#pragma once` and the
SPDX lines of inlined headers are dropped in favour of one of each at the top.

    python3 tools/amalgamate.py          # (re)write single_include/samor/samor.hpp
    python3 tools/amalgamate.py --check  # exit 1 if the committed file is out of date
    python3 tools/amalgamate.py --index  # build from the headers staged in git (git add),
                                         # ignoring unstaged edits, and stage the result
"""

import argparse
import difflib
import pathlib
import re
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
INCLUDE_DIR = ROOT / "include"
ENTRY = "samor/samor.hpp"
OUTPUT = ROOT / "single_include" / "samor" / "samor.hpp"
COMMAND = "python3 tools/amalgamate.py"

SAMOR_INCLUDE = re.compile(r'^\s*#\s*include\s*[<"](samor/[^>"]+)[>"]')
PRAGMA_ONCE = re.compile(r"^\s*#\s*pragma\s+once\b")
SPDX = re.compile(r"^\s*//\s*SPDX-License-Identifier:")


def read_worktree(rel):
    path = INCLUDE_DIR / rel
    return path.read_text(encoding="utf-8") if path.is_file() else None


def read_index(rel):
    r = subprocess.run(["git", "-C", str(ROOT), "show", f":include/{rel}"],
                       capture_output=True)
    return r.stdout.decode("utf-8") if r.returncode == 0 else None


def index_headers():
    r = subprocess.run(["git", "-C", str(ROOT), "ls-files", "--cached", "include/samor"],
                       capture_output=True, text=True, check=True)
    return {line[len("include/"):] for line in r.stdout.splitlines() if line.endswith(".hpp")}


class Amalgamator:
    def __init__(self, read=read_worktree):
        self.seen = set()
        self.out = []
        self.read = read

    def inline(self, rel, included_from):
        if rel in self.seen:
            return
        text = self.read(rel)
        if text is None:
            sys.exit(f"amalgamate.py: {included_from}: includes <{rel}>, "
                     f"which is not a file under include/")
        self.seen.add(rel)
        self.out.append(f"// ---- begin {rel} ----\n")
        for lineno, line in enumerate(text.splitlines(), 1):
            if PRAGMA_ONCE.match(line) or SPDX.match(line):
                continue
            m = SAMOR_INCLUDE.match(line)
            if m:
                self.inline(m.group(1), f"include/{rel}:{lineno}")
                continue
            self.out.append(line.rstrip() + "\n")
        self.out.append(f"// ---- end {rel} ----\n")


def amalgamate(from_index=False):
    a = Amalgamator(read_index if from_index else read_worktree)
    a.inline(ENTRY, "amalgamate.py")
    header = (
        "// SPDX-License-Identifier: MIT\n"
        "// samor, single-header edition. GENERATED FILE, DO NOT EDIT:\n"
        f"// made from include/{ENTRY} by `{COMMAND}`.\n"
        "#pragma once\n"
    )
    if from_index:
        every = index_headers()
    else:
        every = {p.relative_to(INCLUDE_DIR).as_posix() for p in (INCLUDE_DIR / "samor").rglob("*.hpp")}
    return header + "".join(a.out), sorted(every - a.seen)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="do not write; exit 1 if the committed file differs")
    parser.add_argument("--index", action="store_true",
                        help="read the headers staged in git instead of the working tree, "
                             "write the result and stage it")
    args = parser.parse_args()

    text, unreached = amalgamate(from_index=args.index)
    for rel in unreached:
        print(f"amalgamate.py: note: include/{rel} is not reachable from include/{ENTRY} "
              "and is not in the single header", file=sys.stderr)
    shown = OUTPUT.relative_to(ROOT)
    if args.check:
        current = OUTPUT.read_text(encoding="utf-8") if OUTPUT.is_file() else ""
        if current != text:
            diff = list(difflib.unified_diff(current.splitlines(True), text.splitlines(True),
                                             f"{shown} (committed)", f"{shown} (from include/)"))
            sys.stdout.writelines(diff[:40])
            if len(diff) > 40:
                print(f"... ({len(diff) - 40} more diff lines)")
            print(f"{shown} is out of date with include/; regenerate it with `{COMMAND}` "
                  "and commit the result.", file=sys.stderr)
            return 1
        print(f"{shown} is up to date")
        return 0
    OUTPUT.parent.mkdir(parents=True, exist_ok=True)
    if OUTPUT.is_file() and OUTPUT.read_text(encoding="utf-8") == text:
        print(f"{shown}: unchanged")
    else:
        OUTPUT.write_text(text, encoding="utf-8")
        print(f"{shown}: written ({text.count(chr(10))} lines)")
    if args.index:
        subprocess.run(["git", "-C", str(ROOT), "add", str(shown)], check=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
