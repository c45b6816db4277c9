#!/usr/bin/env python3
"""Python >= 3.10 import fix for MinkowskiEngine 0.5.4 sources (idempotent).

`from collections import Sequence` -> `from collections.abc import Sequence`; where other
names share the line (MinkowskiKernelGenerator.py: `from collections import Sequence,
namedtuple`), those stay imported from `collections`.
Usage: patch_me_collections.py DIR [DIR ...]   (every *.py below DIR is patched)
"""
import os
import re
import sys

PAT = re.compile(r"^from collections import ([^\n]*\bSequence\b[^\n]*)$", re.M)


def fix(m):
    names = [n.strip() for n in m.group(1).split(",")]
    rest = [n for n in names if n != "Sequence"]
    out = "from collections.abc import Sequence"
    if rest:
        out = "from collections import " + ", ".join(rest) + "\n" + out
    return out


def main():
    n = 0
    for root in sys.argv[1:]:
        for d, _, fs in os.walk(root):
            for f in fs:
                if not f.endswith(".py"):
                    continue
                p = os.path.join(d, f)
                s = open(p).read()
                # also repair the result of a naive sed (".abc import Sequence, namedtuple")
                s2 = re.sub(r"^from collections\.abc import Sequence, ([^\n]+)$",
                            r"from collections import \1\nfrom collections.abc import Sequence", s, flags=re.M)
                s2 = PAT.sub(fix, s2)
                if s2 != s:
                    open(p, "w").write(s2)
                    print("patched", p)
                    n += 1
    print(n, "files patched")


if __name__ == "__main__":
    main()
