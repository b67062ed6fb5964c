"""``fieldsense place``: static nodes by greedy mutual information."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from fieldsense.cli.common import add_quiet_option, command, load_config, progress_bar
from fieldsense.errors import InputError

HELP = "place static nodes by greedy mutual information"


def add_parser(sub: Any) -> None:
    """Register the subcommand."""
    c = command(sub, "place", HELP)
    c.add_argument("--count", type=int, help="number of nodes (default: [static].count)")
    c.add_argument("--out", type=Path, required=True, help="nodes CSV: node,x,y,z,mi_gain")
    add_quiet_option(c)
    c.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Place the nodes and write their CSV."""
    from fieldsense.gp.prior import prior_from_config
    from fieldsense.io.tables import write_nodes
    from fieldsense.planning.mission import place_static, static_candidates, static_readings
    from fieldsense.planning.placement import describe

    cfg = load_config(args)
    count = cfg.static.count if args.count is None else args.count
    poses = static_candidates(cfg)
    n = len(poses)
    if not 0 <= count <= n:
        raise InputError(f"--count: must be between 0 and the {n} candidate poses, got {count}")
    prior = prior_from_config(cfg)
    print(f"fieldsense place: {describe(prior, static_readings(cfg, poses))}", flush=True)
    with progress_bar(args, "place: nodes") as progress:
        placement = place_static(cfg, count, prior=prior, progress=progress)
    ids = [f"s{i + 1}" for i in range(count)]
    write_nodes(args.out, ids, placement.poses, placement.gains)
    print(
        f"placed {count} static nodes among {n} candidates by greedy MI "
        f"({placement.evaluations:,} evaluations); mutual information reached "
        f"I(A; V\\A) = {placement.mutual_information:.3f} nats; wrote {args.out}"
    )
    return 0
