"""Group the SKIPPED lines of a pytest -ra log by why they skipped, so CI says what it did not test.

Usage: python .ci/skip_summary.py PYTEST_LOG. Standard library only (it runs after the suite, in any
environment). Each reason falls in the first group whose pattern matches; the rest are listed as is.
"""

from __future__ import annotations

import re
import sys
from collections import OrderedDict
from pathlib import Path
from typing import Dict, List, Tuple

# (group title, pattern on the skip reason), checked in order.
GROUPS: Tuple[Tuple[str, str], ...] = (
    ("nuplan-devkit not installed (the plugin's devkit tests)", r"nuplan-devkit|No module named 'nuplan"),
    ("tuplan_garage not installed (PDM planners)", r"tuplan"),
    ("../shared data absent (real AV2 / nuPlan files)", r"shared|Argoverse 2 scenario folder"),
    ("av2 package not installed (official AV2 API cross-checks)", r"'av2|av2\."),
    ("scikit-learn not installed", r"sklearn"),
    ("mamba_ssm / CUDA not available", r"mamba_ssm|CUDA|cuda"),
    ("fused CPU kernels not built", r"CPU kernels"),
)
SKIPPED = re.compile(r"^SKIPPED \[(\d+)\] ([^:]+)(?::\d+)?: (.*)$")


def summarize(lines: List[str]) -> str:
    """The summary text for the lines of one pytest log."""
    counts: Dict[str, int] = OrderedDict((title, 0) for title, _ in GROUPS)
    files: Dict[str, List[str]] = {title: [] for title, _ in GROUPS}
    other: List[str] = []
    for line in lines:
        match = SKIPPED.match(line.strip())
        if not match:
            continue
        count, path, reason = int(match.group(1)), match.group(2), match.group(3)
        title = next((t for t, pattern in GROUPS if re.search(pattern, reason)), None)
        if title is None:
            other.append(f"  {count:4d}  {path}: {reason}")
            continue
        counts[title] += count
        if path not in files[title]:
            files[title].append(path)
    total = sum(counts.values()) + sum(int(o.split()[0]) for o in other)
    out = [f"== not tested in this run: {total} skipped (a module skipped at import counts once) =="]
    for title, count in counts.items():
        if count:
            where = ", ".join(Path(p).name for p in files[title][:4]) + (" ..." if len(files[title]) > 4 else "")
            out.append(f"  {count:4d}  {title}  [{len(files[title])} file(s): {where}]")
    out += other
    return "\n".join(out)


def main(argv: List[str]) -> int:
    if len(argv) != 2:
        print(__doc__.strip().splitlines()[2], file=sys.stderr)
        return 2
    print(summarize(Path(argv[1]).read_text(errors="replace").splitlines()))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
