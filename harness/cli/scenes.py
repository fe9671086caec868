"""`photonbench scenes`: the built-in scenes and the external ones found."""
from __future__ import annotations


def add_parser(sub):
    p = sub.add_parser("scenes", help="list built-in scenes and the external ones found")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from engine.scene import builtin as scenes
    for name, status in scenes.available():
        print(f"{name:<20s} {status}")
    return 0
