"""``platoon reproduce [--out DIR] [--quick] [--section NAME ...]``: the main job."""
from __future__ import annotations


def register(sub):
    p = sub.add_parser(
        "reproduce",
        help="regenerate the paper's analysis, figures and the claims table",
        description="Regenerate the paper's stability analysis, simulations and figures into "
        "a folder, with a claims table (claims.md, claims.json) putting each claim of the paper "
        "beside the toolkit's value and a verdict.",
    )
    p.add_argument("--out", default="results/reproduce",
                   help="output folder: new, empty, or an earlier `platoon reproduce` run, which is "
                   "replaced (default: %(default)s)")
    p.add_argument("--quick", action="store_true", help="smaller grids and Monte Carlo counts")
    p.add_argument("--section", action="append", dest="sections", metavar="NAME",
                   help="run only this section (repeatable)")
    p.set_defaults(func=run)


def run(args) -> int:
    from analysis.files import check_output_dir
    from platoon.reproduce import OWNED, SECTIONS, reproduce

    unknown = [n for n in args.sections or () if n not in SECTIONS]
    if unknown:
        raise ValueError(f"--section must be among {', '.join(SECTIONS)}, got {', '.join(unknown)}")
    check_output_dir(args.out, owned=OWNED, command="platoon reproduce")
    claims = reproduce(args.out, sections=args.sections, quick=args.quick)
    bad = [c for c in claims if c.verdict == "error"]
    print(f"wrote {args.out}/claims.md ({len(claims)} claims, {len(bad)} errors)")
    for c in claims:
        print(f"  {c.verdict:>18}  {c.where}: {c.toolkit}")
    return 1 if bad else 0
