"""``python -m sb3_irp.campaign {run,status} CAMPAIGN.yml``: run the missing cells of a campaign, or show its grid."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from sb3_irp.zoo import ZooError
from sb3_irp.zoo.cli import one_line_errors

PROG = "sb3_irp.campaign"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sb3_irp.campaign", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run the cells that are not done (resumable)")
    run.add_argument("campaign", help="campaign file (YAML; docs/usage.md, 'Campaigns')")
    run.add_argument("--workers", type=int, default=None, help="parallel cells (default: the CPU count)")
    run.add_argument("--ray", default=None, metavar="ADDRESS",
                     help="run each cell as a Ray task (num_cpus=1) on the cluster at ADDRESS ('auto': the running "
                          "cluster, 'local': a new local instance with --workers CPUs)")  # fmt: skip
    run.add_argument("--max-hours", type=float, default=None,
                     help="start only cells that finish within H hours (from the measured cell durations)")  # fmt: skip
    run.add_argument("--dry-run", action="store_true", help="list the cells that would run, run nothing")
    status = sub.add_parser("status", help="grid of done / running / missing / failed cells, hours left")
    status.add_argument("campaign", help="campaign file (YAML)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    with one_line_errors(PROG):
        from sb3_irp.campaign.spec import load_campaign

        if getattr(args, "workers", None) is not None and args.workers < 1:
            raise ZooError(f"--workers must be at least 1, got {args.workers}")
        if getattr(args, "max_hours", None) is not None and not args.max_hours >= 0:
            raise ZooError(f"--max-hours must be a number of hours >= 0, got {args.max_hours}")
        campaign = load_campaign(args.campaign)
        if args.command == "status":
            from sb3_irp.campaign.status import campaign_status, format_status

            print(format_status(campaign, campaign_status(campaign)))
            return 0
        from sb3_irp.campaign.runner import run_campaign

        report = run_campaign(campaign, workers=args.workers, ray_address=args.ray, max_hours=args.max_hours,
                              dry_run=args.dry_run)  # fmt: skip
        if report.interrupted:
            return 130
        return 1 if report.failed else 0


if __name__ == "__main__":
    sys.exit(main())
