"""``maxdt systems``: the simulated systems, their states, actions and parameters."""

from __future__ import annotations

import json


def run(args) -> int:
    from ..core.systems import describe_systems

    systems = describe_systems()
    if args.json:
        print(json.dumps(systems, indent=2))
    else:
        for s in systems:
            print(f"{s['name']:22s} states {len(s['state_names'])}: {', '.join(s['state_names'])}")
            print(f"{'':22s} actions {len(s['action_names'])}: {', '.join(s['action_names'])}")
            print(f"{'':22s} parameters: " + ", ".join(f"{k}={v:g}" for k, v in s["parameters"].items()))
    return 0


def register(sub) -> None:
    s = sub.add_parser("systems", help="list the simulated systems")
    s.add_argument("--json", action="store_true", help="print a JSON list")
    s.set_defaults(func=run)
