"""``python -m sb3_raif.mkl_preload``: the library that makes MKL run its own kernels on AMD CPUs.

Prints the path of the library of :func:`sb3_raif.common.mkl_vendor.build_mkl_shim` (building it
once), for ``LD_PRELOAD``::

    export LD_PRELOAD=$(python -m sb3_raif.mkl_preload)
    python -m sb3_raif.mkl_preload --if-needed     # nothing where MKL runs its own kernels already
"""

from __future__ import annotations

import argparse
import sys

from sb3_raif.common.mkl_vendor import build_mkl_shim, mkl_fast_kernels


def main(argv: list[str] | None = None) -> int:
    """The command line: print the library's path (see the module doc); the exit status."""
    parser = argparse.ArgumentParser(
        prog="python -m sb3_raif.mkl_preload",
        description="Print the path of a library that, preloaded with LD_PRELOAD, makes MKL run its "
        "CPU-specific kernels on AMD CPUs (building it once with the C compiler).",
    )
    parser.add_argument(
        "--if-needed",
        action="store_true",
        help="print nothing when MKL already runs its own kernels, or torch has no MKL",
    )
    args = parser.parse_args(argv)
    if args.if_needed and mkl_fast_kernels() is not False:
        return 0
    try:
        print(build_mkl_shim())
    except RuntimeError as err:
        print(f"sb3_raif.mkl_preload: {err}", file=sys.stderr)
        return 0 if args.if_needed else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
