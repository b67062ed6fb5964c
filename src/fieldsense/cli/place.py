"""``fieldsense place``: static nodes by lazy greedy mutual information."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from fieldsense.cli.common import add_quiet_option, command, load_config, progress_bar
from fieldsense.errors import InputError

HELP = "place static nodes by lazy greedy mutual information"


def add_parser(sub: Any) -> None:
    """Register the subcommand."""
    c = command(sub, "place", HELP)
    c.add_argument("--count", type=int, help="number of nodes (default: [static].count)")
    c.add_argument("--out", type=Path, required=True, help="nodes CSV: node,x,y,z,mi_gain")
    add_quiet_option(c)
    c.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Place the nodes and write their CSV."""
    from fieldsense.io.tables import write_nodes
    from fieldsense.planning.mission import place_static, static_candidates

    cfg = load_config(args)
    count = cfg.static.count if args.count is None else args.count
    n = len(static_candidates(cfg))
    if not 0 <= count <= n:
        raise InputError(f"--count: must be between 0 and the {n} candidate poses, got {count}")
    with progress_bar(args, "place: nodes") as progress:
        placement = place_static(cfg, count, progress=progress)
    ids = [f"s{i + 1}" for i in range(count)]
    write_nodes(args.out, ids, placement.poses, placement.gains)
    print(
        f"placed {count} static nodes among {n} candidates; mutual information reached "
        f"I(A; V\\A) = {placement.mutual_information:.3f} nats; wrote {args.out}"
    )
    return 0
