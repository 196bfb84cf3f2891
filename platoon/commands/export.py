"""``platoon export [--out DIR] [--compile/--no-compile] [--force] [--json]``.

Exports every function generated from the models (:mod:`analysis.export`) into the
content-hashed cache folder (reused when the models are unchanged and every file's sha256 matches
the manifest; a damaged folder is generated again), and optionally copies it to ``--out DIR``
(empty, or holding an earlier export, which is replaced; each file checked against its hash).
Prints the folder, the key, the number of functions and whether a compiled library was built.
"""
from __future__ import annotations


def register(sub):
    p = sub.add_parser(
        "export",
        help="export the generated functions (serialized, C sources, compiled library)",
        description="Export every function generated from the symbolic models: serialized "
        "CasADi functions, C sources and header, a compiled shared library when a C compiler "
        "is found, and manifest.json, into a content-hashed cache folder "
        "($PLATOON_CACHE_DIR overrides the cache root).",
    )
    p.add_argument("--out", metavar="DIR", default=None,
                   help="also copy the exported files into DIR (new, empty, or an earlier "
                   "export, which is replaced)")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--compile", dest="compile", action="store_const", const=True, default=None,
                       help="compile the C sources (error if there is no C compiler)")
    group.add_argument("--no-compile", dest="compile", action="store_const", const=False,
                       help="do not compile (default: compile if a C compiler is found)")
    p.add_argument("--force", action="store_true", help="regenerate even if the folder is valid")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    import json

    from analysis.export import OUT_PATTERNS, export_functions
    from analysis.files import check_output_dir

    if args.out is not None:  # before any work, named as on the command line
        check_output_dir(args.out, owned=OUT_PATTERNS, command="platoon export")
    try:
        result = export_functions(args.out, compile=args.compile, force=args.force)
    except OSError as exc:  # the cache cannot be written (read-only, full): one line, the fix
        raise ValueError(f"cannot write the generated-code cache ({exc.strerror or exc}: "
                         f"{exc.filename or ''}); set PLATOON_CACHE_DIR to a writable folder") from None
    info = {
        "folder": str(result.folder),
        "key": result.key,
        "functions": len(result.manifest["functions"]),
        "compiled": result.compiled,
        "created": result.created,
        "out": str(result.out) if result.out else None,
        "casadi_version": result.manifest["casadi_version"],
        "repaired": list(result.repaired),
    }
    if args.json:
        print(json.dumps(info, indent=1))
        return 0
    state = "generated" if result.created else "reused"
    print(f"{state} {result.folder}")
    if result.repaired:
        print(f"  (the folder was damaged and generated again: {'; '.join(result.repaired)})")
    print(f"  key       {result.key}")
    print(f"  functions {info['functions']}")
    print(f"  compiled  {'yes' if result.compiled else 'no (serialized functions only)'}")
    if result.out:
        print(f"  copied to {result.out}")
    return 0
