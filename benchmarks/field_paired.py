"""Paired differences of field-bench episodes: policy B minus policy A on the same searches.

    .venv/bin/python benchmarks/field_paired.py --a OUT_A --b OUT_B [--only SCENARIO,...] \
        [--policy-a field-search] [--policy-b field-search]

Reads the stored episode files (OUT/episodes/SCENARIO_POLICY...jsonl) of two field-bench
folders, pairs episodes by index (the same world seed: the same target and launch), and
prints per scenario the two means, the mean of the per-search differences (B - A) with its
95% interval (1.96 standard errors), how many searches B took fewer, equal, more steps, and
the shares found. Steps of a search not found are the budget's (what run_episode records).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path


def episodes(folder: Path, scenario: str, policy: str) -> dict[int, dict]:
    """Episode records by index from the one file of `scenario` and `policy` in `folder`."""
    # A budgeted policy's file is SCENARIO_POLICY_BUDGET-..., an unbudgeted one's (the
    # baselines) SCENARIO_POLICY-pm...: "lawnmower" must not match "lawnmower-look".
    prefix = f"{scenario}_{policy}"
    files = sorted(f for f in (folder / "episodes").glob(f"{prefix}*.jsonl")
                   if f.name[len(prefix):].startswith(("_", "-pm")))
    if len(files) != 1:
        raise SystemExit(f"{folder}: expected one episode file of {scenario} / {policy}, "
                         f"found {len(files)}")
    out = {}
    for line in files[0].read_text(encoding="utf-8").splitlines():
        record = json.loads(line) if line.strip().startswith("{") else None
        if record and "index" in record and "steps" in record:
            out[int(record["index"])] = record
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--a", required=True, type=Path, help="the reference's field-bench folder")
    parser.add_argument("--b", required=True, type=Path, help="the variant's field-bench folder")
    parser.add_argument("--only", default=None, help="scenarios, comma-separated (default: "
                        "every scenario with episodes in both)")
    parser.add_argument("--policy-a", default="field-search")
    parser.add_argument("--policy-b", default="field-search")
    args = parser.parse_args()
    if args.only:
        names = args.only.split(",")
    else:
        names = sorted({p.name.split("_", 1)[0] for p in (args.b / "episodes").glob("*.jsonl")})
    print("| scenario | searches | A mean | B mean | B - A paired ± 95% | B fewer / equal / more "
          "| found A / B |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for name in names:
        a = episodes(args.a, name, args.policy_a)
        b = episodes(args.b, name, args.policy_b)
        common = sorted(set(a) & set(b))
        if not common:
            continue
        diffs = [b[i]["steps"] - a[i]["steps"] for i in common]
        k = len(diffs)
        mean = sum(diffs) / k
        sd = math.sqrt(sum((d - mean) ** 2 for d in diffs) / (k - 1)) if k > 1 else math.nan
        half = 1.96 * sd / math.sqrt(k)
        mean_a = sum(a[i]["steps"] for i in common) / k
        mean_b = sum(b[i]["steps"] for i in common) / k
        fewer = sum(d < 0 for d in diffs)
        equal = sum(d == 0 for d in diffs)
        found_a = sum(bool(a[i]["found"]) for i in common) / k
        found_b = sum(bool(b[i]["found"]) for i in common) / k
        print(f"| {name} | {k} | {mean_a:.1f} | {mean_b:.1f} | {mean:+.1f} ± {half:.1f} | "
              f"{fewer} / {equal} / {k - fewer - equal} | {found_a:.0%} / {found_b:.0%} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
