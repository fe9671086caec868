"""`photonbench strategies`: every valid algorithm/layout pair and each algorithm's parameters."""
from __future__ import annotations


def add_parser(sub):
    p = sub.add_parser("strategies", help="list every valid algorithm/layout pair and their parameters")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from engine.layouts import valid_pairs
    from engine.traversal import STRATEGIES
    print("algorithm/layout pairs (use --strategy ALGO/LAYOUT or --strategy ALGO --layout LAYOUT):")
    for algo, lay in valid_pairs():
        print(f"  {algo}/{lay}")
    print("parameters (--param KEY=VALUE):")
    import dataclasses
    for name, cls in sorted(STRATEGIES.items()):
        fields = [f"{f.name}={f.default}" for f in dataclasses.fields(cls.Params)]
        print(f"  {name:<12s} {', '.join(fields) or '(none)'}")
    return 0
